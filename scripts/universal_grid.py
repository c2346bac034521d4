"""The universal model against the per-setting models on a grid of platoon size × delay
(issue 14's results section): a markdown table, a JSON file and a heatmap figure.

    python scripts/universal_grid.py --model models/damarl-universal.zip \
        --json docs/results/universal_grid.json --figure docs/results/universal_grid.png

For each scenario, size N and action delay τ of the grid the universal model runs ``--episodes``
held-out episodes (seeds ``--seed`` on); two more columns per size add heterogeneous per-vehicle
delays (drawn once per size from ``--hetero-range``, seeded) and sensor + V2V delays on top of
τ = 0.5 s. The per-setting models (``models/damarl-{scenario}-n{N}.zip``) run at their own
setting (τ = 0.5 s) and at every grid delay they can run at (none other: their observation width
is fixed by their delay). The bar of the issue is checked at the end: no collision for N in
4..16, τ in [0.1, 1.0] s and the heterogeneous delays, and R̄ within 10 % of each per-setting
model's at its own setting.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from sb3_cacc.evaluation import evaluate
from sb3_cacc.loading import load_model

MODELS = Path(__file__).resolve().parents[1] / "models"
PAPER_SETTINGS = [(s, n) for s in ("catchup", "slowdown") for n in (5, 8, 10)]
KEYS = ("collisions", "episodes", "mean_reward", "avg_headway", "avg_velocity", "min_headway")


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x]


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, default=MODELS / "damarl-universal.zip", help="the universal model")
    p.add_argument("--per-setting", type=Path, default=MODELS, metavar="DIR",
                   help="folder of damarl-{scenario}-n{N}.zip (default: models)")
    p.add_argument("--sizes", type=lambda t: [int(x) for x in t.split(",")], default=[3, 4, 5, 8, 10, 12, 16, 20],
                   help="platoon sizes (default: 3,4,5,8,10,12,16,20; 20 is outside the recipe's 3..16)")
    p.add_argument("--delays", type=_floats, default=[0.0, 0.1, 0.3, 0.5, 0.8, 1.0, 1.2, 1.5],
                   help="action delays in s (default: 0 ... 1.5; above 1.0 is outside the recipe's range)")
    p.add_argument("--scenarios", nargs="+", default=["catchup", "slowdown"])
    p.add_argument("--hetero-range", type=_floats, default=[0.1, 1.0], help="per-vehicle delays drawn from [low, high]")
    p.add_argument("--sensor-comm", type=_floats, default=[0.1, 0.2],
                   help="sensor and V2V delays (s) of the extra column, on top of 0.5 s action delay")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=100_000, help="seed of episode 0 (default: the held-out 100000)")
    p.add_argument("--json", type=Path, default=None, help="write every cell here")
    p.add_argument("--figure", type=Path, default=None, help="write the heatmaps here (PNG)")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="extra env settings for every cell, e.g. horizon=100 (smoke runs only)")
    return p.parse_args()


def _extra(args: argparse.Namespace) -> dict[str, Any]:
    from sb3_cacc.run_config import parse_value

    return {k: parse_value(v) for k, v in (item.split("=", 1) for item in args.set)}


def _cell(label: str, scenario: str, n: int, delay: Any, column: str, metrics: dict[str, Any]) -> dict[str, Any]:
    return {"label": label, "scenario": scenario, "n_vehicles": n, "delay": delay, "column": column,
            **{k: metrics[k] for k in KEYS}}


def _run(policy: Any, settings: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    return evaluate(policy, n_episodes=args.episodes, seed=args.seed, n_platoons=min(args.episodes, 50),
                    **settings, **_extra(args))


def grid(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Every cell: the universal model on the grid, the per-setting models at their settings."""
    universal = load_model(args.model)
    base = universal.default_settings()
    max_delay = base.max_delay or 0.0
    cells, rng = [], np.random.default_rng(args.seed)
    for scenario in args.scenarios:
        for n in args.sizes:
            for delay in args.delays:
                if delay > max_delay + 1e-9:
                    continue
                kw = dict(base.env_kwargs(), scenario=scenario, n_vehicles=n, delay=delay)
                cells.append(_cell("universal", scenario, n, delay, f"{delay:g}", _run(universal.policy, kw, args)))
            hetero = [round(float(x), 1) for x in rng.uniform(*args.hetero_range, n)]
            kw = dict(base.env_kwargs(), scenario=scenario, n_vehicles=n, delay=hetero)
            cells.append(_cell("universal", scenario, n, hetero, "hetero", _run(universal.policy, kw, args)))
            sensor, comm = args.sensor_comm
            kw = dict(base.env_kwargs(), scenario=scenario, n_vehicles=n, delay=0.5, sensor_delay=sensor,
                      comm_delay=comm)
            cells.append(_cell("universal", scenario, n, 0.5, f"0.5+s{sensor:g}+c{comm:g}",
                               _run(universal.policy, kw, args)))
            print(f"universal {scenario} N={n}: done ({time.strftime('%H:%M:%S')})", flush=True)
    for scenario, n in PAPER_SETTINGS:
        path = args.per_setting / f"damarl-{scenario}-n{n}.zip"
        if scenario not in args.scenarios or not path.is_file():
            continue
        model = load_model(path)
        kw = model.default_settings().env_kwargs()
        cells.append(_cell(f"damarl-{scenario}-n{n}", scenario, n, kw.get("delay"), "own",
                           _run(model.policy, kw, args)))
        ukw = dict(base.env_kwargs(), scenario=scenario, n_vehicles=n, delay=kw.get("delay"),
                   sensor_delay=kw.get("sensor_delay", 0.0), comm_delay=kw.get("comm_delay", 0.0))
        cells.append(_cell("universal", scenario, n, kw.get("delay"), "own setting", _run(universal.policy, ukw, args)))
    return cells


def report(cells: list[dict[str, Any]], args: argparse.Namespace) -> str:
    """Markdown: one table per scenario (rows N, columns delay: R̄ and collisions), the bar check."""
    lines = []
    for scenario in args.scenarios:
        mine = [c for c in cells
                if c["label"] == "universal" and c["scenario"] == scenario and c["column"] != "own setting"]
        columns = list(dict.fromkeys(c["column"] for c in mine))
        lines += [f"\n**{scenario}**: universal model, R̄ (collisions / {args.episodes})\n",
                  "| N | " + " | ".join(f"τ = {c} s" if c[0].isdigit() and "+" not in c else c for c in columns) + " |",
                  "|---:|" + "---:|" * len(columns)]
        for n in args.sizes:
            row = {c["column"]: c for c in mine if c["n_vehicles"] == n}
            lines.append(f"| {n} | " + " | ".join(
                f"{row[c]['mean_reward']:.1f} ({row[c]['collisions']})" if c in row else "–" for c in columns) + " |")
    lines += ["\n| setting | per-setting R̄ (coll.) | universal R̄ (coll.) | within 10 % |", "|---|---:|---:|:---:|"]
    for scenario, n in PAPER_SETTINGS:
        own = next((c for c in cells if c["label"] == f"damarl-{scenario}-n{n}"), None)
        uni = next((c for c in cells if c["label"] == "universal" and c["column"] == "own setting"
                    and c["scenario"] == scenario and c["n_vehicles"] == n), None)
        if own and uni:
            ok = uni["mean_reward"] >= own["mean_reward"] - 0.1 * abs(own["mean_reward"])
            lines.append(f"| {scenario}, N = {n} | {own['mean_reward']:.1f} ({own['collisions']}) | "
                         f"{uni['mean_reward']:.1f} ({uni['collisions']}) | {'yes' if ok else 'NO'} |")
    bar = [c for c in cells
           if c["label"] == "universal" and c["column"] != "own setting" and 4 <= c["n_vehicles"] <= 16
           and (c["column"] == "hetero" or (isinstance(c["delay"], float) and 0.1 - 1e-9 <= c["delay"] <= 1.0 + 1e-9))]
    crashed = [c for c in bar if c["collisions"]]
    lines.append(f"\nNo-collision bar (N in 4..16, τ in [0.1, 1.0] s and heterogeneous): {len(bar) - len(crashed)} of "
                 f"{len(bar)} cells collision-free" + ("" if not crashed else ": collisions at " + ", ".join(
                     f"{c['scenario']} N={c['n_vehicles']} {c['column']}" for c in crashed)))
    return "\n".join(lines)


def main() -> None:
    args = parse_args()
    start = time.perf_counter()
    cells = grid(args)
    print(report(cells, args))
    print(f"\n({time.perf_counter() - start:.0f} s, {args.episodes} episodes per cell, seeds {args.seed}..)")
    if args.json:
        args.json.write_text(json.dumps({"episodes": args.episodes, "seed": args.seed, "cells": cells}, indent=1))
    if args.figure:
        from sb3_cacc.plotting import plot_delay_grid

        plot_delay_grid([c for c in cells if c["label"] == "universal" and isinstance(c["delay"], float)
                         and c["column"][0].isdigit() and "+" not in c["column"]], args.figure,
                        title=f"{args.model.name}: R̄ by platoon size and delay")


if __name__ == "__main__":
    main()
