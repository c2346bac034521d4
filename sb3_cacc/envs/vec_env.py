"""The batched SB3 view: ``P`` platoons of ``N`` agents as one ``VecEnv`` of ``P * N`` slots.

Slot ``p * N + i`` is agent ``cav_i`` of platoon ``p`` (platoon-major). All platoons step in one
call of the shared stack (:mod:`sb3_cacc.envs.pipeline`), numpy throughout. It does what SB3's
``DummyVecEnv`` does and SuperSuit's wrapper does not: ``seed()`` works,
``infos[k]["TimeLimit.truncated"]`` is set at the horizon, ``infos[k]["terminal_observation"]``
on every episode end, each platoon resets on its own, and ``infos[k]["episode"]`` carries the
agent's return and length as ``VecMonitor`` would (so ``env_is_wrapped(Monitor)`` is true, and
SB3's ``evaluate_policy`` reads them).
"""

from __future__ import annotations

from typing import Any, ClassVar, Sequence

import numpy as np
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from .config import PlatoonConfig
from .pipeline import build_stack
from .platoon_env import reset_info
from .spaces import TokenBox, action_box


class WholeEnvAttributes:
    """SB3's per-env calls (``get_attr``, ``set_attr``, ``env_method``, ``env_is_wrapped``) for a
    VecEnv whose slots are not separate env objects: every slot is a view of the VecEnv itself.

    ``indices`` follow SB3's ``VecEnv``: ``None`` selects every slot, an int or an iterable of ints
    the slots named (negative ones count from the end, as on ``DummyVecEnv``'s list of envs; out of
    range is an ``IndexError``). Since the slots share one object:

    * ``get_attr`` returns the VecEnv's attribute once per selected slot;
    * ``set_attr`` and ``env_method`` act on the whole VecEnv, once (a method is not run once per
      slot: a ``reset`` or ``seed`` would repeat), so they accept only a selection of every slot;
      one that leaves a slot out cannot be honoured and is a ``ValueError``. ``env_method``
      returns the method's result once per selected slot;
    * ``env_is_wrapped(cls)`` answers, per selected slot, what ``DummyVecEnv`` answers for an env
      wrapped in SB3's ``Monitor`` when :attr:`monitored` is true (``issubclass(Monitor, cls)``),
      else ``False``: nothing wraps the slots, but a monitored VecEnv reports
      ``infos[k]["episode"]`` (``r``, ``l``) at every episode end as ``Monitor`` does, so SB3's
      ``evaluate_policy`` reads those instead of warning.
    """

    num_envs: int
    monitored: ClassVar[bool] = False
    """Each slot's ``infos[k]["episode"] = {"r": return, "l": length}`` at every episode end (Monitor's)."""

    def _slots(self, indices: VecEnvIndices) -> list[int]:
        """The selected slots, checked and made non-negative."""
        if indices is None:
            return list(range(self.num_envs))
        selected = [indices] if isinstance(indices, (int, np.integer)) else list(indices)
        slots = []
        for i in selected:
            if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
                raise TypeError(f"indices must be None, an int or ints, got {indices!r}")
            if not -self.num_envs <= i < self.num_envs:
                raise IndexError(f"index {i} is out of range for {self.num_envs} slots")
            slots.append(int(i) % self.num_envs)
        return slots

    def _whole_env(self, what: str, indices: VecEnvIndices) -> list[int]:
        """The selected slots of a call that acts on the whole VecEnv: every slot, or a ValueError."""
        slots = self._slots(indices)
        if len(set(slots)) != self.num_envs:
            raise ValueError(f"{what} with indices={indices!r}: the {self.num_envs} slots of {type(self).__name__} "
                             f"are one env, so this would reach every slot; use indices=None (all slots) or the "
                             f"VecEnv's own attribute or method")
        return slots

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        slots = self._slots(indices)
        value = getattr(self, attr_name)
        return [value for _ in slots]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._whole_env(f"set_attr({attr_name!r})", indices)
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        slots = self._whole_env(f"env_method({method_name!r})", indices)
        result = getattr(self, method_name)(*method_args, **method_kwargs)
        return [result for _ in slots]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        wrapped = self.monitored and isinstance(wrapper_class, type) and issubclass(Monitor, wrapper_class)
        return [wrapped for _ in self._slots(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]


class _PooledInfo(dict):
    """An empty per-step info dict that notes when somebody writes into it (see ``_InfoPool``)."""

    __slots__ = ("_dirty",)

    def __init__(self, dirty: list[bool]) -> None:
        super().__init__()
        self._dirty = dirty

    def __setitem__(self, key, value) -> None:
        self._dirty[0] = True
        super().__setitem__(key, value)

    def update(self, *args, **kwargs) -> None:
        self._dirty[0] = True
        super().update(*args, **kwargs)

    def setdefault(self, key, default=None):
        self._dirty[0] = True
        return super().setdefault(key, default)

    def __ior__(self, other):  # type: ignore[misc]  # |= vs dict's | overloads: typeshed ignores it for dict too
        self._dirty[0] = True
        return super().__ior__(other)

    def __reduce__(self):  # pickles (and deep-copies) as the plain dict it is
        return dict, (dict(self),)


class _InfoPool:
    """``n`` empty info dicts shared by the steps until one is written into."""

    def __init__(self, n: int) -> None:
        self.dirty = [False]
        self.dicts = tuple(_PooledInfo(self.dirty) for _ in range(n))

    def __reduce__(self):  # a fresh pool on load (the dicts pickle as plain dicts)
        return _InfoPool, (len(self.dicts),)


class CACCVecEnv(WholeEnvAttributes, VecEnv):
    """``n_platoons`` CACC platoons with the delays and filter of ``config`` (docs/spec.md §2-8).

    Besides the SB3 interface it exposes ``n_agents`` (vehicles per platoon), ``n_platoons``,
    ``config`` and ``last_info``: the arrays of the last step, shape ``(P, N)`` (``headway``,
    ``velocity``, ``acceleration``, ``command``, ``reward`` (float64) and, with the filter,
    ``filter_ovm``) and ``(P,)``
    (``collision``). Per-step ``infos`` dicts stay empty except at episode ends, so the hot
    path builds no per-vehicle Python objects. :attr:`reset_infos` holds each agent's initial
    ``headway`` and ``velocity`` of its current episode, with the other keys at their neutral values.
    """

    monitored = True  # infos[k]["episode"] at every episode end (_finish_episodes): env_is_wrapped(Monitor)

    def __init__(self, config: PlatoonConfig, n_platoons: int = 16) -> None:
        if isinstance(n_platoons, bool) or not isinstance(n_platoons, (int, np.integer)) or n_platoons < 1:
            raise ValueError(f"n_platoons must be an integer >= 1, got {n_platoons!r}")
        self.config = config
        self.n_platoons, self.n_agents = int(n_platoons), config.n_vehicles
        self.pipeline = build_stack(config, self.n_platoons)
        pipe = self.pipeline
        self.render_mode = None
        observation_space = TokenBox(pipe.n_tokens, pipe.token_dim, pipe.token_columns)
        super().__init__(self.n_platoons * self.n_agents, observation_space, action_box(pipe.top.action_low,
                                                                                        pipe.top.action_high))
        self._platoon_seeds: list[int | None] | None = None
        self._actions: np.ndarray | None = None
        self._returns = np.zeros(self.num_envs)
        self.last_info: dict[str, np.ndarray] = {}
        self._blank = _InfoPool(self.num_envs)
        self._reset_infos_stale = np.zeros(self.n_platoons, dtype=bool)  # platoons reset since last read

    # -- seeding and reset --------------------------------------------------------------
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Platoon ``p`` draws its episodes from ``default_rng(seed + p)`` from the next ``reset()``.

        This is the generator ``parallel_env().reset(seed=seed + p)`` uses, so platoon ``p`` replays
        that env's episodes. Returns the seed of every slot (its platoon's).
        """
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        self._platoon_seeds = [int(seed) + p for p in range(self.n_platoons)]
        return [s for s in self._platoon_seeds for _ in range(self.n_agents)]

    def reset(self) -> np.ndarray:
        if self._platoon_seeds is not None:
            self.pipeline.base.seed(self._platoon_seeds)
            self._platoon_seeds = None
        # SB3 keeps one options dict per slot; platoon p takes the one of its first slot p * N.
        options = [self._options[p * self.n_agents] or None for p in range(self.n_platoons)]
        if all(o is options[0] for o in options):
            self.pipeline.reset(options=options[0])
        else:
            for p, o in enumerate(options):
                self.pipeline.reset(np.arange(self.n_platoons) == p, options=o)
        self._reset_options()
        self._reset_seeds()
        self._returns[:] = 0.0
        self._reset_infos_stale[:] = True
        return self.pipeline.observations().reshape(self.num_envs, -1)


    @property
    def _lengths(self) -> np.ndarray:
        """``(P,)`` steps of each platoon's current episode: the base's step count ``t`` (0 at a reset)."""
        return self.pipeline.base.t

    @property
    def reset_infos(self) -> list[dict[str, Any]]:
        """``reset_infos[slot]`` (SB3's attribute): the agent's initial ``headway``, ``velocity`` of its
        current episode and the neutral step keys, as ``parallel_env().reset()``'s infos
        (:func:`~sb3_cacc.envs.platoon_env.reset_info`).

        Set for every slot by ``reset()`` and for a platoon's slots by its auto-reset, as SB3's
        ``DummyVecEnv`` does, so a trajectory can be drawn from t = 0. The dicts are built when
        read (the auto-reset only notes the state).
        """
        stale = np.flatnonzero(self._reset_infos_stale)
        if len(stale):
            n, base, ovm_filter = self.n_agents, self.pipeline.base, self.config.ovm_filter
            for p, hp, vp in zip(stale.tolist(), base.initial_h[stale].tolist(), base.initial_v[stale].tolist()):
                for i in range(n):
                    self._reset_infos[p * n + i] = reset_info(hp[i], vp[i], ovm_filter)
            self._reset_infos_stale[:] = False
        return self._reset_infos

    @reset_infos.setter
    def reset_infos(self, value: list[dict[str, Any]]) -> None:  # VecEnv.__init__ sets it
        self._reset_infos = value

    # -- stepping -----------------------------------------------------------------------
    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        pipe, n = self.pipeline, self.n_agents
        actions = np.asarray(self._actions)
        if actions.size != self.num_envs * pipe.action_dim:
            raise ValueError(f"actions have shape {actions.shape}, expected ({self.num_envs}, {pipe.action_dim})")
        result = pipe.step(actions.reshape(self.n_platoons, n, pipe.action_dim))
        self.last_info = dict(result.info, reward=result.rewards)  # float64 rewards for exact metrics
        if pipe.present is not None:  # varying platoon sizes (issue 14): which slots hold a vehicle this episode
            self.last_info["present"] = pipe.present
        rewards = result.rewards.reshape(-1)
        self._returns += rewards
        done = result.terminated | result.truncated
        infos = self._blank_infos()
        if np.count_nonzero(done):  # ndarray.any() goes through a Python wrapper
            finished = done.nonzero()[0]
            # The finished platoons' terminal observations, then their reset: one observation of all after it.
            self._finish_episodes(finished, result.truncated, pipe.observations(finished), infos)
            pipe.reset(done)
            self._reset_infos_stale |= done
        obs = pipe.observations().reshape(self.num_envs, -1)
        return obs, rewards.astype(np.float32), done.repeat(n), infos

    def _blank_infos(self) -> list[dict[str, Any]]:
        """A new list of the slots' empty info dicts (SB3 wants one dict per slot).

        Building 2,048 fresh dicts every step costs more than the physics, so the empty dicts
        are pooled and handed out again; one that a consumer writes into marks the pool, and
        the next step builds a fresh one.
        """
        if self._blank.dirty[0]:
            self._blank = _InfoPool(self.num_envs)
        return list(self._blank.dicts)

    def _finish_episodes(self, finished: np.ndarray, truncated: np.ndarray, final: np.ndarray,
                         infos: list[dict[str, Any]]) -> None:
        """The episode-end infos of the slots of the platoons ``finished``, whose terminal
        observations are ``final`` ``(len(finished), N, obs_dim)``; their returns restart."""
        n = self.n_agents
        returns = self._returns.reshape(self.n_platoons, n)
        # One list of rows for all finished slots: each terminal observation is a view of ``final``.
        rows, slot_returns = list(final.reshape(len(finished) * n, -1)), returns[finished].ravel().tolist()
        lengths = self._lengths[finished].tolist()
        for k, (p, length, trunc) in enumerate(zip(finished.tolist(), lengths, truncated[finished].tolist())):
            infos[p * n : (p + 1) * n] = [{"terminal_observation": o, "TimeLimit.truncated": trunc,
                                           "episode": {"r": r, "l": length}}
                                          for o, r in zip(rows[k * n : (k + 1) * n], slot_returns[k * n : (k + 1) * n])]
        returns[finished] = 0.0

    # -- the rest of the VecEnv interface -------------------------------------------------
    def close(self) -> None:
        pass
