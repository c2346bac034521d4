"""Model zips: the one reader of the files every learner family saves, and what they share.

Every sb3_cacc model zip holds ``sb3_cacc.json`` (:data:`METADATA_NAME`: a plain-JSON
description — the class that saved it as ``algo``, the policy, its keywords, the spaces, the
env settings) and the policy's weights ``policy.pth`` (:data:`WEIGHTS_NAME`); SB3's own entries
(``data``, ``pytorch_variables.pth``) sit beside them for MATD3/MADDPG and the SB3 learners. Safe
loading never unpickles: the learner is rebuilt from the JSON and the weights go through
``torch.load(weights_only=True)``. This module is that machinery, once, for every family:

* :func:`read_entries` / :func:`read_metadata`: open a zip, check it is one of ours, of one of
  the ``algos`` the caller rebuilds, with the entries it needs; a one-line ``ValueError`` (or
  ``FileNotFoundError``) for a missing, corrupt or foreign file;
* :func:`write_model_zip`: write a whole model zip (``sb3_cacc.json`` and the given entries),
  atomically to a path; :func:`save_tensors`: a state dict's bytes for it (the A2C family's save);
* :func:`add_metadata`: append ``sb3_cacc.json`` to a zip SB3's ``save`` wrote;
* :func:`encode_kwargs` / :func:`decode_kwargs`: policy keywords as JSON, classes by allow-listed
  name (:data:`ALLOWED_CLASSES`, or the caller's own);
* :func:`encode_space` / :func:`decode_space` / :func:`check_env_spaces`: the per-agent spaces;
* :func:`load_tensors` / :func:`load_weights`: weights-only loading.

The learner families' own halves: :mod:`sb3_cacc.matd3.serialization` (MATD3/MADDPG),
:mod:`sb3_cacc.sb3_algos` (SB3 learners), :mod:`sb3_cacc.nc.algo` (the A2C family), and
:mod:`sb3_cacc.model_io`, which picks the family of a zip.
"""

from __future__ import annotations

import io
import json
import os
import pathlib
import zipfile
import zlib
from collections.abc import Collection, Mapping
from typing import Any, NamedTuple, Union

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import FlattenExtractor
from torch import nn

from .common.torch_layers import AttentionExtractor
from .utils import atomic_write_with

PathLike = Union[str, os.PathLike, io.BufferedIOBase]
FORMAT = 1
"""The ``format`` entry of ``sb3_cacc.json`` this version writes and reads."""
METADATA_NAME = "sb3_cacc.json"
"""The JSON description in every sb3_cacc model zip."""
WEIGHTS_NAME = "policy.pth"
"""The policy's weights in every sb3_cacc model zip (SB3's own name for them; the A2C family writes the same)."""
MAX_METADATA_BYTES = 1 << 20
"""A larger ``sb3_cacc.json`` is refused unread."""


def qualname(cls: type) -> str:
    """``module.QualName`` of a class: how ``sb3_cacc.json`` names it."""
    return f"{cls.__module__}.{cls.__qualname__}"


ALLOWED_CLASSES: dict[str, type] = {
    qualname(cls): cls
    for cls in (
        *(getattr(nn, name) for name in ("ReLU", "Tanh", "ELU", "LeakyReLU", "GELU", "SiLU", "Sigmoid", "Identity")),
        AttentionExtractor, FlattenExtractor, th.optim.Adam, th.optim.AdamW, th.optim.SGD, th.optim.RMSprop,
    )
}
"""The classes a model's policy keywords may name (activation, features extractor, optimizer), by
qualified name: what MATD3/MADDPG and the SB3 learners rebuild; anything else is refused."""


def classes_by_name(allowed: Mapping[str, type] = ALLOWED_CLASSES) -> dict[str, type]:
    """``allowed`` by qualified and by short name (``torch.nn.modules.activation.Tanh`` and ``Tanh``)."""
    out = dict(allowed)
    out.update({name.rsplit(".", 1)[1]: cls for name, cls in allowed.items()})
    return out


# -- JSON of policy keywords --------------------------------------------------------------------

def encode_kwargs(value: Any, allowed: Mapping[str, type] = ALLOWED_CLASSES) -> Any:
    """Plain JSON for policy keywords: classes by allow-listed name (``{"__class__": name}``), tuples
    as lists, anything else that is not plain data as ``{"__unsupported__": repr}``."""
    if isinstance(value, type):
        name = qualname(value)
        return {"__class__": name} if name in allowed else {"__unsupported__": name}
    if isinstance(value, dict):
        return {str(k): encode_kwargs(v, allowed) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [encode_kwargs(v, allowed) for v in value]
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if isinstance(value, (np.integer, np.floating, np.bool_)):
        return value.item()
    return {"__unsupported__": repr(value)}


def decode_kwargs(value: Any, where: str, allowed: Mapping[str, type] = ALLOWED_CLASSES) -> Any:
    """The inverse of :func:`encode_kwargs`; a one-line ``ValueError`` naming ``where`` for a class
    that is not in ``allowed`` or a value that cannot be rebuilt without executing code."""
    if isinstance(value, dict):
        if "__unsupported__" in value:
            raise ValueError(f"{where} is {value['__unsupported__']}, which cannot be rebuilt without executing "
                             "code; only MATD3.load (trusted files) can load this model")
        if "__class__" in value:
            if value["__class__"] not in allowed:
                raise ValueError(f"{where} names class {value['__class__']!r}, which is not on the allow-list")
            return allowed[value["__class__"]]
        return {k: decode_kwargs(v, f"{where}[{k!r}]", allowed) for k, v in value.items()}
    if isinstance(value, list):
        return [decode_kwargs(v, f"{where}[{i}]", allowed) for i, v in enumerate(value)]
    return value


# -- spaces -------------------------------------------------------------------------------------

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
    """The space of :func:`encode_space`'s JSON (a ``TokenBox`` when it has a token layout)."""
    if data.get("type") != "Box":
        raise ValueError(f"only Box spaces can be rebuilt, got {data.get('type')!r}")
    shape = tuple(int(s) for s in data["shape"])
    low = np.array([float(x) for x in data["low"]], dtype=np.float64).reshape(shape)
    high = np.array([float(x) for x in data["high"]], dtype=np.float64).reshape(shape)
    layout = data.get("token_layout")
    if layout is not None:
        from .envs.spaces import TokenBox

        space = TokenBox(int(layout["n_tokens"]), int(layout["token_dim"]), layout.get("columns"))
        if space.shape == shape and np.array_equal(space.low, low) and np.array_equal(space.high, high):
            return space
    return spaces.Box(low.astype(data["dtype"]), high.astype(data["dtype"]), shape, dtype=np.dtype(data["dtype"]))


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


# -- reading ------------------------------------------------------------------------------------

class ModelZip(NamedTuple):
    """What :func:`read_entries` read: the JSON, the requested entries' bytes, the file's name for messages."""

    metadata: dict[str, Any]
    files: dict[str, bytes]
    label: str


def resolve(path: PathLike) -> tuple[PathLike, str]:
    """``(what to open, its name for messages)``; a path without ``.zip`` finds the ``.zip`` (as SB3's
    load does). ``FileNotFoundError`` / ``ValueError`` (a folder) with one line."""
    if not isinstance(path, (str, os.PathLike)):
        return path, "<stream>"
    p = pathlib.Path(path)
    if not p.exists() and p.suffix != ".zip" and p.with_suffix(".zip").exists():
        p = p.with_suffix(".zip")
    if not p.exists():
        raise FileNotFoundError(f"model not found: {p}")
    if p.is_dir():
        hint = " (a run folder? pass RUN/model.zip)" if (p / "model.zip").exists() else ""
        raise ValueError(f"{p} is a folder, not a model zip{hint}")
    return p, str(p)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0]}" if text else type(exc).__name__


def read_entries(path: PathLike, names: tuple[str, ...] = (), *, algos: Collection[str],
                 optional: tuple[str, ...] = ()) -> ModelZip:
    """Open a model zip and check it: ``sb3_cacc.json`` present, small, valid JSON of :data:`FORMAT`
    naming one of ``algos`` (class names, the caller's family), and the entries ``names`` present.
    Returns the JSON and the bytes of ``names`` and of those of ``optional`` that exist.

    :raises FileNotFoundError: no such file (one line).
    :raises ValueError: one line: a folder, not a zip or corrupt, no ``sb3_cacc.json`` (e.g. a plain
        SB3 zip), another format or algo, a missing entry.
    """
    source, label = resolve(path)
    invalid = f"{label} is not a valid sb3_cacc model zip"
    try:
        with zipfile.ZipFile(source) as archive:
            listed = set(archive.namelist())
            if METADATA_NAME not in listed:
                kind = "an SB3 model without sb3_cacc metadata" if "data" in listed else f"no {METADATA_NAME}"
                raise ValueError(f"{label} is not an sb3_cacc model ({kind})")
            if archive.getinfo(METADATA_NAME).file_size > MAX_METADATA_BYTES:
                raise ValueError(f"{invalid}: {METADATA_NAME} is too large")
            metadata = json.loads(archive.read(METADATA_NAME).decode("utf-8"))
            found = (metadata.get("format"), metadata.get("algo")) if isinstance(metadata, dict) else (None, None)
            if found[0] != FORMAT or found[1] not in algos:
                raise ValueError(f"{invalid}: its {METADATA_NAME} has format {found[0]!r}, algo {found[1]!r}; "
                                 f"expected format {FORMAT} and one of {', '.join(algos)}")
            missing = [n for n in names if n not in listed]
            if missing:
                raise ValueError(f"{invalid}: missing {', '.join(missing)}")
            files = {n: archive.read(n) for n in (*names, *(n for n in optional if n in listed))}
    except zipfile.BadZipFile:
        raise ValueError(f"{invalid} (corrupt or not a zip file)") from None
    except (zlib.error, EOFError, OSError, zipfile.LargeZipFile, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{invalid} (corrupt: {_first_line(exc)})") from None
    return ModelZip(metadata, files, label)


def read_metadata(path: PathLike, algos: Collection[str]) -> dict[str, Any]:
    """The checked ``sb3_cacc.json`` of a model zip of one of ``algos`` (no weights read, nothing unpickled)."""
    return read_entries(path, algos=algos).metadata


# -- writing ------------------------------------------------------------------------------------

def save_tensors(state: Any) -> bytes:
    """``torch.save`` of a state dict (tensors and plain containers) as bytes: an entry for
    :func:`write_model_zip` that :func:`load_tensors` reads back."""
    buffer = io.BytesIO()
    th.save(state, buffer)
    return buffer.getvalue()


def write_model_zip(path: PathLike, metadata: Mapping[str, Any], entries: Mapping[str, bytes], *,
                    allow_nan: bool = False) -> None:
    """Write a model zip: ``sb3_cacc.json`` (``metadata`` as JSON, indent 2; NaN/inf refused unless
    ``allow_nan``), then ``entries`` (name -> bytes) in their order, deflated. A path without
    ``.zip`` gets it (as SB3's ``save``) and its folder is made; the file is written atomically (a
    temporary file beside it, moved over it once complete: a failed or killed save leaves the old
    file, never half a zip). A stream is written in place. The A2C family's ``save`` is this."""
    text = json.dumps(metadata, indent=2, allow_nan=allow_nan)  # a bad value fails before any file is touched
    if METADATA_NAME in entries:
        raise ValueError(f"{METADATA_NAME} is written from metadata, not given as an entry")

    def write(target: Any) -> None:
        with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            archive.writestr(METADATA_NAME, text)
            for name, data in entries.items():
                archive.writestr(name, data)

    if isinstance(path, (str, os.PathLike)):
        target = pathlib.Path(path)
        atomic_write_with(target if target.suffix == ".zip" else target.with_suffix(".zip"), write)
    else:
        write(path)


def add_metadata(target: str | os.PathLike | io.BytesIO, metadata: dict[str, Any], allow_nan: bool = False) -> None:
    """Append ``sb3_cacc.json`` to a zip (a file or a zip held in memory) that SB3's ``save`` wrote."""
    with zipfile.ZipFile(target, mode="a") as archive:
        archive.writestr(METADATA_NAME, json.dumps(metadata, indent=2, allow_nan=allow_nan))


# -- weights ------------------------------------------------------------------------------------

def load_tensors(data: bytes, label: str, name: str = WEIGHTS_NAME, device: th.device | str = "cpu") -> Any:
    """The state dict in entry ``name`` (``torch.load(weights_only=True)``: tensors and plain
    containers only, never unpickled objects); a one-line ``ValueError`` otherwise."""
    try:
        return th.load(io.BytesIO(data), map_location=device, weights_only=True)
    except Exception as e:  # weights_only refuses anything but tensors and plain containers
        raise ValueError(f"{label}: refusing {name}, it is not plain tensor data "
                         f"(torch.load(weights_only=True) failed: {_first_line(e)})") from None


def load_weights(policy: BasePolicy, weights: bytes, label: str, device: th.device | str = "cpu") -> None:
    """Load ``policy.pth`` bytes into ``policy`` (:func:`load_tensors`) and put it in evaluation
    mode; a one-line ``ValueError`` for data that is not plain tensors or does not fit the network.
    The safe loaders of MATD3/MADDPG and of the SB3 learners use it."""
    state = load_tensors(weights, label, WEIGHTS_NAME, device)
    try:
        policy.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as e:
        raise ValueError(f"{label}: the weights do not fit the network described by {METADATA_NAME}: {e}") from None
    policy.set_training_mode(False)


__all__ = ["FORMAT", "METADATA_NAME", "WEIGHTS_NAME", "MAX_METADATA_BYTES", "ALLOWED_CLASSES", "ModelZip",
           "qualname", "classes_by_name", "encode_kwargs", "decode_kwargs", "encode_space", "decode_space",
           "check_env_spaces", "resolve", "read_entries", "read_metadata", "write_model_zip", "save_tensors",
           "add_metadata", "load_tensors", "load_weights"]
