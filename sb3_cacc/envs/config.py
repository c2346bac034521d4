"""Presets, scenarios and delay settings as typed dataclasses (docs/spec.md §1, §4, §7).

Nothing here knows about numpy state, gymnasium or torch: these objects only describe an
environment. :func:`resolve_config` is the one place that turns user keywords into them and
rejects bad input with a :class:`ValueError` that names the parameter and the allowed values.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import types
import warnings
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence, Union

import numpy as np

DelaySpec = Union[float, Sequence[float], None]

RENAMED_PRESET_FIELDS: dict[str, str] = {"reward_scale": "reward_divisor"}
"""Old → new names of :class:`Preset` fields (issue 28: one name, one meaning). An old name still works
as a keyword and a config key, with a DeprecationWarning; files (run folders' ``config.yml``, model
metadata) are read with it silently."""


def warn_renamed(old: str, new: str, where: str = "") -> None:
    """The DeprecationWarning of an old name: it names the new one, and points at the first caller
    outside this package (the user's line, so Python's default filter shows it in a script)."""
    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    frame: types.FrameType | None = sys._getframe(1)  # the caller: stacklevel 2
    level = 2
    while frame is not None and frame.f_code.co_filename.startswith(package):
        frame, level = frame.f_back, level + 1
    warnings.warn(f"{where}{old} is deprecated, use {where}{new} (the same value; renamed in issue 28)",
                  DeprecationWarning, stacklevel=level)


def renamed_keys(mapping: Mapping[str, Any], renames: Mapping[str, str], where: str = "",
                 warn: bool = True) -> dict[str, Any]:
    """``mapping`` with each old key of ``renames`` under its new name, in place of the old (the order kept).

    :param where: the keys' prefix in messages (``"env.overrides."``).
    :param warn: a DeprecationWarning naming the new key for each old one (user input: keywords, config
        files, ``--set``); ``False`` for files this package wrote (run folders, model metadata).
    :raises ValueError: both an old name and its new one are given.
    """
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        new = renames.get(key)
        if new is None:
            out[key] = value
            continue
        if new in mapping:
            raise ValueError(f"{where}{key} is the old name of {where}{new}: give only {where}{new}")
        if warn:
            warn_renamed(key, new, where)
        out[new] = value
    return out


@dataclass(frozen=True)
class Preset:
    """Physical constants, reward weights and scenario ranges of one published setting (docs/spec.md §4)."""

    name: str
    dt: float = 0.1
    """Control interval (s)."""
    horizon: int = 600
    """Steps per episode ``T`` (60 s at 0.1 s)."""
    h_min: float = 1.0
    """A gap below this (m) is a collision."""
    h_s: float = 5.0
    """OVM stop headway (m)."""
    h_g: float = 35.0
    """OVM full-speed headway (m)."""
    v_max: float = 30.0
    """Speed limit (m/s)."""
    u_min: float = -2.0
    """Largest deceleration command (m/s²)."""
    u_max: float = 2.0
    """Largest acceleration command (m/s²)."""
    h_star: float = 20.0
    """Target headway h* (m)."""
    v_star: float = 15.0
    """Target speed v* (m/s)."""
    w1: float = -1.0
    """Reward weight on (h - h*)²."""
    w2: float = -1.0
    """Reward weight on (v - v*)²."""
    w3: float = -0.2
    """Reward weight on u²."""
    reward_divisor: float = 15.0
    """The paper's reward divisor C: every reward is divided by it (``reward_scale`` until 2026-12-24; the
    learner's ``reward_scale`` is a multiplier on what the learner sees, docs/learner.md)."""
    collision_reward: float = 1000.0
    """G: each agent gets -G / C at a collision."""
    reward_shaping: bool = False
    """Training-only safety shaping ``-shaping_weight * min(h - shaping_headway, 0)²``."""
    shaping_weight: float = 5.0
    shaping_headway: float = 10.0
    collision_cost_to_go: bool = False
    """Training only: a collision costs every agent the discounted value of staying frozen at
    ``-G / C`` per step until the horizon, ``-G/C · (1 - γ^(T - t)) / (1 - γ)``, the training
    counterpart of how R̄ counts a collision (docs/spec.md §10), so ending an episode early never pays."""
    cost_to_go_discount: float = 0.99
    """γ of ``collision_cost_to_go`` (the learner's discount)."""
    catchup_gap_factor: tuple[float, float] = (3.0, 4.0)
    """Catchup: the first gap starts at ``a * h*``, ``a ~ U[low, high]``."""
    slowdown_speed_factor: tuple[float, float] = (1.5, 2.5)
    """Slowdown: everybody starts at ``b * v*``, ``b ~ U[low, high]``."""
    slowdown_steps: int = 300
    """Slowdown: steps over which the leader decelerates linearly to v*."""
    delay: float = 0.5
    """Default total action delay τ (s)."""

    @property
    def collision_penalty(self) -> float:
        """The per-agent reward of a collision step, ``-G / C``."""
        return -self.collision_reward / self.reward_divisor

    @property
    def reward_scale(self) -> float:
        """Deprecated name of :attr:`reward_divisor` (a DeprecationWarning)."""
        warn_renamed("reward_scale", "reward_divisor")
        return self.reward_divisor


PRESETS: dict[str, Preset] = {
    "liu2024": Preset(name="liu2024"),
    "chu2020": Preset(
        name="chu2020",
        u_min=-2.5,
        u_max=2.5,
        w3=-0.1,
        reward_divisor=1.0,
        reward_shaping=True,
        catchup_gap_factor=(1.5, 2.5),
        delay=0.0,
    ),
}

SCENARIOS: tuple[str, ...] = ("catchup", "slowdown")

_PRESET_FIELDS = tuple(f.name for f in dataclasses.fields(Preset) if f.name != "name")

REWARD_FIELDS: tuple[str, ...] = ("w1", "w2", "w3", "reward_divisor", "collision_reward", "reward_shaping",
                                  "shaping_weight", "shaping_headway", "collision_cost_to_go", "cost_to_go_discount")
"""Preset fields (and the ``reward_shaping`` keyword) that define the reward. Training may change
them (tuning, shaping); evaluations of R̄ (docs/spec.md §10) put the preset's own back."""


METRIC_ENV: dict[str, Any] = {"reward_shaping": False, "collision_cost_to_go": False}
"""The training-only reward terms, off whenever the paper's metrics are measured (docs/spec.md §10)."""


def metric_env_kwargs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """``env_kwargs`` without the training-only reward terms (:data:`METRIC_ENV`); what
    :func:`sb3_cacc.evaluation.evaluate` always runs with."""
    return {**env_kwargs, **METRIC_ENV}


def scoring_env_kwargs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """``env_kwargs`` with the preset's own reward: every :data:`REWARD_FIELDS` entry dropped and
    the training-only terms off, so R̄ (docs/spec.md §10) is the paper's metric whatever reward a model
    trained with (the one rule of ``evaluate``, the tuner and the periodic evaluation inside
    ``train``; :meth:`sb3_cacc.run_config.EnvSettings.scored` for settings objects). ``randomize``
    is dropped too: R̄ is scored on one fixed setting, a randomised run's base setting (``n_max``
    vehicles, the configured scenario and delays) with the observation width it trained with
    (:func:`derived_max_delay`)."""
    kwargs = {k: v for k, v in env_kwargs.items()
              if k not in REWARD_FIELDS and RENAMED_PRESET_FIELDS.get(k) not in REWARD_FIELDS and k != "randomize"}
    if env_kwargs.get("randomize"):
        kwargs["max_delay"] = derived_max_delay(env_kwargs)
    return metric_env_kwargs(kwargs)


def derived_max_delay(env_kwargs: dict[str, Any]) -> float | None:
    """``max_delay`` in seconds of the env ``env_kwargs`` build: the keyword's own value, or, when
    ``randomize`` draws delays and ``max_delay`` is not set, the longest drawn delay that
    :func:`resolve_config` pads the observation to. A fixed setting of that run (an evaluation,
    ``randomize`` dropped) needs it to keep the training observation's width."""
    max_delay = env_kwargs.get("max_delay")
    if max_delay is not None or not env_kwargs.get("randomize"):
        return max_delay
    config = resolve_config(**env_kwargs)
    return None if config.max_delay_steps is None else round(config.max_delay_steps * config.preset.dt, 10)


@dataclass(frozen=True)
class DelayConfig:
    """Per-vehicle delays in steps (docs/spec.md §7): ``floor(τ / dt)`` of the seconds the user gave
    (the env keywords ``delay``, ``sensor_delay``, ``comm_delay``; each field is its keyword + ``_steps``)."""

    delay_steps: tuple[int, ...]
    """Action (actuator/decision) delay ``k_i``: a command chosen at t runs at t + k_i."""
    sensor_delay_steps: tuple[int, ...]
    """Sensor delay ``d_i``: vehicle i sees its own features from t - d_i."""
    comm_delay_steps: tuple[int, ...]
    """Communication delay ``c_i``: what vehicle i broadcasts reaches its neighbours c_i steps late."""

    @property
    def max_action(self) -> int:
        return max(self.delay_steps, default=0)

    @property
    def max_observation(self) -> int:
        return max(self.sensor_delay_steps + self.comm_delay_steps, default=0)

    @property
    def action(self) -> tuple[int, ...]:
        """Deprecated name of :attr:`delay_steps` (a DeprecationWarning)."""
        warn_renamed("action", "delay_steps", "DelayConfig.")
        return self.delay_steps

    @property
    def sensor(self) -> tuple[int, ...]:
        """Deprecated name of :attr:`sensor_delay_steps` (a DeprecationWarning)."""
        warn_renamed("sensor", "sensor_delay_steps", "DelayConfig.")
        return self.sensor_delay_steps

    @property
    def comm(self) -> tuple[int, ...]:
        """Deprecated name of :attr:`comm_delay_steps` (a DeprecationWarning)."""
        warn_renamed("comm", "comm_delay_steps", "DelayConfig.")
        return self.comm_delay_steps


RENAMED_DELAY_FIELDS: dict[str, str] = {"action": "delay_steps", "sensor": "sensor_delay_steps",
                                        "comm": "comm_delay_steps"}
"""Old → new names of the step fields of :class:`DelayConfig` and :class:`Randomization` (issue 28), as
model metadata (``PlatoonConfig.to_dict()``) written before 2026-12-24 has them."""


@dataclass(frozen=True)
class Randomization:
    """Per-episode, per-platoon draws of the platoon size, scenario and delays (issue 14).

    Every range is inclusive and in steps (``floor(τ / dt)`` of the seconds the user gave); a
    ``None`` field keeps the config's fixed value. Platoon ``p`` draws its episode from its own
    generator (the one its initial state comes from), so the draws are reproducible from the seed.
    """

    n_vehicles: tuple[int, int] | None = None
    """``(n_min, n_max)``: the platoon has ``N ~ U{n_min..n_max}`` vehicles; the env has ``n_max``
    agent slots, those beyond ``N`` are absent (zero observation, zero reward, no collision)."""
    scenarios: tuple[str, ...] | None = None
    """Scenarios drawn uniformly per episode."""
    delay_steps: tuple[int, int] | None = None
    """Range of the actuator delay ``k_i`` (steps; the ``randomize.delay`` key, seconds)."""
    sensor_delay_steps: tuple[int, int] | None = None
    """Range of the sensor delay ``d_i`` (steps; ``randomize.sensor_delay``)."""
    comm_delay_steps: tuple[int, int] | None = None
    """Range of the communication delay ``c_i`` (steps; ``randomize.comm_delay``)."""
    heterogeneous: bool | float = True
    """One draw per vehicle (True) or one per platoon, shared by its vehicles (False); a fraction
    ``q`` in (0, 1) mixes the two: each episode is heterogeneous with probability ``q`` (one more
    draw of the platoon's generator per episode), so that platoons whose vehicles all have a long
    delay are drawn too (16 independent draws in [0, 1] s average 0.5 ± 0.07 s)."""

    @property
    def max_steps(self) -> int:
        """The longest delay any draw can give (steps)."""
        return max((r[1] for r in self.delay_ranges() if r is not None), default=0)

    def delay_ranges(self) -> tuple[tuple[int, int] | None, tuple[int, int] | None, tuple[int, int] | None]:
        """The ranges of the action, sensor and communication delays (steps), in that order."""
        return (self.delay_steps, self.sensor_delay_steps, self.comm_delay_steps)

    @property
    def action(self) -> tuple[int, int] | None:
        """Deprecated name of :attr:`delay_steps` (a DeprecationWarning)."""
        warn_renamed("action", "delay_steps", "Randomization.")
        return self.delay_steps

    @property
    def sensor(self) -> tuple[int, int] | None:
        """Deprecated name of :attr:`sensor_delay_steps` (a DeprecationWarning)."""
        warn_renamed("sensor", "sensor_delay_steps", "Randomization.")
        return self.sensor_delay_steps

    @property
    def comm(self) -> tuple[int, int] | None:
        """Deprecated name of :attr:`comm_delay_steps` (a DeprecationWarning)."""
        warn_renamed("comm", "comm_delay_steps", "Randomization.")
        return self.comm_delay_steps


@dataclass(frozen=True)
class PlatoonConfig:
    """Everything that defines one platoon environment: preset, scenario, size and the MADA-MDP."""

    preset: Preset
    scenario: str = "catchup"
    n_vehicles: int = 8
    reward_shaping: bool = False
    delays: DelayConfig = field(default_factory=lambda: DelayConfig((), (), ()))
    delay_aware: bool = True
    """Put each vehicle's pending commands into its token (docs/spec.md §7)."""
    ovm_filter: bool = False
    """Action ``(α, β, û)`` through the OVM filter (docs/spec.md §8) instead of a bare command."""
    gain_action: bool = False
    """Action ``(α, β)``, executed as the OVM command ``u'(α, β)`` (docs/spec.md §3): Chu et al.'s control.
    Excludes ``ovm_filter``."""
    predictive_gain_action: bool = False
    """Action ``(k_p, k_d, k_a, k_v)``, executed as the delay-compensating CACC law's command on the
    predicted state (:class:`~sb3_cacc.envs.pipeline.PredictiveGainStage`; our extension, not the
    paper's). Excludes ``ovm_filter`` and ``gain_action``."""
    predictive_gain_box: str = "generic"
    """The gains' box of the predictive gain action: ``"generic"``, ``"wide"`` or ``"closing"``
    (:data:`~sb3_cacc.envs.pipeline.PREDICTIVE_GAIN_BOXES`)."""
    alpha_range: tuple[float, float] = (0.0, 1.0)
    beta_range: tuple[float, float] = (0.0, 1.0)
    comm_range: int = 1
    """Neighbours on each side whose tokens an agent receives."""
    max_delay_steps: int | None = None
    """Steps of pending commands the observation holds (issue 14; ``floor(max_delay / dt)`` of the
    ``max_delay`` keyword's seconds). ``None``: ``max(k_i)`` columns,
    the observation's width depends on the delay (the paper's env). An integer ``K``: ``K`` pending
    columns plus ``K`` validity masks and a feature-age column per token, the same width for every
    actuator, sensor and communication delay up to ``K`` steps."""
    delay_aware_filter: bool = False
    """The OVM filter compares ``u'`` and ``û`` on the state predicted at execution time (the
    vehicle rolled ahead through its queued commands), not on the current state."""
    randomize: Randomization | None = None
    """Per-episode draws of size, scenario and delays (the batched VecEnv only)."""

    @property
    def max_action_steps(self) -> int:
        """The longest actuator delay of any episode (steps), randomised draws included."""
        drawn = self.randomize.delay_steps if self.randomize is not None else None
        return max(self.delays.max_action, drawn[1] if drawn else 0)

    @property
    def max_delay(self) -> int | None:
        """Deprecated name of :attr:`max_delay_steps` (steps; a DeprecationWarning: the ``max_delay``
        keyword is seconds)."""
        warn_renamed("max_delay", "max_delay_steps", "PlatoonConfig.")
        return self.max_delay_steps

    @property
    def varying_size(self) -> bool:
        """Whether platoons have fewer vehicles than agent slots in some episodes."""
        r = self.randomize
        return r is not None and r.n_vehicles is not None and r.n_vehicles[0] < r.n_vehicles[1]

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON description (used by saved models and run folders; read back by
        :meth:`sb3_cacc.run_config.EnvSettings.from_platoon_config`, which takes the old names too)."""
        return dataclasses.asdict(self)


def _check_choice(name: str, value: Any, allowed: Sequence[str]) -> str:
    if value not in allowed:
        raise ValueError(f"{name}={value!r} is not known; allowed values: {', '.join(map(repr, allowed))}")
    return value


def check_gain_range(name: str, value: Sequence[float]) -> tuple[float, float]:
    try:
        low, high = (float(x) for x in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (low, high), got {value!r}") from None
    if not (math.isfinite(low) and math.isfinite(high)) or low > high:
        raise ValueError(f"{name}=({low}, {high}) is not a valid range: need finite low <= high")
    return (low, high)


def delay_steps(name: str, seconds: DelaySpec, n_vehicles: int, preset: Preset) -> tuple[int, ...]:
    """Convert a delay in seconds (scalar or one per vehicle) to steps, ``floor(τ / dt)``."""
    if seconds is None:
        seconds = 0.0
    values = np.atleast_1d(np.asarray(seconds, dtype=np.float64))
    if values.ndim != 1 or values.size not in (1, n_vehicles):
        raise ValueError(
            f"{name} must be a number or a list of {n_vehicles} numbers (one per vehicle), got {seconds!r}"
        )
    if not np.all(np.isfinite(values)) or np.any(values < 0):
        raise ValueError(f"{name}={seconds!r} must be finite and >= 0 seconds")
    # A tiny tolerance so 0.5 / 0.1 = 4.999... still counts as 5 steps.
    steps = np.floor(values / preset.dt + 1e-9).astype(int)
    if np.any(steps >= preset.horizon):
        raise ValueError(
            f"{name}={seconds!r} is longer than the episode ({preset.horizon * preset.dt:g} s); "
            f"use a delay below {preset.horizon * preset.dt:g} s"
        )
    steps = np.broadcast_to(steps, (n_vehicles,))
    return tuple(int(s) for s in steps)


def resolve_config(
    scenario: str = "catchup",
    n_vehicles: int = 8,
    preset: str | Preset = "liu2024",
    *,
    reward_shaping: bool | None = None,
    delay: DelaySpec = None,
    sensor_delay: DelaySpec = 0.0,
    comm_delay: DelaySpec = 0.0,
    delay_aware: bool = True,
    ovm_filter: bool = False,
    gain_action: bool = False,
    predictive_gain_action: bool = False,
    predictive_gain_box: str = "generic",
    alpha_range: Sequence[float] = (0.0, 1.0),
    beta_range: Sequence[float] = (0.0, 1.0),
    comm_range: int = 1,
    max_delay: float | None = None,
    delay_aware_filter: bool = False,
    randomize: dict[str, Any] | None = None,
    **overrides: Any,
) -> PlatoonConfig:
    """Validate user keywords and build a :class:`PlatoonConfig`.

    ``delay=None`` takes the preset's τ (0.5 s for ``liu2024``, 0 for ``chu2020``). Any
    :class:`Preset` field (``u_max=3.0``, ``w3=-0.5``, ...) can be overridden by keyword (an old
    name of :data:`RENAMED_PRESET_FIELDS`, ``reward_scale``, with a DeprecationWarning).

    ``max_delay`` (seconds, ``None`` = off) fixes the observation's pending-command block to
    ``floor(max_delay / dt)`` steps (:attr:`PlatoonConfig.max_delay_steps`); every delay must fit it.
    ``randomize`` draws per episode (:class:`Randomization`), in seconds for the delays:
    ``{"n_vehicles": [3, 16], "scenarios": ["catchup", "slowdown"], "delay": [0, 1.0],
    "sensor_delay": [0, 0.2], "comm_delay": [0, 0.2], "heterogeneous": true}``; with
    ``n_vehicles`` drawn, the env has ``n_max`` slots (the ``n_vehicles`` keyword is ignored) and
    ``max_delay`` defaults to the longest delay of the ranges.
    """
    if isinstance(preset, Preset):
        base = preset
    else:
        base = PRESETS[_check_choice("preset", preset, tuple(PRESETS))]
    _check_choice("scenario", scenario, SCENARIOS)
    overrides = renamed_keys(overrides, RENAMED_PRESET_FIELDS)
    unknown = sorted(set(overrides) - set(_PRESET_FIELDS))
    if unknown:
        raise ValueError(
            f"unknown environment parameter(s) {', '.join(unknown)}; allowed: {', '.join(_PRESET_FIELDS)}"
        )
    for key in ("catchup_gap_factor", "slowdown_speed_factor"):
        if key in overrides:
            overrides[key] = check_gain_range(key, overrides[key])
    base = dataclasses.replace(base, **overrides) if overrides else base
    if base.u_min > base.u_max:
        raise ValueError(f"u_min={base.u_min} must not exceed u_max={base.u_max}")
    if not (0 < base.h_s < base.h_g):
        raise ValueError(f"need 0 < h_s < h_g, got h_s={base.h_s}, h_g={base.h_g}")
    if isinstance(n_vehicles, bool) or not isinstance(n_vehicles, (int, np.integer)) or n_vehicles < 1:
        raise ValueError(f"n_vehicles must be an integer >= 1, got {n_vehicles!r}")
    if isinstance(comm_range, bool) or not isinstance(comm_range, (int, np.integer)) or comm_range < 0:
        raise ValueError(f"comm_range must be an integer >= 0 (neighbours each side), got {comm_range!r}")
    if ovm_filter and gain_action:
        raise ValueError("ovm_filter and gain_action are two different actions ((α, β, û) and (α, β)); "
                         "choose one")
    if predictive_gain_action and (ovm_filter or gain_action):
        raise ValueError("predictive_gain_action is its own action (the gains of the delay-compensating law): "
                         "use it without ovm_filter and gain_action")
    if delay_aware_filter and not ovm_filter:
        raise ValueError("delay_aware_filter changes the OVM filter: use it with ovm_filter=True")
    random = _resolve_randomization(randomize, base)
    if random is not None and random.n_vehicles is not None:
        n_vehicles = random.n_vehicles[1]
    n = int(n_vehicles)
    delays = DelayConfig(
        delay_steps=delay_steps("delay", base.delay if delay is None else delay, n, base),
        sensor_delay_steps=delay_steps("sensor_delay", sensor_delay, n, base),
        comm_delay_steps=delay_steps("comm_delay", comm_delay, n, base),
    )
    max_steps = _resolve_max_delay(max_delay, delays, random, base)
    return PlatoonConfig(
        preset=base,
        scenario=scenario,
        n_vehicles=n,
        reward_shaping=base.reward_shaping if reward_shaping is None else bool(reward_shaping),
        delays=delays,
        delay_aware=bool(delay_aware),
        ovm_filter=bool(ovm_filter),
        gain_action=bool(gain_action),
        predictive_gain_action=bool(predictive_gain_action),
        predictive_gain_box=_check_choice("predictive_gain_box", predictive_gain_box, ("generic", "wide", "closing")),
        alpha_range=check_gain_range("alpha_range", alpha_range),
        beta_range=check_gain_range("beta_range", beta_range),
        comm_range=int(comm_range),
        max_delay_steps=max_steps,
        delay_aware_filter=bool(delay_aware_filter),
        randomize=random,
    )


def _resolve_max_delay(max_delay: float | None, delays: DelayConfig, random: Randomization | None,
                       p: Preset) -> int | None:
    """``max_delay`` in steps (``None`` stays off unless delays are drawn); ValueError if a delay exceeds it."""
    if max_delay is None:
        if random is None or random.delay_ranges() == (None, None, None):
            return None
        max_delay = random.max_steps * p.dt
    if isinstance(max_delay, bool) or not isinstance(max_delay, (int, float, np.integer, np.floating)):
        raise ValueError(f"max_delay must be seconds (a number >= 0) or null, got {max_delay!r}")
    steps = delay_steps("max_delay", float(max_delay), 1, p)[0]
    longest = max(delays.max_action, delays.max_observation, random.max_steps if random else 0)
    if longest > steps:
        raise ValueError(f"a delay of {longest * p.dt:g} s ({longest} steps) does not fit max_delay={max_delay:g} s "
                         f"({steps} steps), the longest delay this observation holds; use delays <= {steps * p.dt:g} s "
                         f"or a larger max_delay")
    return steps


def heterogeneous_setting(value: Any) -> bool | float:
    """``randomize.heterogeneous``: ``True``, ``False`` or a fraction in (0, 1) (0 and 1 are ``False``, ``True``)."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, float, np.integer, np.floating)) and 0.0 <= float(value) <= 1.0:
        q = float(value)
        return q if 0.0 < q < 1.0 else q == 1.0
    raise ValueError(f"randomize.heterogeneous must be true, false or a fraction in [0, 1] (the share of episodes "
                     f"whose vehicles draw their own delays), got {value!r}")


RANDOMIZE_KEYS: tuple[str, ...] = ("n_vehicles", "scenarios", "delay", "sensor_delay", "comm_delay", "heterogeneous")
"""The keys of the ``randomize`` keyword (:class:`Randomization`, delays in seconds)."""


def _resolve_randomization(randomize: dict[str, Any] | Randomization | None, p: Preset) -> Randomization | None:
    """:class:`Randomization` (delays in steps) from the user's mapping (delays in seconds)."""
    if randomize is None or isinstance(randomize, Randomization):
        return randomize
    if not isinstance(randomize, dict):
        raise ValueError(f"randomize must be a mapping with keys among {', '.join(RANDOMIZE_KEYS)}, got {randomize!r}")
    unknown = sorted(set(randomize) - set(RANDOMIZE_KEYS))
    if unknown:
        raise ValueError(f"unknown randomize key(s) {', '.join(unknown)}; allowed: {', '.join(RANDOMIZE_KEYS)}")
    sizes = randomize.get("n_vehicles")
    if sizes is not None:
        try:
            n_min, n_max = (int(x) for x in sizes)
        except (TypeError, ValueError):
            raise ValueError(f"randomize.n_vehicles must be a pair (n_min, n_max), got {sizes!r}") from None
        if not 1 <= n_min <= n_max:
            raise ValueError(f"randomize.n_vehicles=({n_min}, {n_max}) needs 1 <= n_min <= n_max")
        sizes = (n_min, n_max)
    scenarios = randomize.get("scenarios")
    if scenarios is not None:
        scenarios = (scenarios,) if isinstance(scenarios, str) else tuple(scenarios)
        if not scenarios:
            raise ValueError("randomize.scenarios must name at least one scenario")
        for s in scenarios:
            _check_choice("randomize.scenarios", s, SCENARIOS)
    ranges: dict[str, tuple[int, int] | None] = {}
    for key in ("delay", "sensor_delay", "comm_delay"):
        value = randomize.get(key)
        if value is None:
            ranges[key] = None
            continue
        low, high = check_gain_range(f"randomize.{key}", value)
        steps = delay_steps(f"randomize.{key}", [low, high], 2, p)
        ranges[key] = (steps[0], steps[1])
    return Randomization(n_vehicles=sizes, scenarios=scenarios, delay_steps=ranges["delay"],
                         sensor_delay_steps=ranges["sensor_delay"], comm_delay_steps=ranges["comm_delay"],
                         heterogeneous=heterogeneous_setting(randomize.get("heterogeneous", True)))
