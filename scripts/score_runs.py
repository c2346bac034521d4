"""Score finished run folders against the setting's classical bar, as the results page does.

    python scripts/score_runs.py runs/exp/RUN [RUN ...]                 # a table row per run
    python scripts/score_runs.py runs/exp/P8-* --json runs/scores.jsonl  # and one JSON line per run

Each run's tested model is chosen as ``scripts/reproduce_paper.py`` chooses it: the best of
``best_model.zip``, every kept checkpoint and ``model.zip`` on ``--val-episodes`` validation
episodes (seeds 1000000+; fewest collisions, then R̄). It is then evaluated on ``--episodes`` test
episodes (seeds 100000+, the page's) and paired per episode with the bar, the tuned
delay-compensating controller (``predictive_tuned``, gains from ``scripts/controller_gains.yaml``)
on the same episodes. Evaluations are cached in ``--eval-cache`` (shared with the page), so a
re-run only evaluates what is new. The row: test R̄ and collisions, the paired gap to the bar with
its 95 % half-width, speed amplification, last-10-s gap error and the chosen model.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parent
sys.path.insert(0, str(SCRIPTS))

import reproduce_paper as page  # noqa: E402  (the page's own selection, cache and pairing)

from sb3_cacc.utils import set_torch_threads  # noqa: E402


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", type=Path, nargs="+", help="run folders (sb3_cacc train --out)")
    p.add_argument("--episodes", type=int, default=500, help="test episodes (default 500)")
    p.add_argument("--eval-seed", type=int, default=100_000, help="seed of test episode 0 (default 100000)")
    p.add_argument("--val-episodes", type=int, default=50, help="validation episodes per candidate (default 50)")
    p.add_argument("--val-seed", type=int, default=1_000_000, help="seed of validation episode 0 (default 1000000)")
    p.add_argument("--eval-cache", type=Path, default=Path("runs/reproduce/evaluations"),
                   help="evaluation cache, shared with reproduce_paper.py (default runs/reproduce/evaluations)")
    p.add_argument("--controller-gains", type=Path, default=SCRIPTS / "controller_gains.yaml",
                   help="the tuned controllers' gains (default scripts/controller_gains.yaml)")
    p.add_argument("--actor", choices=["online", "target"], default="online",
                   help="evaluate the actor (default) or its Polyak-averaged target copy (a probe: "
                        "docs/experiments.md P9)")
    p.add_argument("--eval-n", type=int, default=None, metavar="M",
                   help="choose and test on platoons of M vehicles instead of the run's own size (one shared "
                        "policy acts on any size: the size transfer, docs/experiments.md P12)")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="append one JSON line per run")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    args = p.parse_args(argv)
    args.select, args.teacher_gains = "validation", SCRIPTS / "teacher_gains.yaml"  # read by controller_specs
    return args


def bar_row(scenario: str, n: int, args: argparse.Namespace) -> dict:
    """The tuned predictive controller's metrics on the test episodes (the setting's bar)."""
    for name, ctrl, env, _ in page.controller_specs(scenario, n, args):
        if name == "predictive_tuned":
            return page.cached_evaluation({"controller": repr(ctrl)}, ctrl, env, args)
    raise SystemExit(f"error: no predictive_tuned gains for {scenario} N={n} in {args.controller_gains}")


def load(path: Path, args: argparse.Namespace) -> tuple[object, dict, dict]:
    """The page's :func:`reproduce_paper.load_for_scoring`, with the actor replaced by the target
    actor (``--actor target``, its own cache key) and the platoon size by ``--eval-n``."""
    loaded, env, key = page.load_for_scoring(path)
    if args.actor == "target":
        policy = getattr(loaded.policy, "policy", loaded.policy)  # a weights-only load wraps the policy
        policy.actor.load_state_dict(policy.actor_target.state_dict())
        key["actor"] = "target"
    if args.eval_n is not None:
        env["n_vehicles"] = args.eval_n
    return loaded, env, key


def score(run: Path, args: argparse.Namespace) -> dict:
    if not any((run / name).exists() for name in ("best_model.zip", "model.zip")) \
            and not any((run / "checkpoints").glob("model_*_steps.zip")):
        raise SystemExit(f"error: {run} holds no model.zip, best_model.zip or checkpoint: is it a run folder?")
    model, validation = page.select_model(run, args, load=functools.partial(load, args=args))
    assert model is not None and validation is not None  # args.select is "validation"
    loaded, env, key = load(model, args)
    test = page.cached_evaluation(key, loaded.policy, env, args)
    bar = bar_row(env["scenario"], env["n_vehicles"], args)
    gap, half = page.paired_gap(test, bar)
    trained_n = loaded.default_settings().env_kwargs()["n_vehicles"]
    return {"run": str(run), "model": model.name, "trained_n": trained_n, "scenario": env["scenario"],
            "n": env["n_vehicles"],
            "actor": args.actor, "val_episodes": args.val_episodes, "validation_reward": validation["mean_reward"],
            "mean_reward": test["mean_reward"], "collisions": test["collisions"], "episodes": test["episodes"],
            "bar_reward": bar["mean_reward"], "gap": gap, "gap_ci95": half,
            "speed_amplification": test["speed_amplification"], "gap_error_last10": test["gap_error_last10"],
            "min_headway": test["min_headway"]}


def main() -> None:
    args = parse_args()
    set_torch_threads(args.threads)
    print("| run | model | test R̄ (coll.) | bar | gap ± 95 % | amp. | last-10-s gap error | min headway |")
    print("|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        r = score(run, args)
        amp = "–" if r["speed_amplification"] is None else f"{r['speed_amplification']:.2f}"
        err = "–" if r["gap_error_last10"] is None else f"{r['gap_error_last10']:.2f} m"
        name = run.name if args.eval_n is None else f"{run.name} on N = {args.eval_n}"
        print(f"| {name} | {r['model']} | {r['mean_reward']:.2f} ({r['collisions']}/{r['episodes']}) | "
              f"{r['bar_reward']:.2f} | {r['gap']:+.2f} ± {r['gap_ci95']:.2f} | {amp} | {err} | "
              f"{r['min_headway']:.1f} m |", flush=True)
        if args.json is not None:
            with args.json.open("a") as f:
                f.write(json.dumps(r) + "\n")


if __name__ == "__main__":
    main()
