"""Chu et al.'s networked advantage actor-critic family on the batched CACC VecEnv (docs/spec.md §9):
IA2C, ConseNet and NeurComm (Chu, Chinchali, Katti: "Multi-agent reinforcement learning for
networked system control", ICLR 2020).

- :mod:`.policies`: the recurrent per-agent networks (stacked weights, one batched call for every
  agent of every platoon), with fingerprints and NeurComm's messages;
- :mod:`.algo`: the n-step update rule (:class:`NetworkedA2C`) and the three learners;
- :mod:`.config`: the ``a2c`` section of a run config (no torch).

Imports are lazy so that ``sb3_cacc.run_config`` can read :mod:`.config` without importing the learners.
"""

_LAZY = {"NetworkedA2C": "algo", "IA2C": "algo", "ConseNet": "algo", "NeurComm": "algo", "NC_CLASSES": "algo",
         "load_nc_model": "algo", "load_model": "algo", "build_from_config": "algo", "NCPolicy": "policies",
         "A2CConfig": "config", "NC_ALGOS": "config"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = list(_LAZY)
