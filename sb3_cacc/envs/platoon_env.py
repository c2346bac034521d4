"""The PettingZoo parallel view of one platoon (docs/spec.md §1-6).

:class:`CACCParallelEnv` is the undelayed environment; delays and the OVM filter are added by
the wrappers in :mod:`sb3_cacc.wrappers`, which put a stage on the same batched stack
(:mod:`sb3_cacc.envs.pipeline`) with one platoon. Both go through :class:`PipelineParallelMixin`,
the one place that translates the stack's arrays into PettingZoo's per-agent dicts.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from .config import DelayConfig, PlatoonConfig, resolve_config
from .pipeline import Pipeline, build_stack, stage_plan
from .spaces import TokenBox, action_box


#: ``infos[agent]["filter_branch"]`` with the OVM filter: which candidate became the command ``u*``.
#: ``FILTER_BRANCH_NAMES[b]`` names the value ``b``; ``reset()`` reports ``FILTER_BRANCH_POLICY``
#: (nothing overridden yet). An int, so clients that derive specs from the infos (TorchRL) see numbers.
FILTER_BRANCH_POLICY = 0  # û, the agent's own acceleration
FILTER_BRANCH_OVM = 1  # u'(α, β), the OVM command of the agent's gains
FILTER_BRANCH_NAMES = ("policy", "ovm")


def reset_info(headway: float, velocity: float, ovm_filter: bool) -> dict[str, Any]:
    """One agent's ``reset()`` info: its initial state, to draw from t = 0, and every other key
    ``step()`` reports with a neutral value (nothing applied, commanded or overridden yet), so clients
    that derive their info specs from ``reset()`` (TorchRL's ``PettingZooWrapper``) see every key,
    all numeric."""
    info: dict[str, Any] = {"headway": headway, "velocity": velocity, "acceleration": 0.0, "command": 0.0,
                            "collision": False}
    if ovm_filter:
        info["filter_branch"] = FILTER_BRANCH_POLICY
    return info


def agent_names(n_vehicles: int) -> list[str]:
    """``cav_0 … cav_{N-1}`` in platoon order; ``cav_0`` follows the leader."""
    return [f"cav_{i}" for i in range(n_vehicles)]


class PipelineParallelMixin:
    """PettingZoo ``reset``/``step``/spaces for any env that holds a one-platoon :class:`Pipeline`.

    The subclass sets ``pipeline`` and ``config``; agents live on the unwrapped env.
    """

    pipeline: Pipeline
    config: PlatoonConfig
    unwrapped: Any  # the PettingZoo env (or wrapper) this is mixed into provides it

    def _init_spaces(self) -> None:
        pipe = self.pipeline
        self._observation_space = TokenBox(pipe.n_tokens, pipe.token_dim, pipe.token_columns)
        self._action_space = action_box(pipe.top.action_low, pipe.top.action_high)
        self._state_space = spaces.Box(-np.inf, np.inf, (pipe.n_vehicles * (pipe.token_dim - 1),), np.float32)

    def observation_space(self, agent: str) -> spaces.Space:
        return self._observation_space

    @property
    def observation_spaces(self) -> dict[str, spaces.Space]:
        """PettingZoo's dict form: every possible agent's observation space (one shared object)."""
        return dict.fromkeys(self.unwrapped.possible_agents, self._observation_space)

    @property
    def action_spaces(self) -> dict[str, spaces.Space]:
        """PettingZoo's dict form: every possible agent's action space (one shared object)."""
        return dict.fromkeys(self.unwrapped.possible_agents, self._action_space)

    def action_space(self, agent: str) -> spaces.Space:
        return self._action_space

    @property
    def state_space(self) -> spaces.Space:
        return self._state_space

    def state(self) -> np.ndarray:
        """Global state for centralized training: every vehicle's own row, platoon order."""
        return self.pipeline.global_state()[0]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        env = self.unwrapped
        if seed is not None:
            self.pipeline.base.seed([seed])
        self.pipeline.reset(options=options)
        env.agents = list(env.possible_agents)
        obs = self.pipeline.observations()[0]
        base, ovm_filter = self.pipeline.base, self.config.ovm_filter
        infos = {a: reset_info(h, v, ovm_filter)
                 for a, h, v in zip(env.agents, base.initial_h[0].tolist(), base.initial_v[0].tolist())}
        return dict(zip(env.agents, obs)), infos

    def step(self, actions: dict[str, Any]):
        env = self.unwrapped
        agents = env.agents
        if not agents:
            raise ValueError("step() called on a finished episode; call reset() first")
        missing = [a for a in agents if a not in actions]
        if missing:
            raise ValueError(f"actions are missing for agents {missing}; expected one for each of {agents}")
        dim = self.pipeline.action_dim
        try:  # fast path: every action already has shape (dim,)
            batch = np.array([actions[a] for a in agents], dtype=np.float64)
        except (ValueError, TypeError):
            batch = None
        if batch is None or batch.shape != (len(agents), dim):
            try:
                batch = np.array([np.asarray(actions[a], dtype=np.float64).reshape(dim) for a in agents])
            except (ValueError, TypeError):
                shapes = {a: np.shape(actions[a]) for a in agents}
                raise ValueError(f"each action must have shape ({dim},), got {shapes}") from None
        result = self.pipeline.step(batch[None])
        obs = self.pipeline.observations()[0]
        terminated, truncated = bool(result.terminated[0]), bool(result.truncated[0])
        rewards = result.rewards[0].tolist()
        info = result.info
        headway, velocity = info["headway"][0].tolist(), info["velocity"][0].tolist()
        accel, command = info["acceleration"][0].tolist(), info["command"][0].tolist()
        branch = info.get("filter_ovm")
        infos = {a: {"headway": h, "velocity": v, "acceleration": u, "command": c, "collision": terminated}
                 for a, h, v, u, c in zip(agents, headway, velocity, accel, command)}
        if branch is not None:
            for a, b in zip(agents, branch[0].tolist()):
                infos[a]["filter_branch"] = FILTER_BRANCH_OVM if b else FILTER_BRANCH_POLICY
        out = (
            dict(zip(agents, obs)),
            dict(zip(agents, rewards)),
            dict.fromkeys(agents, terminated),
            dict.fromkeys(agents, truncated),
            infos,
        )
        if terminated or truncated:
            env.agents = []
        return out

    def render(self) -> str | None:
        if getattr(self.unwrapped, "render_mode", None) != "ansi":
            return None
        base = self.pipeline.base
        gaps = " ".join(f"{h:6.2f}" for h in base.h[0])
        speeds = " ".join(f"{v:6.2f}" for v in base.v[0])
        return f"t={int(base.t[0]):3d} gaps[m]: {gaps} | speeds[m/s]: {speeds}"


def _config_without_wrappers(kwargs: dict[str, Any]) -> PlatoonConfig:
    """The config of ``kwargs`` for the unwrapped env; warns if it asks for wrapper stages."""
    config = resolve_config(**kwargs)
    left_out = [kind for kind, _ in stage_plan(config)]
    if left_out:
        warnings.warn(f"CACCParallelEnv (cacc_platoon_v0.raw_env) is the platoon without wrappers: the stages "
                      f"{', '.join(left_out)} that these keywords ask for are left out; "
                      f"sb3_cacc.envs.parallel_env(**kwargs) applies them", UserWarning, stacklevel=3)
    return config


class CACCParallelEnv(PipelineParallelMixin, ParallelEnv):
    """A CACC platoon of ``N`` CAVs behind a virtual leader, as a PettingZoo parallel env.

    Dynamics docs/spec.md §2, reward §5 (paper eq. 8), observation tokens §6. Action per agent: the
    acceleration command (m/s², ``Box(u_min, u_max, (1,))``, clipped as in §2). Observation per
    agent: a flat vector of ``1 + 2 * comm_range`` equal-width tokens — own, predecessors
    (nearest first), followers — each ``[v_state, vdiff, vhdiff, h_state, u_state, present,
    extra...]``; the layout is on the observation space (:class:`~sb3_cacc.envs.spaces.TokenBox`).

    The config's delay and filter settings are ignored here: build through
    :func:`sb3_cacc.envs.parallel_env`, or wrap with :mod:`sb3_cacc.wrappers`.

    :param config: the platoon's settings; without it, ``kwargs`` (those of
        :func:`sb3_cacc.envs.parallel_env`, see :func:`~sb3_cacc.envs.config.resolve_config`) make
        one, so ``CACCParallelEnv(**kwargs)`` (``cacc_platoon_v0.raw_env(**kwargs)``) is
        ``parallel_env(**kwargs)`` without its wrappers; a ``UserWarning`` names the wrappers those
        keywords ask for and this env leaves out
    :param render_mode: ``None`` or ``"ansi"``
    """

    metadata = {"name": "cacc_platoon_v0", "render_modes": ["ansi"], "is_parallelizable": True}

    def __init__(self, config: PlatoonConfig | None = None, render_mode: str | None = None, **kwargs: Any) -> None:
        if config is None:
            config = _config_without_wrappers(kwargs)
        elif kwargs:
            raise TypeError(f"give a config or keywords, not both (got {', '.join(kwargs)})")
        if render_mode not in (None, "ansi"):
            raise ValueError(f"render_mode={render_mode!r} is not supported; allowed: None, 'ansi'")
        zero = (0,) * config.n_vehicles
        if getattr(config, "randomize", None) is not None:
            raise ValueError("randomised episodes (randomize=...) are an option of the batched env: use "
                             "sb3_cacc.envs.make_vec_env")
        self.config = dataclasses.replace(config, delays=DelayConfig(zero, zero, zero), ovm_filter=False,
                                          gain_action=False, predictive_gain_action=False, max_delay_steps=None,
                                          delay_aware_filter=False)
        self.render_mode = render_mode
        self.possible_agents = agent_names(config.n_vehicles)
        self.agents: list[str] = []
        self.pipeline = build_stack(self.config, n_platoons=1)
        self._init_spaces()
        self.pipeline.base.seed([None])
        self.pipeline.reset()

    @property
    def unwrapped(self) -> "CACCParallelEnv":
        return self


__all__ = ["CACCParallelEnv", "PipelineParallelMixin", "agent_names", "reset_info", "FILTER_BRANCH_POLICY",
           "FILTER_BRANCH_OVM", "FILTER_BRANCH_NAMES"]
