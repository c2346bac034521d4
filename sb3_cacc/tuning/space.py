"""Search spaces: a YAML file of dotted ``train``-config keys and their distributions.

A search-space file (``tuning/search_space.yaml`` is the shipped default) has two sections::

    study:                  # optional: defaults for the `sb3_cacc tune` flags (a study definition)
      algo: damarl
      scenario: catchup
    params:                 # required: one entry per tuned key of the train config
      env.w1: {type: float, low: -2.0, high: -0.25}
      env.reward_divisor: {type: float, low: 5.0, high: 40.0, log: true}
      env.alpha_range: {type: range, low: [0.0, 0.5], high: [0.5, 2.0]}
      learner.batch_size: {type: categorical, choices: [64, 128, 256]}

Types: ``float`` and ``int`` (``low``, ``high``, optional ``log`` or ``step``), ``categorical``
(``choices``) and ``range`` — a ``[low, high]`` pair such as a filter gain range, sampled as two
Optuna parameters ``KEY.low`` and ``KEY.high``, each from its own interval; the intervals may not
overlap, so every sample is a valid range. Every problem is reported as a :class:`SearchSpaceError`
that names the file and the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Collection, Mapping

import optuna
import yaml

TYPES = ("float", "int", "categorical", "range")
_SPEC_KEYS = {
    "float": {"type", "low", "high", "log", "step"},
    "int": {"type", "low", "high", "log", "step"},
    "categorical": {"type", "choices"},
    "range": {"type", "low", "high"},
}
FIXED_KEYS = ("algo", "timesteps", "seed", "env.scenario", "env.n_vehicles", "env.delay", "env.preset")
"""Keys that define the evaluation task itself: set with the tune flags, never tuned."""


class SearchSpaceError(ValueError):
    """A search-space file that cannot be used; the message is one line."""


@dataclass(frozen=True)
class Param:
    """One tuned key and its distribution."""

    key: str
    type: str
    low: Any = None
    high: Any = None
    log: bool = False
    step: float | int | None = None
    choices: tuple[Any, ...] = ()

    def suggest(self, trial: optuna.Trial) -> Any:
        """Sample this parameter from ``trial`` (two Optuna parameters for a ``range``)."""
        if self.type == "float":
            return trial.suggest_float(self.key, self.low, self.high, log=self.log, step=self.step)
        if self.type == "int":
            # an int parameter's step is an int (checked by parse_search_space)
            return trial.suggest_int(self.key, self.low, self.high, log=self.log,
                                     step=self.step or 1)  # type: ignore[arg-type]
        if self.type == "categorical":
            return trial.suggest_categorical(self.key, list(self.choices))
        low = trial.suggest_float(f"{self.key}.low", *self.low)
        high = trial.suggest_float(f"{self.key}.high", *self.high)
        return [low, high]

    def to_dict(self) -> dict[str, Any]:
        if self.type == "categorical":
            return {"type": self.type, "choices": list(self.choices)}
        if self.type == "range":
            return {"type": self.type, "low": list(self.low), "high": list(self.high)}
        out: dict[str, Any] = {"type": self.type, "low": self.low, "high": self.high}
        if self.log:
            out["log"] = True
        if self.step is not None:
            out["step"] = self.step
        return out


@dataclass(frozen=True)
class SearchSpace:
    """The tuned parameters of a study and the ``study:`` defaults of its file."""

    params: tuple[Param, ...]
    study: Mapping[str, Any]
    source: str = "<dict>"

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(p.key for p in self.params)

    def suggest(self, trial: optuna.Trial) -> dict[str, Any]:
        """Sample every parameter: ``{dotted key: value}`` (a range is a ``[low, high]`` list)."""
        return {p.key: p.suggest(trial) for p in self.params}

    def values_from_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """Turn a finished trial's Optuna parameters back into ``{dotted key: value}``."""
        out = {}
        for p in self.params:
            out[p.key] = [params[f"{p.key}.low"], params[f"{p.key}.high"]] if p.type == "range" else params[p.key]
        return out

    def check_keys(self, known: Collection[str]) -> None:
        """Reject keys the train config does not have, and the keys that define the task."""
        for p in self.params:
            if p.key in FIXED_KEYS:
                raise SearchSpaceError(
                    f"{self.source}: {p.key} cannot be tuned (it defines the evaluation task); "
                    f"set it with the tune flags instead")
            if p.key not in known:
                raise SearchSpaceError(
                    f"{self.source}: unknown parameter {p.key!r}; tunable keys: {', '.join(sorted(known))}")

    def to_dict(self) -> dict[str, Any]:
        return {p.key: p.to_dict() for p in self.params}


def _number(source: str, key: str, name: str, value: Any, integer: bool = False) -> float | int:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and integer and not float(value).is_integer():
        ok = False
    if not ok:
        kind = "an integer" if integer else "a finite number"
        raise SearchSpaceError(f"{source}: {key}.{name} must be {kind}, got {value!r}")
    return int(value) if integer else float(value)


def _interval(source: str, key: str, low: Any, high: Any, integer: bool = False) -> tuple[Any, Any]:
    low = _number(source, key, "low", low, integer)
    high = _number(source, key, "high", high, integer)
    if not low < high:
        raise SearchSpaceError(
            f"{source}: {key} has an empty range [{low}, {high}]: need low < high "
            f"(to fix a value, pass it with --set {key}=VALUE instead)")
    return low, high


def _pair(source: str, key: str, name: str, value: Any) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise SearchSpaceError(f"{source}: {key}.{name} must be an interval [min, max], got {value!r}")
    return _interval(source, f"{key}.{name}", value[0], value[1])


def parse_param(key: str, spec: Any, source: str = "<dict>") -> Param:
    """Validate one ``params`` entry."""
    if not isinstance(key, str) or "." not in key:
        raise SearchSpaceError(f"{source}: parameter names are dotted config keys like env.w1, got {key!r}")
    if not isinstance(spec, Mapping):
        raise SearchSpaceError(f"{source}: {key} must be a mapping like {{type: float, low: 0, high: 1}}")
    kind = spec.get("type")
    if kind not in TYPES:
        raise SearchSpaceError(f"{source}: {key}.type must be one of {', '.join(TYPES)}, got {kind!r}")
    extra = sorted(set(spec) - _SPEC_KEYS[kind])
    if extra:
        raise SearchSpaceError(
            f"{source}: {key}: unknown field(s) {', '.join(map(str, extra))} for type {kind}; "
            f"allowed: {', '.join(sorted(_SPEC_KEYS[kind]))}")
    if kind == "categorical":
        choices = spec.get("choices")
        if not isinstance(choices, (list, tuple)) or not choices:
            raise SearchSpaceError(f"{source}: {key}.choices must be a non-empty list")
        if len({repr(c) for c in choices}) != len(choices):
            raise SearchSpaceError(f"{source}: {key}.choices has duplicates: {list(choices)}")
        for c in choices:
            if c is not None and not isinstance(c, (bool, int, float, str)):
                raise SearchSpaceError(f"{source}: {key}.choices must be numbers, strings or booleans, got {c!r}")
        return Param(key, kind, choices=tuple(choices))
    if kind == "range":
        lo, hi = _pair(source, key, "low", spec.get("low")), _pair(source, key, "high", spec.get("high"))
        if lo[1] > hi[0]:
            raise SearchSpaceError(
                f"{source}: {key}: the interval of the lower bound {list(lo)} overlaps that of the "
                f"upper bound {list(hi)}, so a sample could be an empty range; need low[1] <= high[0]")
        return Param(key, kind, low=lo, high=hi)
    integer = kind == "int"
    low, high = _interval(source, key, spec.get("low"), spec.get("high"), integer)
    log = spec.get("log", False)
    if not isinstance(log, bool):
        raise SearchSpaceError(f"{source}: {key}.log must be true or false, got {log!r}")
    step = spec.get("step")
    if step is not None:
        step = _number(source, key, "step", step, integer)
        if step <= 0 or log:
            raise SearchSpaceError(f"{source}: {key}.step must be > 0 and cannot be combined with log")
    if log and low <= 0:
        raise SearchSpaceError(f"{source}: {key}: a log scale needs 0 < low, got low={low}")
    return Param(key, kind, low=low, high=high, log=log, step=step)


def parse_search_space(data: Any, source: str = "<dict>") -> SearchSpace:
    """Validate the contents of a search-space file (see the module docstring)."""
    if not isinstance(data, Mapping):
        raise SearchSpaceError(f"{source}: must be a mapping with a 'params' section")
    extra = sorted(set(data) - {"study", "params"})
    if extra:
        raise SearchSpaceError(f"{source}: unknown section(s) {', '.join(map(str, extra))}; allowed: study, params")
    params = data.get("params")
    if not isinstance(params, Mapping) or not params:
        raise SearchSpaceError(f"{source}: needs a non-empty 'params' section")
    study = data.get("study") or {}
    if not isinstance(study, Mapping):
        raise SearchSpaceError(f"{source}: 'study' must be a mapping of tune settings")
    return SearchSpace(tuple(parse_param(k, v, source) for k, v in params.items()), dict(study), source)


def load_search_space(path: str | Path) -> SearchSpace:
    """Read and validate a search-space YAML file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise SearchSpaceError(f"cannot read search space {path}: {e.strerror or e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise SearchSpaceError(f"{path}: not valid YAML{where}") from None
    return parse_search_space(data, str(path))
