"""Tune the classical rows of the results page per setting (``predictive_tuned``, ``linear_tuned``).

    python scripts/tune_controllers.py                                  # both rows, six settings
    python scripts/tune_controllers.py --controllers predictive_tuned --scenarios catchup --sizes 5
    python scripts/tune_controllers.py --storage postgresql://user@host/db   # share the studies

Each study tunes ``k_p, k_d, k_a, k_v`` of the delay-compensating law with Optuna
(:mod:`sb3_cacc.tuning.controllers`) on ``--episodes`` training episodes from ``--seed`` (never the
page's validation or test seeds). Run the same command in several processes against one
``--storage`` to share the studies (each keeps its global budget of ``--trials``); a finished study
is read back, not re-run. Writes ``--out`` (default ``scripts/controller_gains.yaml``): per row and
setting the gains, the objective, the trials, the tuning episodes and ``tuning_platoon_steps``,
which ``scripts/reproduce_paper.py`` copies into ``results.json``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import optuna
import yaml

from sb3_cacc.tuning.controllers import TUNED_CONTROLLERS, ControllerTuning, tune_controller
from sb3_cacc.utils import atomic_write_text

DEFAULT_OUT = Path(__file__).with_name("controller_gains.yaml")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controllers", nargs="+", choices=sorted(TUNED_CONTROLLERS), default=list(TUNED_CONTROLLERS))
    p.add_argument("--scenarios", nargs="+", default=["catchup", "slowdown"])
    p.add_argument("--sizes", type=int, nargs="+", default=[5, 8, 10])
    p.add_argument("--trials", type=int, default=200, help="completed trials per study (default 200)")
    p.add_argument("--episodes", type=int, default=100, help="tuning episodes per trial (default 100)")
    p.add_argument("--seed", type=int, default=5000, help="seed of tuning episode 0 (default 5000)")
    p.add_argument("--storage", default="runs/tune_controllers/studies.journal",
                   help="journal file or SQLAlchemy URL of the studies (default runs/tune_controllers/studies.journal)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"gains file (default {DEFAULT_OUT.name})")
    args = p.parse_args()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    old = yaml.safe_load(args.out.read_text()) if args.out.exists() else None
    table: dict[str, dict[str, dict]] = old or {}
    for controller in args.controllers:
        for scenario in args.scenarios:
            for n in args.sizes:
                start = time.perf_counter()
                tuning = ControllerTuning(controller, scenario, n, args.trials, args.episodes, args.seed)
                result = tune_controller(tuning, args.storage)
                table.setdefault(controller, {})[f"{scenario}-n{n}"] = result
                print(f"{controller} {scenario} N={n}: objective {result['objective']:.2f} "
                      f"({time.perf_counter() - start:.0f} s, {result['trials']} trials) {result['gains']}", flush=True)
                # after every study, so an interrupted run keeps what it finished
                header = ("# Tuned classical controllers per setting: scripts/tune_controllers.py "
                          f"--trials {args.trials} --episodes {args.episodes} --seed {args.seed}\n")
                atomic_write_text(args.out, header + yaml.safe_dump(table, sort_keys=False))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
