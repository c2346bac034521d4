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

OWN, PREDECESSOR = 0, 1  # token order: own, then the nearest predecessor (docs/spec.md §6)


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
        self.columns: tuple[str, ...] = ()
        self.action_dim = 1
        self.filter_gains: tuple[float, float] = (0.0, 0.0)

    def bind(self, env: Any) -> "Controller":
        """Take the preset, token layout and action size of an sb3_cacc env (VecEnv or parallel)."""
        self.preset = env.config.preset
        space = env.observation_space if not callable(env.observation_space) else env.observation_space(
            env.possible_agents[0])
        action_space = env.action_space if not callable(env.action_space) else env.action_space(env.possible_agents[0])
        self.n_tokens, self.token_dim = space.n_tokens, space.token_dim
        self.columns = tuple(space.columns)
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
    """Fixed-gain OVM: ``u = α (v°(h) - v) + β (v_lead - v)`` (docs/spec.md §3, paper eq. 12)."""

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


class PredictiveController(LinearController):
    """Delay-compensating linear CACC: the :class:`LinearController` law applied to the state
    predicted at the time the new command will run (a Smith predictor).

    Under an action delay of ``k`` steps the command chosen at ``t`` runs at ``t + k``. The
    delay-aware observation (docs/spec.md §7) carries the ``k`` commands still queued for this vehicle and
    for its predecessor, so the controller rolls the vehicle model (docs/spec.md §2) ``k`` steps ahead
    with them, holding the first vehicle's leader at its current speed, and applies

        u = k_p (ĥ - h*) + k_d (v̂_lead - v̂) + k_a û_lead + k_v (v* - v̂)

    on the predicted gap ``ĥ`` and speeds ``v̂``, with the predecessor's last queued command as
    ``û_lead``. Without pending commands in the observation (no delay, or a delay-unaware env)
    there is nothing to predict with and it is the linear law on the current state, plus the
    ``k_v`` term. Under the OVM filter it hands ``(alpha, beta, u)`` to the filter.
    """

    def __init__(self, k_p: float = 0.2, k_d: float = 0.8, k_a: float = 0.5, k_v: float = 0.0,
                 alpha: float = 0.5, beta: float = 1.0, preset: str | Preset = "liu2024") -> None:
        super().__init__(k_p, k_d, k_a, preset)
        self.k_v = float(k_v)
        self.alpha, self.beta = float(alpha), float(beta)
        self.filter_gains = (self.alpha, self.beta)
        self._pending: tuple[np.ndarray, ...] | None = None  # own and predecessor's queues and their lengths

    def _decode(self, obs: np.ndarray) -> _Decoded:
        x = super()._decode(obs)
        pending = [j for j, name in enumerate(self.columns) if name.startswith("pending_")]
        if not pending:
            self._pending = None
            return x
        p = self.preset
        assert self.n_tokens is not None and self.token_dim is not None, "bind() sets the token layout"
        tokens = np.asarray(obs, dtype=np.float64).reshape(len(x.v), self.n_tokens, self.token_dim)
        present = tokens[:, PREDECESSOR, core.PRESENCE_INDEX] > 0.5  # no token: the leader
        own = tokens[:, OWN, pending] * p.u_max
        pred = tokens[:, PREDECESSOR, pending] * p.u_max * present[:, None]
        masks = [j for j, name in enumerate(self.columns) if name.startswith("mask_pending_")]
        if masks:  # the padded layout (issue 14): each vehicle's own k_i valid slots, a prefix
            steps = (tokens[:, OWN, masks] > 0.5).sum(axis=1)
            lead_steps = (tokens[:, PREDECESSOR, masks] > 0.5).sum(axis=1) * present
        else:
            steps, lead_steps = np.full(len(own), own.shape[1]), np.where(present, own.shape[1], 0)
        self._pending = (own, pred, steps, lead_steps)
        return x

    def predicted_state(self, x: _Decoded) -> _Decoded:
        """The state when the new command will run: ``x`` rolled ahead over the queued commands
        (:func:`~sb3_cacc.envs.core.predict_ahead`, the leader's speed held), with the predecessor's
        newest queued command as its acceleration."""
        if self._pending is None:
            return x
        own, pred, steps, lead_steps = self._pending
        h, v, v_lead = core.predict_ahead(x.h, x.v, x.v_lead, own, steps, pred, lead_steps, self.preset)
        return _Decoded(h, v, v_lead, core.newest_queued(pred, lead_steps))

    def command(self, x: _Decoded) -> np.ndarray:
        p = self.preset
        y = self.predicted_state(x)
        return np.clip(core.cacc_law(y.h, y.v, y.v_lead, y.u_lead, self.k_p, self.k_d, self.k_a, self.k_v, p),
                       p.u_min, p.u_max)

    def __repr__(self) -> str:
        return (f"PredictiveController(k_p={self.k_p}, k_d={self.k_d}, k_a={self.k_a}, k_v={self.k_v}, "
                f"alpha={self.alpha}, beta={self.beta})")


CONTROLLERS = {"ovm": OVMController, "linear": LinearController, "predictive": PredictiveController}


def make_controller(name: str, **kwargs: Any) -> Controller:
    """``"ovm"``, ``"linear"`` or ``"predictive"`` with their gains as keywords; ValueError for an
    unknown name or a gain the controller does not have."""
    if name not in CONTROLLERS:
        raise ValueError(f"controller={name!r} is not known; allowed values: {', '.join(map(repr, CONTROLLERS))}")
    try:
        return CONTROLLERS[name](**kwargs)
    except TypeError as exc:
        raise ValueError(f"gains do not fit the {name} controller: {exc}") from None
