"""The shared-policy view of the platoon VecEnv: what any Stable-Baselines3 algorithm consumes.

:class:`SharedPolicyVecEnv` wraps :class:`~sb3_cacc.envs.CACCVecEnv` (``P`` platoons of ``N``
agents, with its delays, OVM filter and attention token layout) so that one SB3 policy drives
every vehicle of every platoon — parameter-shared independent learners (IPPO, ISAC, ...)::

    env = SharedPolicyVecEnv(make_vec_env(n_platoons=16, n_vehicles=5, seed=0))
    PPO("MlpPolicy", env).learn(env.agent_steps(100_000))   # 100k platoon steps

What the wrapper guarantees, slot by slot (slot ``p * N + i`` is agent ``i`` of platoon ``p``):

* every agent slot is one SB3 env: observations ``(P * N, obs_dim)``, actions ``(P * N, act_dim)``,
  per-agent rewards; the observation space is the VecEnv's ``TokenBox``, so
  ``policy_kwargs=dict(features_extractor_class=AttentionExtractor)`` reads the token layout;
* a platoon's episode ends for all its slots at once: ``dones`` is true for each, with
  ``infos[k]["terminal_observation"]`` (the slot's last observation before the reset) and
  ``infos[k]["TimeLimit.truncated"]`` (true at the horizon, false on a collision), so SB3's
  algorithms bootstrap truncated episodes and not crashed ones;
* ``infos[k]["episode"]`` is the agent's return and length (what SB3's ``ep_rew_mean`` averages),
  and ``infos[k]["platoon_episode"]`` the platoon's: ``r`` (sum over its agents), ``l``,
  ``collision`` and ``platoon``;
* **step counts**: SB3 counts one timestep per slot, ``N`` per platoon step. This wrapper is the
  factor is :attr:`slot_factor` (``N``, with :meth:`platoon_steps` and :meth:`agent_steps`);
  :func:`sb3_cacc.steps.slot_factor` reads it, the package's one conversion edge.

Everything else (``config``, ``n_platoons``, ``last_info``, ``pipeline``, ``seed``) is the wrapped
VecEnv's. A model trained on it acts on any platoon size of the same per-agent spaces.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn


class SharedPolicyVecEnv(VecEnvWrapper):
    """One SB3 env per agent slot of a platoon VecEnv (see the module docstring).

    :param venv: the batched platoon env (:func:`sb3_cacc.envs.make_vec_env`), or anything with its
        ``n_agents`` / ``n_platoons`` and platoon-major slots
    """

    def __init__(self, venv: VecEnv) -> None:
        n_agents, n_platoons = getattr(venv, "n_agents", None), getattr(venv, "n_platoons", None)
        if n_agents is None or n_platoons is None or venv.num_envs != n_agents * n_platoons:
            raise ValueError(f"SharedPolicyVecEnv wraps sb3_cacc's platoon VecEnv (sb3_cacc.envs.make_vec_env), "
                             f"got {venv!r}")
        super().__init__(venv)
        self.n_agents, self.n_platoons = int(n_agents), int(n_platoons)

    # -- the step-count edge ------------------------------------------------------------
    @property
    def slot_factor(self) -> int:
        """SB3 timesteps per platoon step: one per agent slot of a platoon (``N``)."""
        return self.n_agents

    def platoon_steps(self, agent_steps: int) -> int:
        """SB3's ``num_timesteps`` (agent transitions) as platoon steps."""
        return int(agent_steps) // self.n_agents

    def agent_steps(self, platoon_steps: int) -> int:
        """Platoon steps as SB3 timesteps (``total_timesteps`` of ``learn``)."""
        return int(platoon_steps) * self.n_agents

    # -- VecEnv ---------------------------------------------------------------------------
    def reset(self) -> VecEnvObs:
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        if dones.any():
            n = self.n_agents
            for p in np.flatnonzero(dones.reshape(self.n_platoons, n)[:, 0]):
                slots = range(p * n, (p + 1) * n)
                first = infos[p * n]
                stats = {"r": float(sum(infos[k]["episode"]["r"] for k in slots)), "l": int(first["episode"]["l"]),
                         "collision": not first["TimeLimit.truncated"], "platoon": int(p)}
                for k in slots:
                    infos[k]["platoon_episode"] = stats
        return obs, rewards, dones, infos


__all__ = ["SharedPolicyVecEnv"]
