"""The MADA-MDP as a stack of batched stages over ``P`` platoons of ``N`` vehicles.

One stack serves every view: the PettingZoo env and its wrappers hold a stack with ``P = 1``,
the SB3 VecEnv one with ``P = n_platoons``. Each stage holds only its own state (the vehicles,
an action queue, an observation history) and calls :mod:`sb3_cacc.envs.core` for the maths:

- :class:`PlatoonBatch`: the vehicles, scenario resets, dynamics, reward, collision (SPEC §2-6);
- :class:`ActionDelayStage`: per-vehicle FIFO action queues, pending commands in the token (§7);
- :class:`ObservationDelayStage`: stale own features (sensor) and neighbour tokens (V2V) (§7);
- :class:`OVMFilterStage`: action ``(α, β, û)`` → ``u*`` by the OVM filter (§8);
- :class:`OVMGainStage`: action ``(α, β)`` → the OVM command ``u'(α, β)`` (§3, Chu et al.'s control).

:class:`Pipeline` puts the tokens together and is what the views talk to.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from . import core
from .config import Preset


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
    if not np.isfinite(actions).all():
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


class PlatoonBatch(Stage):
    """``P`` platoons of ``N`` vehicles behind virtual leaders (SPEC §1-6), float64 state."""

    def __init__(self, preset: Preset, scenario: str, n_vehicles: int, n_platoons: int, shaping: bool) -> None:
        self.preset, self.scenario, self.n_vehicles, self.n_platoons = preset, scenario, n_vehicles, n_platoons
        self.shaping = shaping
        shape = (n_platoons, n_vehicles)
        self.h, self.v, self.u = np.zeros(shape), np.zeros(shape), np.zeros(shape)
        self.leader = np.full((n_platoons, preset.horizon + 1), preset.v_star)
        self.t = np.zeros(n_platoons, dtype=np.intp)
        self.rngs = [np.random.default_rng() for _ in range(n_platoons)]
        self._rows: np.ndarray | None = None
        self._platoons = np.arange(n_platoons)
        self._low = np.array([preset.u_min])
        self._high = np.array([preset.u_max])

    base = property(lambda self: self)  # type: ignore[assignment]
    action_low = property(lambda self: self._low)  # type: ignore[assignment]
    action_high = property(lambda self: self._high)  # type: ignore[assignment]
    extra_columns = property(lambda self: ())  # type: ignore[assignment]

    def stages(self) -> list[Stage]:
        return [self]

    def seed(self, seeds: Sequence[int | None]) -> None:
        """One generator per platoon, ``np.random.default_rng(seed)`` (as PettingZoo's seeding)."""
        self.rngs = [np.random.default_rng(s) for s in seeds]

    def reset(self, mask: np.ndarray, options: dict[str, Any] | None = None) -> None:
        p = self.preset
        # New arrays: the last step's info arrays must keep the terminal state.
        # (The leader profile is in no info, so it is overwritten in place: no 2.4 MB copy per reset at P = 256.)
        self.h, self.v, self.u = self.h.copy(), self.v.copy(), self.u.copy()
        for k in np.flatnonzero(mask):
            h, v, leader = core.sample_initial_state(self.scenario, self.n_vehicles, self.rngs[k], p)
            if options:
                h, v, leader = self._apply_options(options, h, v, leader)
            self.h[k], self.v[k], self.leader[k] = h, v, leader
        self.u[mask] = 0.0  # SPEC §6: the applied acceleration is 0 at reset
        self.t[mask] = 0
        if self._rows is None or mask.all():
            self._rows = None
        else:  # recompute the features of the reset platoons only (new array: the old may be referenced)
            rows = self._rows.copy()
            rows[mask] = core.vehicle_features(self.h[mask], self.v[mask], self.u[mask],
                                               core.predecessor_speeds(self.v[mask], self.leader[mask, 0]), p)
            self._rows = rows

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
        return self.leader[self._platoons, self.t + offset]

    def predecessor_speeds(self) -> np.ndarray:
        """``(P, N)``: the speed each vehicle follows right now."""
        return core.predecessor_speeds(self.v, self.leader_speed())

    def step(self, actions: np.ndarray) -> StepResult:
        p = self.preset
        command = actions[..., 0]
        self.h, self.v, self.u, v_pred_next = core.platoon_step(
            self.h, self.v, self.leader_speed(), self.leader_speed(1), command, p
        )
        self.t = self.t + 1
        rewards, collision = core.platoon_rewards(self.h, self.v, self.u, p, self.shaping, self.t)
        self._rows = core.vehicle_features(self.h, self.v, self.u, v_pred_next, p)
        truncated = (self.t >= p.horizon) & ~collision
        info = {"headway": self.h, "velocity": self.v, "acceleration": self.u, "command": command,
                "collision": collision}
        return StepResult(rewards, collision, truncated, info)

    def own_rows(self) -> np.ndarray:
        if self._rows is None:
            self._rows = core.vehicle_features(self.h, self.v, self.u, self.predecessor_speeds(), self.preset)
        return self._rows

    published_rows = own_rows


class ActionDelayStage(Stage):
    """Per-vehicle action delay ``k_i`` (SPEC §7, the MADA-MDP transition of paper eq. 2).

    A FIFO queue per vehicle, zero commands at reset; each step the new command enters and the
    oldest runs. When ``aware``, the ``max(k)`` pending commands (oldest first, ``/ u_max``,
    zero-padded past ``k_i``) are appended to the vehicle's row.
    """

    def __init__(self, inner: Stage, steps: Sequence[int], aware: bool = True) -> None:
        super().__init__(inner)
        if len(inner.action_low) != 1:
            raise ValueError("the action delay queues bare acceleration commands: apply it inside the OVM "
                             "filter, i.e. OVMFilter(ActionDelay(env))")
        base = self.base
        self.steps = np.asarray(steps, dtype=np.intp)
        if self.steps.shape != (base.n_vehicles,) or np.any(self.steps < 0):
            raise ValueError(f"delay steps must be {base.n_vehicles} integers >= 0, got {list(steps)}")
        self.aware = aware
        self.k_max = int(self.steps.max(initial=0))
        self.queue = np.zeros((base.n_platoons, base.n_vehicles, self.k_max, 1))
        self._scale = 1.0 / base.preset.u_max
        self._cache: tuple[np.ndarray, np.ndarray] | None = None  # (inner rows, rows with pending)

    @property
    def extra_columns(self) -> tuple[str, ...]:
        own = tuple(f"pending_{j}" for j in range(self.k_max)) if self.aware else ()
        return self.inner.extra_columns + own

    def reset(self, mask: np.ndarray, options: dict[str, Any] | None = None) -> None:
        self.inner.reset(mask, options)
        self.queue[mask] = 0.0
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
        out = np.concatenate([rows, self.queue[..., 0] * self._scale], axis=-1)
        self._cache = (rows, out)
        return out

    def own_rows(self) -> np.ndarray:
        return self._with_pending(self.inner.own_rows())

    def published_rows(self) -> np.ndarray:
        return self._with_pending(self.inner.published_rows())


class ObservationDelayStage(Stage):
    """Sensor delay ``d_i`` and communication delay ``c_i`` (SPEC §7).

    Vehicle i sees its own five features from ``t - d_i`` (its other columns, e.g. the pending
    commands it issued itself, are current); what vehicle j broadcasts reaches its neighbours
    ``c_j`` steps late. Before the first step the history holds the reset state.
    """

    def __init__(self, inner: Stage, sensor_steps: Sequence[int], comm_steps: Sequence[int]) -> None:
        super().__init__(inner)
        base = self.base
        self.sensor = np.asarray(sensor_steps, dtype=np.intp)
        self.comm = np.asarray(comm_steps, dtype=np.intp)
        for name, s in (("sensor delay", self.sensor), ("communication delay", self.comm)):
            if s.shape != (base.n_vehicles,) or np.any(s < 0):
                raise ValueError(f"{name} steps must be {base.n_vehicles} integers >= 0, got {list(s)}")
        self.depth = int(max(self.sensor.max(initial=0), self.comm.max(initial=0))) + 1
        self._own_hist: np.ndarray | None = None
        self._pub_hist: np.ndarray | None = None
        self._ptr = 0
        self._vehicles = np.arange(base.n_vehicles)

    def _record(self, fill: bool) -> None:
        """Push the inner rows into the history; ``fill`` overwrites all of it (first reset)."""
        own, pub = self.inner.own_rows(), self.inner.published_rows()
        if fill or self._own_hist is None:
            shape = (own.shape[0], self.depth) + own.shape[1:]
            self._own_hist, self._pub_hist = np.empty(shape), np.empty(shape)
            self._own_hist[:] = own[:, None]
            self._pub_hist[:] = pub[:, None]
            return
        self._ptr = (self._ptr + 1) % self.depth
        self._own_hist[:, self._ptr] = own
        self._pub_hist[:, self._ptr] = pub

    def reset(self, mask: np.ndarray, options: dict[str, Any] | None = None) -> None:
        self.inner.reset(mask, options)
        if self._own_hist is None or mask.all():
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
        stale = self._own_hist[:, (self._ptr - self.sensor) % self.depth, self._vehicles]
        rows[..., : core.N_FEATURES] = stale[..., : core.N_FEATURES]
        return rows

    def published_rows(self) -> np.ndarray:
        return self._pub_hist[:, (self._ptr - self.comm) % self.depth, self._vehicles]


class OVMFilterStage(Stage):
    """The OVM action filter (SPEC §8, paper eq. 14): action ``(α, β, û)`` → command ``u*``.

    ``α, β`` are clipped to their ranges and ``û`` to ``[u_min, u_max]``; the filter runs on the
    current (true) state and ``u*`` goes down the stack (into the delay queue, if any).
    """

    def __init__(self, inner: Stage, alpha_range=(0.0, 1.0), beta_range=(0.0, 1.0)) -> None:
        super().__init__(inner)
        if len(inner.action_low) != 1:
            raise ValueError("the OVM filter needs an environment whose action is one acceleration command")
        for name, (low, high) in (("alpha_range", alpha_range), ("beta_range", beta_range)):
            if not low <= high:
                raise ValueError(f"{name}=({low}, {high}) is not a valid range: need low <= high")
        p = self.base.preset
        self._low = np.array([alpha_range[0], beta_range[0], p.u_min])
        self._high = np.array([alpha_range[1], beta_range[1], p.u_max])

    action_low = property(lambda self: self._low)  # type: ignore[assignment]
    action_high = property(lambda self: self._high)  # type: ignore[assignment]

    def step(self, actions: np.ndarray) -> StepResult:
        base = self.base
        a = np.clip(actions, self._low, self._high)
        u_star, use_ovm = core.ovm_filter(base.h, base.v, base.predecessor_speeds(), a[..., 0], a[..., 1], a[..., 2],
                                          base.preset)
        result = self.inner.step(u_star[..., None])
        result.info["command"] = u_star
        result.info["filter_ovm"] = use_ovm
        return result


class OVMGainStage(Stage):
    """Action ``(α, β)`` → the OVM command ``u'(α, β)`` (SPEC §3; Chu et al.'s control, where a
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

    action_low = property(lambda self: self._low)  # type: ignore[assignment]
    action_high = property(lambda self: self._high)  # type: ignore[assignment]

    def step(self, actions: np.ndarray) -> StepResult:
        base = self.base
        p = base.preset
        a = np.clip(actions, self._low, self._high)
        u = core.ovm_acceleration(base.h, base.v, base.predecessor_speeds(), a[..., 0], a[..., 1], p)
        u = np.minimum(np.maximum(u, p.u_min), p.u_max)
        result = self.inner.step(u[..., None])
        result.info["command"] = u
        return result


class Pipeline:
    """The outermost stage plus token assembly: what the env views call (SPEC §6)."""

    def __init__(self, top: Stage, comm_range: int = 1) -> None:
        self.top, self.comm_range = top, comm_range
        self.base = top.base
        self.n_platoons, self.n_vehicles = self.base.n_platoons, self.base.n_vehicles
        self.n_tokens = 1 + 2 * comm_range
        self.token_dim = core.N_FEATURES + 1 + len(top.extra_columns)
        self.obs_dim = self.n_tokens * self.token_dim
        self.action_dim = len(top.action_low)
        self._all = np.ones(self.n_platoons, dtype=bool)

    @property
    def token_columns(self) -> tuple[str, ...]:
        return core.FEATURE_NAMES + ("present",) + self.top.extra_columns

    def reset(self, mask: np.ndarray | None = None, options: dict[str, Any] | None = None) -> None:
        """Reset the platoons in ``mask`` (all by default); ``options`` as in SPEC §4."""
        self.top.reset(self._all if mask is None else mask, options)

    def observations(self, platoons: np.ndarray | None = None) -> np.ndarray:
        """``(P, N, obs_dim)`` float32 observations of every agent (of the ``platoons`` mask/index only, if given)."""
        own, published = self.top.own_rows(), self.top.published_rows()
        if platoons is not None:
            own, published = own[platoons], published[platoons]
        tokens = core.assemble_tokens(own, published, self.comm_range, np.float32)
        return tokens.reshape(own.shape[0], self.n_vehicles, self.obs_dim)

    def global_state(self) -> np.ndarray:
        """``(P, N * W)``: every vehicle's own row, for centralized critics."""
        return self.top.own_rows().reshape(self.n_platoons, -1).astype(np.float32)

    def step(self, actions: np.ndarray) -> StepResult:
        actions = _validate_actions(actions, (self.n_platoons, self.n_vehicles, self.action_dim))
        return self.top.step(actions)


def build_stack(config, n_platoons: int) -> Pipeline:
    """The canonical stack for a :class:`~sb3_cacc.envs.config.PlatoonConfig`:
    base → action delay → observation delay → OVM filter or OVM gain action."""
    stage: Stage = PlatoonBatch(config.preset, config.scenario, config.n_vehicles, n_platoons, config.reward_shaping)
    d = config.delays
    if d.max_action > 0:
        stage = ActionDelayStage(stage, d.action, config.delay_aware)
    if d.max_observation > 0:
        stage = ObservationDelayStage(stage, d.sensor, d.comm)
    if config.ovm_filter:
        stage = OVMFilterStage(stage, config.alpha_range, config.beta_range)
    if getattr(config, "gain_action", False):
        stage = OVMGainStage(stage, config.alpha_range, config.beta_range)
    return Pipeline(stage, config.comm_range)

