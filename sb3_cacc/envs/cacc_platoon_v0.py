"""``cacc_platoon_v0``: the PettingZoo-style versioned module of the platoon env.

``env(**kwargs)`` gives the AEC env (``parallel_to_aec``), ``parallel_env(**kwargs)`` the
parallel one; both take the keywords of :func:`sb3_cacc.envs.parallel_env` and are wrapped (the
delays, the OVM filter, the gain actions: :mod:`sb3_cacc.wrappers`). ``raw_env`` is the unwrapped
:class:`~sb3_cacc.envs.CACCParallelEnv` class, PettingZoo's convention: ``raw_env(**kwargs)`` is the
platoon of ``parallel_env(**kwargs)`` (scenario, preset, reward) without those wrappers (a
``UserWarning`` names the ones the keywords ask for), ``raw_env(config)`` the same from a
:class:`~sb3_cacc.envs.PlatoonConfig`, and ``parallel_env(**kwargs).unwrapped`` is a ``raw_env``.

Version history:

- v0: initial release (Chu et al.'s dynamics, catchup/slowdown, liu2024/chu2020 presets,
  MADA-MDP delays and the OVM filter as wrappers).
  Later additions that leave the default env unchanged (still v0): ``max_delay`` (the padded
  delay layout with validity masks and feature ages) and ``delay_aware_filter`` (issue 14);
  issue 29: ``reset()`` infos carry every step key with a neutral value, ``filter_branch`` is an
  int (``FILTER_BRANCH_OVM`` / ``FILTER_BRANCH_POLICY``, was ``"ovm"`` / ``"policy"``), and the
  ``observation_spaces`` / ``action_spaces`` dicts (dynamics, observations, rewards unchanged).
  Issue 28: ``raw_env`` is the unwrapped class (it was ``parallel_env``, the wrapped env; the
  same keywords are accepted, ``env`` and ``parallel_env`` are unchanged).
"""

from typing import Any

from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from . import parallel_env as _make_parallel
from .platoon_env import CACCParallelEnv


def parallel_env(**kwargs: Any) -> ParallelEnv:
    """The parallel env (see :func:`sb3_cacc.envs.parallel_env`)."""
    return _make_parallel(**kwargs)


def env(**kwargs: Any) -> Any:
    """The AEC env: ``parallel_to_aec(parallel_env(**kwargs))``."""
    return parallel_to_aec(_make_parallel(**kwargs))


raw_env = CACCParallelEnv
"""The unwrapped parallel env class (see the module docstring)."""

__all__ = ["env", "parallel_env", "raw_env"]
