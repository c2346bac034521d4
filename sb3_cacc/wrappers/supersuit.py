"""The small adapter SuperSuit's vectorized PettingZoo envs need to train with SB3 learners.

``supersuit.concat_vec_envs_v1(pettingzoo_env_to_vec_env_v1(env), P, base_class=...)`` gives a
VecEnv whose slots are agents grouped by platoon, as :func:`sb3_cacc.envs.make_vec_env` does,
but (1) it has no ``seed()``, so SB3's ``set_random_seed`` fails, and (2) its SB3 wrapper
reports ``done = terminated or truncated`` without ``infos["TimeLimit.truncated"]``, so
time-limit truncation would be stored as termination. :class:`SuperSuitVecEnv` wraps the
gymnasium-style vector env underneath and fixes both; it also adds ``n_agents``, ``config``,
``infos["episode"]`` (as ``VecMonitor``) and ``last_info`` (``collision``, ``filter_ovm``) so the
learner logs the same metrics as on the native VecEnv.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvStepReturn

from ..envs.platoon_env import FILTER_BRANCH_OVM
from ..envs.vec_env import WholeEnvAttributes


def _gym_vector_env(venv: Any) -> Any:
    """The gymnasium-style (5-tuple) vector env under SuperSuit's SB3 wrapper, if any."""
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    return venv.venv if isinstance(venv, SB3VecEnvWrapper) else venv


class SuperSuitVecEnv(WholeEnvAttributes, VecEnv):
    """SB3 VecEnv over ``supersuit.concat_vec_envs_v1(...)`` (either ``base_class``).

    :param venv: SuperSuit's concatenated vector env; slot ``p * N + i`` is agent ``i`` of copy ``p``
    :param n_agents: platoon size, read from the PettingZoo env when not given
    """

    monitored = True  # infos[k]["episode"] at every episode end (step_wait): env_is_wrapped(Monitor)

    def __init__(self, venv: Any, n_agents: int | None = None) -> None:
        self.venv = _gym_vector_env(venv)
        par_env = self._parallel_env()
        if n_agents is None:
            if par_env is None:
                raise ValueError("cannot find the PettingZoo env inside this SuperSuit vector env; pass n_agents=...")
            n_agents = len(par_env.possible_agents)
        self.n_agents = int(n_agents)
        if self.n_agents < 1 or self.venv.num_envs % self.n_agents:
            raise ValueError(f"the SuperSuit env has {self.venv.num_envs} slots, not a multiple of the platoon "
                             f"size n_agents={self.n_agents}")
        self.n_platoons = self.venv.num_envs // self.n_agents
        self.config = getattr(par_env, "config", None)
        self.render_mode = None
        super().__init__(self.venv.num_envs, self.venv.observation_space, self.venv.action_space)
        self._seed: int | None = None
        self._returns = np.zeros(self.num_envs)
        self._lengths = np.zeros(self.num_envs, dtype=np.int64)
        self.last_info: dict[str, np.ndarray] = {}

    def _parallel_env(self) -> Any:
        copies = getattr(self.venv, "vec_envs", None)  # SuperSuit's ConcatVecEnv (num_cpus=0)
        return getattr(copies[0], "par_env", None) if copies else None

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Copy ``p`` resets with ``seed + p`` at the next ``reset()`` (as ``make_vec_env``'s platoons)."""
        self._seed = seed
        return [None if seed is None else seed + p for p in range(self.n_platoons) for _ in range(self.n_agents)]

    def reset(self) -> np.ndarray:
        obs, self.reset_infos = self.venv.reset(seed=self._seed)
        self._seed = None
        self._returns[:] = 0.0
        self._lengths[:] = 0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
        terminated, truncated = np.asarray(terminated, dtype=bool), np.asarray(truncated, dtype=bool)
        dones = terminated | truncated
        self._returns += rewards
        self._lengths += 1
        infos = [dict(info) for info in infos]
        for k in np.flatnonzero(dones):
            infos[k]["TimeLimit.truncated"] = bool(truncated[k] and not terminated[k])
            infos[k]["episode"] = {"r": float(self._returns[k]), "l": int(self._lengths[k])}
            self._returns[k], self._lengths[k] = 0.0, 0
        self._update_last_info(infos, terminated)
        return obs, np.asarray(rewards, dtype=np.float32), dones, infos

    def _update_last_info(self, infos: list[dict[str, Any]], terminated: np.ndarray) -> None:
        p, n = self.n_platoons, self.n_agents
        self.last_info = {"collision": np.asarray(terminated.reshape(p, n).any(axis=1))}
        if "filter_branch" in infos[0]:
            ovm = [i.get("filter_branch") == FILTER_BRANCH_OVM for i in infos]
            self.last_info["filter_ovm"] = np.array(ovm).reshape(p, n)

    def close(self) -> None:
        self.venv.close()



def make_supersuit_vec_env(n_platoons: int = 16, seed: int | None = 0, **env_kwargs: Any) -> SuperSuitVecEnv:
    """``n_platoons`` copies of :func:`sb3_cacc.envs.parallel_env` through SuperSuit, adapted for SB3.

    Takes the keywords of :func:`~sb3_cacc.envs.parallel_env`; copy ``p`` is seeded ``seed + p``.
    """
    import supersuit as ss

    from ..envs import parallel_env

    env = ss.pettingzoo_env_to_vec_env_v1(parallel_env(**env_kwargs))
    venv = SuperSuitVecEnv(ss.concat_vec_envs_v1(env, n_platoons, num_cpus=0, base_class="stable_baselines3"))
    if seed is not None:
        venv.seed(seed)
    return venv


__all__ = ["SuperSuitVecEnv", "make_supersuit_vec_env"]
