"""sb3_cacc: delay-aware multi-agent RL for CACC platoons on Stable-Baselines3 (DAMARL).

Liu, Wang, Hang, Sun: "Delay-Aware Multi-Agent Reinforcement Learning for Cooperative Adaptive
Cruise Control with Model-based Stability Enhancement".
"""

__version__ = "0.1.0"

_LAZY = {"MATD3": "sb3_cacc.matd3", "MADDPG": "sb3_cacc.matd3",
         "IA2C": "sb3_cacc.nc", "ConseNet": "sb3_cacc.nc", "NeurComm": "sb3_cacc.nc"}


def __getattr__(name: str):
    """``from sb3_cacc import MATD3, MADDPG, ConseNet`` imports the learner on first use, so that
    ``import sb3_cacc`` itself stays light (no torch, no SB3). :mod:`sb3_cacc.envs` does import SB3,
    hence torch: the batched env is an SB3 ``VecEnv``."""
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'sb3_cacc' has no attribute {name!r}")


__all__ = ["__version__", "MATD3", "MADDPG", "IA2C", "ConseNet", "NeurComm"]
