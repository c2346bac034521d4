"""Time to quality of the default DAMARL config, from scratch (issue 11's benchmark).

    python scripts/bench_learning.py                       # catchup N = 5, seeds 0 1 2, 200k platoon steps each
    python scripts/bench_learning.py --seeds 0 --timesteps 50000 --runs runs/bench_small
    python scripts/bench_learning.py --set learner.compile_updates=true --runs runs/bench_compiled

Trains ``sb3_cacc train --algo damarl`` with the shipped default config (only the setting, the
seed, the length and the evaluation schedule are set here) into one run folder per seed under
``--runs``; an existing run folder is resumed, a finished one reused, so the command can be re-run
after an interruption. Then it prints, per seed, the learning curve (the periodic evaluation: 10
episodes every ``--eval-freq`` platoon steps), the wall-clock time, and the held-out test of the
run's ``best_model.zip`` (the periodic evaluation's choice, as SB3's ``EvalCallback`` makes it) on
``--episodes`` episodes with seeds from ``--eval-seed`` (disjoint from training and from the
periodic evaluation). The bar: 0 collisions and R̄ at least ``--target`` for at least
``--need`` of the seeds. A benchmark, not a test: it takes 15-40 minutes per seed on 2 cores.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from sb3_cacc.evaluation import evaluate
from sb3_cacc.loading import load_model
from sb3_cacc.run_config import load_train_config
from sb3_cacc.training import train


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="catchup")
    p.add_argument("--n-vehicles", type=int, default=5)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--timesteps", type=int, default=200_000, help="platoon steps per seed (default 200000)")
    p.add_argument("--eval-freq", type=int, default=10_000, help="platoon steps between evaluations (default 10000)")
    p.add_argument("--episodes", type=int, default=50, help="held-out test episodes (default 50)")
    p.add_argument("--eval-seed", type=int, default=100_000, help="seed of held-out episode 0 (default 100000)")
    p.add_argument("--target", type=float, default=-16.0, help="R̄ bar (default -16.0, the paper's DAMARL)")
    p.add_argument("--need", type=int, default=2, help="seeds that must pass (default 2)")
    p.add_argument("--runs", type=Path, default=Path("runs/bench_learning"),
                   help="run folders (default runs/bench_learning)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per run (default 1)")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="more config overrides, as sb3_cacc train --set (e.g. learner.compile_updates=true)")
    return p.parse_args()


def run_seed(args: argparse.Namespace, seed: int) -> Path:
    run = args.runs / f"{args.scenario}-n{args.n_vehicles}-s{seed}"
    cfg = load_train_config("damarl", overrides={
        "env.scenario": args.scenario, "env.n_vehicles": args.n_vehicles, "seed": seed, "timesteps": args.timesteps,
        "eval_freq": args.eval_freq, "eval_episodes": 10, "checkpoint_freq": 20_000, "final_eval_episodes": 0,
        **dict(item.split("=", 1) for item in args.set)})
    meta = run / "metadata.json"
    status = json.loads(meta.read_text()).get("status") if meta.exists() else None
    if status != "finished":
        train(cfg, out_dir=run, resume=status in ("running", "interrupted"), force=status == "failed",
              command="scripts/bench_learning.py")
    return run


def main() -> None:
    args = parse_args()
    import torch

    torch.set_num_threads(args.threads)
    passed = 0
    for seed in args.seeds:
        run = run_seed(args, seed)
        with open(run / "eval_log.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        print(f"\n## seed {seed} ({run})\n\n"
              "| platoon steps | R̄ (10 episodes) | collisions | wall clock (min) |\n|---|---|---|---|")
        for r in rows:
            print(f"| {int(r['timesteps']):,} | {float(r['mean_reward']):.1f} | {r['collisions']}/{r['episodes']} | "
                  f"{float(r['wall_time']) / 60:.1f} |")
        loaded = load_model(run / "best_model.zip")
        m = evaluate(loaded.policy, n_episodes=args.episodes, seed=args.eval_seed,
                     **loaded.default_settings().env_kwargs())
        best = max(rows, key=lambda r: float(r["mean_reward"]))
        ok = m["collisions"] == 0 and m["mean_reward"] >= args.target
        passed += ok
        print(f"\nbest_model.zip (chosen at {int(best['timesteps']):,} platoon steps, "
              f"{float(best['wall_time']) / 60:.1f} min): held-out {m['collisions']}/{m['episodes']} collisions, "
              f"R̄ {m['mean_reward']:.2f} -> {'PASS' if ok else 'FAIL'} (bar: 0 collisions, R̄ >= {args.target})")
    verdict = "PASS" if passed >= args.need else "FAIL"
    print(f"\n{passed}/{len(args.seeds)} seeds reach the bar within {args.timesteps:,} platoon steps "
          f"(need {args.need}): {verdict}")


if __name__ == "__main__":
    main()
