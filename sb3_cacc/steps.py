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
the platoon size to convert step counts. :class:`PlatoonStepCallback` is the base of the
callbacks that count in platoon steps, :class:`PlatoonProgressBarCallback` the progress bar of
``learn(progress_bar=True)``.
"""

from __future__ import annotations

import sys
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback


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


def resolve_n_steps(n_steps: int | str, env: Any) -> int:
    """The n-step return horizon ``n_steps`` asks for on ``env``: ``"auto"`` is the env's largest
    action delay in steps + 1 (``env.config.max_action_steps + 1``, randomised draws included), so
    the TD target of an action reaches past its execution; 1 for an env that does not tell its delay
    (no ``config``). An integer is used as it is."""
    if n_steps != "auto":
        return int(n_steps)
    steps = getattr(getattr(env, "config", None), "max_action_steps", None)
    return 1 if steps is None else int(steps) + 1


def platoon_steps(model: Any) -> int:
    """``model.num_timesteps`` in platoon steps."""
    return int(model.num_timesteps) // slot_factor(model)


class PlatoonStepCallback(BaseCallback):
    """An SB3 callback that knows its model's progress in platoon steps (:attr:`steps`)."""

    @property
    def steps(self) -> int:
        return platoon_steps(self.model)

    def _crossed(self, freq: int, last: int) -> bool:
        return freq > 0 and self.steps // freq > last // freq


class PlatoonProgressBarCallback(PlatoonStepCallback):
    """``model.learn(total, progress_bar=True)``'s bar, counted in platoon steps.

    SB3's ``ProgressBarCallback`` adds ``training_env.num_envs`` (agent slots) per step against a
    total in the learner's own unit; MATD3 counts platoon steps, so its bar showed ``16,000/2,000``
    for 8 platoons of 8. This bar counts :func:`platoon_steps` against the total converted to
    platoon steps, so count and total agree for MATD3, MADDPG and SB3's TD3 (built by
    :func:`sb3_cacc.model_io.build_model`) alike. On stderr by default.
    """

    def __init__(self, file: Any = None) -> None:
        super().__init__()
        self.file = file if file is not None else sys.stderr
        self.bar: Any = None
        self._shown = 0

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        factor = slot_factor(self.model)
        self._shown = self.steps
        total = int(self.locals["total_timesteps"]) // factor  # the absolute target, in the model's unit
        self.bar = tqdm(total=total, initial=self._shown, unit="step", desc="platoon steps", file=self.file,
                        dynamic_ncols=True)

    def _on_step(self) -> bool:
        assert self.bar is not None, "the bar is made at the training start"
        steps = min(self.steps, self.bar.total)
        self.bar.update(steps - self._shown)
        self._shown = steps
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.refresh()
            self.bar.close()


__all__ = ["slot_factor", "resolve_n_steps", "platoon_steps", "PlatoonStepCallback", "PlatoonProgressBarCallback"]
