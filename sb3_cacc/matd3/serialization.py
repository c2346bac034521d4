"""Saved models that load without executing code.

SB3's ``load`` unpickles parts of the zip (the ``data`` entry holds cloudpickled objects), so a
crafted zip runs arbitrary code (SB3 issues #1831, #1852). :meth:`MATD3.save` therefore also
writes ``sb3_cacc.json``, a plain-JSON description of the model (algorithm, policy, network
sizes, spaces, env settings). :func:`safe_load` rebuilds the policy from our own classes and
that JSON and loads ``policy.pth`` with ``torch.load(weights_only=True)``: it never unpickles.
Classes inside ``policy_kwargs`` (activation, features extractor, optimizer) are stored by name
and resolved against a fixed allow-list; anything else makes :func:`safe_load` refuse.

:meth:`MATD3.load` (SB3's full load, unpickling) stays for resuming training of trusted files.
"""

from __future__ import annotations

import io
import json
import os
import pathlib
import zipfile
import zlib
from typing import Any, Union

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import FlattenExtractor
from torch import nn

from ..common.torch_layers import AttentionExtractor
from ..registry import class_names
from .policies import AttentionPolicy, MATD3Policy, MlpPolicy

PathLike = Union[str, os.PathLike, io.BufferedIOBase]
FORMAT = 1
METADATA_NAME = "sb3_cacc.json"
WEIGHTS_NAME = "policy.pth"
"""The policy's weights in every sb3_cacc model zip (SB3's own name for them; the A2C family writes the same)."""
MAX_METADATA_BYTES = 1 << 20
MATD3_CLASSES: tuple[str, ...] = class_names("matd3")
"""The ``algo`` entries this module's safe loader rebuilds (the registry's family ``matd3``; the others:
:mod:`sb3_cacc.model_io`)."""
POLICIES: dict[str, type[MATD3Policy]] = {"AttentionPolicy": AttentionPolicy, "MlpPolicy": MlpPolicy}


def _qualname(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


_ALLOWED_CLASSES: dict[str, type] = {
    _qualname(cls): cls
    for cls in (
        *(getattr(nn, name) for name in ("ReLU", "Tanh", "ELU", "LeakyReLU", "GELU", "SiLU", "Sigmoid", "Identity")),
        AttentionExtractor, FlattenExtractor, th.optim.Adam, th.optim.AdamW, th.optim.SGD, th.optim.RMSprop,
    )
}


# -- JSON encoding ------------------------------------------------------------------------------
def _encode(value: Any) -> Any:
    """Plain JSON for policy kwargs: classes by allow-listed name, tuples as lists."""
    if isinstance(value, type):
        name = _qualname(value)
        return {"__class__": name} if name in _ALLOWED_CLASSES else {"__unsupported__": name}
    if isinstance(value, dict):
        return {str(k): _encode(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_encode(v) for v in value]
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if isinstance(value, (np.integer, np.floating, np.bool_)):
        return value.item()
    return {"__unsupported__": repr(value)}


def _decode(value: Any, where: str) -> Any:
    if isinstance(value, dict):
        if "__unsupported__" in value:
            raise ValueError(f"{where} is {value['__unsupported__']}, which cannot be rebuilt without executing "
                             "code; only MATD3.load (trusted files) can load this model")
        if "__class__" in value:
            if value["__class__"] not in _ALLOWED_CLASSES:
                raise ValueError(f"{where} names class {value['__class__']!r}, which is not on the allow-list")
            return _ALLOWED_CLASSES[value["__class__"]]
        return {k: _decode(v, f"{where}[{k!r}]") for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v, f"{where}[{i}]") for i, v in enumerate(value)]
    return value


def _encode_array(a: np.ndarray) -> list:
    return [x if np.isfinite(x) else str(x) for x in np.asarray(a, dtype=np.float64).reshape(-1).tolist()]


def encode_space(space: spaces.Space) -> dict[str, Any]:
    """JSON of a per-agent ``Box`` (with the token layout when the space carries one)."""
    if not isinstance(space, spaces.Box):
        return {"type": type(space).__name__, "unsupported": repr(space)}
    data = {"type": "Box", "shape": list(space.shape), "dtype": str(space.dtype),
            "low": _encode_array(space.low), "high": _encode_array(space.high)}
    layout = getattr(space, "layout", None)  # a TokenBox's token layout
    if callable(layout):
        data["token_layout"] = layout()
    return data


def decode_space(data: dict[str, Any]) -> spaces.Box:
    if data.get("type") != "Box":
        raise ValueError(f"only Box spaces can be rebuilt, got {data.get('type')!r}")
    shape = tuple(int(s) for s in data["shape"])
    low = np.array([float(x) for x in data["low"]], dtype=np.float64).reshape(shape)
    high = np.array([float(x) for x in data["high"]], dtype=np.float64).reshape(shape)
    layout = data.get("token_layout")
    if layout is not None:
        from ..envs.spaces import TokenBox

        space = TokenBox(int(layout["n_tokens"]), int(layout["token_dim"]), layout.get("columns"))
        if space.shape == shape and np.array_equal(space.low, low) and np.array_equal(space.high, high):
            return space
    return spaces.Box(low.astype(data["dtype"]), high.astype(data["dtype"]), shape, dtype=np.dtype(data["dtype"]))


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
        "policy_kwargs": _encode(model.policy_kwargs),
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


def add_metadata(zip_buffer: io.BytesIO, metadata: dict[str, Any]) -> None:
    """Append ``sb3_cacc.json`` to an SB3 zip held in memory."""
    with zipfile.ZipFile(zip_buffer, mode="a") as archive:
        archive.writestr(METADATA_NAME, json.dumps(metadata, indent=2, allow_nan=False))


# -- reading ------------------------------------------------------------------------------------
def _resolve(path: PathLike) -> tuple[PathLike, str]:
    if isinstance(path, (str, os.PathLike)):
        p = pathlib.Path(path)
        if not p.exists() and p.suffix != ".zip" and p.with_suffix(".zip").exists():
            p = p.with_suffix(".zip")  # as SB3's load does
        if not p.exists():
            raise FileNotFoundError(f"no model file at {p}")
        return p, str(p)
    return path, "<stream>"


def _read_entries(path: PathLike, names: tuple[str, ...]) -> tuple[dict[str, Any], dict[str, bytes]]:
    source, label = _resolve(path)
    try:
        with zipfile.ZipFile(source) as archive:
            listed = set(archive.namelist())
            if METADATA_NAME not in listed:
                raise ValueError(f"{label} is not an sb3_cacc model (no {METADATA_NAME})")
            if archive.getinfo(METADATA_NAME).file_size > MAX_METADATA_BYTES:
                raise ValueError(f"{label} is not a valid sb3_cacc model zip: {METADATA_NAME} is too large")
            metadata = json.loads(archive.read(METADATA_NAME).decode("utf-8"))
            missing = [n for n in names if n not in listed]
            if missing:
                raise ValueError(f"{label} is not a valid sb3_cacc model zip: missing {', '.join(missing)}")
            files = {n: archive.read(n) for n in names}
    except (zipfile.BadZipFile, zlib.error, EOFError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{label} is not a valid sb3_cacc model zip: {e}") from None
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT or metadata.get("algo") not in MATD3_CLASSES:
        raise ValueError(f"{label} is not a valid sb3_cacc model zip: {METADATA_NAME} has format "
                         f"{metadata.get('format') if isinstance(metadata, dict) else None!r}, algo "
                         f"{metadata.get('algo') if isinstance(metadata, dict) else None!r}; expected format "
                         f"{FORMAT} and one of {MATD3_CLASSES}")
    return metadata, files


def read_metadata(path: PathLike) -> dict[str, Any]:
    """The ``sb3_cacc.json`` dict of a saved model (no unpickling, no weights)."""
    return _read_entries(path, ())[0]


def check_env_spaces(observation_space: spaces.Space, action_space: spaces.Space, env: Any, n_agents: int,
                     share_parameters: bool) -> None:
    """``ValueError`` naming both spaces when ``env``'s per-agent spaces differ from the model's."""
    if env.observation_space != observation_space:
        raise ValueError(f"per-agent observation spaces differ: the model has {observation_space!r} "
                         f"(shape {observation_space.shape}), the env has {env.observation_space!r} "
                         f"(shape {env.observation_space.shape})")
    if env.action_space != action_space:
        raise ValueError(f"per-agent action spaces differ: the model has {action_space!r}, the env has "
                         f"{env.action_space!r}")
    env_agents = getattr(env, "n_agents", None)
    if not share_parameters and env_agents is not None and int(env_agents) != n_agents:
        raise ValueError(f"the model has per-agent parameters for {n_agents} agents, the env's platoons have "
                         f"{env_agents}")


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
    metadata, files = _read_entries(path, (WEIGHTS_NAME,))
    label = _resolve(path)[1]
    try:
        policy_class = POLICIES[metadata["policy"]]
        observation_space = decode_space(metadata["observation_space"])
        action_space = decode_space(metadata["action_space"])
        kwargs = _decode(metadata.get("policy_kwargs") or {}, "policy_kwargs")
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{label} cannot be rebuilt safely: {e}") from None
    if env is not None:
        check_env_spaces(observation_space, action_space, env, int(metadata["n_agents"]),
                         bool(metadata["share_parameters"]))
    policy = policy_class(observation_space, action_space, lambda _: 0.0, **kwargs).to(device)
    load_weights(policy, files[WEIGHTS_NAME], label, device)
    return SafeModel(policy, metadata)


def load_weights(policy: BasePolicy, weights: bytes, label: str, device: th.device | str = "cpu") -> None:
    """Load ``policy.pth`` bytes into ``policy`` with ``torch.load(weights_only=True)`` (never
    unpickling objects) and put it in evaluation mode; a one-line ``ValueError`` for data that is
    not plain tensors or does not fit the network. Every safe loader of the package uses it."""
    try:
        state = th.load(io.BytesIO(weights), map_location=device, weights_only=True)
    except Exception as e:  # weights_only refuses anything but tensors and plain containers
        raise ValueError(f"{label}: refusing {WEIGHTS_NAME}, it is not plain tensor data "
                         f"(torch.load(weights_only=True) failed: {type(e).__name__}: {e})") from None
    try:
        policy.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as e:
        raise ValueError(f"{label}: the weights do not fit the network described by {METADATA_NAME}: {e}") from None
    policy.set_training_mode(False)


__all__ = ["safe_load", "load_weights", "read_metadata", "model_metadata", "add_metadata", "SafeModel",
           "check_env_spaces", "encode_space", "decode_space", "METADATA_NAME", "FORMAT", "MATD3_CLASSES"]
