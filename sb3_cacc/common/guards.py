"""The one NaN guard of the package: :class:`TrainingDivergedError` and :func:`require_finite`.

Every learner and callback that checks for NaN/inf raises through :func:`require_finite`, so
``train`` and the tuner catch one exception type. It subclasses ``FloatingPointError``, what
NumPy and PyTorch raise for floating-point trouble. Ground floor: imports nothing of sb3_cacc.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np


class TrainingDivergedError(FloatingPointError):
    """A NaN or infinity in the observations, rewards, losses or network parameters during training."""


def is_finite(value: Any) -> bool:
    """Whether a float, NumPy array or torch tensor holds no NaN or inf."""
    if isinstance(value, float):
        return math.isfinite(value)
    if hasattr(value, "isfinite") and hasattr(value, "all") and not isinstance(value, np.ndarray):  # torch
        import torch

        return bool(torch.isfinite(value).all())
    return bool(np.isfinite(value).all())


def require_finite(value: Any, message: str | Callable[[], str]) -> None:
    """Raise :class:`TrainingDivergedError` with ``message`` (or ``message()``, built only when
    needed) unless ``value`` is finite."""
    if not is_finite(value):
        raise TrainingDivergedError(message() if callable(message) else message)


__all__ = ["TrainingDivergedError", "is_finite", "require_finite"]
