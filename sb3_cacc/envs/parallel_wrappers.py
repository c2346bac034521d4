"""PettingZoo parallel wrappers for the MADA-MDP delays and the OVM filter (docs/spec.md §7-8).

Each wrapper puts one stage of :mod:`sb3_cacc.envs.pipeline` on top of the wrapped env's
stack; the batched VecEnv builds the very same stack, so both views share one implementation.
They live beside the env, which applies them (:func:`sb3_cacc.envs.wrap_parallel`), and are
exported as :mod:`sb3_cacc.wrappers` (``from sb3_cacc.wrappers import ActionDelay``).
The canonical order (what the factories build) is
``OVMFilter(ObservationDelay(ActionDelay(env)))``: the filtered command enters the queue.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from .config import DelayConfig, DelaySpec, check_gain_range, delay_steps
from .platoon_env import PipelineParallelMixin
from .pipeline import (
    ActionDelayStage,
    ObservationDelayStage,
    OVMFilterStage,
    OVMGainStage,
    Pipeline,
    PredictiveGainStage,
    Stage,
)


class _StageWrapper(PipelineParallelMixin, BaseParallelWrapper):
    """Base of the wrappers: a new stage over the wrapped env's stack."""

    def __init__(self, env: ParallelEnv, stage: Stage, **config_changes) -> None:
        BaseParallelWrapper.__init__(self, env)
        self.pipeline = Pipeline(stage, env.pipeline.comm_range)
        self.config = dataclasses.replace(env.config, **config_changes)
        self._init_spaces()
        self.pipeline.reset(np.zeros(1, dtype=bool))  # initialise this stage's state, draw nothing

    @staticmethod
    def _inner_pipeline(env: ParallelEnv, what: str) -> Pipeline:
        """The stack of ``env``, which must be an sb3_cacc platoon env or one of these wrappers itself.

        The new stage steps the stack below it directly (``env.step`` is never called), so any
        other wrapper in between would be bypassed; reading ``env.pipeline`` through its
        ``__getattr__`` would hide that. Such a stack is refused: other wrappers go outside ours.
        """
        if not isinstance(env, PipelineParallelMixin):
            name = type(env).__name__
            if isinstance(getattr(env, "unwrapped", None), PipelineParallelMixin):  # a foreign wrapper over ours
                raise ValueError(f"{what} must wrap an sb3_cacc platoon env or wrapper directly, got {name}, which is "
                                 f"not sb3_cacc's: {what} steps the sb3_cacc stack below it, so {name} in between "
                                 f"would be bypassed. Put other wrappers outside the sb3_cacc ones, e.g. "
                                 f"{name}(sb3_cacc.envs.parallel_env(...))")
            raise ValueError(
                f"{what} wraps sb3_cacc platoon envs (sb3_cacc.envs.parallel_env or its wrappers), got {env!r}"
            )
        overridden = [m for m in ("reset", "step") if getattr(type(env), m) is not getattr(PipelineParallelMixin, m)]
        if overridden:
            raise ValueError(f"{what} cannot wrap {type(env).__name__}: it overrides {' and '.join(overridden)}, which "
                             f"{what} would bypass (it steps the sb3_cacc stack below it); wrap it outside instead")
        return env.pipeline


class ActionDelay(_StageWrapper):
    """Per-vehicle action delay ``k_i = floor(τ_i / dt)`` with a FIFO queue (docs/spec.md §7, paper eq. 2).

    :param env: an sb3_cacc platoon env
    :param delay: seconds, one number or one per vehicle
    :param delay_aware: append the pending commands (oldest first, ``/ u_max``) to each token;
        ``False`` gives the delay-unaware baseline on the same delayed dynamics
    :param max_steps: pad the pending block to this many steps, with validity masks (``max_delay_steps``)
    """

    def __init__(self, env: ParallelEnv, delay: DelaySpec = 0.5, delay_aware: bool = True,
                 *, steps: Sequence[int] | None = None, max_steps: int | None = None) -> None:
        inner = self._inner_pipeline(env, "ActionDelay")
        cfg = env.config
        if steps is None:
            steps = delay_steps("delay", delay, cfg.n_vehicles, cfg.preset)
        stage = ActionDelayStage(inner.top, steps, delay_aware, max_steps)
        delays = dataclasses.replace(cfg.delays, delay_steps=tuple(int(s) for s in steps))
        super().__init__(env, stage, delays=delays, delay_aware=bool(delay_aware), max_delay_steps=max_steps)


class ObservationDelay(_StageWrapper):
    """Sensor delay (own features from ``t - d_i``) and V2V delay (a vehicle's broadcast reaches
    its neighbours ``c_i`` steps late), docs/spec.md §7.

    :param sensor_delay: seconds, one number or one per vehicle
    :param comm_delay: seconds, one number or one per (sending) vehicle
    :param max_steps: history depth and the ``age`` column of the padded layout (``max_delay_steps``)
    """

    def __init__(self, env: ParallelEnv, sensor_delay: DelaySpec = 0.0, comm_delay: DelaySpec = 0.0,
                 *, steps: tuple[Sequence[int], Sequence[int]] | None = None, max_steps: int | None = None) -> None:
        inner = self._inner_pipeline(env, "ObservationDelay")
        cfg = env.config
        if steps is None:
            steps = (delay_steps("sensor_delay", sensor_delay, cfg.n_vehicles, cfg.preset),
                     delay_steps("comm_delay", comm_delay, cfg.n_vehicles, cfg.preset))
        sensor, comm = (tuple(int(s) for s in x) for x in steps)
        stage = ObservationDelayStage(inner.top, sensor, comm, max_steps)
        delays = DelayConfig(cfg.delays.delay_steps, sensor, comm)
        super().__init__(env, stage, delays=delays, **({} if max_steps is None else {"max_delay_steps": max_steps}))


class OVMFilter(_StageWrapper):
    """The OVM action filter (docs/spec.md §8, paper eq. 14): each agent's action becomes ``(α, β, û)``.

    ``u* = u'(α, β)`` when its one-step reward is at least that of ``û``, else ``û``; ``u*`` is
    what enters the delay queue. ``infos[agent]["command"]`` is ``u*`` and
    ``infos[agent]["filter_branch"]`` is ``FILTER_BRANCH_OVM`` (1, ``u'``) or ``FILTER_BRANCH_POLICY``
    (0, ``û``; also at reset), :data:`sb3_cacc.envs.FILTER_BRANCH_NAMES` their names.
    ``delay_aware`` compares the candidates on the state predicted at execution time (issue 14).
    """

    def __init__(self, env: ParallelEnv, alpha_range: Sequence[float] = (0.0, 1.0),
                 beta_range: Sequence[float] = (0.0, 1.0), delay_aware: bool = False) -> None:
        inner = self._inner_pipeline(env, "OVMFilter")
        alpha_range = check_gain_range("alpha_range", alpha_range)
        beta_range = check_gain_range("beta_range", beta_range)
        stage = OVMFilterStage(inner.top, alpha_range, beta_range, delay_aware)
        super().__init__(env, stage, ovm_filter=True, alpha_range=alpha_range, beta_range=beta_range,
                         delay_aware_filter=bool(delay_aware))


class OVMGainAction(_StageWrapper):
    """Each agent's action becomes the OVM gains ``(α, β)``, executed as ``u'(α, β)`` (docs/spec.md §3;
    Chu et al.'s control). The command is what enters the delay queue."""

    def __init__(self, env: ParallelEnv, alpha_range: Sequence[float] = (0.0, 1.0),
                 beta_range: Sequence[float] = (0.0, 1.0)) -> None:
        inner = self._inner_pipeline(env, "OVMGainAction")
        alpha_range = check_gain_range("alpha_range", alpha_range)
        beta_range = check_gain_range("beta_range", beta_range)
        stage = OVMGainStage(inner.top, alpha_range, beta_range)
        super().__init__(env, stage, gain_action=True, alpha_range=alpha_range, beta_range=beta_range)


class PredictiveGainAction(_StageWrapper):
    """Each agent's action becomes the gains ``(k_p, k_d, k_a, k_v)`` of the delay-compensating
    CACC law, executed on the predicted state (:class:`~sb3_cacc.envs.pipeline.PredictiveGainStage`;
    our extension). The command is what enters the delay queue. ``box``: ``"generic"``, ``"wide"`` or ``"closing"``
    (:data:`~sb3_cacc.envs.pipeline.PREDICTIVE_GAIN_BOXES`)."""

    def __init__(self, env: ParallelEnv, box: str = "generic") -> None:
        inner = self._inner_pipeline(env, "PredictiveGainAction")
        super().__init__(env, PredictiveGainStage(inner.top, box), predictive_gain_action=True,
                         predictive_gain_box=box)
