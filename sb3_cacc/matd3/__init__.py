"""Multi-agent TD3 with centralized critics (DAMARL's learner, docs/spec.md §9) and MADDPG."""

from .algo import MADDPG, MATD3, platoon_size
from .buffers import PlatoonReplayBuffer
from .policies import AttentionPolicy, CentralizedCritic, MATD3Policy, MlpPolicy, MultiAgentActor
from .serialization import SafeModel, read_metadata, safe_load
from ..wrappers.supersuit import SuperSuitVecEnv, make_supersuit_vec_env  # the env adapter lives in wrappers

__all__ = [
    "MATD3", "MADDPG", "MATD3Policy", "MlpPolicy", "AttentionPolicy", "MultiAgentActor", "CentralizedCritic",
    "PlatoonReplayBuffer", "SuperSuitVecEnv", "make_supersuit_vec_env", "safe_load", "read_metadata", "SafeModel",
    "platoon_size",
]
