"""A replay buffer of whole platoon transitions (docs/spec.md §9, centralized critics), with n-step returns.

SB3's :class:`~stable_baselines3.common.buffers.ReplayBuffer` samples a random env slot per
row; a centralized critic needs every agent of one platoon at one time step together. This
buffer keeps SB3's storage and ``add`` (slots ``p * N + i``, timeouts from
``infos["TimeLimit.truncated"]``) and changes what a sample is: a platoon transition, optionally
an n-step one, optionally with the executed command and the filter's state (the critic of the
executed command, :class:`~sb3_cacc.matd3.MATD3` ``critic_action="executed"``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize

STATE_DIM = 3
"""The OVM filter's inputs per vehicle: gap ``h``, speed ``v``, predecessor speed ``v_lead`` (docs/spec.md §8)."""


class PlatoonSamples(NamedTuple):
    """A batch of ``B`` platoon transitions (SB3's ``ReplayBufferSamples`` fields first).

    ``observations``/``next_observations`` ``(B, N, D)``, ``actions`` ``(B, N, A)`` (the policy's
    proposal), ``rewards`` ``(B, N)`` (the n-step discounted sum), ``dones`` ``(B, N)``
    (termination at the end of the window), ``discounts`` ``(B, 1)`` (``γ^L`` for a window of
    ``L`` steps). With extras: ``executed`` ``(B, N, 1)`` (the executed command ``u*/u_max``),
    ``states`` / ``next_states`` ``(B, N, 3)`` (the filter's ``h, v, v_lead`` before the first and
    after the last step of the window); otherwise ``None``.
    """

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None = None
    executed: th.Tensor | None = None
    states: th.Tensor | None = None
    next_states: th.Tensor | None = None


class PlatoonReplayBuffer(ReplayBuffer):
    """Stores ``n_envs = P * N`` agent slots per step; samples platoon transitions.

    A sample of ``batch_size`` rows is a :class:`PlatoonSamples`; row ``b`` is platoon ``p_b``
    from time step ``t_b``, all its ``N`` agents.

    **n-step returns** (``n_steps > 1``): the reward is ``Σ_{j<L} γ^j r_{t+j}`` over a window
    of ``L = min(n, steps to the episode's end, steps stored)`` transitions, the next observation
    the one after the window, ``dones`` the termination flag at its last step (a time-limit
    truncation bootstraps) and ``discounts = γ^L``; the TD target is
    ``r + (1 - d) · discount · Q'(s')``. All agents of a platoon end their episodes together,
    so one window serves the whole platoon.

    :param buffer_size: capacity in platoon transitions (a step of ``P`` platoons stores ``P``)
    :param n_agents: platoon size ``N``; ``n_envs`` must be a multiple of it
    :param n_steps: length of the return window (1 = one-step TD)
    :param gamma: discount of the n-step sum (the learner's)
    :param extras: also store the executed command and the filter's state per slot
        (:meth:`stage_extras` before each ``add``)
    """

    def __init__(self, buffer_size: int, observation_space: spaces.Space, action_space: spaces.Space,
                 device: th.device | str = "auto", n_envs: int = 1, optimize_memory_usage: bool = False,
                 handle_timeout_termination: bool = True, n_agents: int = 1, n_steps: int = 1,
                 gamma: float = 0.99, extras: bool = False) -> None:
        if n_agents < 1 or n_envs % n_agents:
            raise ValueError(f"the VecEnv has {n_envs} slots, not a multiple of the platoon size {n_agents}")
        if int(n_steps) < 1:
            raise ValueError(f"n_steps must be >= 1, got {n_steps}")
        if n_steps > 1 and optimize_memory_usage:
            raise ValueError("n-step returns need the stored next observations: use optimize_memory_usage=False")
        self.n_agents, self.n_platoons = int(n_agents), n_envs // n_agents
        self.n_steps, self.gamma, self.extras = int(n_steps), float(gamma), bool(extras)
        # SB3 divides the capacity by n_envs (slot transitions); ours counts platoon transitions.
        super().__init__(buffer_size * n_agents, observation_space, action_space, device, n_envs,
                         optimize_memory_usage, handle_timeout_termination)
        if self.extras:
            self.executed = np.zeros((self.buffer_size, self.n_envs, 1), dtype=np.float32)
            self.states = np.zeros((self.buffer_size, self.n_envs, STATE_DIM), dtype=np.float32)
            self.next_states = np.zeros((self.buffer_size, self.n_envs, STATE_DIM), dtype=np.float32)
        self._staged: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def stage_extras(self, executed: np.ndarray, states: np.ndarray | None, next_states: np.ndarray | None) -> None:
        """The executed commands ``(n_envs, 1)`` (in ``u/u_max`` units) and filter states
        ``(n_envs, 3)`` of the transition the next :meth:`add` stores (``None``: zeros, e.g. an env
        without the filter)."""
        zeros = np.zeros((self.n_envs, STATE_DIM), dtype=np.float32)
        self._staged = (np.asarray(executed).reshape(self.n_envs, 1),
                        zeros if states is None else np.asarray(states).reshape(self.n_envs, STATE_DIM),
                        zeros if next_states is None else np.asarray(next_states).reshape(self.n_envs, STATE_DIM))

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        if self.extras:
            if self._staged is None:
                raise RuntimeError("this buffer stores executed commands: call stage_extras() before add()")
            self.executed[self.pos], self.states[self.pos], self.next_states[self.pos] = self._staged
            self._staged = None
        super().add(obs, next_obs, action, reward, done, infos)

    def _windows(self, batch_inds: np.ndarray, slots0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per row: the window length ``L`` and the buffer index of its last transition."""
        n = self.n_steps
        # Transitions stored at or after each row's index, up to the write position (never past it:
        # the row at ``pos`` is the oldest when full, or empty).
        avail = (self.pos - batch_inds - 1) % self.buffer_size + 1 if self.full else self.pos - batch_inds
        idx = (batch_inds[:, None] + np.arange(n)) % self.buffer_size  # (B, n)
        ended = self.dones[idx, slots0[:, None]] > 0  # termination or truncation ends the window
        ended[:, -1] = True
        ended |= np.arange(n) + 1 >= avail[:, None]
        length = ended.argmax(axis=1) + 1
        return length, (batch_inds + length - 1) % self.buffer_size

    # SB3 types the samples as ReplayBufferSamples; a platoon batch has more fields (and per-agent shapes).
    def _get_samples(  # type: ignore[override]
            self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> PlatoonSamples:
        n = self.n_agents
        platoons = np.random.randint(0, self.n_platoons, size=len(batch_inds))
        slots = platoons[:, None] * n + np.arange(n)  # (B, N): all agents of the sampled platoon
        rows = batch_inds[:, None]
        discounts = None
        if self.n_steps == 1:
            last = rows
            rewards = self._normalize_reward(self.rewards[rows, slots], env)
        else:
            length, last_inds = self._windows(batch_inds, slots[:, 0])
            last = last_inds[:, None]
            j = np.arange(self.n_steps)
            idx = (batch_inds[:, None] + j) % self.buffer_size  # (B, n)
            weights = np.where(j < length[:, None], self.gamma**j, 0.0).astype(np.float32)  # (B, n)
            seq = self._normalize_reward(self.rewards[idx[:, :, None], slots[:, None, :]], env)  # (B, n, N)
            rewards = np.einsum("bj,bjn->bn", weights, seq)
            discounts = (self.gamma**length)[:, None].astype(np.float32)
        if self.optimize_memory_usage:
            next_obs = self.observations[(last + 1) % self.buffer_size, slots]
        else:
            next_obs = self.next_observations[last, slots]
        dones = self.dones[last, slots] * (1 - self.timeouts[last, slots])
        data = [
            self._normalize_obs(self.observations[rows, slots], env),
            self.actions[rows, slots],
            self._normalize_obs(next_obs, env),
            dones,
            rewards,
            discounts,
        ]
        if self.extras:
            data += [self.executed[rows, slots], self.states[rows, slots], self.next_states[last, slots]]
        # Only discounts (1-step) and the extras (no filter) are None.
        return PlatoonSamples(*(None if d is None else self.to_torch(d) for d in data))  # type: ignore[arg-type]


__all__ = ["PlatoonReplayBuffer", "PlatoonSamples", "STATE_DIM"]
