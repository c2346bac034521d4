"""The MADA-MDP as a stack of batched stages over ``P`` platoons of ``N`` vehicles.

One stack serves every view: the PettingZoo env and its wrappers hold a stack with ``P = 1``,
the SB3 VecEnv one with ``P = n_platoons``. Each stage holds only its own state (the vehicles,
an action queue, an observation history) and calls :mod:`sb3_cacc.envs.core` for the maths:

- :class:`PlatoonBatch`: the vehicles, scenario resets, dynamics, reward, collision (docs/spec.md §2-6);
- :class:`ActionDelayStage`: per-vehicle FIFO action queues, pending commands in the token (§7);
- :class:`ObservationDelayStage`: stale own features (sensor) and neighbour tokens (V2V) (§7);
- :class:`OVMFilterStage`: action ``(α, β, û)`` → ``u*`` by the OVM filter (§8);
- :class:`OVMGainStage`: action ``(α, β)`` → the OVM command ``u'(α, β)`` (§3, Chu et al.'s control).
- :class:`PredictiveGainStage`: action ``(k_p, k_d, k_a, k_v)`` → the delay-compensating CACC law's
  command on the predicted state (our extension, not the paper's: docs/learner.md).

:class:`Pipeline` puts the tokens together and is what the views talk to.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from . import core
from .config import SCENARIOS, Preset, Randomization


@dataclass
class StepResult:
    """What a stage's ``step`` returns: arrays over platoons (and vehicles)."""

    rewards: np.ndarray  # (P, N)
    terminated: np.ndarray  # (P,) collision
    truncated: np.ndarray  # (P,) horizon reached without collision
    info: dict[str, np.ndarray]  # headway, velocity, acceleration, command: (P, N); collision: (P,)


def _validate_actions(actions: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    actions = np.asarray(actions, dtype=np.float64)
    if actions.shape != shape:
        if actions.size == int(np.prod(shape)):
            actions = actions.reshape(shape)
        else:
            raise ValueError(f"actions have shape {actions.shape}, expected {shape} (platoons, vehicles, action dim)")
    if np.count_nonzero(np.isfinite(actions)) != actions.size:  # ndarray.all() goes through a Python wrapper
        raise ValueError("actions contain NaN or inf; every command must be a finite number")
    return actions


class Stage:
    """A layer of the pipeline. Subclasses wrap ``inner`` and override what they change."""

    inner: "Stage"

    def __init__(self, inner: "Stage") -> None:
        self.inner = inner

    @property
    def base(self) -> "PlatoonBatch":
        return self.inner.base

    @property
    def action_low(self) -> np.ndarray:
        return self.inner.action_low

    @property
    def action_high(self) -> np.ndarray:
        return self.inner.action_high

    @property
    def extra_columns(self) -> tuple[str, ...]:
        """Names of the row columns after the five features."""
        return self.inner.extra_columns

    def reset(self, mask: np.ndarray, options: dict[str, Any] | None = None) -> None:
        """Reset the platoons where ``mask`` is true (the base draws their initial state first)."""
        self.inner.reset(mask, options)

    def step(self, actions: np.ndarray) -> StepResult:
        return self.inner.step(actions)

    def own_rows(self) -> np.ndarray:
        """``(P, N, W)``: what each vehicle knows of itself."""
        return self.inner.own_rows()

    def published_rows(self) -> np.ndarray:
        """``(P, N, W)``: what each vehicle's neighbours receive from it."""
        return self.inner.published_rows()

    def stages(self) -> list["Stage"]:
        """This stage and every stage below it, outermost first."""
        return [self] + self.inner.stages()


DELAY_KINDS = ("action", "sensor", "comm")
"""The three per-vehicle delays of docs/spec.md §7: the keys of :attr:`PlatoonBatch.drawn_delays`."""

RANDOMIZED_FIELDS = {"action": "delay_steps", "sensor": "sensor_delay_steps", "comm": "comm_delay_steps"}
"""Each delay kind's range field of :class:`~sb3_cacc.envs.config.Randomization`."""


class PlatoonBatch(Stage):
    """``P`` platoons of ``N`` vehicles behind virtual leaders (docs/spec.md §1-6), float64 state.

    With ``randomize`` (issue 14) every reset draws, per platoon and from that platoon's
    generator, its size ``N_p <= N`` (vehicles ``N_p..N-1`` are absent: simulated but masked out
    of rewards, collisions and observations), its scenario and the delays of the randomised kinds
    (:attr:`drawn_delays`, which the delay stages read); then its initial state, as without.
    """

    def __init__(self, preset: Preset, scenario: str, n_vehicles: int, n_platoons: int, shaping: bool,
                 randomize: Randomization | None = None) -> None:
        self.preset, self.scenario, self.n_vehicles, self.n_platoons = preset, scenario, n_vehicles, n_platoons
        self.shaping = shaping
        self.randomize = randomize
        r = randomize
        self.varying_size = r is not None and r.n_vehicles is not None and r.n_vehicles[0] < n_vehicles
        self.n_active = np.full(n_platoons, n_vehicles, dtype=np.intp)
        """``(P,)`` vehicles present in each platoon's current episode."""
        self.present: np.ndarray | None = None
        """``(P, N)`` presence of each slot's vehicle (``None``: every slot is present)."""
        self.scenarios = np.full(n_platoons, SCENARIOS.index(scenario), dtype=np.intp)
        """``(P,)`` index into :data:`~sb3_cacc.envs.config.SCENARIOS` of each platoon's episode."""
        self.drawn_delays: dict[str, np.ndarray] = {
            kind: np.zeros((n_platoons, n_vehicles), dtype=np.intp)
            for kind in DELAY_KINDS if r is not None and getattr(r, RANDOMIZED_FIELDS[kind]) is not None}
        """``(P, N)`` steps of each randomised delay kind for the current episodes."""
        shape = (n_platoons, n_vehicles)
        self.h, self.v, self.u = np.zeros(shape), np.zeros(shape), np.zeros(shape)
        self._initial = np.zeros((2,) + shape)  # h and v at the start of each platoon's current episode
        self.leader = np.full((n_platoons, preset.horizon + 1), preset.v_star)
        self.t = np.zeros(n_platoons, dtype=np.intp)
        self._v0 = self.leader[:, 0].copy()  # leader[p, t[p]], kept up to date by step and reset
        self._v_pred = core.predecessor_speeds(self.v, self._v0)  # kept as well: the speeds each vehicle follows
        self.rngs = [np.random.default_rng() for _ in range(n_platoons)]
        self._rows: np.ndarray | None = None
        self._ahead: tuple | None = None  # scenario draws made ahead (see _next_initial_states)
        self._platoons = np.arange(n_platoons)
        self._v_opt: np.ndarray | None = None  # v°(h) of the current state, float64, kept for the OVM gain action
        self._low = np.array([preset.u_min])
        self._high = np.array([preset.u_max])

    base = property(lambda self: self)
    action_low = property(lambda self: self._low)
    action_high = property(lambda self: self._high)
    extra_columns = property(lambda self: ())

    def stages(self) -> list[Stage]:
        return [self]

    def keep_ovm_velocity(self) -> None:
        """Keep ``v°(h)`` of the current state (float64) from now on: the OVM gain action's command
        needs it every step, and the features then take it too instead of computing their own."""
        if self._v_opt is None:
            self._v_opt = core.ovm_velocity(self.h, self.preset)

    def ovm_velocity(self) -> np.ndarray:
        """``(P, N)`` ``v°(h)`` of the current state (kept, with :meth:`keep_ovm_velocity`)."""
        return core.ovm_velocity(self.h, self.preset) if self._v_opt is None else self._v_opt

    def seed(self, seeds: Sequence[int | None]) -> None:
        """One generator per platoon, ``np.random.default_rng(seed)`` (as PettingZoo's seeding)."""
        self.rngs = [np.random.default_rng(s) for s in seeds]

    def reset(self, mask: np.ndarray, options: dict[str, Any] | None = None) -> None:
        index = np.asarray(mask).nonzero()[0]
        if not len(index):
            return
        state, leader, rows, episode = self._next_initial_states(index)
        if episode is not None:
            self._apply_episode(index, episode)
        if options:
            drawn = []
            for x in zip(state[0], state[1], leader):  # a loop, not a comprehension: the warning counts frames
                drawn.append(self._apply_options(options, *x))
            state[0], state[1], leader = (np.stack(x) for x in zip(*drawn))
            state[3] = core.predecessor_speeds(state[1], leader[:, 0])
            rows = None
        # New arrays: the last step's info arrays must keep the terminal state. h, v, u and the
        # predecessor speeds become views of one new array, so the reset platoons' rows are one copy.
        # (The leader profile is in no info, so it is overwritten in place: no 2.4 MB copy per reset at P = 256.)
        new = np.array((self.h, self.v, self.u, self._v_pred))
        new[:, index] = state  # docs/spec.md §6: the applied acceleration is 0 at reset
        self.h, self.v, self.u, self._v_pred = new
        self._initial[:, index] = state[:2]  # the views' reset infos
        if self._v_opt is not None:  # (a new array: the old one may be referenced)
            self._v_opt = self._v_opt.copy()
            self._v_opt[index] = core.ovm_velocity(state[0], self.preset)
        self.leader[index] = leader
        self.t[index] = 0
        self._v0 = self._v0.copy()
        self._v0[index] = leader[:, 0]
        if self._rows is None or len(index) == self.n_platoons:
            self._rows = None
        else:  # the features of the reset platoons only (new array: the old may be referenced)
            if rows is None:
                h, v, u, v_pred = state
                rows = core.vehicle_features(h, v, u, v_pred, self.preset)
            self._rows = self._rows.copy(order="K")  # "K": keeps the feature-major layout
            self._rows[index] = rows

    @property
    def initial_h(self) -> np.ndarray:
        """``(P, N)`` headways at the start of each platoon's current episode (the views' reset infos)."""
        return self._initial[0]

    @property
    def initial_v(self) -> np.ndarray:
        """``(P, N)`` speeds at the start of each platoon's current episode."""
        return self._initial[1]

    def _next_initial_states(self, index: np.ndarray):
        """The next scenario draw of the platoons in ``index``: ``(state, leader, rows, episode)``,
        ``state`` ``(4, len(index), N)`` their initial ``h, v, u`` (``u = 0``) and predecessor speeds.

        Each platoon's generator is used in the same order as one draw per reset, but the draws
        and their features are made ahead, for every platoon at once: a VecEnv resetting one or
        two platoons a step then copies rows instead of running ~30 numpy calls on 16 numbers.
        A new set of generators (``seed``) discards what was drawn ahead.
        """
        if self._ahead is None or self._ahead[0] is not self.rngs:
            ready = np.zeros(self.n_platoons, dtype=bool)
            episode = None if self.randomize is None else {
                "n": np.empty(self.n_platoons, dtype=np.intp), "scenario": self.scenarios.copy(),
                **{kind: np.empty_like(a) for kind, a in self.drawn_delays.items()}}
            self._ahead = (self.rngs, ready, np.zeros((4, self.n_platoons, self.n_vehicles)),
                           np.empty_like(self.leader), np.empty((self.n_platoons, self.n_vehicles, core.N_FEATURES)),
                           episode)
        rngs, ready, state, leader, rows, episode = self._ahead
        if np.count_nonzero(ready[index]) < len(index):  # draw for every platoon that has nothing drawn ahead
            todo = np.flatnonzero(~ready)
            if episode is not None:  # the episode's settings first, then its initial state (same generator)
                self._draw_episodes(todo, [rngs[k] for k in todo], episode)
                scenario_of = episode["scenario"][todo]
            else:
                scenario_of = np.full(len(todo), SCENARIOS.index(self.scenario))
            for s in np.unique(scenario_of):  # one vectorized draw per scenario
                group = todo[scenario_of == s]
                state[0, group], state[1, group], leader[group] = core.sample_initial_states(
                    SCENARIOS[s], self.n_vehicles, [rngs[k] for k in group], self.preset)
            state[3, todo] = core.predecessor_speeds(state[1, todo], leader[todo, 0])
            h, v, u, v_pred = state[:, todo]  # u stays 0
            rows[todo] = core.vehicle_features(h, v, u, v_pred, self.preset)
            ready[todo] = True
        ready[index] = False
        drawn = None if episode is None else {k: a[index] for k, a in episode.items()}
        return state[:, index], leader[index], rows[index], drawn

    def _draw_episodes(self, todo: np.ndarray, rngs: list[np.random.Generator], out: dict[str, np.ndarray]) -> None:
        """The randomised settings of one episode of each platoon in ``todo`` (one draw sequence
        per generator: size, scenario, then each randomised delay kind; vectorized over vehicles)."""
        r, n = self.randomize, self.n_vehicles
        assert r is not None, "only a randomised batch draws episodes"
        for k, rng in zip(todo.tolist(), rngs):
            if r.n_vehicles is not None:
                out["n"][k] = rng.integers(r.n_vehicles[0], r.n_vehicles[1] + 1)
            else:
                out["n"][k] = n
            if r.scenarios is not None:
                out["scenario"][k] = SCENARIOS.index(r.scenarios[rng.integers(len(r.scenarios))])
            per_vehicle = r.heterogeneous
            if not isinstance(per_vehicle, bool) and self.drawn_delays:  # a mix: this episode's kind
                per_vehicle = bool(rng.random() < per_vehicle)
            for kind in self.drawn_delays:
                low, high = getattr(r, RANDOMIZED_FIELDS[kind])
                out[kind][k] = rng.integers(low, high + 1, size=n if per_vehicle else 1)

    def _apply_episode(self, index: np.ndarray, episode: dict[str, np.ndarray]) -> None:
        """Make the drawn settings of the platoons in ``index`` current (new arrays: infos may hold the old)."""
        self.scenarios = self.scenarios.copy()
        self.scenarios[index] = episode["scenario"]
        for kind in self.drawn_delays:
            self.drawn_delays[kind] = self.drawn_delays[kind].copy()
            self.drawn_delays[kind][index] = episode[kind]
        if self.varying_size:
            self.n_active = self.n_active.copy()
            self.n_active[index] = episode["n"]
            self.present = np.arange(self.n_vehicles) < self.n_active[:, None]

    def _apply_options(self, options: dict[str, Any], h, v, leader):
        allowed = {"headways": self.n_vehicles, "velocities": self.n_vehicles, "leader_velocities": len(leader)}
        unknown = sorted(set(options) - set(allowed))
        if unknown:  # a warning, not an error: PettingZoo's API tests reset with options={"options": 1}
            warnings.warn(f"ignoring unknown reset option(s) {unknown}; known: {sorted(allowed)}", stacklevel=4)
        out = {"headways": h, "velocities": v, "leader_velocities": leader}
        for key, length in allowed.items():
            if options.get(key) is None:
                continue
            value = np.asarray(options[key], dtype=np.float64)
            if value.shape != (length,):
                raise ValueError(f"options[{key!r}] must have {length} values, got shape {value.shape}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"options[{key!r}] contains NaN or inf")
            out[key] = value.copy()
        return out["headways"], out["velocities"], out["leader_velocities"]

    def leader_speed(self, offset: int = 0) -> np.ndarray:
        """``(P,)``: every leader's speed ``offset`` steps from now (the current one is kept, not looked up)."""
        if offset == 0:
            return self._v0
        return self.leader[self._platoons, self.t + offset]

    def predecessor_speeds(self) -> np.ndarray:
        """``(P, N)``: the speed each vehicle follows right now (kept by step and reset)."""
        return self._v_pred

    def step(self, actions: np.ndarray) -> StepResult:
        p = self.preset
        command = actions[..., 0]
        v0_next = self.leader_speed(1)
        self.h, self.v, self.u, self._v_pred = core.platoon_step(self.h, self.v, self._v0, v0_next, command, p,
                                                                 self._v_pred)
        self.t = self.t + 1
        self._v0 = v0_next
        rewards, collision = core.platoon_rewards(self.h, self.v, self.u, p, self.shaping, self.t, self.present)
        if self._v_opt is not None:
            self._v_opt = core.ovm_velocity(self.h, p)
        self._rows = core.vehicle_features(self.h, self.v, self.u, self._v_pred, p, self._v_opt)
        truncated = (self.t >= p.horizon) & ~collision
        info = {"headway": self.h, "velocity": self.v, "acceleration": self.u, "command": command,
                "collision": collision}
        return StepResult(rewards, collision, truncated, info)

    def own_rows(self) -> np.ndarray:
        if self._rows is None:
            self._rows = core.vehicle_features(self.h, self.v, self.u, self.predecessor_speeds(), self.preset,
                                               self._v_opt)
        return self._rows

    published_rows = own_rows


class ActionDelayStage(Stage):
    """Per-vehicle action delay ``k_i`` (docs/spec.md §7, the MADA-MDP transition of paper eq. 2).

    A FIFO queue per vehicle, zero commands at reset; each step the new command enters and the
    oldest runs. When ``aware``, the ``max(k)`` pending commands (oldest first, ``/ u_max``,
    zero-padded past ``k_i``) are appended to the vehicle's row.

    With ``max_steps = K`` (issue 14's ``max_delay``) the queue and the pending block have ``K``
    slots whatever the delays, followed by ``K`` validity masks (``mask_pending_j = 1`` iff slot
    ``j`` holds a pending command, ``j < k_i``): every delay up to ``K`` gives the same row width.
    If the base draws the action delay per episode (``randomize``), the steps are per platoon.
    """

    def __init__(self, inner: Stage, steps: Sequence[int], aware: bool = True, max_steps: int | None = None) -> None:
        super().__init__(inner)
        if len(inner.action_low) != 1:
            raise ValueError("the action delay queues bare acceleration commands: apply it inside the OVM "
                             "filter, i.e. OVMFilter(ActionDelay(env))")
        base = self.base
        self.steps = np.asarray(steps, dtype=np.intp)
        if self.steps.shape != (base.n_vehicles,) or np.any(self.steps < 0):
            raise ValueError(f"delay steps must be {base.n_vehicles} integers >= 0, got {list(steps)}")
        self.aware = aware
        self.padded = max_steps is not None
        self.k_max = int(self.steps.max(initial=0)) if max_steps is None else int(max_steps)
        if self.steps.max(initial=0) > self.k_max:
            raise ValueError(f"action delay steps {list(self.steps)} exceed max_delay_steps={self.k_max}; "
                             f"use delays <= {self.k_max} steps or a larger max_delay")
        self.randomized = "action" in getattr(base, "drawn_delays", {})
        if self.randomized:
            if not self.padded:
                raise ValueError("randomised action delays need a fixed observation width: set max_delay")
            self.steps = np.broadcast_to(self.steps, (base.n_platoons, base.n_vehicles)).copy()
        self.queue = np.zeros((base.n_platoons, base.n_vehicles, self.k_max, 1))
        self._scale = 1.0 / base.preset.u_max
        self._cache: tuple[np.ndarray, np.ndarray] | None = None  # (inner rows, rows with pending)
        self._mask = self._pending_mask()

    def _pending_mask(self) -> np.ndarray:
        """``(P, N, K)`` float validity of the queue slots (the padded layout's mask columns)."""
        mask = core.pending_mask(self.steps, self.k_max).astype(np.float64)
        return np.broadcast_to(mask, (self.base.n_platoons, self.base.n_vehicles, self.k_max))

    @property
    def extra_columns(self) -> tuple[str, ...]:
        own = tuple(f"pending_{j}" for j in range(self.k_max)) if self.aware else ()
        if self.aware and self.padded:
            own += tuple(f"mask_pending_{j}" for j in range(self.k_max))
        return self.inner.extra_columns + own

    def reset(self, mask: np.ndarray, options: dict[str, Any] | None = None) -> None:
        self.inner.reset(mask, options)
        self.queue[mask] = 0.0
        if self.randomized:
            self.steps[mask] = self.base.drawn_delays["action"][mask]
            self._mask = self._pending_mask()
        self._cache = None

    def step(self, actions: np.ndarray) -> StepResult:
        executed, self.queue = core.push_pop_queue(self.queue, self.steps, actions)
        self._cache = None
        result = self.inner.step(executed)
        result.info["command"] = actions[..., 0]  # the command that entered the queue
        return result

    def _with_pending(self, rows: np.ndarray) -> np.ndarray:
        if not self.aware or self.k_max == 0:
            return rows
        if self._cache is not None and self._cache[0] is rows:  # own and published rows are often one array
            return self._cache[1]
        blocks = [rows, self.queue[..., 0] * self._scale] + ([self._mask] if self.padded else [])
        out = np.concatenate(blocks, axis=-1)
        self._cache = (rows, out)
        return out

    def own_rows(self) -> np.ndarray:
        return self._with_pending(self.inner.own_rows())

    def published_rows(self) -> np.ndarray:
        return self._with_pending(self.inner.published_rows())


class ObservationDelayStage(Stage):
    """Sensor delay ``d_i`` and communication delay ``c_i`` (docs/spec.md §7).

    Vehicle i sees its own five features from ``t - d_i`` (its other columns, e.g. the pending
    commands it issued itself, are current); what vehicle j broadcasts reaches its neighbours
    ``c_j`` steps late. Before the first step the history holds the reset state.

    With ``max_steps = K`` (issue 14's ``max_delay``) the history is ``K + 1`` steps deep whatever
    the delays, and every row gains an ``age`` column: the age (s) of the features it carries,
    ``d_i dt`` in a vehicle's own row and ``c_j dt`` in what it publishes, so the token says how
    stale it is. If the base draws these delays per episode (``randomize``), they are per platoon.
    """

    def __init__(self, inner: Stage, sensor_steps: Sequence[int], comm_steps: Sequence[int],
                 max_steps: int | None = None) -> None:
        super().__init__(inner)
        base = self.base
        self.sensor = np.asarray(sensor_steps, dtype=np.intp)
        self.comm = np.asarray(comm_steps, dtype=np.intp)
        for name, s in (("sensor delay", self.sensor), ("communication delay", self.comm)):
            if s.shape != (base.n_vehicles,) or np.any(s < 0):
                raise ValueError(f"{name} steps must be {base.n_vehicles} integers >= 0, got {list(s)}")
        longest = int(max(self.sensor.max(initial=0), self.comm.max(initial=0)))
        self.padded = max_steps is not None
        if max_steps is not None and longest > max_steps:
            raise ValueError(f"sensor/communication delay steps up to {longest} exceed max_delay_steps={max_steps}; "
                             f"use delays <= {max_steps} steps or a larger max_delay")
        drawn = getattr(base, "drawn_delays", {})
        self.randomized = tuple(k for k in ("sensor", "comm") if k in drawn)
        if self.randomized and not self.padded:
            raise ValueError("randomised sensor/communication delays need a fixed observation width: set max_delay")
        if self.padded:
            shape = (base.n_platoons, base.n_vehicles)
            self.sensor = np.broadcast_to(self.sensor, shape).copy()
            self.comm = np.broadcast_to(self.comm, shape).copy()
        self.depth = (longest if max_steps is None else int(max_steps)) + 1
        self._platoons = np.arange(base.n_platoons)[:, None]
        self._ages()
        self._own_hist: np.ndarray | None = None
        self._pub_hist: np.ndarray | None = None
        self._ptr = 0
        self._vehicles = np.arange(base.n_vehicles)

    def _record(self, fill: bool) -> None:
        """Push the inner rows into the history; ``fill`` overwrites all of it (first reset)."""
        own, pub = self.inner.own_rows(), self.inner.published_rows()
        if fill or self._own_hist is None or self._pub_hist is None:
            shape = (own.shape[0], self.depth) + own.shape[1:]
            self._own_hist, self._pub_hist = np.empty(shape), np.empty(shape)
            self._own_hist[:] = own[:, None]
            self._pub_hist[:] = pub[:, None]
            return
        self._ptr = (self._ptr + 1) % self.depth
        self._own_hist[:, self._ptr] = own
        self._pub_hist[:, self._ptr] = pub

    def _ages(self) -> None:
        """The age columns ``(P, N, 1)`` of the own and the published rows (padded layout)."""
        dt = self.base.preset.dt
        self._own_age, self._pub_age = (self.sensor * dt)[..., None], (self.comm * dt)[..., None]

    @property
    def extra_columns(self) -> tuple[str, ...]:
        return self.inner.extra_columns + (("age",) if self.padded else ())

    def _stale(self, hist: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """``hist`` rows ``steps`` steps old, ``(P, N, W)``."""
        index = (self._ptr - steps) % self.depth
        if index.ndim == 1:
            return hist[:, index, self._vehicles]
        return hist[self._platoons, index, self._vehicles]

    def reset(self, mask: np.ndarray, options: dict[str, Any] | None = None) -> None:
        self.inner.reset(mask, options)
        for kind in self.randomized:
            getattr(self, kind)[mask] = self.base.drawn_delays[kind][mask]
        if self.randomized:
            self._ages()
        if self._own_hist is None or self._pub_hist is None or mask.all():
            self._record(fill=True)
        else:  # platoons just reset: their whole history is the reset state
            own, pub = self.inner.own_rows(), self.inner.published_rows()
            self._own_hist[mask] = own[mask][:, None]
            self._pub_hist[mask] = pub[mask][:, None]

    def step(self, actions: np.ndarray) -> StepResult:
        result = self.inner.step(actions)
        self._record(fill=False)
        return result

    def own_rows(self) -> np.ndarray:
        rows = self.inner.own_rows().copy()
        assert self._own_hist is not None, "reset() first"
        stale = self._stale(self._own_hist, self.sensor)
        rows[..., : core.N_FEATURES] = stale[..., : core.N_FEATURES]
        if self.padded:
            return np.concatenate([rows, np.broadcast_to(self._own_age, rows.shape[:-1] + (1,))], axis=-1)
        return rows

    def published_rows(self) -> np.ndarray:
        assert self._pub_hist is not None, "reset() first"
        rows = self._stale(self._pub_hist, self.comm)
        if self.padded:
            return np.concatenate([rows, np.broadcast_to(self._pub_age, rows.shape[:-1] + (1,))], axis=-1)
        return rows


class OVMFilterStage(Stage):
    """The OVM action filter (docs/spec.md §8, paper eq. 14): action ``(α, β, û)`` → command ``u*``.

    ``α, β`` are clipped to their ranges and ``û`` to ``[u_min, u_max]``; the filter runs on the
    current (true) state and ``u*``, clipped to ``[u_min, u_max]``, goes down the stack (into the
    delay queue, if any). ``info`` gains ``filter_ovm`` (the branch taken) and ``filter_state`` /
    ``filter_next_state``: ``(h, v, v_lead)`` per vehicle before and after the step, ``(P, N, 3)``.

    ``delay_aware`` (issue 14): the command chosen now runs ``k_i`` steps later, so ``u'`` and the
    two one-step rewards are computed on the state predicted at execution time instead,
    :func:`~sb3_cacc.envs.core.predict_execution_state` of the current state and the action
    queues below (each vehicle's, and its predecessor's for the predecessor's speed; the leader's
    speed held); ``filter_state`` / ``filter_next_state`` are then
    those predicted states, so :class:`~sb3_cacc.matd3.executed.ExecutedCommand` needs no change.
    """

    def __init__(self, inner: Stage, alpha_range=(0.0, 1.0), beta_range=(0.0, 1.0), delay_aware: bool = False) -> None:
        super().__init__(inner)
        self.delay_aware = bool(delay_aware)
        self._queue_stage = next((s for s in inner.stages() if isinstance(s, ActionDelayStage)), None)
        self._next: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # the last step's filter_next_state
        if len(inner.action_low) != 1:
            raise ValueError("the OVM filter needs an environment whose action is one acceleration command")
        for name, (low, high) in (("alpha_range", alpha_range), ("beta_range", beta_range)):
            if not low <= high:
                raise ValueError(f"{name}=({low}, {high}) is not a valid range: need low <= high")
        p = self.base.preset
        self._low = np.array([alpha_range[0], beta_range[0], p.u_min])
        self._high = np.array([alpha_range[1], beta_range[1], p.u_max])
        self._bounds = core.column_bounds(self._low, self._high)

    action_low = property(lambda self: self._low)
    action_high = property(lambda self: self._high)

    def filter_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(h, v, v_lead)`` the filter decides on: the current state, or (``delay_aware``) the
        state when the command about to be chosen will run."""
        base = self.base
        h, v, v_lead = base.h, base.v, base.predecessor_speeds()
        q = self._queue_stage
        if self.delay_aware and q is not None and q.k_max > 0:
            h, v, v_lead = core.predict_execution_state(h, v, v_lead, q.queue[..., 0], q.steps, base.preset)
        return h, v, v_lead

    def reset(self, mask: np.ndarray, options: dict[str, Any] | None = None) -> None:
        self.inner.reset(mask, options)
        self._next = None

    def step(self, actions: np.ndarray) -> StepResult:
        p = self.base.preset
        alpha, beta, u_hat = core.clip_columns(actions, self._bounds)
        # The state the last step predicted for now, unless a reset came in between (the prediction's cost).
        h, v, v_lead = self.filter_state() if self._next is None else self._next
        u_star, use_ovm = core.ovm_filter(h, v, v_lead, alpha, beta, u_hat, p)
        # docs/spec.md §8: u* enters the queue clipped (execution clips anyway; the pending features stay in ±1).
        u_star = core.clip_command(u_star, p)
        result = self.inner.step(u_star[..., None])
        result.info["command"] = u_star
        result.info["filter_ovm"] = use_ovm
        # The filter's inputs before and after the step, for a critic of the executed command.
        result.info["filter_state"] = np.stack([h, v, v_lead], axis=-1)
        self._next = self.filter_state() if self.delay_aware else None
        result.info["filter_next_state"] = np.stack(self._next or self.filter_state(), axis=-1)
        return result


class TokenAssembler:
    """:func:`~sb3_cacc.envs.core.assemble_tokens` for a fixed ``(P, N, W)``, as one gather.

    The rows (cast to float32, the presence flag already in place) go into a scratch table
    whose last row is the zero token; every observation is then one ``np.take`` of table rows
    by a precomputed index (token ``j`` of vehicle ``i`` is row ``i + offset_j``, or the zero
    row beyond either end of the platoon). The same numbers as ``assemble_tokens``, in a
    fraction of its calls.
    """

    def __init__(self, n_platoons: int, n_vehicles: int, width: int, comm_range: int) -> None:
        m = n_platoons * n_vehicles
        self.n_platoons, self.n_vehicles, self.width = n_platoons, n_vehicles, width
        self._table = np.zeros((2 * m + 1, width + 1), dtype=np.float32)  # own rows, published rows, zero
        self._table[: 2 * m, core.PRESENCE_INDEX] = 1.0
        self._views()
        self._offsets = core.neighbour_offsets(comm_range)
        self._index_same, self._index_split = self._indices(np.full(n_platoons, n_vehicles))

    def _indices(self, sizes: np.ndarray, platoons: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The gather indices of the ``platoons`` (all by default) with ``sizes`` vehicles present:
        token ``j`` of vehicle ``i`` is the zero row when ``i + offset_j`` is outside the platoon,
        and every token of an absent vehicle (``i >= size``) is (issue 14's varying sizes)."""
        n, m, offsets = self.n_vehicles, self.n_platoons * self.n_vehicles, self._offsets
        platoons = np.arange(self.n_platoons) if platoons is None else platoons
        size = np.asarray(sizes)[:, None, None]
        i = np.arange(n)[:, None] + offsets[None, :]  # (N, tokens): the neighbour's vehicle index
        inside = (i >= 0)[None] & (i[None] < size) & (np.arange(n)[None, :, None] < size)  # (P', N, tokens)
        rows = platoons[:, None, None] * n + np.where(inside, i[None], 0)
        published = np.broadcast_to(offsets != 0, rows.shape)
        zero = ~inside
        # One index when the own and published rows are one array (no delays), one when they differ.
        return (np.where(zero, 2 * m, rows).reshape(len(platoons), -1),
                np.where(zero, 2 * m, rows + m * published).reshape(len(platoons), -1))

    def set_sizes(self, sizes: np.ndarray, platoons: np.ndarray) -> None:
        """Platoon ``platoons[k]`` has ``sizes[k]`` vehicles present from now on."""
        same, split = self._indices(sizes, platoons)
        self._index_same, self._index_split = self._index_same.copy(), self._index_split.copy()
        self._index_same[platoons], self._index_split[platoons] = same, split

    def _views(self) -> None:
        m, shape = self.n_platoons * self.n_vehicles, (self.n_platoons, self.n_vehicles, self.width + 1)
        self._own, self._pub = self._table[:m].reshape(shape), self._table[m : 2 * m].reshape(shape)

    def __getstate__(self) -> dict[str, Any]:  # views do not survive pickling: rebuilt on load
        return {k: v for k, v in self.__dict__.items() if k not in ("_own", "_pub")}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._views()

    def _fill(self, dst: np.ndarray, rows: np.ndarray, platoons: np.ndarray | None = None) -> None:
        """Copy ``rows`` into the table around the presence column (of ``platoons`` only, if given)."""
        sel = slice(None) if platoons is None else platoons
        f = core.N_FEATURES
        if platoons is None and rows.strides[-1] != rows.itemsize:  # feature-major rows (core.vehicle_features)
            # One copy per column: numpy would copy (and cast) the whole block five numbers at a time.
            for k in range(rows.shape[-1]):
                dst[sel, :, k + (k >= f)] = rows[sel, :, k]
            return
        dst[sel, :, :f] = rows[sel, :, :f]
        if self.width > f:
            dst[sel, :, f + 1 :] = rows[sel, :, f:]

    def __call__(self, own: np.ndarray, published: np.ndarray, platoons: np.ndarray | None = None) -> np.ndarray:
        """``(P', N, tokens * (W + 1))`` float32 tokens of the platoons selected (all by default)."""
        same = published is own
        index = self._index_same if same else self._index_split
        if platoons is None:
            self._fill(self._own, own)
            if not same:
                self._fill(self._pub, published)
        else:  # only the selected platoons' rows: their tokens read no other platoon
            platoons = np.flatnonzero(platoons) if np.asarray(platoons).dtype == np.bool_ else platoons
            index = index[platoons]
            self._fill(self._own, own, platoons)
            if not same:
                self._fill(self._pub, published, platoons)
        return self._table.take(index, axis=0).reshape(len(index), self.n_vehicles, -1)


class OVMGainStage(Stage):
    """Action ``(α, β)`` → the OVM command ``u'(α, β)`` (docs/spec.md §3; Chu et al.'s control, where a
    policy picks the OVM gains). ``α, β`` are clipped to their ranges; the command is computed on
    the current (true) state, clipped to ``[u_min, u_max]`` and goes down the stack (into the delay
    queue, if any), like the filter's ``u*``.
    """

    def __init__(self, inner: Stage, alpha_range=(0.0, 1.0), beta_range=(0.0, 1.0)) -> None:
        super().__init__(inner)
        if len(inner.action_low) != 1:
            raise ValueError("the OVM gain action needs an environment whose action is one acceleration command")
        for name, (low, high) in (("alpha_range", alpha_range), ("beta_range", beta_range)):
            if not low <= high:
                raise ValueError(f"{name}=({low}, {high}) is not a valid range: need low <= high")
        self._low = np.array([alpha_range[0], beta_range[0]])
        self._high = np.array([alpha_range[1], beta_range[1]])
        self._bounds = core.column_bounds(self._low, self._high)
        self.base.keep_ovm_velocity()

    action_low = property(lambda self: self._low)
    action_high = property(lambda self: self._high)

    def step(self, actions: np.ndarray) -> StepResult:
        base = self.base
        p = base.preset
        alpha, beta = core.clip_columns(actions, self._bounds)
        u = core.ovm_acceleration(base.h, base.v, base.predecessor_speeds(), alpha, beta, p, base.ovm_velocity())
        u = core.clip_command(u, p)
        result = self.inner.step(u[..., None])
        result.info["command"] = u
        return result


PREDICTIVE_GAIN_NAMES = ("k_p", "k_d", "k_a", "k_v")
PREDICTIVE_GAIN_BOXES: dict[str, tuple[tuple[float, float, bool], ...]] = {
    "generic": ((0.0, 1.0, False), (0.0, 2.0, False), (0.0, 1.0, False), (0.0, 0.5, False)),
    "wide": ((0.02, 4.0, True), (0.05, 10.0, True), (0.0, 2.0, False), (0.0, 1.0, False)),
    "closing": ((0.2, 4.0, True), (0.05, 10.0, True), (0.0, 2.0, False), (0.0, 1.0, False)),
}
"""The boxes of the predictive gain action, ``(low, high, log)`` per gain; no tuned gains go into
either. ``generic``: CACC gain ranges fixed before any tuning (the search ranges
``scripts/tune_teacher.py`` used for the first teacher). ``wide``: the search space the classical
bar's gains were tuned in (:data:`sb3_cacc.tuning.controllers.GAIN_RANGES`, the same ranges), with
``k_p`` and ``k_d`` log-scaled: the action is ``(ln k_p, ln k_d, k_a, k_v)``, so a uniform action
is a log-uniform gain, exploration noise is relative, and neither feedback gain can reach 0 (a
``k_p`` of 0 leaves a standing gap error: docs/experiments.md, P3). ``closing``: ``wide`` with ``k_p``
at least 0.2 (the untuned default of :class:`~sb3_cacc.controllers.PredictiveController`), so even
the floor closes a gap error at a useful rate (P8)."""

PREDICTIVE_GAIN_RANGES = tuple((low, high) for low, high, _ in PREDICTIVE_GAIN_BOXES["generic"])
"""The ``generic`` box's ``(low, high)`` per gain (the default)."""


class PredictiveGainStage(Stage):
    """Action ``(k_p, k_d, k_a, k_v)`` → the delay-compensating CACC command (our extension, issue 27).

    Each agent picks the gains of :func:`~sb3_cacc.envs.core.cacc_law` (clipped to the ``box``
    of :data:`PREDICTIVE_GAIN_BOXES`; a log-scaled gain's action is its logarithm); the stage
    applies the law on the state predicted for when the
    command will run (:func:`~sb3_cacc.envs.core.predict_execution_state` through the action queues
    below, the leader's speed held), with the predecessor's newest queued command as its
    acceleration (the applied one without a queue; 0 behind the leader), exactly as
    :class:`~sb3_cacc.controllers.PredictiveController` does on the delay-aware observation. The
    command, clipped to ``[u_min, u_max]``, goes down the stack. A constant action is that
    controller with those gains; a policy makes the gains depend on the situation. No filter.
    """

    def __init__(self, inner: Stage, box: str = "generic") -> None:
        super().__init__(inner)
        if len(inner.action_low) != 1:
            raise ValueError("the predictive gain action needs an environment whose action is one acceleration command")
        if box not in PREDICTIVE_GAIN_BOXES:
            raise ValueError(f"predictive_gain_box={box!r} is not a box; allowed: "
                             + ", ".join(map(repr, PREDICTIVE_GAIN_BOXES)))
        self.box = box
        self._queue_stage = next((s for s in inner.stages() if isinstance(s, ActionDelayStage)), None)
        ranges = PREDICTIVE_GAIN_BOXES[box]
        self._log = np.array([log for *_, log in ranges])
        self._low = np.array([np.log(lo) if log else lo for lo, _, log in ranges])
        self._high = np.array([np.log(hi) if log else hi for _, hi, log in ranges])
        self._bounds = core.column_bounds(self._low, self._high)

    action_low = property(lambda self: self._low)
    action_high = property(lambda self: self._high)

    def law_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(h, v, v_lead, u_lead)`` the law acts on: predicted to the command's execution time."""
        base = self.base
        h, v, v_lead = base.h, base.v, base.predecessor_speeds()
        q = self._queue_stage
        if q is not None and q.k_max > 0:
            h, v, v_lead = core.predict_execution_state(h, v, v_lead, q.queue[..., 0], q.steps, base.preset)
            return h, v, v_lead, core.predecessor_values(core.newest_queued(q.queue[..., 0], q.steps))
        return h, v, v_lead, core.predecessor_values(base.u)

    def step(self, actions: np.ndarray) -> StepResult:
        p = self.base.preset
        gains = core.clip_columns(actions, self._bounds)
        # a log-scaled gain's action is ln(gain)
        k_p, k_d, k_a, k_v = (np.exp(g) if log else g for g, log in zip(gains, self._log))
        h, v, v_lead, u_lead = self.law_state()
        u = core.clip_command(core.cacc_law(h, v, v_lead, u_lead, k_p, k_d, k_a, k_v, p), p)
        result = self.inner.step(u[..., None])
        result.info["command"] = u
        return result


class Pipeline:
    """The outermost stage plus token assembly: what the env views call (docs/spec.md §6)."""

    def __init__(self, top: Stage, comm_range: int = 1) -> None:
        self.top, self.comm_range = top, comm_range
        self.base = top.base
        self.n_platoons, self.n_vehicles = self.base.n_platoons, self.base.n_vehicles
        self.n_tokens = 1 + 2 * comm_range
        self.token_dim = core.N_FEATURES + 1 + len(top.extra_columns)
        self.obs_dim = self.n_tokens * self.token_dim
        self.action_dim = len(top.action_low)
        self._all = np.ones(self.n_platoons, dtype=bool)
        self._tokens = TokenAssembler(self.n_platoons, self.n_vehicles, self.token_dim - 1, comm_range)

    @property
    def token_columns(self) -> tuple[str, ...]:
        return core.FEATURE_NAMES + ("present",) + self.top.extra_columns

    def reset(self, mask: np.ndarray | None = None, options: dict[str, Any] | None = None) -> None:
        """Reset the platoons in ``mask`` (all by default); ``options`` as in docs/spec.md §4."""
        mask = self._all if mask is None else mask
        self.top.reset(mask, options)
        if self.base.varying_size:  # the episode's size draw: absent vehicles' tokens become zero tokens
            index = np.flatnonzero(mask)
            self._tokens.set_sizes(self.base.n_active[index], index)

    @property
    def present(self) -> np.ndarray | None:
        """``(P, N)`` whether each slot's vehicle is in its platoon this episode (``None``: all are)."""
        return self.base.present

    def observations(self, platoons: np.ndarray | None = None) -> np.ndarray:
        """``(P, N, obs_dim)`` float32 observations of every agent (of the ``platoons`` mask/index only, if given)."""
        return self._tokens(self.top.own_rows(), self.top.published_rows(), platoons)

    def global_state(self) -> np.ndarray:
        """``(P, N * W)``: every vehicle's own row, for centralized critics."""
        return self.top.own_rows().reshape(self.n_platoons, -1).astype(np.float32)

    def step(self, actions: np.ndarray) -> StepResult:
        actions = _validate_actions(actions, (self.n_platoons, self.n_vehicles, self.action_dim))
        return self.top.step(actions)


def stage_plan(config: Any) -> list[tuple[str, dict[str, Any]]]:
    """The layers a :class:`~sb3_cacc.envs.config.PlatoonConfig` asks for above the base, in the
    canonical order — action delay → observation delay → OVM filter, OVM gain or predictive gain action — as
    ``(kind, arguments)``. The one source of that order: :func:`build_stack` (the batched stages)
    and :func:`sb3_cacc.envs.wrap_parallel` (the PettingZoo wrappers) both follow it."""
    max_steps = getattr(config, "max_delay_steps", None)
    d, plan = config.delays, []
    if d.max_action > 0 or max_steps is not None:  # the padded layout (issue 14) has the stages at any delay
        plan.append(("action_delay", dict(steps=d.delay_steps, aware=config.delay_aware, max_steps=max_steps)))
    if d.max_observation > 0 or max_steps is not None:
        plan.append(("observation_delay", dict(sensor=d.sensor_delay_steps, comm=d.comm_delay_steps,
                                               max_steps=max_steps)))
    if config.ovm_filter:
        plan.append(("ovm_filter", dict(alpha_range=config.alpha_range, beta_range=config.beta_range,
                                        delay_aware=getattr(config, "delay_aware_filter", False))))
    if getattr(config, "gain_action", False):
        plan.append(("ovm_gain", dict(alpha_range=config.alpha_range, beta_range=config.beta_range)))
    if getattr(config, "predictive_gain_action", False):
        plan.append(("predictive_gain", dict(box=getattr(config, "predictive_gain_box", "generic"))))
    return plan


def build_stack(config: Any, n_platoons: int) -> Pipeline:
    """The batched stack of :func:`stage_plan` over ``n_platoons`` platoons."""
    stage: Stage = PlatoonBatch(config.preset, config.scenario, config.n_vehicles, n_platoons, config.reward_shaping,
                                getattr(config, "randomize", None))
    for kind, a in stage_plan(config):
        if kind == "action_delay":
            stage = ActionDelayStage(stage, a["steps"], a["aware"], a["max_steps"])
        elif kind == "observation_delay":
            stage = ObservationDelayStage(stage, a["sensor"], a["comm"], a["max_steps"])
        elif kind == "ovm_filter":
            stage = OVMFilterStage(stage, a["alpha_range"], a["beta_range"], a["delay_aware"])
        elif kind == "ovm_gain":
            stage = OVMGainStage(stage, a["alpha_range"], a["beta_range"])
        else:
            stage = PredictiveGainStage(stage, a["box"])
    return Pipeline(stage, config.comm_range)

