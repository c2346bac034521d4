"""Optimal-control references for the results page: discounted LQR and box-constrained MPC.

They answer "how much better can any controller be?", not "what can a vehicle deploy": both are
**centralised** (one controller for the whole platoon), see the **full state** (every gap and
speed, the leader's speed and every queued command, read from the env's simulator, not from the
agents' observations) and know the **linear model** of docs/spec.md §2 with the action delay in the state.
Their cost is the paper's reward (docs/spec.md §5) as a quadratic: per step and vehicle
``w1 (h - h*)² + w2 (v - v*)² + w3 u²`` on the state after the step, ``u`` the executed command,
discounted by ``gamma``. They are evaluated on the real env (command and speed clipping,
collisions), like any other row.

- :func:`platoon_model`: the model in deviation variables ``x = [e_1..e_N, s_1..s_N, s_0,
  q_1..q_N]`` (gap errors ``h - h*``, speed errors ``v - v*``, the leader's speed error and each
  vehicle's ``k`` queued commands, oldest first): ``x' = A x + B c + D d`` with the new commands
  ``c`` and the leader's speed change ``d``; the executed command is ``E x + F c``.
- :func:`discounted_lqr`: the infinite-horizon discounted LQR with the cross term, by Riccati
  iteration. :class:`LQRController` applies ``c = -K x`` (clipped by the env): the unconstrained case.
- :class:`MPCController`: receding-horizon MPC. Every step it solves, for each platoon, the QP
  "minimise the discounted cost over ``horizon`` steps plus the LQR's cost-to-go ``xᵀ P x`` at its
  end, subject to ``u_min <= c <= u_max``" with OSQP, and applies the first command. The commands
  are held over blocks of steps (``blocks``, finer first) to keep the QP small. With
  ``preview=True`` it also knows the leader's speed profile over the horizon (the scenario's
  deceleration in slowdown); otherwise it holds the leader at its current speed.

With no constraint active and one block per step, the MPC's command is the LQR's
(``tests/test_optimal_control.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from .envs.config import Preset
from .envs.pipeline import (ActionDelayStage, ObservationDelayStage, OVMFilterStage, OVMGainStage,
                            PredictiveGainStage)


@dataclass(frozen=True)
class PlatoonModel:
    """``x' = A x + B c + D d``; executed command ``E x + F c``; stage cost weights (docs/spec.md §5)."""

    A: np.ndarray
    B: np.ndarray
    D: np.ndarray
    E: np.ndarray
    F: np.ndarray
    n_vehicles: int
    delay_steps: int
    weights: np.ndarray
    """``(n_x,)`` diagonal state weights on the state after the step (``-w1`` on gaps, ``-w2`` on speeds)."""
    w_u: float
    """Weight of the executed command squared (``-w3``)."""

    @property
    def n_x(self) -> int:
        return self.A.shape[0]

    def stage_cost(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Q, R, S)`` of the stage cost ``xᵀQx + 2 xᵀSc + cᵀRc`` (the cost of the step it starts)."""
        W = np.diag(self.weights)
        Q = self.A.T @ W @ self.A + self.w_u * self.E.T @ self.E
        R = self.B.T @ W @ self.B + self.w_u * self.F.T @ self.F
        S = self.A.T @ W @ self.B + self.w_u * self.E.T @ self.F
        return Q, R, S


def platoon_model(n_vehicles: int, delay_steps: int, preset: Preset) -> PlatoonModel:
    """The platoon of docs/spec.md §2 without clipping, in the deviation variables of the module docstring."""
    n, k, dt = n_vehicles, delay_steps, preset.dt
    e, s, s0, q = 0, n, 2 * n, 2 * n + 1  # offsets of the blocks of x
    n_x = 2 * n + 1 + n * k
    A, B, D = np.zeros((n_x, n_x)), np.zeros((n_x, n)), np.zeros((n_x, 1))
    E, F = np.zeros((n, n_x)), np.zeros((n, n))
    if k == 0:
        F[:] = np.eye(n)
    for i in range(n * bool(k)):  # the queue: vehicle i's slots q + i k ... (oldest first)
        E[i, q + i * k] = 1.0  # the oldest runs now
        for j in range(k - 1):  # the others move up one slot; the new command enters last
            A[q + i * k + j, q + i * k + j + 1] = 1.0
        B[q + i * k + k - 1, i] = 1.0
    A[s0, s0], D[s0, 0] = 1.0, 1.0
    # s_i' = s_i + dt a_i,  e_i' = e_i + dt/2 (s_{i-1} + s_{i-1}' - s_i - s_i'),  a = E x + F c
    exec_x, exec_c = E, F
    for i in range(n):
        A[s + i, s + i] = 1.0
        A[s + i] += dt * exec_x[i]
        B[s + i] += dt * exec_c[i]
        lead = s0 if i == 0 else s + i - 1
        A[e + i, e + i] = 1.0
        A[e + i, lead] += dt
        A[e + i, s + i] -= dt
        A[e + i] -= 0.5 * dt * dt * exec_x[i]
        B[e + i] -= 0.5 * dt * dt * exec_c[i]
        if i == 0:
            D[e, 0] += 0.5 * dt
        else:
            A[e + i] += 0.5 * dt * dt * exec_x[i - 1]
            B[e + i] += 0.5 * dt * dt * exec_c[i - 1]
    weights = np.zeros(n_x)
    weights[e:e + n], weights[s:s + n] = -preset.w1, -preset.w2
    return PlatoonModel(A, B, D, E, F, n, k, weights, -preset.w3)


def discounted_lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, S: np.ndarray | None = None,
                   gamma: float = 0.99, tol: float = 1e-10, max_iter: int = 100_000) -> tuple[np.ndarray, np.ndarray]:
    """``(K, P)`` of ``min Σ γ^t (xᵀQx + 2xᵀSu + uᵀRu)``, ``x' = Ax + Bu``: ``u = -Kx``, cost-to-go ``xᵀPx``.

    Riccati iteration from ``P = 0``; ``R`` may be singular where ``Bᵀ P B`` makes up for it (the
    command's cost is paid when it leaves the delay queue), so a tiny ridge keeps the first
    iterations solvable.
    """
    S = np.zeros((A.shape[0], B.shape[1])) if S is None else S
    P = np.zeros_like(Q)
    ridge = 1e-12 * np.eye(B.shape[1])
    for _ in range(max_iter):
        G = R + gamma * B.T @ P @ B + ridge
        H = S + gamma * A.T @ P @ B
        K = np.linalg.solve(G, H.T)
        P_next = Q + gamma * A.T @ P @ A - H @ K
        P_next = 0.5 * (P_next + P_next.T)
        if np.max(np.abs(P_next - P)) <= tol * max(1.0, np.max(np.abs(P_next))):
            P = P_next
            break
        P = P_next
    else:
        raise RuntimeError("the Riccati iteration did not converge; is the system stabilizable with this gamma?")
    G = R + gamma * B.T @ P @ B + ridge
    K = np.linalg.solve(G, (S + gamma * A.T @ P @ B).T)
    return K, P


class _StateController:
    """Base of the references: ``bind(env)`` to a :class:`~sb3_cacc.envs.CACCVecEnv`, then
    ``predict(obs)`` reads the env's full state (the observations are ignored)."""

    def __init__(self, gamma: float = 0.99) -> None:
        self.gamma = float(gamma)
        self.env: Any = None
        self._key: tuple | None = None

    def bind(self, env: Any) -> "_StateController":
        stages = env.pipeline.top.stages()
        unreadable = (OVMFilterStage, OVMGainStage, PredictiveGainStage, ObservationDelayStage)
        if any(isinstance(s, unreadable) for s in stages):
            raise ValueError(f"{type(self).__name__} runs on an env without the OVM filter or a gain action and "
                             "without observation delays (it acts on the true state)")
        if getattr(env.pipeline.base, "randomize", None) is not None:
            raise ValueError(f"{type(self).__name__} needs a fixed setting (no randomize)")
        self.env = env
        self._queue_stage = next((s for s in stages if isinstance(s, ActionDelayStage)), None)
        k = 0 if self._queue_stage is None else int(np.max(self._queue_stage.steps, initial=0))
        if self._queue_stage is not None and np.any(self._queue_stage.steps != k):
            raise ValueError(f"{type(self).__name__} needs the same action delay for every vehicle")
        preset = env.pipeline.base.preset
        key = (env.n_agents, k, preset)
        if key != self._key:
            self._key = key
            self.preset = preset
            self.model = platoon_model(env.n_agents, k, preset)
            self._setup()
        return self

    def _setup(self) -> None:
        raise NotImplementedError

    def state(self) -> np.ndarray:
        """``(P, n_x)`` deviation state of every platoon now."""
        base, p = self.env.pipeline.base, self.preset
        parts = [base.h - p.h_star, base.v - p.v_star, (base.leader_speed() - p.v_star)[:, None]]
        if self._queue_stage is not None and self.model.delay_steps:
            parts.append(self._queue_stage.queue[..., 0].reshape(base.n_platoons, -1))
        return np.concatenate(parts, axis=1)

    def commands(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        if self.env is None:
            raise RuntimeError(f"{type(self).__name__} acts on an env's state: bind(env) first "
                               "(sb3_cacc.evaluation.evaluate does)")
        c = np.clip(self.commands(self.state()), self.preset.u_min, self.preset.u_max)
        return c.reshape(-1, 1).astype(np.float32), None


class LQRController(_StateController):
    """Centralised discounted LQR on the full state: ``c = -K x`` (:func:`discounted_lqr`), clipped
    to ``[u_min, u_max]`` by the env. The unconstrained case of :class:`MPCController`."""

    def _setup(self) -> None:
        Q, R, S = self.model.stage_cost()
        self.K, self.P = discounted_lqr(self.model.A, self.model.B, Q, R, S, self.gamma)

    def commands(self, x: np.ndarray) -> np.ndarray:
        return -x @ self.K.T

    def __repr__(self) -> str:
        return f"LQRController(gamma={self.gamma})"


DEFAULT_BLOCKS = (1, 1, 1, 1, 1, 5, 5, 5, 5, 5, 10, 10)
"""Steps each command block of the MPC holds (sum: the horizon, 5 s): free for the first 0.5 s,
then held for 0.5 s and 1 s."""


class MPCController(_StateController):
    """Centralised receding-horizon MPC with box constraints on the commands (module docstring).

    ``blocks``: how many steps each decision holds (their sum is the horizon; ``None`` with
    ``horizon``: one decision per step). ``preview``: the leader's future speeds are known.
    ``eps``: OSQP's tolerance.
    """

    def __init__(self, gamma: float = 0.99, blocks: Sequence[int] | None = DEFAULT_BLOCKS, horizon: int | None = None,
                 preview: bool = False, eps: float = 1e-4) -> None:
        super().__init__(gamma)
        if blocks is None:
            if horizon is None or horizon < 1:
                raise ValueError("give blocks, or horizon >= 1 for one decision per step")
            blocks = (1,) * int(horizon)
        if not blocks or any(int(b) < 1 for b in blocks):
            raise ValueError(f"blocks must be positive step counts, got {blocks!r}")
        self.blocks = tuple(int(b) for b in blocks)
        self.horizon = sum(self.blocks)
        self.preview = bool(preview)
        self.eps = float(eps)
        self.solves = 0
        self.failures = 0

    def _setup(self) -> None:
        try:
            import osqp
            from scipy import sparse
        except ImportError:
            raise ImportError("MPCController needs the OSQP solver: pip install 'sb3_cacc[reference]'") from None

        m, H, g = self.model, self.horizon, self.gamma
        Q, R, S = m.stage_cost()
        _, P_end = discounted_lqr(m.A, m.B, Q, R, S, g)
        n_x, n_u = m.n_x, m.n_vehicles
        # Predictions X = Phi x0 + Gamma U + Lambda d over j = 0..H (stacked), U: per-step commands.
        Phi = np.zeros(((H + 1) * n_x, n_x))
        Gam = np.zeros(((H + 1) * n_x, H * n_u))
        Lam = np.zeros(((H + 1) * n_x, H))
        Phi[:n_x] = np.eye(n_x)
        for j in range(H):
            rows, prev = slice((j + 1) * n_x, (j + 2) * n_x), slice(j * n_x, (j + 1) * n_x)
            Phi[rows] = m.A @ Phi[prev]
            Gam[rows] = m.A @ Gam[prev]
            Gam[rows, j * n_u:(j + 1) * n_u] += m.B
            Lam[rows] = m.A @ Lam[prev]
            Lam[rows, j] += m.D[:, 0]
        Qbar = np.zeros(((H + 1) * n_x, (H + 1) * n_x))
        Sbar = np.zeros(((H + 1) * n_x, H * n_u))
        Rbar = np.zeros((H * n_u, H * n_u))
        for j in range(H):
            xs, us = slice(j * n_x, (j + 1) * n_x), slice(j * n_u, (j + 1) * n_u)
            Qbar[xs, xs], Sbar[xs, us], Rbar[us, us] = g**j * Q, g**j * S, g**j * R
        Qbar[H * n_x:, H * n_x:] = g**H * P_end
        # Move blocking: U = T z.
        T = np.zeros((H * n_u, len(self.blocks) * n_u))
        step = 0
        for b, length in enumerate(self.blocks):
            for _ in range(length):
                T[step * n_u:(step + 1) * n_u, b * n_u:(b + 1) * n_u] = np.eye(n_u)
                step += 1
        G = Gam @ T
        hess = G.T @ Qbar @ G + G.T @ Sbar @ T + T.T @ Sbar.T @ G + T.T @ Rbar @ T
        hess = 0.5 * (hess + hess.T)
        self.prediction = (Phi, Gam, Lam, T)  # X = Phi x0 + Gamma T z + Lambda d over the horizon (tests read it)
        lin = (Qbar @ G + Sbar @ T).T  # q = 2 lin (Phi x0 + Lambda d), as x0 @ q_x + d @ q_d
        self._q_x, self._q_d = 2.0 * (lin @ Phi).T, 2.0 * (lin @ Lam).T
        n_z = T.shape[1]
        p = self.preset
        self._solver = osqp.OSQP()
        self._solver.setup(P=sparse.csc_matrix(2 * np.triu(hess)), q=np.zeros(n_z), A=sparse.eye(n_z, format="csc"),
                           l=np.full(n_z, p.u_min), u=np.full(n_z, p.u_max), eps_abs=self.eps, eps_rel=self.eps,
                           polishing=False, warm_starting=True, verbose=False, max_iter=20_000)
        self._n_z = n_z
        self._warm: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _leader_changes(self) -> np.ndarray:
        """``(P, H)`` the leader's speed change at each step of the horizon (0 without preview)."""
        base = self.env.pipeline.base
        if not self.preview:
            return np.zeros((base.n_platoons, self.horizon))
        last = base.leader.shape[1] - 1
        index = np.minimum(base.t[:, None] + np.arange(self.horizon + 1), last)
        speeds = np.take_along_axis(base.leader, index, axis=1)
        return np.diff(speeds, axis=1)

    def commands(self, x: np.ndarray) -> np.ndarray:
        d = self._leader_changes()
        q_all = x @ self._q_x + d @ self._q_d
        out = np.zeros((len(x), self.model.n_vehicles))
        for p, q in enumerate(q_all):
            self._solver.update(q=q)
            if p in self._warm:
                self._solver.warm_start(x=self._warm[p][0], y=self._warm[p][1])
            res = self._solver.solve(raise_error=False)
            self.solves += 1
            solved = res.info.status in ("solved", "solved inaccurate") and res.x is not None
            if not solved or not np.all(np.isfinite(res.x)):
                self.failures += 1  # fall back to the LQR-like unconstrained step (clipped)
                self._warm.pop(p, None)
                z = np.zeros(self._n_z)
            else:
                z = res.x
                self._warm[p] = (res.x.copy(), res.y.copy())
            out[p] = z[:self.model.n_vehicles]
        return out

    def bind(self, env: Any) -> "MPCController":
        super().bind(env)
        self._warm = {}
        return self

    def __repr__(self) -> str:
        return (f"MPCController(gamma={self.gamma}, horizon={self.horizon}, blocks={self.blocks}, "
                f"preview={self.preview}, eps={self.eps})")
