"""A delay-aware action delay for any single-agent Gymnasium env with a Box action space."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..envs.core import push_pop_queue


class GymActionDelay(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Execute each action ``k`` steps after it was chosen (the DAMDP of Chen et al., paper eq. 1).

    A FIFO queue filled with ``fill`` (zeros by default, clipped into the action space) at reset;
    each step the new action enters, the oldest runs. When ``delay_aware`` the observation becomes
    ``Dict(observation=..., pending=Box(k, *action_shape))`` with the pending actions oldest
    first, so the delayed process is Markov again. Uses the same queue function as the platoon.

    :param env: a Gymnasium env with a ``Box`` action space
    :param steps: the delay ``k >= 0`` in steps
    :param delay_aware: add the pending actions to the observation
    """

    def __init__(self, env: gym.Env, steps: int, delay_aware: bool = True, fill: np.ndarray | None = None) -> None:
        # RecordConstructorArgs: gymnasium re-creates wrapped envs from their spec (check_env does).
        gym.utils.RecordConstructorArgs.__init__(self, steps=steps, delay_aware=delay_aware, fill=fill)
        gym.Wrapper.__init__(self, env)
        if not isinstance(env.action_space, spaces.Box):
            raise ValueError(f"GymActionDelay needs a Box action space, got {env.action_space!r}")
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise ValueError(f"steps must be an integer >= 0, got {steps!r}")
        self.steps, self.delay_aware = int(steps), delay_aware
        box = env.action_space
        self._shape = box.shape
        fill = np.zeros(box.shape) if fill is None else np.asarray(fill, dtype=np.float64)
        self._fill = np.clip(fill, box.low, box.high).reshape(1, -1)
        self._queue = np.zeros((1, self.steps, self._fill.shape[1]))
        if delay_aware:
            low = np.broadcast_to(box.low, (self.steps,) + box.shape)
            high = np.broadcast_to(box.high, (self.steps,) + box.shape)
            self.observation_space = spaces.Dict(
                {"observation": env.observation_space, "pending": spaces.Box(low, high, dtype=box.dtype)}
            )

    def _observe(self, obs: Any) -> Any:
        if not self.delay_aware:
            return obs
        pending = self._queue[0].reshape((self.steps,) + self._shape).astype(self.env.action_space.dtype)
        return {"observation": obs, "pending": pending}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._queue = np.repeat(self._fill[:, None, :], self.steps, axis=1)
        return self._observe(obs), info

    def step(self, action):
        flat = np.asarray(action, dtype=np.float64).reshape(1, -1)
        executed, queue = push_pop_queue(self._queue[None], np.array([self.steps]), flat[None])
        self._queue = queue[0]
        run = executed[0, 0].reshape(self._shape).astype(self.env.action_space.dtype)
        obs, reward, terminated, truncated, info = self.env.step(run)
        info = dict(info, executed_action=run)
        return self._observe(obs), reward, terminated, truncated, info
