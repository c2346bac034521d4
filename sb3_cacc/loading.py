"""Load what the command line evaluates: a saved model (safe by default) or a classical controller,
together with the environment settings it was trained on.

A model zip is recognized as ours by its ``sb3_cacc.json`` member (see
:func:`sb3_cacc.training.save_model` and :meth:`sb3_cacc.MATD3.save`). The safe path never
unpickles: MATD3/MADDPG zips go through :func:`sb3_cacc.matd3.serialization.safe_load`, the SB3
learners' zips (TD3, PPO, SAC, ...) through :func:`sb3_cacc.sb3_algos.safe_load_sb3`, which
rebuilds the policy from the JSON and reads ``policy.pth`` with ``torch.load(weights_only=True)``.
``trust_pickle=True`` uses SB3's full ``load`` instead (only for files you trust).
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .controllers import CONTROLLERS, PredictiveController, make_controller
from .envs.config import REWARD_FIELDS
from .run_config import EnvSettings
from .sb3_algos import CLASS_NAMES

METADATA_MEMBER = "sb3_cacc.json"
MODEL_CLASSES = ("MATD3", "MADDPG", *CLASS_NAMES, "IA2C", "ConseNet", "NeurComm")
"""The ``algo`` entry of a model's metadata: the class that saved it."""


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
        """The env the model was trained on, with the preset's own reward (R̄ is the paper's
        metric whatever weights, shaping or collision cost the model trained with); a controller's
        default is the paper's setting without the action buffer or the filter, except that the
        predictive controller observes the queued commands it predicts with (delay-aware)."""
        if self.metadata:
            settings = EnvSettings.from_platoon_config(self.metadata["env_config"])
            settings.overrides = {k: v for k, v in settings.overrides.items() if k not in REWARD_FIELDS}
            # A model trained on randomised episodes is evaluated on one fixed setting: its slot
            # count N_max and its base delays, unless the command line says otherwise (issue 14).
            settings.randomize = None
        else:
            settings = EnvSettings(delay_aware=isinstance(self.policy, PredictiveController), ovm_filter=False)
        settings.reward_shaping = False
        settings.collision_cost_to_go = False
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
    if not isinstance(meta, dict) or not meta.get("env_config") or meta.get("algo") not in MODEL_CLASSES:
        raise ValueError(f"{path} is not a valid sb3_cacc model (its {METADATA_MEMBER} names no known algo or env)")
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
        elif algo in CLASS_NAMES:
            from .sb3_algos import safe_load_sb3

            model = safe_load_sb3(path, meta)
        elif algo in ("IA2C", "ConseNet", "NeurComm"):  # sb3_cacc.nc: its own loader never unpickles
            from .nc.algo import load_model as load_nc

            model = load_nc(path)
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
                label: str | None = None, controller_kwargs: dict[str, Any] | None = None) -> LoadedPolicy:
    """A model zip (``spec``) or a controller by name (``controller``: ``ovm`` / ``linear`` /
    ``predictive``, with its gains as ``controller_kwargs``)."""
    if controller is not None:
        out = LoadedPolicy(make_controller(controller, **(controller_kwargs or {})), label=controller)
    elif spec is not None:
        out = load_model(spec, trust_pickle)
    else:
        raise ValueError("give a MODEL.zip or --controller {ovm,linear,predictive}")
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
    """ValueError naming the problem when ``env``'s per-agent spaces or platoon size do not fit the model."""
    meta = loaded.metadata
    if not meta:
        return
    from .matd3.serialization import check_env_spaces, decode_space

    try:
        check_env_spaces(decode_space(meta["observation_space"]), decode_space(meta["action_space"]), env,
                         int(meta.get("n_agents", env.n_agents)), bool(meta.get("share_parameters", True)))
    except ValueError as exc:
        hint = "" if meta["env_config"].get("max_delay") is not None else (
            "; a model trained with max_delay runs at any delay up to it")
        raise ValueError(f"{loaded.label} cannot run in these settings (the delay changes the observation of a "
                         f"delay-aware model, the OVM filter the action): {exc}{hint}") from None


def _label(path: Path) -> str:
    return path.parent.name if path.name == "model.zip" and path.parent.name else path.stem


__all__ = ["LoadedPolicy", "load_model", "load_policy", "parse_entry", "read_metadata", "check_compatible"]
