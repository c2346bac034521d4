"""Tune the gains of the delay-compensating CACC teacher per setting, with Optuna.

    python scripts/tune_teacher.py                       # every setting, writes scripts/teacher_gains.yaml
    python scripts/tune_teacher.py --env unaware            # MADDPG's env, writes scripts/teacher_gains_unaware.yaml
    python scripts/tune_teacher.py --scenarios catchup --sizes 5 --trials 40 --out /tmp/gains.yaml

The teacher (:class:`sb3_cacc.controllers.PredictiveController`) is what the DAMARL recipe of
``scripts/reproduce_paper.py`` warm-starts from (:mod:`sb3_cacc.warm_start`). It acts in
DAMARL's own environment (τ = 0.5 s, delay-aware observations, OVM filter, ``liu2024``), so the
filter gains ``alpha``/``beta`` it hands to the filter are tuned with the law's gains. The
objective is R̄ on ``--episodes`` episodes from seed ``--seed`` (disjoint from the evaluation
seeds 100000+ of the results and 1000000+ of the periodic evaluations), minus 1000 per collision.
``--env unaware`` tunes it for MADDPG's env instead (delay-unaware, no filter): there it sees no
queued commands and is the linear law plus the ``k_v`` term, the best a delay-unaware teacher can do.
TPE with a fixed seed, one process: the same command gives the same gains.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import optuna
import yaml

from sb3_cacc.controllers import PredictiveController
from sb3_cacc.evaluation import evaluate

GAINS_FILES = {"aware": Path(__file__).with_name("teacher_gains.yaml"),
               "unaware": Path(__file__).with_name("teacher_gains_unaware.yaml")}
ENVS = {"aware": dict(delay_aware=True, ovm_filter=True), "unaware": dict(delay_aware=False, ovm_filter=False)}
"""DAMARL's env (the queued commands observed, the OVM filter on) and MADDPG's."""


def tune(scenario: str, n: int, trials: int, episodes: int, seed: int,
         env: str = "aware") -> tuple[dict[str, float], float]:
    filtered = ENVS[env]["ovm_filter"]

    def objective(trial: optuna.Trial) -> float:
        gains = dict(k_p=trial.suggest_float("k_p", 0.02, 1.0, log=True),
                     k_d=trial.suggest_float("k_d", 0.05, 2.0, log=True),
                     k_a=trial.suggest_float("k_a", 0.0, 1.0), k_v=trial.suggest_float("k_v", 0.0, 0.5))
        if filtered:
            gains.update(alpha=trial.suggest_float("alpha", 0.0, 1.0), beta=trial.suggest_float("beta", 0.0, 1.0))
        r = evaluate(PredictiveController(**gains), n_episodes=episodes, seed=seed, scenario=scenario, n_vehicles=n,
                     **ENVS[env])
        return r["mean_reward"] - 1000.0 * r["collisions"]

    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.TPESampler(seed=0))
    start = dict(k_p=0.2, k_d=0.8, k_a=0.5, k_v=0.0)  # the class defaults
    study.enqueue_trial(dict(start, alpha=0.5, beta=1.0) if filtered else start)
    study.optimize(objective, n_trials=trials)
    return {k: round(float(v), 4) for k, v in study.best_params.items()}, float(study.best_value)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenarios", nargs="+", default=["catchup", "slowdown"])
    p.add_argument("--sizes", type=int, nargs="+", default=[5, 8, 10])
    p.add_argument("--trials", type=int, default=120, help="Optuna trials per setting (default 120)")
    p.add_argument("--episodes", type=int, default=30, help="episodes per trial (default 30)")
    p.add_argument("--seed", type=int, default=5000, help="seed of the tuning episodes (default 5000)")
    p.add_argument("--env", choices=sorted(ENVS), default="aware",
                   help="aware: DAMARL's env (default); unaware: MADDPG's (no queued commands, no filter)")
    p.add_argument("--out", type=Path, default=None,
                   help="YAML to write (default scripts/teacher_gains.yaml, or teacher_gains_unaware.yaml)")
    args = p.parse_args()
    args.out = args.out or GAINS_FILES[args.env]
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    gains: dict[str, dict[str, float]] = {}
    for scenario in args.scenarios:
        for n in args.sizes:
            start = time.perf_counter()
            gains[f"{scenario}-n{n}"], value = tune(scenario, n, args.trials, args.episodes, args.seed, args.env)
            print(f"{scenario} N={n}: objective {value:.2f} ({time.perf_counter() - start:.0f} s) "
                  f"{gains[f'{scenario}-n{n}']}", flush=True)
    header = ("# Gains of the predictive CACC teacher per setting (scripts/tune_teacher.py "
              f"--env {args.env} --trials {args.trials} --episodes {args.episodes} --seed {args.seed}).\n")
    args.out.write_text(header + yaml.safe_dump(gains, sort_keys=False))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
