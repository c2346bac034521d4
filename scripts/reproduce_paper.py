"""Reproduce the paper's Table I and Table II: train DAMARL and MADDPG, evaluate them and the
classical controllers on the same held-out seeds, write tables, figures and the shipped models.

    python scripts/reproduce_paper.py --budget 1.0 --seeds 0 1 2          # the paper: 1M platoon steps, 3 seeds
    python scripts/reproduce_paper.py --budget 0.05 --seeds 0 --sizes 5    # a reduced budget

``--budget`` scales the paper's 1M platoon steps per model. Runs go to ``--runs`` (one run folder
per algorithm, scenario, size and seed); a finished run is reused and an interrupted one resumed,
so the command can be re-run after a crash or with more seeds. Every model is evaluated on
``--episodes`` episodes with seeds from ``--eval-seed`` on, which no training or periodic
evaluation uses. Output (``--out``, default ``docs/results``): ``README.md`` (the tables, the
budget, wall-clock times), ``results.json``, ``table1.md``, ``table2.md``, ``curves_*.png``
(Fig. 3), ``episode_*.png`` (Fig. 4); with ``--ship``, the best seed's model of each setting as
``models/{algo}-{scenario}-n{N}.zip`` with its ``.yml`` config. Each run's model is its
``best_model.zip`` (the best periodic evaluation, on seeds disjoint from the held-out ones, as
SB3's ``EvalCallback`` selects it), else its final ``model.zip``.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from sb3_cacc.controllers import LinearController, OVMController
from sb3_cacc.evaluation import evaluate, record_episode
from sb3_cacc.loading import load_model
from sb3_cacc.plotting import _figure, _save, plot_episode
from sb3_cacc.run_config import load_train_config
from sb3_cacc.training import train

PAPER_STEPS = 1_000_000
LABELS = {"damarl": "DAMARL", "maddpg": "MADDPG", "ovm": "OVM (α=β=0.5)", "linear": "linear CACC"}
# SPEC §10: the paper's DAMARL and MADDPG numbers (τ = 0.5 s).
PAPER = {
    ("DAMARL", "catchup"): {"headway": 27.7, "velocity": 15.1, "collisions": 0, "R": {5: -16.0, 8: -36.6, 10: -43.4}},
    ("DAMARL", "slowdown"): {"headway": 21.9, "velocity": 18.8, "collisions": 3, "R": {5: -22.8, 8: -60.3, 10: -48.4}},
    ("MADDPG", "catchup"): {"headway": 25.7, "velocity": 15.3, "collisions": 27,
                            "R": {5: -20.1, 8: -636.2, 10: -414.2}},
    ("MADDPG", "slowdown"): {"headway": 20.7, "velocity": 21.7, "collisions": 50,
                             "R": {5: -39.1, 8: -488.4, 10: -608.5}},
}


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--budget", type=float, default=1.0, help="fraction of the paper's 1M platoon steps (default 1.0)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds (default 0 1 2)")
    p.add_argument("--scenarios", nargs="+", default=["catchup", "slowdown"], help="(default catchup slowdown)")
    p.add_argument("--sizes", type=int, nargs="+", default=[5, 8, 10], help="platoon sizes (default 5 8 10)")
    p.add_argument("--algos", nargs="+", default=["damarl", "maddpg"], help="learners (default damarl maddpg)")
    p.add_argument("--set", dest="overrides", nargs="*", default=[], metavar="KEY=VALUE",
                   help="train-config overrides for every run, e.g. learner.batch_size=64 (default: none)")
    p.add_argument("--episodes", type=int, default=50, help="evaluation episodes per model (default 50)")
    p.add_argument("--eval-seed", type=int, default=100_000, help="seed of evaluation episode 0 (default 100000)")
    p.add_argument("--runs", type=Path, default=Path("runs/reproduce"), help="run folders (default runs/reproduce)")
    p.add_argument("--out", type=Path, default=Path("docs/results"), help="tables and figures (default docs/results)")
    p.add_argument("--ship", type=Path, default=None, metavar="DIR",
                   help="copy each setting's best model to DIR, e.g. models (default: do not)")
    return p.parse_args()


def run_one(algo: str, scenario: str, n: int, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    """Train (or reuse / resume) one run and evaluate its final model."""
    timesteps = max(int(round(args.budget * PAPER_STEPS)), 1)
    overrides = dict(item.split("=", 1) for item in args.overrides)
    overrides.update({"env.scenario": scenario, "env.n_vehicles": str(n), "seed": str(seed),
                      "timesteps": str(timesteps)})
    cfg = load_train_config(algo, overrides=overrides)
    run_dir = args.runs / f"{algo}-{scenario}-n{n}-s{seed}"
    record = run_dir / "reproduce.json"
    status = json.loads((run_dir / "metadata.json").read_text()).get("status") if (run_dir / "metadata.json").exists() \
        else None
    if status != "finished" or not record.exists():
        start = time.perf_counter()
        train(cfg, out_dir=run_dir, resume=status in ("running", "interrupted"), force=status == "failed",
              command="scripts/reproduce_paper.py")
        seconds = time.perf_counter() - start
        record.write_text(json.dumps({"train_seconds": seconds, "timesteps": timesteps}))
    info = json.loads(record.read_text())
    # Model selection as SB3's EvalCallback does it: the best periodic evaluation (its own seeds,
    # disjoint from the held-out ones below), else the final model.
    model = run_dir / "best_model.zip" if (run_dir / "best_model.zip").exists() else run_dir / "model.zip"
    loaded = load_model(model)
    metrics = evaluate(loaded.policy, n_episodes=args.episodes, seed=args.eval_seed, **scoring_env(loaded))
    return {"method": LABELS[algo], "algo": algo, "scenario": scenario, "n": n, "seed": seed, "run": str(run_dir),
            "model": str(model),
            "train_seconds": info["train_seconds"], "timesteps": info["timesteps"], **_summary(metrics)}


def scoring_env(loaded: Any) -> dict[str, Any]:
    """The model's training env with the preset's own reward (the paper's weights)."""
    return loaded.default_settings().env_kwargs()


def _summary(metrics: dict[str, Any]) -> dict[str, Any]:
    keys = ("episodes", "collisions", "avg_headway", "avg_velocity", "mean_reward", "min_headway", "rms_acceleration")
    return {k: metrics[k] for k in keys}


def controllers(scenario: str, n: int, args: argparse.Namespace) -> list[dict[str, Any]]:
    out = []
    for name, ctrl in (("ovm", OVMController(0.5, 0.5)), ("linear", LinearController())):
        metrics = evaluate(ctrl, n_episodes=args.episodes, seed=args.eval_seed, scenario=scenario, n_vehicles=n,
                           delay=0.5)
        out.append({"method": LABELS[name], "algo": name, "scenario": scenario, "n": n, "seed": None,
                    **_summary(metrics)})
    return out


def _cell(values: list[float], fmt: str = "{:.1f}") -> str:
    if not values:
        return "–"
    mean = fmt.format(float(np.mean(values)))
    return mean if len(values) == 1 else f"{mean} ± {fmt.format(float(np.std(values)))}"


def tables(rows: list[dict[str, Any]], args: argparse.Namespace) -> tuple[str, str]:
    methods = list(dict.fromkeys(r["method"] for r in rows))
    size = 8 if 8 in args.sizes else args.sizes[0]
    t1 = [f"| N = {size}, τ = 0.5 s | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for scenario in args.scenarios:
        sel = {m: [r for r in rows if r["method"] == m and r["scenario"] == scenario and r["n"] == size]
               for m in methods}
        t1.append(f"| {scenario} avg headway / velocity | " + " | ".join(
            f"{_cell([r['avg_headway'] for r in sel[m]])} / {_cell([r['avg_velocity'] for r in sel[m]])}"
            for m in methods) + " |")
        t1.append(f"| {scenario} collisions (of {args.episodes}) | " + " | ".join(
            _cell([r["collisions"] for r in sel[m]]) for m in methods) + " |")
    t2 = ["| R̄ | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for scenario in args.scenarios:
        cells = []
        for m in methods:
            cells.append(" / ".join(_cell([r["mean_reward"] for r in rows if r["method"] == m
                                           and r["scenario"] == scenario and r["n"] == n]) for n in args.sizes))
        t2.append(f"| {scenario}, N = {' / '.join(map(str, args.sizes))} | " + " | ".join(cells) + " |")
    return "\n".join(t1), "\n".join(t2)


def curves(rows: list[dict[str, Any]], scenario: str, n: int, path: Path) -> Path | None:
    """Fig. 3: periodic-evaluation R̄ over platoon steps, mean over seeds, per learner."""
    fig, axes = _figure(1, size=(7.0, 4.0))
    ax, drawn = axes[0, 0], False
    for algo in dict.fromkeys(r["algo"] for r in rows if r.get("run")):
        series = []
        for r in rows:
            log = Path(r.get("run") or "") / "eval_log.csv"
            if r["algo"] == algo and r["scenario"] == scenario and r["n"] == n and log.exists():
                with log.open() as f:
                    series.append([(int(x["timesteps"]), float(x["mean_reward"])) for x in csv.DictReader(f)])
        series = [s for s in series if s]
        if not series:
            continue
        length = min(len(s) for s in series)
        steps = np.array([s[i][0] for i in range(length) for s in series[:1]])
        values = np.array([[s[i][1] for i in range(length)] for s in series])
        ax.plot(steps, values.mean(axis=0), label=LABELS[algo])
        if len(series) > 1:
            ax.fill_between(steps, values.min(axis=0), values.max(axis=0), alpha=0.2)
        drawn = True
    if not drawn:
        return None
    ax.set_xlabel("platoon steps")
    ax.set_ylabel("R̄ (evaluation)")
    ax.set_title(f"{scenario}, N = {n}, τ = 0.5 s")
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def best_runs(rows: list[dict[str, Any]]) -> dict[tuple[str, str, int], dict[str, Any]]:
    """Per (algo, scenario, N): the seed with the fewest collisions, then the best R̄."""
    best: dict[tuple[str, str, int], dict[str, Any]] = {}
    for r in rows:
        if not r.get("run"):
            continue
        key = (r["algo"], r["scenario"], r["n"])
        if key not in best or (r["collisions"], -r["mean_reward"]) < (best[key]["collisions"], -best[key]["mean_reward"]):
            best[key] = r
    return best


def main() -> None:
    args = parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    for scenario in args.scenarios:
        for n in args.sizes:
            for algo in args.algos:
                for seed in args.seeds:
                    rows.append(run_one(algo, scenario, n, seed, args))
                    r = rows[-1]
                    print(f"{r['method']} {scenario} N={n} seed {seed}: R̄ {r['mean_reward']:.1f}, "
                          f"collisions {r['collisions']}/{r['episodes']} ({r['train_seconds'] / 60:.1f} min)", flush=True)
            rows += controllers(scenario, n, args)
    table1, table2 = tables(rows, args)
    (args.out / "table1.md").write_text(table1 + "\n")
    (args.out / "table2.md").write_text(table2 + "\n")
    figures = []
    for scenario in args.scenarios:
        for n in args.sizes:
            path = curves(rows, scenario, n, args.out / f"curves_{scenario}_n{n}.png")
            if path:
                figures.append(path.name)
    best = best_runs(rows)
    for (algo, scenario, n), r in best.items():
        if n == (8 if 8 in args.sizes else args.sizes[0]):
            loaded = load_model(r["model"])
            trace = record_episode(loaded.policy, seed=args.eval_seed, **scoring_env(loaded))
            name = f"episode_{algo}_{scenario}_n{n}.png"
            plot_episode(trace, args.out / name, title=f"{LABELS[algo]}, {scenario}, N = {n} (seed {args.eval_seed})")
            figures.append(name)
        if args.ship:
            args.ship.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(r["model"], args.ship / f"{algo}-{scenario}-n{n}.zip")
            shutil.copyfile(Path(r["run"]) / "config.yml", args.ship / f"{algo}-{scenario}-n{n}.yml")
    (args.out / "results.json").write_text(json.dumps({"budget": args.budget, "seeds": args.seeds,
                                                       "episodes": args.episodes, "eval_seed": args.eval_seed,
                                                       "overrides": args.overrides, "rows": rows}, indent=1))
    hours = sum(r.get("train_seconds", 0.0) for r in rows) / 3600
    (args.out / "README.md").write_text(results_page(args, table1, table2, figures, rows, hours))
    print("\n" + table1 + "\n\n" + table2)
    print(f"\ntraining wall clock: {hours:.2f} h in all; figures: {', '.join(figures)}")


def results_page(args: argparse.Namespace, table1: str, table2: str, figures: list[str], rows: list[dict[str, Any]],
                 hours: float) -> str:
    """The generated part of the results page: command, budget, tables, times, figures."""
    command = " ".join(["python scripts/reproduce_paper.py", f"--budget {args.budget:g}",
                        "--seeds " + " ".join(map(str, args.seeds)), "--scenarios " + " ".join(args.scenarios),
                        "--sizes " + " ".join(map(str, args.sizes)), "--algos " + " ".join(args.algos),
                        *(["--set " + " ".join(args.overrides)] if args.overrides else []),
                        f"--episodes {args.episodes}", f"--eval-seed {args.eval_seed}"])
    times = "\n".join(f"| {r['method']} | {r['scenario']} | {r['n']} | {r['seed']} | {r['timesteps']:,} | "
                      f"{r['train_seconds'] / 60:.1f} |" for r in rows if r.get("run"))
    paper = "\n".join(f"| {m} | {sc} | {v['headway']} / {v['velocity']} | {v['collisions']} | "
                      + " / ".join(str(v["R"][n]) for n in (5, 8, 10)) + " |" for (m, sc), v in PAPER.items())
    return f"""# Results (generated by scripts/reproduce_paper.py)

```bash
{command}
```

Budget: {args.budget:g} × the paper's 1M platoon steps per model, seeds {args.seeds}; every model and
controller evaluated on {args.episodes} episodes with seeds {args.eval_seed} … {args.eval_seed + args.episodes - 1}
(never used in training), τ = 0.5 s, `liu2024`. Mean ± standard deviation over seeds.

## Table I

{table1}

## Table II

{table2}

## The paper's numbers (SPEC §10)

| method | scenario | avg headway / velocity | collisions | R̄, N = 5 / 8 / 10 |
|---|---|---|---|---|
{paper}

## Training wall clock on this machine ({hours:.2f} h in all)

| method | scenario | N | seed | platoon steps | minutes |
|---|---|---|---|---|---|
{times}

## Figures

""" + "\n".join(f"![{f}]({f})" for f in figures) + "\n"


if __name__ == "__main__":
    main()
