"""Wrappers: MADA-MDP delays and the OVM filter for the platoon env, and a generic Gymnasium
action delay for any single-agent env with a Box action space."""

from .gym_delay import GymActionDelay
from .platoon import ActionDelay, ObservationDelay, OVMFilter, OVMGainAction

__all__ = ["ActionDelay", "ObservationDelay", "OVMFilter", "OVMGainAction", "GymActionDelay"]
