"""Wrappers: MADA-MDP delays and the OVM filter for the platoon env, and a generic Gymnasium
action delay for any single-agent env with a Box action space, and the shared-policy view of the
batched platoon VecEnv for any SB3 algorithm; the SuperSuit adapter. The platoon env's own wrappers
are defined beside it, in :mod:`sb3_cacc.envs.parallel_wrappers` (the env applies them), and
exported here."""

from ..envs.parallel_wrappers import ActionDelay, ObservationDelay, OVMFilter, OVMGainAction, PredictiveGainAction
from .gym_delay import GymActionDelay
from .shared_policy import SharedPolicyVecEnv
from .supersuit import SuperSuitVecEnv, make_supersuit_vec_env

__all__ = ["ActionDelay", "ObservationDelay", "OVMFilter", "OVMGainAction", "PredictiveGainAction", "GymActionDelay",
           "SharedPolicyVecEnv", "SuperSuitVecEnv", "make_supersuit_vec_env"]
