"""Load what the command line evaluates: a saved model (safe by default) or a classical controller,
together with the environment settings it was trained on.

A model zip is recognized as ours by its ``sb3_cacc.json`` member; reading and rebuilding it
is :mod:`sb3_cacc.model_io`'s job (:func:`~sb3_cacc.model_io.read_metadata`,
:func:`~sb3_cacc.model_io.load_saved`: safe by default, never unpickling; ``trust_pickle=True``
uses SB3's full ``load``, only for files you trust). This module wraps a model or a controller
as a :class:`LoadedPolicy` with the settings it was trained on.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .controllers import CONTROLLERS, PredictiveController, make_controller
from .run_config import EnvSettings
from .model_io import load_saved, read_metadata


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
            return EnvSettings.from_platoon_config(self.metadata["env_config"]).scored()
        return EnvSettings(delay_aware=isinstance(self.policy, PredictiveController), ovm_filter=False).scored()


def load_model(path: str | Path, trust_pickle: bool = False) -> LoadedPolicy:
    """A saved model as a :class:`LoadedPolicy` (see the module docstring for safe vs trusted)."""
    path = Path(path)
    meta = read_metadata(path)
    model = load_saved(path, meta, trust_pickle)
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
    from .model_zip import check_env_spaces, decode_space

    try:
        check_env_spaces(decode_space(meta["observation_space"]), decode_space(meta["action_space"]), env,
                         int(meta.get("n_agents", env.n_agents)), bool(meta.get("share_parameters", True)))
    except ValueError as exc:
        padded = {"max_delay_steps", "max_delay"} & {k for k, v in meta["env_config"].items() if v is not None}
        hint = "" if padded else (  # max_delay: the name (steps) in metadata written before issue 28
            "; a model trained with max_delay runs at any delay up to it")
        raise ValueError(f"{loaded.label} cannot run in these settings (the delay changes the observation of a "
                         f"delay-aware model, the OVM filter the action): {exc}{hint}") from None


def _label(path: Path) -> str:
    return path.parent.name if path.name == "model.zip" and path.parent.name else path.stem


__all__ = ["LoadedPolicy", "load_model", "load_policy", "parse_entry", "read_metadata", "check_compatible"]
