"""sb3_cacc: delay-aware multi-agent RL for CACC platoons on Stable-Baselines3 (DAMARL).

Liu, Wang, Hang, Sun: "Delay-Aware Multi-Agent Reinforcement Learning for Cooperative Adaptive
Cruise Control with Model-based Stability Enhancement".
"""

__version__ = "0.1.0"

from .registry import LEARNERS as _LEARNERS  # imports nothing else

_LAZY = {spec.class_name: spec for spec in _LEARNERS.values() if spec.module.startswith(f"{__name__}.")}
"""The package's own learner classes (MATD3, MADDPG, IA2C, ConseNet, NeurComm), from :mod:`sb3_cacc.registry`."""


def __getattr__(name: str):
    """``from sb3_cacc import MATD3, MADDPG, ConseNet`` imports the learner on first use, so that
    ``import sb3_cacc`` itself stays light (no torch, no SB3). :mod:`sb3_cacc.envs` does import SB3,
    hence torch: the batched env is an SB3 ``VecEnv``."""
    if name in _LAZY:
        return _LAZY[name].load_class()
    raise AttributeError(f"module 'sb3_cacc' has no attribute {name!r}")


__all__ = ["__version__", *_LAZY]
