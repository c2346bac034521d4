"""Saved models that load without executing code.

SB3's ``load`` unpickles parts of the zip (the ``data`` entry holds cloudpickled objects), so a
crafted zip runs arbitrary code (SB3 issues #1831, #1852). :meth:`MATD3.save` therefore also
writes ``sb3_cacc.json``, a plain-JSON description of the model (algorithm, policy, network
sizes, spaces, env settings). :func:`safe_load` rebuilds the policy from our own classes and
that JSON and loads ``policy.pth`` with ``torch.load(weights_only=True)``: it never unpickles.
Classes inside ``policy_kwargs`` (activation, features extractor, optimizer) are stored by name
and resolved against a fixed allow-list; anything else makes :func:`safe_load` refuse.

:meth:`MATD3.load` (SB3's full load, unpickling) stays for resuming training of trusted files.

The zip reading, the JSON of keywords and spaces and the weights-only load are every family's:
:mod:`sb3_cacc.model_zip` (its names are re-exported here); this module is MATD3/MADDPG's half.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import torch as th

from ..model_zip import (FORMAT, METADATA_NAME, WEIGHTS_NAME, PathLike, add_metadata, check_env_spaces,
                         decode_kwargs, decode_space, encode_kwargs, encode_space, load_weights, read_entries)
from ..registry import class_names
from .policies import AttentionPolicy, MATD3Policy, MlpPolicy

MATD3_CLASSES: tuple[str, ...] = class_names("matd3")
"""The ``algo`` entries this module's safe loader rebuilds (the registry's family ``matd3``; the others:
:mod:`sb3_cacc.model_io`)."""
POLICIES: dict[str, type[MATD3Policy]] = {"AttentionPolicy": AttentionPolicy, "MlpPolicy": MlpPolicy}


def _hyperparameters(model: Any) -> dict[str, Any]:
    keys = ("learning_rate", "critic_learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma",
            "gradient_steps", "policy_delay", "target_policy_noise", "target_noise_clip", "exploration_noise",
            "critic_action", "n_steps", "reward_scale", "actor_reg")
    out = {}
    for key in keys:
        value = getattr(model, key, None)
        out[key] = value if isinstance(value, (int, float, str)) else (None if value is None else repr(value))
    return out


def model_metadata(model: Any) -> dict[str, Any]:
    """The ``sb3_cacc.json`` description of a :class:`~sb3_cacc.matd3.MATD3` / ``MADDPG`` model."""
    from .. import __version__

    policy_name = next((k for k, v in POLICIES.items() if v is model.policy_class), model.policy_class.__name__)
    config = getattr(model.env, "config", None) if model.env is not None else None
    return {
        "format": FORMAT,
        "algo": type(model).__name__,
        "policy": policy_name,
        "policy_kwargs": encode_kwargs(model.policy_kwargs),
        "share_parameters": bool(model.share_parameters),
        "n_agents": int(model.n_agents),
        "observation_space": encode_space(model.observation_space),
        "action_space": encode_space(model.action_space),
        "env_config": (json.loads(json.dumps(config.to_dict(), default=str))
                       if config is not None and hasattr(config, "to_dict") else None),
        "num_timesteps": int(model.num_timesteps),
        "timesteps_unit": "platoon steps",
        "hyperparameters": _hyperparameters(model),
        "sb3_cacc_version": __version__,
    }


def read_metadata(path: PathLike) -> dict[str, Any]:
    """The ``sb3_cacc.json`` dict of a saved MATD3/MADDPG model (no unpickling, no weights)."""
    return read_entries(path, algos=MATD3_CLASSES).metadata


class SafeModel:
    """A policy rebuilt by :func:`safe_load`: acts like a model's ``predict``; cannot train.

    ``predict`` takes the VecEnv's batched slot observations ``(P * N, obs_dim)`` (a shared
    policy takes any batch) and returns actions in the env's units.
    """

    def __init__(self, policy: MATD3Policy, metadata: dict[str, Any]) -> None:
        self.policy, self.metadata = policy, metadata
        self.observation_space, self.action_space = policy.observation_space, policy.action_space
        self.n_agents, self.share_parameters = policy.n_agents, policy.share_parameters
        self.algo = metadata["algo"]

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        return self.policy.predict(observation, state, episode_start, deterministic)

    def __repr__(self) -> str:
        return (f"SafeModel({self.algo}, {self.metadata['policy']}, n_agents={self.n_agents}, "
                f"share_parameters={self.share_parameters})")


def safe_load(path: PathLike, env: Any = None, device: th.device | str = "cpu") -> SafeModel:
    """Rebuild a saved model's policy from ``sb3_cacc.json`` and its weights, never unpickling.

    :param path: the zip written by ``MATD3.save`` / ``MADDPG.save``
    :param env: optional env to check the per-agent spaces against
    :param device: where the weights go
    :raises ValueError: not a zip or corrupt, no ``sb3_cacc.json``, weights that are not plain
        tensors, or spaces that do not match ``env``
    """
    metadata, files, label = read_entries(path, (WEIGHTS_NAME,), algos=MATD3_CLASSES)
    try:
        policy_class = POLICIES[metadata["policy"]]
        observation_space = decode_space(metadata["observation_space"])
        action_space = decode_space(metadata["action_space"])
        kwargs = decode_kwargs(metadata.get("policy_kwargs") or {}, "policy_kwargs")
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{label} cannot be rebuilt safely: {e}") from None
    if env is not None:
        check_env_spaces(observation_space, action_space, env, int(metadata["n_agents"]),
                         bool(metadata["share_parameters"]))
    policy = policy_class(observation_space, action_space, lambda _: 0.0, **kwargs).to(device)
    load_weights(policy, files[WEIGHTS_NAME], label, device)
    return SafeModel(policy, metadata)


__all__ = ["safe_load", "load_weights", "read_metadata", "model_metadata", "add_metadata", "SafeModel",
           "check_env_spaces", "encode_space", "decode_space", "METADATA_NAME", "FORMAT", "MATD3_CLASSES"]
