"""Optuna tuning of classical controllers' gains, on the studies' own storage.

A classical row of the results page is only as strong as its gains, so its gains are tuned the
way a learner's hyperparameters are: with Optuna, per setting, on **training seeds only**
(``seed`` … ``seed + episodes - 1``; the page's validation seeds are 1,000,000+ and its test seeds
100,000+, so neither is ever seen), and the search budget is recorded next to the result.

Two tuned rows (docs/results, issue 26):

- ``predictive_tuned``: the delay-compensating law (:class:`~sb3_cacc.controllers.PredictiveController`)
  on the delay-aware observation, **without** the OVM filter: it predicts the state at which its
  command will run from the queued commands and applies ``k_p, k_d, k_a, k_v`` there;
- ``linear_tuned``: the same formula on the delay-unaware observation (no queued commands, so no
  prediction: the linear CACC law plus the ``k_v`` term), no filter.

The objective of a trial is R̄ (docs/spec.md §10) on the tuning episodes minus 1000 per collision.
Studies live in any storage :func:`~sb3_cacc.tuning.storage.open_storage` opens (a journal file
by default, PostgreSQL for many workers); several processes running the same call share one study
and its budget (:class:`optuna.study.MaxTrialsCallback`). TPE with a fixed seed: one worker gives
the same gains on every run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import optuna

from ..controllers import PredictiveController
from ..envs.config import PRESETS
from ..envs.pipeline import PREDICTIVE_GAIN_BOXES, PREDICTIVE_GAIN_NAMES
from ..evaluation import evaluate
from .storage import open_storage

TUNED_CONTROLLERS: dict[str, dict[str, Any]] = {
    "predictive_tuned": dict(delay_aware=True, ovm_filter=False),
    "linear_tuned": dict(delay_aware=False, ovm_filter=False),
}
"""Each tuned row's env (besides the setting): the observation it gets, no filter."""

GAIN_RANGES: dict[str, tuple[float, float, bool]] = dict(zip(PREDICTIVE_GAIN_NAMES, PREDICTIVE_GAIN_BOXES["wide"]))
"""``(low, high, log)`` of each gain: wide generic ranges. The old teacher's gains reached the upper
end of its narrower ranges, and a first study with ``k_d <= 4`` put slowdown's best ``k_d`` at 4.0,
so the ranges are a multiple of every optimum found (docs/experiments.md, B1). The same box is the
predictive gain action's ``wide`` box (one definition: :data:`~sb3_cacc.envs.pipeline.PREDICTIVE_GAIN_BOXES`)."""

COLLISION_PENALTY = 1000.0
"""Subtracted from a trial's R̄ per collided tuning episode (a collision-free trial always wins)."""


@dataclass(frozen=True)
class ControllerTuning:
    """One study: which controller, which setting, how much search."""

    controller: str = "predictive_tuned"
    scenario: str = "catchup"
    n_vehicles: int = 8
    n_trials: int = 200
    episodes: int = 100
    seed: int = 5000
    """Seed of tuning episode 0 (training seeds: disjoint from validation 1,000,000+ and test 100,000+)."""
    delay: float | None = None
    """Action delay in seconds (``None``: the preset's, 0.5 s)."""
    sampler_seed: int = 0

    @property
    def study_name(self) -> str:
        return f"{self.controller}-{self.scenario}-n{self.n_vehicles}"

    def env_kwargs(self) -> dict[str, Any]:
        if self.controller not in TUNED_CONTROLLERS:
            raise ValueError(f"controller={self.controller!r} is not tunable; allowed values: "
                             + ", ".join(map(repr, TUNED_CONTROLLERS)))
        env = dict(TUNED_CONTROLLERS[self.controller], scenario=self.scenario, n_vehicles=self.n_vehicles)
        if self.delay is not None:
            env["delay"] = self.delay
        return env


def simulated_platoon_steps(metrics: dict[str, Any], horizon: int) -> int:
    """Platoon steps an evaluation actually simulated (a collided episode ends at its collision)."""
    return int(sum(horizon if s is None else s + 1 for s in metrics["collision_steps"]))


def tune_controller(tuning: ControllerTuning, storage: str) -> dict[str, Any]:
    """Run (or join, or finish) the study of ``tuning`` on ``storage``; the best gains and the budget.

    Returns ``gains``, ``objective`` (the best trial's), ``trials`` (completed), ``episodes``,
    ``seed`` and ``tuning_platoon_steps`` (platoon steps simulated by all completed trials).
    """
    env = tuning.env_kwargs()
    horizon = PRESETS["liu2024"].horizon

    def objective(trial: optuna.Trial) -> float:
        gains = {name: trial.suggest_float(name, low, high, log=log) for name, (low, high, log) in GAIN_RANGES.items()}
        controller = PredictiveController(gains["k_p"], gains["k_d"], gains["k_a"], gains["k_v"])
        m = evaluate(controller, n_episodes=tuning.episodes, seed=tuning.seed,
                     n_platoons=tuning.episodes, **env)
        trial.set_user_attr("platoon_steps", simulated_platoon_steps(m, horizon))
        trial.set_user_attr("collisions", m["collisions"])
        trial.set_user_attr("mean_reward", m["mean_reward"])
        return float(m["mean_reward"] - COLLISION_PENALTY * m["collisions"])

    handle = open_storage(storage)
    study = optuna.create_study(study_name=tuning.study_name, storage=handle.storage, direction="maximize",
                                sampler=optuna.samplers.TPESampler(seed=tuning.sampler_seed), load_if_exists=True)
    study.set_user_attr("tuning", {"episodes": tuning.episodes, "seed": tuning.seed, "env": env})
    if not study.trials:  # the old teacher's defaults as trial 0
        study.enqueue_trial(dict(k_p=0.2, k_d=0.8, k_a=0.5, k_v=0.0))
    complete = (optuna.trial.TrialState.COMPLETE,)
    done = len(study.get_trials(deepcopy=False, states=complete))
    if done < tuning.n_trials:
        study.optimize(objective, n_trials=tuning.n_trials - done,
                       callbacks=[optuna.study.MaxTrialsCallback(tuning.n_trials, states=complete)])
    trials = study.get_trials(deepcopy=False, states=complete)
    return {"gains": {k: round(float(v), 4) for k, v in study.best_params.items()},
            "objective": round(float(study.best_value), 4), "trials": len(trials), "episodes": tuning.episodes,
            "seed": tuning.seed,
            "tuning_platoon_steps": int(np.sum([t.user_attrs.get("platoon_steps", 0) for t in trials]))}
