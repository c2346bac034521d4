"""Warm start of a multi-agent learner from a classical controller (demonstrations + cloning).

The recipe, in the spirit of DDPG from demonstrations (Večerík et al., 2017) and TD3+BC
(Fujimoto & Gu, 2021), in three phases before :meth:`MATD3.learn`:

1. **Demonstrations.** The teacher (a :mod:`sb3_cacc.controllers` controller) drives the
   training VecEnv for ``steps`` platoon steps, with Gaussian exploration noise on its actions
   (in SB3's ``[-1, 1]`` units) so that the buffer also holds the states next to its path. Every
   transition goes into the model's replay buffer exactly as SB3's rollouts store them.
2. **Behaviour cloning.** The actor is fitted to the teacher's noise-free action on replay
   observations, ``min_θ E_o ‖μ_θ(o) − scale(teacher(o))‖²``; its target copies it.
3. **Critic warm-up.** ``critic_steps`` TD3 critic updates with the actor held fixed, so that
   the first actor gradients of :meth:`learn` come from a critic of this actor, not a random one.

Then :meth:`learn` runs MATD3 (or MADDPG) on the replay buffer that already holds the
demonstrations; with ``q_weight`` set the actor loss keeps the teacher as a regulariser,
``-q_weight · Q / mean|Q| + ‖μ(o) − teacher(o)‖²`` (TD3+BC's form, with the teacher's action on
the sampled observation in place of the dataset action), otherwise it is MATD3's own.
Environment steps spent on demonstrations are not counted in ``num_timesteps``;
:func:`warm_start` returns them (and the cloning loss) for the run's records.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F

from .controllers import Controller
from .run_config import check_warm_start_budget


def collect_demonstrations(model: Any, teacher: Controller, steps: int, noise_std: float,
                           rng: np.random.Generator) -> dict[str, float]:
    """Phase 1: ``steps`` platoon steps (rounded up to whole VecEnv steps) of the teacher."""
    env = model.get_env()
    n_platoons, n_agents = model.platoon_shape
    vec_steps = -(-steps // n_platoons)
    policy = model.policy
    obs = env.reset()
    model._last_obs = obs
    returns, episodes = 0.0, 0
    for _ in range(vec_steps):
        action, _ = teacher.predict(obs, deterministic=True)
        scaled = policy.scale_action(np.asarray(action, dtype=np.float32))
        if noise_std > 0:
            scaled = scaled + rng.normal(0.0, noise_std, size=scaled.shape)
        scaled = np.clip(scaled, -1.0, 1.0).astype(np.float32)
        obs, rewards, dones, infos = env.step(policy.unscale_action(scaled))
        model.store_platoon_transition(env, model.replay_buffer, scaled, obs, rewards, dones, infos)
        for info in infos:
            if "episode" in info:
                returns, episodes = returns + float(info["episode"]["r"]), episodes + 1
    return {"demonstration_steps": vec_steps * n_platoons,
            "demonstration_episodes": episodes // n_agents,
            "demonstration_return": returns / max(episodes, 1) * n_agents}


def clone_teacher(model: Any, teacher: Controller, gradient_steps: int, batch_size: int,
                  learning_rate: float) -> float:
    """Phase 2: fit the actor to the teacher's actions on replay observations; returns the last loss."""
    actor, policy = model.actor, model.policy
    optimizer = th.optim.Adam(actor.parameters(), lr=learning_rate)
    policy.set_training_mode(True)
    loss_value = float("nan")
    for _ in range(gradient_steps):
        obs = model.replay_buffer.sample(batch_size).observations  # (B, N, D)
        loss = F.mse_loss(actor(obs), model.teacher_actions(obs, teacher))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        loss_value = loss.item()
    policy.set_training_mode(False)
    model.actor_target.load_state_dict(actor.state_dict())
    return loss_value


def warm_up_critic(model: Any, gradient_steps: int, batch_size: int) -> None:
    """Phase 3: TD3 critic updates (targets included) with the cloned actor held fixed."""
    model.freeze_actor = True
    try:
        model.train(gradient_steps=gradient_steps, batch_size=batch_size)
    finally:
        model.freeze_actor = False


def warm_start(model: Any, teacher: Controller, steps: int = 20_000, noise_std: float = 0.1,
               actor_steps: int = 2_000, critic_steps: int = 2_000, batch_size: int | None = None,
               learning_rate: float = 1e-3, q_weight: float | None = None,
               seed: int | None = None) -> dict[str, float]:
    """Run the three phases of the module docstring on ``model`` (a MATD3 or MADDPG with an env).

    :param model: the learner, built on its training VecEnv (``model.get_env()``)
    :param teacher: the controller to learn from; it is bound to the env here
    :param steps: platoon steps of demonstrations
    :param noise_std: std of the exploration noise on the teacher's actions, in ``[-1, 1]`` units
    :param actor_steps: behaviour-cloning gradient steps
    :param critic_steps: critic-only TD3 gradient steps
    :param batch_size: platoon transitions per gradient step (default: the model's)
    :param learning_rate: Adam step size of the cloning phase
    :param q_weight: keep the teacher in the actor loss during :meth:`learn`,
        ``-q_weight · Q / mean|Q| + ‖μ − teacher‖²`` (:meth:`MATD3.set_teacher`); ``None``: plain MATD3
    :param seed: seed of the demonstration noise
    :returns: ``demonstration_steps``, ``demonstration_episodes``, ``demonstration_return`` (mean
        platoon return of the finished demonstration episodes), ``bc_loss``, ``seconds``
    """
    if getattr(model, "platoon_shape", None) is None:
        raise ValueError("warm_start needs a multi-agent learner (MATD3/MADDPG) built with its training env")
    check_warm_start_budget(steps, actor_steps, critic_steps, noise_std, learning_rate, q_weight)
    start = time.time()
    teacher.bind(model.get_env())
    batch_size = batch_size or model.batch_size
    with model.silent_logger():  # train() records scalars; learn() builds its own logger afterwards
        stats = collect_demonstrations(model, teacher, steps, noise_std, np.random.default_rng(seed))
        stats["bc_loss"] = clone_teacher(model, teacher, actor_steps, batch_size, learning_rate)
        if critic_steps:
            warm_up_critic(model, critic_steps, batch_size)
        model.set_teacher(teacher, q_weight)
    stats["seconds"] = round(time.time() - start, 3)
    return stats


__all__ = ["warm_start", "collect_demonstrations", "clone_teacher", "warm_up_critic"]
