"""Classical platoon controllers with an SB3-like ``predict``, usable wherever a trained model is.

They act on the agents' observations (the same tokens a policy gets), decode the physical
quantities with the preset's constants and output the command. Under delay they act on the
delayed env without knowing it (the paper's point); with the OVM filter on they output
``(α, β, û)`` with ``û`` their own command.

Decoding is exact except where Chu et al.'s features saturate: ``vdiff`` is clipped to ±2, so a
speed difference to the predecessor beyond ±10 m/s reads as ±10 m/s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .envs import core
from .envs.config import PRESETS, Preset

OWN, PREDECESSOR = 0, 1  # token order: own, then the nearest predecessor (SPEC §6)


@dataclass
class _Decoded:
    h: np.ndarray
    v: np.ndarray
    v_lead: np.ndarray
    u_lead: np.ndarray  # predecessor's applied acceleration, 0 where it has no token (the leader)


class Controller:
    """Base class: decode observations, compute a command, answer ``predict`` like SB3."""

    def __init__(self, preset: str | Preset = "liu2024") -> None:
        self.preset = PRESETS[preset] if isinstance(preset, str) else preset
        self.token_dim: int | None = None
        self.n_tokens: int | None = None
        self.action_dim = 1
        self.filter_gains: tuple[float, float] = (0.0, 0.0)

    def bind(self, env: Any) -> "Controller":
        """Take the preset, token layout and action size of an sb3_cacc env (VecEnv or parallel)."""
        self.preset = env.config.preset
        space = env.observation_space if not callable(env.observation_space) else env.observation_space(
            env.possible_agents[0])
        action_space = env.action_space if not callable(env.action_space) else env.action_space(env.possible_agents[0])
        self.n_tokens, self.token_dim = space.n_tokens, space.token_dim
        self.action_dim = action_space.shape[0]
        return self

    def _decode(self, obs: np.ndarray) -> _Decoded:
        p = self.preset
        obs = np.asarray(obs, dtype=np.float64)
        tokens = obs.reshape(obs.shape[0], self.n_tokens or 3, -1)  # unbound: the default comm_range=1
        own = tokens[:, OWN]
        v = own[:, 0] * p.v_star + p.v_star
        dv = own[:, 1] * 5.0
        h = own[:, 3] * p.h_star + p.h_star - dv * p.dt
        if tokens.shape[1] > PREDECESSOR:
            pred = tokens[:, PREDECESSOR]
            u_lead = pred[:, 4] * p.u_max * pred[:, core.PRESENCE_INDEX]
        else:
            u_lead = np.zeros_like(v)
        return _Decoded(h, v, v + dv, u_lead)

    def command(self, x: _Decoded) -> np.ndarray:
        raise NotImplementedError

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """Actions for a batch of agent observations ``(n, obs_dim)`` (a single one is fine too)."""
        obs = np.asarray(observation)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        u = self.command(self._decode(batch))
        if self.action_dim == 3:  # OVM-filter env: hand our command over as û
            alpha, beta = self.filter_gains
            actions = np.stack([np.full_like(u, alpha), np.full_like(u, beta), u], axis=-1)
        else:
            actions = u[:, None]
        actions = actions.astype(np.float32)
        return (actions[0] if single else actions), None


class OVMController(Controller):
    """Fixed-gain OVM: ``u = α (v°(h) - v) + β (v_lead - v)`` (SPEC §3, paper eq. 12)."""

    def __init__(self, alpha: float = 0.5, beta: float = 0.5, preset: str | Preset = "liu2024") -> None:
        super().__init__(preset)
        self.alpha, self.beta = float(alpha), float(beta)
        self.filter_gains = (self.alpha, self.beta)

    def command(self, x: _Decoded) -> np.ndarray:
        return core.ovm_acceleration(x.h, x.v, x.v_lead, self.alpha, self.beta, self.preset)

    def __repr__(self) -> str:
        return f"OVMController(alpha={self.alpha}, beta={self.beta})"


class LinearController(Controller):
    """Linear CACC law with constant spacing ``h*``:
    ``u = k_p (h - h*) + k_d (v_lead - v) + k_a u_lead`` (gap and speed-error feedback plus the
    predecessor's acceleration, received over V2V, as feedforward)."""

    def __init__(self, k_p: float = 0.2, k_d: float = 0.8, k_a: float = 0.5, preset: str | Preset = "liu2024") -> None:
        super().__init__(preset)
        self.k_p, self.k_d, self.k_a = float(k_p), float(k_d), float(k_a)

    def command(self, x: _Decoded) -> np.ndarray:
        return self.k_p * (x.h - self.preset.h_star) + self.k_d * (x.v_lead - x.v) + self.k_a * x.u_lead

    def __repr__(self) -> str:
        return f"LinearController(k_p={self.k_p}, k_d={self.k_d}, k_a={self.k_a})"


CONTROLLERS = {"ovm": OVMController, "linear": LinearController}


def make_controller(name: str, **kwargs: Any) -> Controller:
    """``"ovm"`` or ``"linear"`` with their gains as keywords."""
    if name not in CONTROLLERS:
        raise ValueError(f"controller={name!r} is not known; allowed values: {', '.join(map(repr, CONTROLLERS))}")
    return CONTROLLERS[name](**kwargs)
