"""Load what the command line evaluates: a saved model (safe by default) or a classical controller,
together with the environment settings it was trained on.

A model zip is recognized as ours by its ``sb3_cacc.json`` member (see
:func:`sb3_cacc.training.save_model` and :meth:`sb3_cacc.MATD3.save`). The safe path never
unpickles: MATD3/MADDPG zips go through :func:`sb3_cacc.matd3.serialization.safe_load`, SB3
TD3 zips are rebuilt here from the JSON and ``policy.pth`` (``torch.load(weights_only=True)``).
``trust_pickle=True`` uses SB3's full ``load`` instead (only for files you trust).
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .controllers import CONTROLLERS, make_controller
from .run_config import EnvSettings

METADATA_MEMBER = "sb3_cacc.json"


@dataclass
class LoadedPolicy:
    """Something with SB3's ``predict``, a label for tables, and what it was trained on."""

    policy: Any
    label: str
    metadata: dict[str, Any] = field(default_factory=dict)
    """The model's sb3_cacc JSON (empty for a controller)."""

    @property
    def is_model(self) -> bool:
        return bool(self.metadata)

    def default_settings(self) -> EnvSettings:
        """The env the model was trained on (shaping off); a controller's default is the paper's
        setting without the action buffer or the filter."""
        if self.metadata:
            settings = EnvSettings.from_platoon_config(self.metadata["env_config"])
        else:
            settings = EnvSettings(delay_aware=False, ovm_filter=False)
        settings.reward_shaping = False
        return settings


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The sb3_cacc JSON of a model zip; one-line ValueError/FileNotFoundError otherwise."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"model not found: {path}")
    if path.is_dir():
        hint = " (a run folder? pass RUN/model.zip)" if (path / "model.zip").exists() else ""
        raise ValueError(f"{path} is a folder, not a model zip{hint}")
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
            if METADATA_MEMBER not in names:
                kind = "an SB3 model without sb3_cacc metadata" if "data" in names else "not a model zip"
                raise ValueError(f"{path} is not an sb3_cacc model ({kind})")
            meta = json.loads(zf.read(METADATA_MEMBER))
    except zipfile.BadZipFile:
        raise ValueError(f"{path} is not a valid model zip (corrupt or not a zip file)") from None
    except (json.JSONDecodeError, UnicodeDecodeError, OSError, EOFError, zipfile.LargeZipFile) as exc:
        raise ValueError(f"{path} is corrupt ({type(exc).__name__}: {exc})") from None
    if not isinstance(meta, dict) or "env_config" not in meta or "algo" not in meta:
        raise ValueError(f"{path} has sb3_cacc metadata without algo/env_config; not a model this version can load")
    return meta


def load_model(path: str | Path, trust_pickle: bool = False) -> LoadedPolicy:
    """A saved model as a :class:`LoadedPolicy` (see the module docstring for safe vs trusted)."""
    path = Path(path)
    meta = read_metadata(path)
    algo = meta["algo"]
    try:
        if trust_pickle:
            from .training import algo_class

            model = algo_class(algo).load(path, device="cpu")
        elif algo == "td3":
            model = _safe_load_td3(path, meta)
        else:
            from .matd3.serialization import safe_load

            model = safe_load(str(path))
    except (ValueError, FileNotFoundError):
        raise
    except Exception as exc:  # a damaged member inside a readable zip
        message = str(exc).splitlines()[0] if str(exc) else ""
        raise ValueError(f"cannot load {path}: {type(exc).__name__}: {message}") from None
    return LoadedPolicy(model, label=_label(path), metadata=meta)


def load_policy(spec: str | None = None, controller: str | None = None, trust_pickle: bool = False,
                label: str | None = None) -> LoadedPolicy:
    """A model zip (``spec``) or a controller by name (``controller``: ``ovm`` / ``linear``)."""
    if controller is not None:
        out = LoadedPolicy(make_controller(controller), label=controller)
    elif spec is not None:
        out = load_model(spec, trust_pickle)
    else:
        raise ValueError("give a MODEL.zip or --controller {ovm,linear}")
    if label:
        out.label = label
    return out


def parse_entry(entry: str, trust_pickle: bool = False) -> LoadedPolicy:
    """One ``compare`` entry: ``ovm``, ``linear``, ``PATH.zip`` or ``LABEL=...`` of either."""
    label, sep, spec = entry.partition("=")
    if not sep:
        label, spec = "", entry
    if spec in CONTROLLERS and not Path(spec).is_file():
        return load_policy(controller=spec, label=label or None)
    return load_policy(spec, trust_pickle=trust_pickle, label=label or None)


def check_compatible(loaded: LoadedPolicy, env: Any) -> None:
    """ValueError naming the setting when ``env``'s spaces differ from the model's."""
    meta = loaded.metadata
    if not meta:
        return
    obs = list(env.observation_space.shape)
    want = meta.get("observation_shape")
    if want is not None and list(want) != obs:
        raise ValueError(f"{loaded.label} expects observations of size {want[0]} but this env gives {obs[0]} "
                         "(the delay changes the observation of delay-aware models); choose settings the "
                         "model was trained for")
    low = meta.get("action_low")
    if low is not None and len(low) != env.action_space.shape[0]:
        raise ValueError(f"{loaded.label} outputs {len(low)} action values but this env takes "
                         f"{env.action_space.shape[0]} (ovm_filter differs)")
    n_train = meta["env_config"]["n_vehicles"]
    shared = meta.get("train_config", {}).get("learner", {}).get("share_parameters", True)
    shared = meta.get("share_parameters", shared)
    if not shared and env.n_agents != n_train:
        raise ValueError(f"{loaded.label} has one policy per agent for {n_train} vehicles; it cannot drive "
                         f"{env.n_agents} (only shared-policy models change platoon size)")


def _label(path: Path) -> str:
    return path.parent.name if path.name == "model.zip" and path.parent.name else path.stem


def _safe_load_td3(path: Path, meta: dict[str, Any]) -> Any:
    """Rebuild an SB3 TD3 policy from the JSON and load ``policy.pth`` without unpickling."""
    import torch
    from gymnasium import spaces
    from stable_baselines3.td3.policies import TD3Policy

    from .envs import resolve_config
    from .envs.spaces import TokenBox

    settings = EnvSettings.from_platoon_config(meta["env_config"])
    from .envs.pipeline import build_stack

    pipe = build_stack(resolve_config(**settings.env_kwargs()), 1)
    obs_space = TokenBox(pipe.n_tokens, pipe.token_dim, pipe.token_columns)
    if list(obs_space.shape) != list(meta["observation_shape"]):
        raise ValueError(f"{path}: metadata does not match its env ({obs_space.shape} vs {meta['observation_shape']})")
    action_space = spaces.Box(np.asarray(meta["action_low"], dtype=np.float32),
                              np.asarray(meta["action_high"], dtype=np.float32), dtype=np.float32)
    kwargs = {k: v for k, v in (meta.get("policy_kwargs") or {}).items() if v is not None}
    policy = TD3Policy(obs_space, action_space, lambda _: 0.0, **kwargs)
    with zipfile.ZipFile(path) as zf:
        if "policy.pth" not in zf.namelist():
            raise ValueError(f"{path} has no policy.pth; not a complete model")
        state = torch.load(io.BytesIO(zf.read("policy.pth")), map_location="cpu", weights_only=True)
    try:
        policy.load_state_dict(state)
    except RuntimeError as exc:
        raise ValueError(f"{path}: the weights do not fit the described policy ({str(exc).splitlines()[0]})") from None
    policy.set_training_mode(False)
    return policy


__all__ = ["LoadedPolicy", "load_model", "load_policy", "parse_entry", "read_metadata", "check_compatible"]
