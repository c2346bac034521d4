"""Presets, scenarios and delay settings as typed dataclasses (SPEC §1, §4, §7).

Nothing here knows about numpy state, gymnasium or torch: these objects only describe an
environment. :func:`resolve_config` is the one place that turns user keywords into them and
rejects bad input with a :class:`ValueError` that names the parameter and the allowed values.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Sequence, Union

import numpy as np

DelaySpec = Union[float, Sequence[float], None]


@dataclass(frozen=True)
class Preset:
    """Physical constants, reward weights and scenario ranges of one published setting (SPEC §4)."""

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
    reward_scale: float = 15.0
    """Reward divisor C."""
    collision_reward: float = 1000.0
    """G: each agent gets -G / C at a collision."""
    reward_shaping: bool = False
    """Training-only safety shaping ``-shaping_weight * min(h - shaping_headway, 0)²``."""
    shaping_weight: float = 5.0
    shaping_headway: float = 10.0
    collision_cost_to_go: bool = False
    """Training only: a collision costs every agent the discounted value of staying frozen at
    ``-G / C`` per step until the horizon, ``-G/C · (1 - γ^(T - t)) / (1 - γ)``, the training
    counterpart of how R̄ counts a collision (SPEC §10), so ending an episode early never pays."""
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
        return -self.collision_reward / self.reward_scale


PRESETS: dict[str, Preset] = {
    "liu2024": Preset(name="liu2024"),
    "chu2020": Preset(
        name="chu2020",
        u_min=-2.5,
        u_max=2.5,
        w3=-0.1,
        reward_scale=1.0,
        reward_shaping=True,
        catchup_gap_factor=(1.5, 2.5),
        delay=0.0,
    ),
}

SCENARIOS: tuple[str, ...] = ("catchup", "slowdown")

_PRESET_FIELDS = tuple(f.name for f in dataclasses.fields(Preset) if f.name != "name")

REWARD_FIELDS: tuple[str, ...] = ("w1", "w2", "w3", "reward_scale", "collision_reward", "reward_shaping",
                                  "shaping_weight", "shaping_headway", "collision_cost_to_go", "cost_to_go_discount")
"""Preset fields (and the ``reward_shaping`` keyword) that define the reward. Training may change
them (tuning, shaping); evaluations of R̄ (SPEC §10) put the preset's own back."""


METRIC_ENV: dict[str, Any] = {"reward_shaping": False, "collision_cost_to_go": False}
"""The training-only reward terms, off whenever the paper's metrics are measured (SPEC §10)."""


def metric_env_kwargs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """``env_kwargs`` without the training-only reward terms (:data:`METRIC_ENV`); what
    :func:`sb3_cacc.evaluation.evaluate` always runs with."""
    return {**env_kwargs, **METRIC_ENV}


def scoring_env_kwargs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """``env_kwargs`` with the preset's own reward: every :data:`REWARD_FIELDS` entry dropped and
    the training-only terms off, so R̄ (SPEC §10) is the paper's metric whatever reward a model
    trained with (the one rule of ``evaluate``, the tuner and the periodic evaluation inside
    ``train``; :meth:`sb3_cacc.run_config.EnvSettings.scored` for settings objects)."""
    return metric_env_kwargs({k: v for k, v in env_kwargs.items() if k not in REWARD_FIELDS})


@dataclass(frozen=True)
class DelayConfig:
    """Per-vehicle delays in steps (SPEC §7): ``floor(τ / dt)`` of the seconds the user gave."""

    action: tuple[int, ...]
    """Action (actuator/decision) delay ``k_i``: a command chosen at t runs at t + k_i."""
    sensor: tuple[int, ...]
    """Sensor delay ``d_i``: vehicle i sees its own features from t - d_i."""
    comm: tuple[int, ...]
    """Communication delay ``c_i``: what vehicle i broadcasts reaches its neighbours c_i steps late."""

    @property
    def max_action(self) -> int:
        return max(self.action, default=0)

    @property
    def max_observation(self) -> int:
        return max(self.sensor + self.comm, default=0)


@dataclass(frozen=True)
class PlatoonConfig:
    """Everything that defines one platoon environment: preset, scenario, size and the MADA-MDP."""

    preset: Preset
    scenario: str = "catchup"
    n_vehicles: int = 8
    reward_shaping: bool = False
    delays: DelayConfig = field(default_factory=lambda: DelayConfig((), (), ()))
    delay_aware: bool = True
    """Put each vehicle's pending commands into its token (SPEC §7)."""
    ovm_filter: bool = False
    """Action ``(α, β, û)`` through the OVM filter (SPEC §8) instead of a bare command."""
    gain_action: bool = False
    """Action ``(α, β)``, executed as the OVM command ``u'(α, β)`` (SPEC §3): Chu et al.'s control.
    Excludes ``ovm_filter``."""
    alpha_range: tuple[float, float] = (0.0, 1.0)
    beta_range: tuple[float, float] = (0.0, 1.0)
    comm_range: int = 1
    """Neighbours on each side whose tokens an agent receives."""

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON description (used by saved models and run folders)."""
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
    alpha_range: Sequence[float] = (0.0, 1.0),
    beta_range: Sequence[float] = (0.0, 1.0),
    comm_range: int = 1,
    **overrides: Any,
) -> PlatoonConfig:
    """Validate user keywords and build a :class:`PlatoonConfig`.

    ``delay=None`` takes the preset's τ (0.5 s for ``liu2024``, 0 for ``chu2020``). Any
    :class:`Preset` field (``u_max=3.0``, ``w3=-0.5``, ...) can be overridden by keyword.
    """
    if isinstance(preset, Preset):
        base = preset
    else:
        base = PRESETS[_check_choice("preset", preset, tuple(PRESETS))]
    _check_choice("scenario", scenario, SCENARIOS)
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
    n = int(n_vehicles)
    delays = DelayConfig(
        action=delay_steps("delay", base.delay if delay is None else delay, n, base),
        sensor=delay_steps("sensor_delay", sensor_delay, n, base),
        comm=delay_steps("comm_delay", comm_delay, n, base),
    )
    return PlatoonConfig(
        preset=base,
        scenario=scenario,
        n_vehicles=n,
        reward_shaping=base.reward_shaping if reward_shaping is None else bool(reward_shaping),
        delays=delays,
        delay_aware=bool(delay_aware),
        ovm_filter=bool(ovm_filter),
        gain_action=bool(gain_action),
        alpha_range=check_gain_range("alpha_range", alpha_range),
        beta_range=check_gain_range("beta_range", beta_range),
        comm_range=int(comm_range),
    )
