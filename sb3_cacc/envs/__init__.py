"""Platoon environments: the PettingZoo parallel env and the batched SB3 VecEnv.

Both factories take the same keywords (see :func:`sb3_cacc.envs.config.resolve_config`):
``scenario``, ``n_vehicles``, ``preset``, ``reward_shaping``, ``delay``, ``sensor_delay``,
``comm_delay``, ``delay_aware``, ``ovm_filter``, ``gain_action``, ``predictive_gain_action``, ``predictive_gain_box``,
``alpha_range``, ``beta_range``, ``comm_range``, ``max_delay``, ``delay_aware_filter``, ``randomize``
(the batched env only) and any :class:`Preset` field as an override.
"""

from __future__ import annotations

from typing import Any

from pettingzoo import ParallelEnv

from .config import PRESETS, SCENARIOS, DelayConfig, PlatoonConfig, Preset, Randomization, resolve_config
from .parallel_wrappers import ActionDelay, ObservationDelay, OVMFilter, OVMGainAction, PredictiveGainAction
from .pipeline import stage_plan
from .platoon_env import FILTER_BRANCH_NAMES, FILTER_BRANCH_OVM, FILTER_BRANCH_POLICY, CACCParallelEnv, agent_names
from .spaces import TokenBox, token_layout
from .vec_env import CACCVecEnv


def wrap_parallel(env: ParallelEnv, config: PlatoonConfig) -> ParallelEnv:
    """Apply the delay and filter wrappers a config asks for, in the canonical order
    (:func:`sb3_cacc.envs.pipeline.stage_plan`, the same as the batched stack's)."""
    for kind, a in stage_plan(config):
        if kind == "action_delay":
            env = ActionDelay(env, delay_aware=a["aware"], steps=a["steps"], max_steps=a["max_steps"])
        elif kind == "observation_delay":
            env = ObservationDelay(env, steps=(a["sensor"], a["comm"]), max_steps=a["max_steps"])
        elif kind == "ovm_filter":
            env = OVMFilter(env, a["alpha_range"], a["beta_range"], delay_aware=a["delay_aware"])
        elif kind == "ovm_gain":
            env = OVMGainAction(env, a["alpha_range"], a["beta_range"])
        else:
            env = PredictiveGainAction(env, a["box"])
    return env


def parallel_env(scenario: str = "catchup", n_vehicles: int = 8, preset: str = "liu2024",
                 render_mode: str | None = None, **kwargs: Any) -> ParallelEnv:
    """One platoon as a PettingZoo parallel env, agents ``cav_0 … cav_{N-1}``.

    ``delay`` defaults to the preset's τ (0.5 s for ``liu2024``, 0 for ``chu2020``); the
    returned env is the base env wrapped by :mod:`sb3_cacc.wrappers` as the keywords ask.
    """
    config = resolve_config(scenario, n_vehicles, preset, **kwargs)
    return wrap_parallel(CACCParallelEnv(config, render_mode=render_mode), config)


def make_vec_env(n_platoons: int = 16, seed: int | None = 0, **kwargs: Any) -> CACCVecEnv:
    """``n_platoons`` platoons as one SB3 VecEnv whose slots are the agents (slot ``p * N + i``).

    Takes the keywords of :func:`parallel_env`. Platoon ``p`` is seeded with ``seed + p``.
    """
    config = resolve_config(**kwargs)
    env = CACCVecEnv(config, n_platoons)
    if seed is not None:
        env.seed(seed)
    return env


__all__ = [
    "PRESETS", "SCENARIOS", "Preset", "PlatoonConfig", "DelayConfig", "Randomization", "resolve_config",
    "CACCParallelEnv", "FILTER_BRANCH_NAMES", "FILTER_BRANCH_OVM", "FILTER_BRANCH_POLICY",
    "CACCVecEnv", "TokenBox", "token_layout", "agent_names", "parallel_env", "make_vec_env", "wrap_parallel",
]
