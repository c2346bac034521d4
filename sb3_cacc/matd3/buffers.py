"""A replay buffer of whole platoon transitions (SPEC §9, centralized critics).

SB3's :class:`~stable_baselines3.common.buffers.ReplayBuffer` samples a random env slot per
row; a centralized critic needs every agent of one platoon at one time step together. This
buffer keeps SB3's storage and ``add`` (slots ``p * N + i``, timeouts from
``infos["TimeLimit.truncated"]``) and only changes what a sample is.
"""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize


class PlatoonReplayBuffer(ReplayBuffer):
    """Stores ``n_envs = P * N`` agent slots per step; samples platoon transitions.

    A sample of ``batch_size`` rows has ``observations``/``next_observations`` of shape
    ``(B, N, obs_dim)``, ``actions`` ``(B, N, act_dim)``, ``rewards`` and ``dones`` ``(B, N)``
    (per-agent rewards; ``dones`` is termination without time-limit truncation). Row ``b`` is
    platoon ``p_b`` at time step ``t_b``, all its ``N`` agents.

    :param buffer_size: capacity in platoon transitions (a step of ``P`` platoons stores ``P``)
    :param n_agents: platoon size ``N``; ``n_envs`` must be a multiple of it
    """

    def __init__(self, buffer_size: int, observation_space: spaces.Space, action_space: spaces.Space,
                 device: th.device | str = "auto", n_envs: int = 1, optimize_memory_usage: bool = False,
                 handle_timeout_termination: bool = True, n_agents: int = 1) -> None:
        if n_agents < 1 or n_envs % n_agents:
            raise ValueError(f"the VecEnv has {n_envs} slots, not a multiple of the platoon size {n_agents}")
        self.n_agents, self.n_platoons = int(n_agents), n_envs // n_agents
        # SB3 divides the capacity by n_envs (slot transitions); ours counts platoon transitions.
        super().__init__(buffer_size * n_agents, observation_space, action_space, device, n_envs,
                         optimize_memory_usage, handle_timeout_termination)

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> ReplayBufferSamples:
        n = self.n_agents
        platoons = np.random.randint(0, self.n_platoons, size=len(batch_inds))
        slots = platoons[:, None] * n + np.arange(n)  # (B, N): all agents of the sampled platoon
        rows = batch_inds[:, None]
        if self.optimize_memory_usage:
            next_obs = self.observations[(rows + 1) % self.buffer_size, slots]
        else:
            next_obs = self.next_observations[rows, slots]
        dones = self.dones[rows, slots] * (1 - self.timeouts[rows, slots])
        data = (
            self._normalize_obs(self.observations[rows, slots], env),
            self.actions[rows, slots],
            self._normalize_obs(next_obs, env),
            dones,
            self._normalize_reward(self.rewards[rows, slots], env),
        )
        return ReplayBufferSamples(*tuple(map(self.to_torch, data)))


__all__ = ["PlatoonReplayBuffer"]
