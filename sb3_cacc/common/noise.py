"""The one exploration-noise default of the off-policy learners (SB3 units: actions in ``[-1, 1]``).

:class:`~sb3_cacc.MATD3`/``MADDPG`` without an ``action_noise`` and a ``TrainConfig``'s
``learner.noise_type``/``noise_std`` both build their noise with :func:`exploration_noise`.
Ground floor: the module imports only numpy (SB3 inside the function).
"""

from __future__ import annotations

from typing import Any

import numpy as np

NOISE_TYPES: tuple[str, ...] = ("normal", "ornstein-uhlenbeck", "none")
"""Kinds of exploration noise (``learner.noise_type``)."""
DEFAULT_NOISE_TYPE = "normal"
DEFAULT_NOISE_STD = 0.1
"""Std of the exploration noise on actions scaled to ``[-1, 1]`` (TD3's 0.1)."""


def exploration_noise(kind: str, std: float, action_dim: int) -> Any:
    """SB3's ``NormalActionNoise`` / ``OrnsteinUhlenbeckActionNoise`` of ``std`` per action
    dimension, or ``None`` for ``kind="none"`` or ``std == 0``."""
    if kind not in NOISE_TYPES:
        raise ValueError(f"noise type {kind!r} is not known; allowed: {', '.join(NOISE_TYPES)}")
    if kind == "none" or std == 0:
        return None
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    mean, sigma = np.zeros(action_dim), np.full(action_dim, float(std))
    return NormalActionNoise(mean, sigma) if kind == "normal" else OrnsteinUhlenbeckActionNoise(mean, sigma)


__all__ = ["exploration_noise", "NOISE_TYPES", "DEFAULT_NOISE_TYPE", "DEFAULT_NOISE_STD"]
