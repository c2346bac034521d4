"""Platoon steps, the package's one unit of training time, and the one place it is converted.

A *platoon step* is one step of one platoon (the paper's "environment step"); every
``timesteps``, ``eval_freq``, checkpoint name and CSV column counts them. Learners count
their ``num_timesteps`` in one of two ways, declared by the class attribute
``counts_platoon_steps``:

* ``True`` — :class:`~sb3_cacc.MATD3`, :class:`~sb3_cacc.MADDPG` and the networked A2C family
  (:mod:`sb3_cacc.nc`) count platoon steps themselves;
* absent — SB3's own learners (TD3, PPO, ...) count one step per VecEnv slot, i.e. per agent
  on a :class:`~sb3_cacc.wrappers.SharedPolicyVecEnv`, ``N`` per platoon step.

:func:`slot_factor` is the conversion; nothing else in the package multiplies or divides by
the platoon size to convert step counts.
"""

from __future__ import annotations

from typing import Any


def slot_factor(learner: Any, env: Any = None) -> int:
    """The learner's ``num_timesteps`` per platoon step on ``env`` (default: the model's own env).

    :param learner: a learner class or instance
    :param env: the VecEnv it runs on; the factor of a slot-counting learner is the env's
        ``slot_factor`` (:class:`~sb3_cacc.wrappers.SharedPolicyVecEnv`) or, on a bare
        :func:`~sb3_cacc.envs.make_vec_env` VecEnv, its ``n_agents``
    :raises ValueError: a slot-counting learner without an env to tell the platoon size
    """
    if getattr(learner, "counts_platoon_steps", False):
        return 1
    if env is None and not isinstance(learner, type):
        env = learner.get_env()
    factor = getattr(env, "slot_factor", None) or getattr(env, "n_agents", None)
    if factor is None:
        name = learner.__name__ if isinstance(learner, type) else type(learner).__name__
        raise ValueError(f"{name} counts one step per agent slot; its platoon steps need the env it trains on "
                         "(a SharedPolicyVecEnv or make_vec_env VecEnv): pass env=")
    return int(factor)


def platoon_steps(model: Any) -> int:
    """``model.num_timesteps`` in platoon steps."""
    return int(model.num_timesteps) // slot_factor(model)


__all__ = ["slot_factor", "platoon_steps"]
