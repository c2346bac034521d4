"""The tuning objective: train with the sampled settings, score on the paper's fixed evaluation.

The score never depends on what is tuned. A trial trains with its sampled reward weights,
scale, filter gain ranges and learner hyperparameters, then is evaluated with
:func:`sb3_cacc.evaluation.evaluate` on held-out seeds, in the same environment **with the
preset's published reward** (``liu2024``: w = (-1, -1, -0.2), C = 15 — docs/spec.md §5), so trials that
changed the weights are compared on one scale:

- single objective: maximize R̄ (docs/spec.md §10) subject to ``collisions <= max_collisions``
  (an Optuna constraint, ``trial.set_constraint``; infeasible trials never become "best");
- ``multi_objective``: minimize collisions (safety), maximize R̄ without its comfort term
  (tracking), minimize the RMS acceleration (comfort) — a Pareto front.

The filter's gain ranges are part of the policy's action space, so the evaluation keeps the
trained ranges (and every other non-reward setting); only the reward fields go back to the
preset's. Intermediate evaluations (on other held-out seeds) feed Optuna's pruner; a trial whose
metrics or weights are not finite is pruned as diverged, never counted as complete.

With ``trial_seeds`` = K > 1 a trial trains K models (training seeds ``seed``, ..., ``seed + K - 1``)
one after the other and scores their mean R̄ (collisions summed), because one training seed's spread
is larger than most effects a study ranks (docs/results/tuning/README.md). Seed k's intermediate
evaluations are reported at step ``k * timesteps + t``, so the pruner compares each seed with the
same seed of the other trials (Optuna's pattern for cross-validation folds).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Literal

import numpy as np
import optuna
from stable_baselines3.common.callbacks import BaseCallback

from ..envs.config import resolve_config, scoring_env_kwargs
from ..evaluation import evaluate
from .space import SearchSpace

Direction = Literal["minimize", "maximize"]
MULTI_OBJECTIVES: tuple[tuple[str, Direction], ...] = (("collisions", "minimize"), ("tracking_reward", "maximize"),
                                                       ("rms_acceleration", "minimize"))
SINGLE_OBJECTIVE: tuple[str, Direction] = ("mean_reward", "maximize")
METRIC_ATTRS = ("mean_reward", "tracking_reward", "collisions", "rms_acceleration", "avg_headway", "avg_velocity",
                "min_headway", "reward_std")


BASELINE_ATTR = "baseline"
"""User attribute of the trial that holds the base config's own values (``sb3_cacc tune --baseline``);
it is never pruned, so the study has its final score."""


@dataclass(frozen=True)
class ObjectiveSettings:
    """How trials are scored."""

    eval_episodes: int = 20
    """Episodes of the final evaluation of each trial."""
    eval_seed: int = 10_000
    """Episode e of the final evaluation uses seed ``eval_seed + e`` (held out from training)."""
    n_evaluations: int = 2
    """Intermediate evaluations during training, for pruning (0 = none)."""
    intermediate_episodes: int = 10
    """Episodes of each intermediate evaluation (5 until 2026-12-25: one crash in five episodes
    swung R̄ by ~400, so the pruner ranked trials by luck; docs/results/tuning/README.md)."""
    prune_warmup: float = 0.5
    """Fraction of a trial's training before the pruner may stop it (0 until 2026-12-25: the
    evaluation at a third of the budget, in the learner's crash phase, did not predict the final R̄)."""
    intermediate_seed: int = 20_000
    """Seed base of the intermediate evaluations (held out from training and the final score)."""
    max_collisions: int = 0
    """Single objective: a trial with more collisions than this is infeasible."""
    multi_objective: bool = False
    trial_seeds: int = 1
    """Training seeds per trial: its score is their mean (see the module docstring)."""

    @property
    def directions(self) -> list[Direction]:
        return [d for _, d in MULTI_OBJECTIVES] if self.multi_objective else [SINGLE_OBJECTIVE[1]]

    @property
    def names(self) -> list[str]:
        return [n for n, _ in MULTI_OBJECTIVES] if self.multi_objective else [SINGLE_OBJECTIVE[0]]


def eval_env_kwargs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The scoring environment of a trial: its training env with the preset's own reward."""
    return scoring_env_kwargs(env_kwargs)


def scored_metrics(metrics: dict[str, Any], env_kwargs: dict[str, Any]) -> dict[str, float]:
    """The evaluation's metrics a study records, plus ``tracking_reward``: R̄ without its comfort term.

    The comfort part of R̄ is ``w3 Σu² / (C T)`` per episode; ``evaluate`` gives the RMS
    acceleration over all executed vehicle-steps, and the executed steps follow from the
    collision steps, so it is recovered exactly.
    """
    preset = resolve_config(**env_kwargs).preset
    n = int(env_kwargs.get("n_vehicles", 8))
    steps = [preset.horizon if s is None else s + 1 for s in metrics["collision_steps"]]
    u2_total = metrics["rms_acceleration"] ** 2 * n * sum(steps)
    comfort = preset.w3 * u2_total / (preset.reward_divisor * preset.horizon * len(steps))
    out = {k: float(metrics[k]) for k in METRIC_ATTRS if k != "tracking_reward" and metrics.get(k) is not None}
    out["tracking_reward"] = float(metrics["mean_reward"] - comfort)
    return out


def combined_metrics(per_seed: list[dict[str, float]]) -> dict[str, Any]:
    """One trial's metrics from its seeds' (``trial_seeds``): collisions summed, the smallest minimum
    headway, the mean of the rest; the seeds' R̄ stay as ``mean_reward_seeds``."""
    out: dict[str, Any] = {}
    for key in per_seed[0]:
        values = [m[key] for m in per_seed]
        out[key] = float(sum(values)) if key == "collisions" else float(min(values)) if key == "min_headway" \
            else float(np.mean(values))
    if len(per_seed) > 1:
        out["mean_reward_seeds"] = [m["mean_reward"] for m in per_seed]
    return out


def _evaluate(model: Any, **kwargs: Any) -> dict[str, Any] | None:
    """``evaluate``, or ``None`` when the policy's actions are not finite (the env refuses them)."""
    try:
        return evaluate(model, **kwargs)
    except ValueError as e:
        if "NaN" in str(e) or "inf" in str(e):
            return None
        raise


def _finite_weights(model: Any) -> bool:
    policy = getattr(model, "policy", None)
    if policy is None or not hasattr(policy, "parameters"):
        return True
    return all(bool(np.isfinite(p.detach().cpu().numpy()).all()) for p in policy.parameters())


class TrialEvalCallback(BaseCallback):
    """Evaluate during training and report to the trial, so the pruner can stop it (the zoo's idea).

    Every ``eval_every`` platoon steps it runs :func:`~sb3_cacc.evaluation.evaluate` with the
    scoring environment and reports R̄ at that step. It stops training when the pruner says so
    (``is_pruned``) or when R̄ is not finite (``diverged``). Multi-objective studies cannot be
    pruned by Optuna, so there it only watches for divergence.
    """

    def __init__(self, trial: optuna.Trial, env_kwargs: dict[str, Any], eval_every: int,
                 n_episodes: int = 5, seed: int = 20_000, report: bool = True, verbose: int = 0,
                 n_evaluations: int | None = None, prune: bool = True, step_offset: int = 0) -> None:
        super().__init__(verbose)
        self.trial, self.env_kwargs = trial, env_kwargs
        self.eval_every = max(int(eval_every), 1)
        self.n_evaluations = n_evaluations  # None: every eval_every steps to the end of training
        self.prune = prune  # False: report only (the baseline trial is scored to its end)
        self.n_episodes, self.seed, self.report = n_episodes, seed, report
        self.step_offset = step_offset  # trial_seeds > 1: seed k reports at k * timesteps + its steps
        self.next_eval = self.eval_every
        self.is_pruned = False
        self.diverged: str | None = None
        self.last_mean_reward = -math.inf

    @property
    def platoon_steps(self) -> int:
        from ..steps import platoon_steps

        return platoon_steps(self.model)

    def _on_step(self) -> bool:
        if self.platoon_steps < self.next_eval:
            return True
        if self.n_evaluations is not None and self.next_eval > self.n_evaluations * self.eval_every:
            return True  # done: the trial's final evaluation follows training anyway
        self.next_eval += self.eval_every
        result = _evaluate(self.model, n_episodes=self.n_episodes, seed=self.seed, **self.env_kwargs) \
            if _finite_weights(self.model) else None
        value = math.nan if result is None else float(result["mean_reward"])
        self.last_mean_reward = value
        if not math.isfinite(value):
            self.diverged = f"diverged at {self.platoon_steps} platoon steps (R̄={value})"
            return False
        if self.report:
            self.trial.report(value, self.step_offset + self.platoon_steps)
            if self.prune and self.trial.should_prune():
                self.is_pruned = True
                return False
        return True


TrainFn = Callable[..., Any]


class Objective:
    """``objective(trial)``: sample, build the train config, train, score (see the module docstring).

    :param base: the resolved train config every trial starts from (``--config`` and ``--set``).
    :param space: what is tuned.
    :param settings: how trials are scored.
    :param train_fn: ``train(cfg, callbacks=[...]) -> model`` (default :func:`sb3_cacc.training.train`).
    """

    def __init__(self, base: Any, space: SearchSpace, settings: ObjectiveSettings,
                 train_fn: TrainFn | None = None) -> None:
        self.base, self.space, self.settings = base, space, settings
        self.train_fn = train_fn

    def trial_config(self, values: dict[str, Any]) -> Any:
        """The train config of a trial: the base config with ``{dotted key: value}`` applied."""
        from ..run_config import TrainConfig, set_dotted

        data = self.base.to_dict()
        for key, value in values.items():
            set_dotted(data, key, value, warn=False)  # the shipped spaces keep env.reward_scale (issue 28)
        return TrainConfig.from_dict(data)

    def __call__(self, trial: optuna.Trial) -> float | tuple[float, ...]:
        values = self.space.suggest(trial)
        try:
            cfg = self.trial_config(values)
        except ValueError as e:  # a sampled combination the config rejects: not a result, not a crash
            raise optuna.TrialPruned(f"invalid configuration: {e}") from None
        env_kwargs = eval_env_kwargs(cfg.env.env_kwargs())
        s = self.settings
        per_seed = [self._train_and_score(trial, dataclasses.replace(cfg, seed=cfg.seed + k), env_kwargs,
                                          step_offset=k * cfg.timesteps)
                    for k in range(s.trial_seeds)]
        metrics = combined_metrics(per_seed)
        for key, value in metrics.items():
            trial.set_user_attr(key, value)
        objectives = [metrics[name] for name in s.names]
        if s.multi_objective:
            return tuple(objectives)
        trial.set_constraint("collisions", metrics["collisions"] - s.max_collisions)
        return objectives[0]

    def _train_and_score(self, trial: optuna.Trial, cfg: Any, env_kwargs: dict[str, Any],
                         step_offset: int = 0) -> dict[str, float]:
        """Train one model of the trial and score it; :class:`optuna.TrialPruned` when pruned or diverged."""
        s = self.settings
        callbacks = []
        cb = None
        if s.n_evaluations > 0:
            cb = TrialEvalCallback(trial, env_kwargs, eval_every=cfg.timesteps // (s.n_evaluations + 1) or 1,
                                   n_episodes=s.intermediate_episodes, n_evaluations=s.n_evaluations,
                                   seed=s.intermediate_seed, report=not s.multi_objective,
                                   prune=not trial.user_attrs.get(BASELINE_ATTR), step_offset=step_offset)
            callbacks.append(cb)
        train = self.train_fn
        if train is None:
            from ..training import train as default_train

            train = default_train
        from ..callbacks import TrainingDivergedError

        start = time.monotonic()
        try:
            model = train(cfg, callbacks=callbacks)
        except TrainingDivergedError as e:
            raise optuna.TrialPruned(f"diverged: {str(e).splitlines()[0]}") from None
        seconds = trial.user_attrs.get("train_seconds", 0.0) + time.monotonic() - start  # summed over the seeds
        trial.set_user_attr("train_seconds", round(seconds, 3))
        if cb is not None and cb.diverged:
            raise optuna.TrialPruned(cb.diverged)
        if cb is not None and cb.is_pruned:
            raise optuna.TrialPruned(f"pruned at {cb.step_offset + cb.platoon_steps} platoon steps "
                                     f"(R̄={cb.last_mean_reward:.3f})")
        if not _finite_weights(model):
            raise optuna.TrialPruned("diverged: the policy's weights are not finite")
        result = _evaluate(model, n_episodes=s.eval_episodes, seed=s.eval_seed, **env_kwargs)
        if result is None:
            raise optuna.TrialPruned("diverged: the policy's actions are not finite")
        metrics = scored_metrics(result, env_kwargs)
        scores = [metrics[name] for name in s.names]
        if not all(math.isfinite(v) for v in scores):
            raise optuna.TrialPruned(f"diverged: non-finite score {dict(zip(s.names, scores))}")
        return metrics
