"""Reproduce the paper's Table I and Table II: train DAMARL and MADDPG, evaluate them and the
classical controllers on the same held-out seeds, write tables, figures and the shipped models.

    python scripts/reproduce_paper.py --budget 1.0 --seeds 0 1 2          # the paper: 1M platoon steps, 3 seeds
    python scripts/reproduce_paper.py --budget 0.05 --seeds 0 --sizes 5    # a reduced budget

Each learner trains with its recipe, ``scripts/recipes/{algo}.yaml`` merged over the package's
default config: DAMARL and MADDPG train from scratch with the package's defaults (docs/learner.md,
"Learning from scratch"); ``damarl_ws`` / ``maddpg_ws`` warm-start from the delay-compensating
CACC controller with the gains ``scripts/tune_teacher.py`` found for the setting
(``scripts/teacher_gains.yaml``) and keep it as a regulariser (:mod:`sb3_cacc.warm_start`).
``--previous results.json ...`` takes the rows of learners not trained in this invocation from
earlier pages (same held-out seeds; a learner's rows of a setting from the last file that has
them), so one learner can be regenerated without retraining the others, and ``--algos`` with no
name rebuilds the page from such files alone (with ``--keep-figures`` when the older runs'
folders are gone). Their trained runs' rows are shown apart; their shipped models' rows measured
on this invocation's test episodes join its tables, as if the models were given to ``--models``
(whose files may be gone: ``docs/results/previous/damarl-warmstart.json``).
``--budget`` scales the paper's 1M platoon steps per model. Runs go to ``--runs`` (one run folder
per algorithm, scenario, size and seed); a finished run is reused and an interrupted one resumed,
so the command can be re-run after a crash or with more seeds. Every model is evaluated on
``--episodes`` episodes with seeds from ``--eval-seed`` on, which no training or periodic
evaluation uses. Output (``--out``, default ``docs/results``): ``README.md`` (the tables, the
budget, wall-clock times), ``results.json``, ``table1.md``, ``table2.md``, ``curves_*.png``
(Fig. 3), ``episode_*.png`` (Fig. 4); with ``--ship``, the best seed's model of each setting as
``models/{algo}-{scenario}-n{N}.zip`` with its ``.yml`` config (``--ship-best``: the best from-scratch
run of each setting among all learners, as ``best-{scenario}-n{N}.zip``; seeds are ranked on the
validation episodes). ``--algos ALGO@SCENARIO:N,N`` trains a learner on those settings only, so
per-setting recipes are one grid. Each run's tested model is the
best of its saved models (``best_model.zip``, the kept checkpoints, ``model.zip``) on 50
validation episodes (seeds 1000000+, disjoint from the held-out ones); ``--select best`` takes
``best_model.zip`` (the periodic evaluation's choice, as SB3's ``EvalCallback`` makes it).

The grid on many workers (docs/cli.md, "The paper's grid on many workers"): ``--print-commands``
prints it as one re-runnable ``sb3_cacc train ... --out RUN --resume-if-exists`` command per cell
(a SLURM job array, GNU parallel); ``--worker --storage PATH|URL`` trains the cells it claims from
one Optuna study shared with any number of workers (a journal file on one machine, PostgreSQL for
many; a killed worker's cell is resumed by another; :mod:`sb3_cacc.tuning.grid`), ``--workers K``
starts K of them on this machine; ``--status`` says how far the grid is (each cell's state and platoon
steps). Either way the same flags with ``--no-train`` then evaluate the
finished cells and build the page (a cell without a finished run is left out, and named).
"""

from __future__ import annotations

import argparse
import csv
import functools
import hashlib
import json
import os
import platform
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

import yaml

from sb3_cacc import __version__
from sb3_cacc.controllers import LinearController, OVMController, PredictiveController
from sb3_cacc.evaluation import evaluate, record_episode
from sb3_cacc.optimal_control import LQRController, MPCController
from sb3_cacc.loading import load_model
from sb3_cacc.plotting import _figure, _save, plot_episode
from sb3_cacc.registry import LEARNERS
from sb3_cacc.run_config import load_train_config, read_yaml
from sb3_cacc.run_folder import checkpoint_file_steps, checkpoint_steps, continuation
from sb3_cacc.training import train
from sb3_cacc.utils import process_exists, set_torch_threads

PAPER_STEPS = 1_000_000
LABELS = {**{name: spec.label for name, spec in LEARNERS.items()},  # every --algo (sb3_cacc.registry)
          "maddpg_ws": "MADDPG (warm start)", "damarl_ws": "DAMARL (warm start)", "ovm": "OVM (α=β=0.5)",
          "linear": "linear CACC", "linear_tuned": "linear CACC, tuned", "predictive": "predictive CACC (teacher)",
          "predictive_tuned": "predictive CACC, tuned", "lqr": "LQR (reference)", "mpc": "MPC (reference)",
          "mpc_preview": "MPC + leader preview (reference)", "damarl_universal": "DAMARL (universal model)",
          "damarl_gains": "DAMARL-gains (ours: predictive gain action)",
          "damarl_gains_norm": "DAMARL-gains, normalised critic (ours)",
          "damarl_gains_closing": "DAMARL-gains, closing box (ours)",
          "damarl_gains_closing_large": "DAMARL-gains, closing box, TD3 smoothing (ours)",
          "damarl_gains_slow_actor": "DAMARL-gains, slower actor (ours)",
          "damarl_gains_closing_large_slow_actor": "DAMARL-gains, TD3 smoothing, slower actor (ours)"}
SCRIPTS = Path(__file__).resolve().parent
# docs/spec.md §10.3: the paper's numbers (τ = 0.5 s).
PAPER = {
    ("DAMARL", "catchup"): {"headway": 27.7, "velocity": 15.1, "collisions": 0, "R": {5: -16.0, 8: -36.6, 10: -43.4}},
    ("DAMARL", "slowdown"): {"headway": 21.9, "velocity": 18.8, "collisions": 3, "R": {5: -22.8, 8: -60.3, 10: -48.4}},
    ("MADDPG", "catchup"): {"headway": 25.7, "velocity": 15.3, "collisions": 27,
                            "R": {5: -20.1, 8: -636.2, 10: -414.2}},
    ("MADDPG", "slowdown"): {"headway": 20.7, "velocity": 21.7, "collisions": 50,
                             "R": {5: -39.1, 8: -488.4, 10: -608.5}},
    ("ConseNet", "catchup"): {"headway": 27.3, "velocity": 15.5, "collisions": 0,
                              "R": {5: -13.4, 8: -30.9, 10: -390.1}},
    ("ConseNet", "slowdown"): {"headway": 21.5, "velocity": 19.1, "collisions": 12,
                               "R": {5: -23.7, 8: -142.7, 10: -132.1}},
    ("NeurComm", "catchup"): {"headway": 27.2, "velocity": 16.8, "collisions": 50,
                              "R": {5: -14.8, 8: -667.8, 10: -506.5}},
    ("NeurComm", "slowdown"): {"headway": 23.8, "velocity": 25.3, "collisions": 50,
                               "R": {5: -38.7, 8: -750.8, 10: -1149.6}},
}


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--budget", type=float, default=1.0, help="fraction of the paper's 1M platoon steps (default 1.0)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds (default 0 1 2)")
    p.add_argument("--scenarios", nargs="+", default=["catchup", "slowdown"], help="(default catchup slowdown)")
    p.add_argument("--sizes", type=int, nargs="+", default=[5, 8, 10], help="platoon sizes (default 5 8 10)")
    p.add_argument("--algos", nargs="*", default=["damarl", "maddpg"], metavar="ALGO[@SCENARIO[:N,...]]",
                   help="learners: recipe names in --recipes (default damarl maddpg; also maddpg_ws, consenet, "
                        "neurcomm, ia2c: the package configs when no recipe file); ALGO@SCENARIO or "
                        "ALGO@SCENARIO:N,N trains that learner on those settings of the grid only (a learner may be "
                        "named more than once: damarl_gains_closing@slowdown:5 "
                        "damarl_gains_closing_large@slowdown:8,10)")
    p.add_argument("--set", dest="overrides", nargs="*", default=[], metavar="KEY=VALUE",
                   help="train-config overrides for every run, e.g. learner.batch_size=64 (default: none)")
    p.add_argument("--eval-freq", type=int, default=10_000,
                   help="platoon steps between periodic evaluations, the learning curves' points (default 10000)")
    p.add_argument("--previous", type=Path, nargs="+", default=[], metavar="RESULTS_JSON",
                   help="rows of learners not in --algos from earlier results.json files; a learner's rows of a "
                        "setting come from the last file that has them: trained runs' rows are shown apart, shipped "
                        "models' rows measured on these --episodes / --eval-seed join the tables (learners not in "
                        "--models) (default: none)")
    p.add_argument("--early-budget", type=float, default=None, metavar="FRACTION",
                   help="also test each trained run's model chosen on validation among its checkpoints up to "
                        "FRACTION × 1M platoon steps (the same runs at a smaller budget, e.g. 0.2 beside --budget 1: "
                        "the page then says where the longer training changes the picture; default: off)")
    p.add_argument("--no-train", action="store_true",
                   help="use finished run folders only: skip (and leave out) every run that is missing or unfinished; "
                        "the left-out cells are named at the end and on the page")
    p.add_argument("--select", choices=["validation", "best"], default="validation",
                   help="which saved model of a run is tested: the best on validation episodes among best_model.zip, "
                        "the kept checkpoints and model.zip (default), or best_model.zip alone")
    p.add_argument("--val-episodes", type=int, default=50,
                   help="validation episodes for --select validation (default 50)")
    p.add_argument("--val-seed", type=int, default=1_000_000,
                   help="seed of validation episode 0 (default 1000000, disjoint from --eval-seed's)")
    p.add_argument("--episodes", type=int, default=500,
                   help="test episodes per model and controller (default 500; the protocol of docs/spec.md §10.1 "
                        "for our claims)")
    p.add_argument("--paper-episodes", type=int, default=50,
                   help="the first this many test episodes are also reported alone, the paper's protocol (default 50)")
    p.add_argument("--models", nargs="+", default=[], metavar="DIR|ALGO=DIR|ALGO=FILE",
                   help="shipped models to evaluate as learner rows: DIR's {algo}-{scenario}-n{N}.zip, ALGO=DIR's "
                        "files of that learner, or ALGO=FILE.zip one model for every setting (default: none)")
    p.add_argument("--controller-gains", type=Path, default=SCRIPTS / "controller_gains.yaml",
                   help="tuned classical rows per setting, from scripts/tune_controllers.py "
                        "(default scripts/controller_gains.yaml)")
    p.add_argument("--eval-seed", type=int, default=100_000, help="seed of evaluation episode 0 (default 100000)")
    p.add_argument("--runs", type=Path, default=Path("runs/reproduce"), help="run folders (default runs/reproduce)")
    p.add_argument("--eval-cache", type=Path, default=Path("runs/reproduce/evaluations"),
                   help="where test evaluations are kept by what was evaluated, so a rebuilt page re-runs none "
                        "(default runs/reproduce/evaluations; delete it after changing the simulator or a controller)")
    p.add_argument("--out", type=Path, default=Path("docs/results"), help="tables and figures (default docs/results)")
    p.add_argument("--recipes", type=Path, default=SCRIPTS / "recipes",
                   help="folder of {algo}.yaml recipes (default scripts/recipes; a missing file: the package defaults)")
    p.add_argument("--teacher-gains", type=Path, default=SCRIPTS / "teacher_gains.yaml",
                   help="teacher gains per setting in DAMARL's env, from scripts/tune_teacher.py (default "
                        "scripts/teacher_gains.yaml; for a delay-unaware recipe, the _unaware file beside it)")
    p.add_argument("--ship-algos", nargs="+", default=["damarl", "maddpg"],
                   help="which learners --ship copies (default damarl maddpg)")
    p.add_argument("--readme", type=Path, default=None, metavar="FILE",
                   help="also put the tables between the results markers of FILE, e.g. README.md (default: do not)")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="torch CPU threads of this process (default 1: several reproduce processes side by side "
                        "do not oversubscribe the cores)")
    p.add_argument("--keep-figures", action="store_true",
                   help="keep the figures and the size-transfer table already in --out instead of redrawing them "
                        "(for a page regenerated from --previous rows whose run folders are gone); the curves the "
                        "rows carry go to curves_{scenario}_n{N}_{their algos}.png beside the kept ones")
    p.add_argument("--ship", type=Path, default=None, metavar="DIR",
                   help="copy each setting's best model to DIR, e.g. models (default: do not)")
    p.add_argument("--ship-best", type=Path, default=None, metavar="DIR",
                   help="copy each setting's best trained run among the from-scratch learners of --algos (no warm "
                        "start, no init_model; fewest validation collisions, then validation R̄) to "
                        "DIR/best-{scenario}-n{N}.zip with its .yml (default: do not)")
    g = p.add_argument_group("the grid on many workers (then the same flags with --no-train build the page)")
    g.add_argument("--print-commands", action="store_true",
                   help="print the grid, one `sb3_cacc train ... --out RUN --resume-if-exists` command per cell (the "
                        "same config as this script trains; re-runnable), for a SLURM job array or GNU parallel; "
                        "train nothing")
    g.add_argument("--status", action="store_true",
                   help="print how far the grid is, from its run folders: each cell's state and platoon steps "
                        "(the last checkpoint's), then the totals and an estimate of the time left; train nothing")
    g.add_argument("--worker", action="store_true",
                   help="train cells claimed from a study in --storage shared with any number of other workers "
                        "(one machine or many), until no cell is left; evaluate nothing")
    g.add_argument("--workers", type=int, default=None, metavar="K",
                   help="start K --worker processes on this machine and wait for them (one per core: each "
                        "trains on one thread)")
    g.add_argument("--storage", default=None, metavar="PATH|URL",
                   help="the workers' study: a journal file (one machine) or a PostgreSQL URL (many; password in "
                        "~/.pgpass or $PGPASSWORD) (default: RUNS/grid.journal)")
    g.add_argument("--study-name", default=None,
                   help="(default: reproduce-<hash of the grid's cells and configs>: the same flags share a study)")
    g.add_argument("--heartbeat-interval", type=int, default=60, metavar="SEC",
                   help="PostgreSQL: seconds between a running cell's heartbeats (default 60)")
    g.add_argument("--grace-period", type=int, default=180, metavar="SEC",
                   help="PostgreSQL: a cell without a heartbeat this long is failed and claimed again (default 180)")
    g.add_argument("--max-retry", type=int, default=3,
                   help="times a dead worker's cell is queued again (default 3; a new worker queues it once more)")
    g.add_argument("--poll-interval", type=float, default=10.0, metavar="SEC",
                   help="seconds between looks while other workers' cells run (default 10)")
    args = p.parse_args()
    modes = [f for f, on in (("--print-commands", args.print_commands), ("--status", args.status),
                             ("--worker", args.worker),
                             ("--workers", args.workers is not None), ("--no-train", args.no_train)) if on]
    if len(modes) > 1 and modes != ["--worker", "--workers"]:
        p.error(f"{' and '.join(modes)} do not go together")
    if args.workers is not None and args.workers < 1:
        p.error("--workers must be at least 1")
    if args.grace_period <= args.heartbeat_interval:
        p.error("--grace-period must exceed --heartbeat-interval")
    if args.early_budget is not None and not 0 < args.early_budget < args.budget:
        p.error(f"--early-budget must lie between 0 and --budget ({args.budget:g}), got {args.early_budget:g}")
    args.algo_specs = list(args.algos)  # as given (the page's command line)
    try:
        args.algos, args.algo_settings = parse_algo_specs(args.algo_specs, args.scenarios, args.sizes)
    except ValueError as e:
        p.error(str(e))
    return args


def parse_algo_specs(specs: list[str], scenarios: list[str], sizes: list[int],
                     ) -> tuple[list[str], dict[str, set[tuple[str, int]] | None]]:
    """``--algos`` items, ``ALGO``, ``ALGO@SCENARIO`` or ``ALGO@SCENARIO:N,N``, as the learners in order and
    the settings each trains (``None``: every setting of the grid). ``ValueError`` for a scenario or
    size outside ``--scenarios`` / ``--sizes``."""
    algos: list[str] = []
    settings: dict[str, set[tuple[str, int]] | None] = {}
    for spec in specs:
        algo, at, where = spec.partition("@")
        if algo not in settings:
            algos.append(algo)
            settings[algo] = set() if at else None
        if not at:
            settings[algo] = None
            continue
        scenario, colon, ns = where.partition(":")
        if scenario not in scenarios:
            raise ValueError(f"--algos {spec}: scenario {scenario!r} is not in --scenarios ({' '.join(scenarios)})")
        try:
            picked = [int(x) for x in ns.split(",")] if colon else list(sizes)
        except ValueError:
            raise ValueError(f"--algos {spec}: sizes must be integers, e.g. {algo}@{scenario}:8,10") from None
        if not set(picked) <= set(sizes):
            raise ValueError(f"--algos {spec}: size not in --sizes ({' '.join(map(str, sizes))})")
        chosen = settings[algo]
        if chosen is not None:
            chosen.update((scenario, n) for n in picked)
    return algos, settings


def trains_setting(args: argparse.Namespace, algo: str, scenario: str, n: int) -> bool:
    """Whether ``--algos`` trains ``algo`` on the setting (every setting unless ``ALGO@...`` restricts it)."""
    chosen = getattr(args, "algo_settings", {}).get(algo)
    return chosen is None or (scenario, n) in chosen


Cell = tuple[str, str, int, int]
"""One run of the grid: ``(algo, scenario, N, seed)``."""


def grid(args: argparse.Namespace) -> list[Cell]:
    """The grid's cells in the order they are trained (and claimed by ``--worker``)."""
    return [(algo, scenario, n, seed) for scenario in args.scenarios for n in args.sizes for algo in args.algos
            if trains_setting(args, algo, scenario, n) for seed in args.seeds]


def cell_key(cell: Cell) -> str:
    """``{algo}-{scenario}-n{N}-s{seed}``: the name of the cell's run folder."""
    algo, scenario, n, seed = cell
    return f"{algo}-{scenario}-n{n}-s{seed}"


def cell_dir(cell: Cell, args: argparse.Namespace) -> Path:
    return args.runs / cell_key(cell)


def run_status(run_dir: Path) -> str | None:
    """``metadata.json``'s status (running / interrupted / finished / failed); ``None`` without one."""
    try:
        return json.loads((run_dir / "metadata.json").read_text()).get("status")
    except (OSError, ValueError):
        return None


def recipe_learner(algo: str, recipe_file: Path | None) -> str:
    """The ``--algo`` a recipe trains: the ``algo:`` it names, else its own name (``damarl``, ``maddpg``)."""
    return (read_yaml(recipe_file).get("algo") if recipe_file else None) or algo


def cell_config(cell: Cell, args: argparse.Namespace) -> tuple[str, Path | None, dict[str, Any], Any]:
    """``(learner, recipe file, overrides, TrainConfig)`` of a cell: its recipe merged over the learner's
    package config, then the cell's setting, budget and buffer, then ``--set``."""
    algo, scenario, n, seed = cell
    timesteps = max(int(round(args.budget * PAPER_STEPS)), 1)
    recipe = args.recipes / f"{algo}.yaml"
    recipe_file = recipe if recipe.exists() else None
    base = recipe_learner(algo, recipe_file)
    overrides: dict[str, Any] = {"env.scenario": scenario, "env.n_vehicles": n, "seed": seed, "timesteps": timesteps,
                                 "eval_freq": max(min(args.eval_freq, timesteps), 1)}
    cfg = load_train_config(base, recipe_file, overrides)
    if cfg.warm_start.enabled:
        overrides["warm_start.controller_kwargs"] = teacher_gains(args, scenario, n, aware=cfg.env.delay_aware)
    # A buffer that holds the whole run (demonstrations included): nothing is dropped, no memory wasted.
    overrides["learner.buffer_size"] = timesteps + (cfg.warm_start.steps if cfg.warm_start.enabled else 0)
    overrides.update(dict(item.split("=", 1) for item in args.overrides))
    return base, recipe_file, overrides, load_train_config(base, recipe_file, overrides)


def train_cell(cell: Cell, args: argparse.Namespace) -> float | None:
    """Train a cell's run, resume it (interrupted or killed), or start it over (failed); ``None`` when its
    folder already holds a finished run (trained by any route: reused, nothing trained). Writes the
    run's ``reproduce.json`` (training seconds and platoon steps)."""
    _, _, _, cfg = cell_config(cell, args)
    run_dir = cell_dir(cell, args)
    record = run_dir / "reproduce.json"
    if run_status(run_dir) == "finished":
        if not record.exists():  # trained by `sb3_cacc train` itself (--print-commands): its own clock
            timesteps = json.loads((run_dir / "metadata.json").read_text())["num_timesteps"]
            record.write_text(json.dumps({"train_seconds": run_clock(run_dir), "timesteps": timesteps}))
        return None
    action = continuation(run_dir, cfg)  # what `sb3_cacc train --resume-if-exists` does too
    start = time.perf_counter()
    train(cfg, out_dir=run_dir, resume=action == "resume", force=action == "restart",
          command="scripts/reproduce_paper.py")
    seconds = time.perf_counter() - start
    # A resumed run trained before this process too: its own clock goes on across resumes.
    seconds = max(seconds, run_clock(run_dir))
    record.write_text(json.dumps({"train_seconds": seconds, "timesteps": cfg.timesteps}))
    return seconds


def _set_value(value: Any) -> str:
    """A ``--set`` value the CLI parses back to ``value`` (strings as given, the rest as JSON, a subset of YAML)."""
    return value if isinstance(value, str) else json.dumps(value)


def cell_command(cell: Cell, args: argparse.Namespace) -> str:
    """The cell as one ``sb3_cacc train`` command: the same config as :func:`train_cell` trains (its recipe
    as ``--config``, the overrides as ``--set``), into the cell's run folder, re-runnable
    (``--resume-if-exists``: resumes an interrupted or killed run, does nothing for a finished one)."""
    base, recipe_file, overrides, _ = cell_config(cell, args)
    argv = ["sb3_cacc", "train", "--algo", base, *(["--config", str(recipe_file)] if recipe_file else []),
            "--set", *(f"{k}={_set_value(v)}" for k, v in overrides.items()),
            *(["--threads", str(args.threads)] if args.threads else []),
            "--out", str(cell_dir(cell, args)), "--resume-if-exists"]
    return shlex.join(argv)


def print_commands(args: argparse.Namespace) -> None:
    """``--print-commands``: one command per cell on stdout (for a SLURM job array or GNU parallel)."""
    cells = grid(args)
    for cell in cells:
        print(cell_command(cell, args))
    done = sum(run_status(cell_dir(c, args)) == "finished" for c in cells)
    print(f"# {len(cells)} cells, {done} finished already (their commands do nothing); afterwards the same "
          "flags with --no-train build the page", file=sys.stderr)


def grid_status(args: argparse.Namespace) -> None:
    """``--status``: each cell's state (finished, training: a live process of this host, interrupted,
    killed: "running" with its process gone, failed, not started) and platoon steps (a finished run's,
    else its last checkpoint's: where a resume starts), then the totals."""
    cells = grid(args)
    timesteps = max(int(round(args.budget * PAPER_STEPS)), 1)
    counts: dict[str, int] = {}
    done_steps = 0
    progress: list[tuple[Cell, int, float]] = []  # (cell, platoon steps done, its run clock in seconds)
    for cell in cells:
        run_dir = cell_dir(cell, args)
        try:
            meta = json.loads((run_dir / "metadata.json").read_text())
        except (OSError, ValueError):
            meta = {}
        status = meta.get("status") or "not started"
        if status == "running":
            pid = meta.get("pid")
            alive = meta.get("host") == platform.node() and isinstance(pid, int) and process_exists(pid)
            status = "training" if alive else ("killed" if meta.get("host") == platform.node() else "running elsewhere")
        steps = meta.get("num_timesteps", 0) if status == "finished" else (checkpoint_steps(run_dir) or 0)
        done_steps += min(steps, timesteps)
        counts[status] = counts.get(status, 0) + 1
        progress.append((cell, min(steps, timesteps), run_clock(run_dir) if steps else 0.0))
        print(f"{cell_key(cell)}: {status}, {steps:,} of {timesteps:,} platoon steps")
    total = len(cells) * timesteps
    print(f"# {len(cells)} cells: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
          + f"; {done_steps:,} of {total:,} platoon steps ({100 * done_steps / total:.1f} %)")
    left = time_left(progress, timesteps, counts.get("training", 0))
    if left:
        print(f"# {left}")


def time_left(progress: list[tuple[Cell, int, float]], timesteps: int, workers: int) -> str | None:
    """``--status``'s estimate of the work left: each unfinished cell's platoon steps at the seconds per
    platoon step its learner and size have taken so far (their run clocks over their steps; another
    size's of the same learner, else the grid's, where none has run), in worker-hours, and in hours of
    wall-clock on ``workers`` workers (the cells training now). ``None`` before any cell has a clock."""
    def rate(rows: list[tuple[Cell, int, float]]) -> float | None:
        steps, seconds = sum(r[1] for r in rows if r[2] > 0), sum(r[2] for r in rows if r[2] > 0)
        return seconds / steps if steps and seconds else None

    overall = rate(progress)
    if overall is None:
        return None
    seconds, borrowed = 0.0, 0
    for (algo, _, n, _), steps, _ in progress:
        if steps >= timesteps:
            continue
        own = rate([r for r in progress if r[0][0] == algo and r[0][2] == n])
        if own is None:
            borrowed += 1
        per_step = own or rate([r for r in progress if r[0][0] == algo]) or overall
        seconds += (timesteps - steps) * per_step
    hours = seconds / 3600
    text = f"left: ~{hours:.1f} worker-hours at the speed each learner and size has trained at so far"
    if borrowed:
        text += f" ({borrowed} cell{'s' if borrowed > 1 else ''} priced at another size's or learner's)"
    if workers:
        text += f"; ~{hours / workers:.1f} h on the {workers} worker{'s' if workers > 1 else ''} training now"
    return text


def run_one(algo: str, scenario: str, n: int, seed: int, args: argparse.Namespace) -> dict[str, Any] | None:
    """Train (or reuse / resume) one run and evaluate its model; ``None`` with ``--no-train`` when
    the run folder holds no finished run."""
    cell = (algo, scenario, n, seed)
    run_dir = cell_dir(cell, args)
    if run_status(run_dir) != "finished" and args.no_train:
        return None
    train_cell(cell, args)
    info = json.loads((run_dir / "reproduce.json").read_text())
    model, validation = select_model(run_dir, args)
    assert model is not None  # every finished run has a model.zip
    loaded, metrics = tested(model, args)
    row = {"method": LABELS[algo], "algo": algo, "scenario": scenario, "n": n, "seed": seed, "run": str(run_dir),
           "model": str(model), "model_steps": trained_steps(loaded), "validation": validation,
           "curve": eval_curve(run_dir), "train_seconds": info["train_seconds"], "timesteps": info["timesteps"],
           **_summary(metrics)}
    if args.early_budget is not None:
        row["early"] = early_row(run_dir, args)
    return row


def early_row(run_dir: Path, args: argparse.Namespace) -> dict[str, Any] | None:
    """``--early-budget``: the run as a shorter run would have tested it — its model chosen on the
    validation episodes among the checkpoints up to that many platoon steps, scored on the test
    episodes — and its periodic evaluations after that step (collisions late in training);
    ``None`` when it kept no checkpoint that early."""
    steps = int(round(args.early_budget * PAPER_STEPS))
    model, validation = select_model(run_dir, args, max_steps=steps)
    if model is None:
        return None
    loaded, metrics = tested(model, args)
    later = [x for x in _eval_log(run_dir) if int(float(x["timesteps"])) > steps]
    return {"budget": args.early_budget, "steps": steps, "model": str(model), "model_steps": trained_steps(loaded),
            "validation": validation,
            **{k: metrics[k] for k in ("episodes", "collisions", "mean_reward", "speed_amplification")},
            "later_eval_episodes": sum(int(float(x["episodes"])) for x in later),
            "later_eval_collisions": sum(int(float(x["collisions"])) for x in later)}


def tested(model: Path, args: argparse.Namespace) -> tuple[Any, dict[str, Any]]:
    """A model file loaded, and its metrics on the test episodes (through the evaluation cache, which
    ``scripts/score_runs.py`` shares)."""
    loaded = load_model(model)
    return loaded, cached_evaluation(model_key(model), loaded.policy, scoring_env(loaded), args)


def trained_steps(loaded: Any) -> int | None:
    """The platoon steps a loaded model had trained for when saved (``best_model.zip``'s step is in no
    name), from its ``sb3_cacc.json``; ``None`` for a file that does not say."""
    meta = loaded.metadata
    steps = meta.get("num_timesteps")
    return int(steps) if isinstance(steps, int) and meta.get("timesteps_unit") == "platoon steps" else None


def run_clock(run_dir: Path) -> float:
    """The run's own training clock: ``eval_log.csv``'s last ``wall_time``, which goes on across
    resumes (the steps lost to a kill, trained again, count once); 0 without an evaluation."""
    log = _eval_log(run_dir)
    return float(log[-1]["wall_time"]) if log else 0.0


def _eval_log(run_dir: Path) -> list[dict[str, str]]:
    """The rows of ``eval_log.csv`` (none without it)."""
    log = run_dir / "eval_log.csv"
    if not log.exists():
        return []
    with log.open() as f:
        return list(csv.DictReader(f))


def eval_curve(run_dir: Path) -> list[list[float]]:
    """The run's periodic evaluations as ``[platoon steps, R̄]`` pairs (``eval_log.csv``), kept in
    ``results.json`` so a later invocation can draw the curves without the run folder."""
    return [[int(x["timesteps"]), float(x["mean_reward"])] for x in _eval_log(run_dir)]


def model_key(path: Path) -> dict[str, Any]:
    """The evaluation cache's key of a model file: its bytes' hash."""
    return {"model": hashlib.sha256(path.read_bytes()).hexdigest()}


def load_for_scoring(path: Path) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    """A model file, its scoring env and its cache key (:func:`select_model`'s default ``load``)."""
    loaded = load_model(path)
    return loaded, scoring_env(loaded), model_key(path)


def select_model(run_dir: Path, args: argparse.Namespace,
                 load: Callable[[Path], tuple[Any, dict[str, Any], dict[str, Any]]] = load_for_scoring,
                 max_steps: int | None = None) -> tuple[Path | None, dict[str, Any] | None]:
    """The run's model to test: with ``--select best``, its ``best_model.zip`` (the periodic
    evaluation's choice, as SB3's ``EvalCallback`` makes it; else ``model.zip``); with ``--select
    validation`` (default), the best of ``best_model.zip``, the kept checkpoints and ``model.zip``
    on ``--val-episodes`` validation episodes from ``--val-seed`` (fewest collisions, then R̄).
    Validation seeds are disjoint from the held-out test seeds, so the test stays unseen; the
    periodic evaluation's 10 episodes proved too few to choose by in slowdown (docs/experiments.md, E5).
    ``load`` turns a candidate's path into ``(model, scoring env, cache key)`` (``scripts/score_runs.py``
    scores variants of each candidate through it). ``max_steps``: among the checkpoints of at most that
    many platoon steps only (``--early-budget``; not ``best_model.zip`` or ``model.zip``, which may be
    later); ``(None, None)`` when there is none."""
    best = run_dir / "best_model.zip"
    default = best if best.exists() else run_dir / "model.zip"
    checkpoints = sorted((run_dir / "checkpoints").glob("model_*_steps.zip"), key=checkpoint_file_steps)  # by step
    if max_steps is not None:
        candidates = [p for p in checkpoints if 0 <= checkpoint_file_steps(p) <= max_steps]
        if not candidates:
            return None, None
    elif args.select == "best":
        return default, None
    else:
        candidates = [p for p in [best, *checkpoints, run_dir / "model.zip"] if p.exists()]
    scores = []
    for path in candidates:
        loaded, env, key = load(path)
        m = cached_evaluation(key, loaded.policy, env, args, args.val_episodes, args.val_seed)
        scores.append(((m["collisions"], -m["mean_reward"]), path, m))
    _, path, m = min(scores, key=lambda x: x[0])
    return path, {"candidates": [str(p) for _, p, _ in scores], "collisions": m["collisions"],
                  "mean_reward": m["mean_reward"], "episodes": args.val_episodes, "seed": args.val_seed}


def _last_file_rows(args: argparse.Namespace,
                    pick: Callable[[dict[str, Any]], list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """The rows ``pick(page)`` takes from each ``--previous`` page, a learner's from the last page that
    has any (the rule both readers below follow)."""
    source: dict[str, list[dict[str, Any]]] = {}  # algo -> its rows in the last file that has them
    for path in args.previous:
        picked = pick(read_page(path))
        for algo in dict.fromkeys(r["algo"] for r in picked):
            source[algo] = [r for r in picked if r["algo"] == algo]
    return [r for rows in source.values() for r in rows]


def previous_rows(args: argparse.Namespace, scenario: str, n: int) -> list[dict[str, Any]]:
    """The trained-run learner rows of ``--previous`` for a setting, for learners this invocation does
    not train (marked ``"previous": true``). They keep the episodes they were measured on and are shown
    in the page's "previous" section only, never mixed into the tables of this invocation's test
    episodes (shipped models' rows are :func:`previous_shipped_rows`')."""
    def pick(old: dict[str, Any]) -> list[dict[str, Any]]:
        return [dict(r, episodes=r.get("episodes", old.get("episodes"))) for r in old["rows"]
                if r.get("run") and r["algo"] not in args.algos and r["scenario"] == scenario and r["n"] == n]

    return [dict(r, previous=True) for r in _last_file_rows(args, pick)]


def previous_shipped_rows(args: argparse.Namespace, scenario: str, n: int) -> list[dict[str, Any]]:
    """The shipped-model rows of ``--previous`` for a setting that were measured on this invocation's
    test episodes (the same ``--episodes``, ``--eval-seed`` and ``--paper-episodes``), for learners
    neither trained nor given by ``--models`` here; a learner's rows of a setting from the last file
    that has them. They join this invocation's tables as they were measured, so a page keeps the row
    of a model whose file has left the tree (``docs/results/previous/damarl-warmstart.json``: the
    superseded warm-started models); rows of other episodes are :func:`previous_rows`' (shown apart)."""
    given = {algo for algo, _ in model_entries(args, scenario, n)}

    def pick(old: dict[str, Any]) -> list[dict[str, Any]]:
        if (old.get("eval_seed"), old.get("paper_episodes", 50)) != (args.eval_seed, args.paper_episodes):
            return []
        return [r for r in old["rows"] if r.get("shipped") and r["algo"] not in args.algos and r["algo"] not in given
                and r["scenario"] == scenario and r["n"] == n
                and r.get("episodes", old.get("episodes")) == args.episodes == len(r.get("episode_rewards", ()))]

    return [dict(r) for r in _last_file_rows(args, pick)]


def in_learner_order(measured: list[dict[str, Any]], earlier: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``measured`` (the ``--models`` rows, in their order) with each of ``earlier`` (the
    :func:`previous_shipped_rows`) before the first row of a learner that comes after it in
    :data:`LABELS` (a learner not in it: last): the tables list the learners as if the earlier ones
    had been given to ``--models``."""
    order = list(LABELS)

    def rank(algo: str) -> int:
        return order.index(algo) if algo in order else len(order)

    out = list(measured)
    for r in earlier:
        k = rank(r["algo"])
        out.insert(next((i for i, m in enumerate(out) if rank(m["algo"]) > k), len(out)), r)
    return out


@functools.lru_cache(maxsize=None)
def read_page(path: Path) -> dict[str, Any]:
    """A ``results.json`` of an earlier invocation, read once (every setting and the size table use it; not mutated)."""
    return json.loads(path.read_text())


def teacher_gains(args: argparse.Namespace, scenario: str, n: int, aware: bool = True) -> dict[str, float]:
    """The teacher's gains for a setting: ``--teacher-gains`` for DAMARL's env, the ``_unaware`` file
    beside it for a delay-unaware one; the class defaults where a file or setting is missing."""
    path = args.teacher_gains if aware else args.teacher_gains.with_name(
        args.teacher_gains.stem + "_unaware" + args.teacher_gains.suffix)
    gains = yaml.safe_load(path.read_text()) if path.exists() else {}
    return dict((gains or {}).get(f"{scenario}-n{n}", {}))


def scoring_env(loaded: Any) -> dict[str, Any]:
    """The model's training env with the preset's own reward (the paper's weights)."""
    return loaded.default_settings().env_kwargs()


SUMMARY_KEYS = ("episodes", "collisions", "avg_headway", "avg_velocity", "mean_reward", "reward_std", "reward_ci95",
                "min_headway", "rms_acceleration", "speed_amplification", "gap_error_last10")


def _summary(metrics: dict[str, Any], paper_episodes: int = 50) -> dict[str, Any]:
    """A row's metrics: the summary keys, the per-episode R̄ (for paired comparisons) and the first
    ``paper_episodes`` episodes alone (the paper's protocol: R̄ and collisions)."""
    episode = metrics["episode_rewards"]
    first = episode[:paper_episodes]
    return {**{k: metrics[k] for k in SUMMARY_KEYS},
            "paper_episodes": len(first), "mean_reward_paper": float(np.mean(first)),
            "collisions_paper": sum(s is not None for s in metrics["collision_steps"][:paper_episodes]),
            "episode_rewards": [round(float(x), 4) for x in episode]}


# -- classical rows and references -------------------------------------------------------------------
TEACHER_TUNING_STEPS = 120 * 30 * 600
"""The teacher's search (scripts/tune_teacher.py: 120 trials x 30 episodes x 600 steps, an upper
bound: a collided episode ends early)."""
DEPLOYABLE = ("ovm", "linear", "linear_tuned", "predictive", "predictive_tuned")
"""The classical rows a learner is compared with (the references are centralised, full-state: not the bar)."""
REFERENCES = ("lqr", "mpc", "mpc_preview")


def controller_gains(args: argparse.Namespace) -> dict[str, Any]:
    path = args.controller_gains
    return (yaml.safe_load(path.read_text()) or {}) if path.exists() else {}


def controller_specs(scenario: str, n: int, args: argparse.Namespace) -> list[tuple[str, Any, dict, dict]]:
    """``(algo, controller, env kwargs, extra row fields)`` of every classical and reference row."""
    plain = dict(scenario=scenario, n_vehicles=n, delay=0.5, delay_aware=False)
    aware = dict(plain, delay_aware=True)
    specs: list[tuple[str, Any, dict, dict]] = [("ovm", OVMController(0.5, 0.5), plain, {}),
                                                ("linear", LinearController(), plain, {})]
    tuned = controller_gains(args)
    for name, env in (("linear_tuned", plain), ("predictive_tuned", aware)):
        entry = tuned.get(name, {}).get(f"{scenario}-n{n}")
        if entry:
            specs.append((name, PredictiveController(**entry["gains"]), env, {
                "gains": entry["gains"], "tuning_platoon_steps": entry["tuning_platoon_steps"],
                "tuning": {k: entry[k] for k in ("trials", "episodes", "seed")}}))
    gains = teacher_gains(args, scenario, n)
    specs.append(("predictive", PredictiveController(**gains), dict(aware, ovm_filter=True),
                  {"gains": gains, "tuning_platoon_steps": TEACHER_TUNING_STEPS,
                   "tuning": {"trials": 120, "episodes": 30, "seed": 5000, "bound": True}}))
    specs.append(("lqr", LQRController(), aware, {"reference": True}))
    specs.append(("mpc", MPCController(), aware, {"reference": True}))
    if scenario == "slowdown":  # catchup's leader holds v*: the preview would change nothing
        # gamma chosen on training episodes (slowdown N = 5, seeds 5000+, docs/experiments.md B2): with
        # the preview a longer discount pays (-13.18 at 0.999 against -13.63 at 0.99)
        specs.append(("mpc_preview", MPCController(gamma=0.999, preview=True), aware,
                      {"reference": True, "gamma": 0.999}))
    return specs


def cached_evaluation(key: dict[str, Any], policy: Any, env: dict[str, Any], args: argparse.Namespace,
                      episodes: int | None = None, seed: int | None = None) -> dict[str, Any]:
    """``policy``'s metrics on the test episodes in ``env``, kept in ``--eval-cache`` under a hash
    of ``key`` (what was evaluated), ``env``, the episodes and the package version, so a page can be
    rebuilt without re-running the slow references; a changed controller, env or version evaluates afresh."""
    episodes = args.episodes if episodes is None else episodes
    seed = args.eval_seed if seed is None else seed
    text = json.dumps(dict(key, env=env, version=__version__, episodes=episodes, eval_seed=seed),
                      sort_keys=True, default=str)
    cache = getattr(args, "eval_cache", None) or args.runs / "evaluations"
    path = cache / f"{hashlib.sha1(text.encode()).hexdigest()[:16]}.json"
    if path.exists():
        return json.loads(path.read_text())["metrics"]
    metrics = evaluate(policy, n_episodes=episodes, seed=seed, n_platoons=100, **env)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"key": text, "metrics": metrics}))
    tmp.replace(path)
    return metrics


def controllers(scenario: str, n: int, args: argparse.Namespace) -> list[dict[str, Any]]:
    """Every classical and reference row of a setting on the test episodes (:func:`controller_specs`)."""
    out = []
    for name, ctrl, env, extra in controller_specs(scenario, n, args):
        metrics = cached_evaluation({"controller": repr(ctrl)}, ctrl, env, args)
        out.append({"method": LABELS[name], "algo": name, "scenario": scenario, "n": n, "seed": None, **extra,
                    **_summary(metrics, args.paper_episodes)})
        print(f"{LABELS[name]} {scenario} N={n}: R̄ {metrics['mean_reward']:.2f}, collisions {metrics['collisions']}",
              flush=True)
    return out


# -- shipped models -------------------------------------------------------------------------------------
def model_entries(args: argparse.Namespace, scenario: str, n: int) -> list[tuple[str, Path]]:
    """``(algo, model file)`` of ``--models`` for a setting."""
    out = []
    for entry in args.models:
        algo, _, where = entry.rpartition("=")
        path = Path(where)
        if path.suffix == ".zip":
            out.append((algo or path.stem, path))
        elif algo:
            candidate = path / f"{algo.removesuffix('_ws')}-{scenario}-n{n}.zip"
            out += [(algo, candidate)] if candidate.is_file() else []
        else:
            for algo_name in LABELS:
                candidate = path / f"{algo_name}-{scenario}-n{n}.zip"
                out += [(algo_name, candidate)] if candidate.is_file() else []
    return out


def shipped_rows(args: argparse.Namespace, scenario: str, n: int) -> list[dict[str, Any]]:
    """Each ``--models`` model of a setting on the test episodes (a universal model: at this setting)."""
    out = []
    for algo, path in model_entries(args, scenario, n):
        if algo not in LABELS:
            raise SystemExit(f"--models {algo}=...: unknown learner {algo!r}; one of {', '.join(LABELS)}")
        loaded = load_model(path)
        env = scoring_env(loaded)
        if env.get("n_vehicles") != n or env.get("scenario") != scenario:  # a universal model
            env = dict(env, scenario=scenario, n_vehicles=n, delay=0.5, sensor_delay=0.0, comm_delay=0.0)
        config = path.with_suffix(".yml")
        seed = (yaml.safe_load(config.read_text()) or {}).get("seed") if config.is_file() else None
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        metrics = cached_evaluation({"model": digest}, loaded.policy, env, args)
        out.append({"method": LABELS[algo], "algo": algo, "scenario": scenario, "n": n, "seed": seed,
                    "model": str(path), "shipped": True, **_summary(metrics, args.paper_episodes)})
        print(f"{LABELS[algo]} {scenario} N={n} ({path}): R̄ {metrics['mean_reward']:.2f}, "
              f"collisions {metrics['collisions']}", flush=True)
    return out


# -- tables -----------------------------------------------------------------------------------------------
def _cell(values: list[float], fmt: str = "{:.1f}") -> str:
    if not values:
        return "–"
    mean = fmt.format(float(np.mean(values)))
    return mean if len(values) == 1 else f"{mean} ± {fmt.format(float(np.std(values)))}"


def _settings(args: argparse.Namespace) -> list[tuple[str, int]]:
    return [(scenario, n) for scenario in args.scenarios for n in args.sizes]


def _reward_cell(sel: list[dict[str, Any]]) -> str:
    """One method in one setting: R̄ ± its 95 % interval (one model) or mean ± std over seeds; collisions."""
    if not sel:
        return "–"
    collisions = sum(r["collisions"] for r in sel) / len(sel)
    tail = f" ({collisions:.3g} coll.)" if collisions else ""
    if len(sel) == 1:
        ci = sel[0].get("reward_ci95")
        return f"{sel[0]['mean_reward']:.1f}" + (f" ± {ci:.1f}" if ci is not None else "") + tail
    return _cell([r["mean_reward"] for r in sel]) + tail


def _select(rows: list[dict[str, Any]], method: str, scenario: str, n: int) -> list[dict[str, Any]]:
    return [r for r in rows if r["method"] == method and r["scenario"] == scenario and r["n"] == n]


def tables(rows: list[dict[str, Any]], args: argparse.Namespace) -> tuple[str, str]:
    """Table I (headway / velocity / collisions at N = 8) and Table II (R̄ per setting), one row per method."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    size = 8 if 8 in args.sizes else args.sizes[0]
    t1 = [f"| N = {size}, τ = 0.5 s | " + " | ".join(f"{sc} headway / velocity | {sc} collisions (of {args.episodes})"
                                                     for sc in args.scenarios) + " |",
          "|---|" + "---|---|" * len(args.scenarios)]
    for m in methods:
        cells = []
        for scenario in args.scenarios:
            sel = _select(rows, m, scenario, size)
            cells.append(f"{_cell([r['avg_headway'] for r in sel])} / {_cell([r['avg_velocity'] for r in sel])}"
                         if sel else "–")
            cells.append(_cell([r["collisions"] for r in sel], "{:.3g}"))
        t1.append(f"| {m} | " + " | ".join(cells) + " |")
    settings = _settings(args)
    t2 = ["| R̄ (± 95 % interval) | " + " | ".join(f"{sc} N = {n}" for sc, n in settings) + " |",
          "|---|" + "---|" * len(settings)]
    for m in methods:
        t2.append(f"| {m} | " + " | ".join(_reward_cell(_select(rows, m, sc, n)) for sc, n in settings) + " |")
    return "\n".join(t1), "\n".join(t2)


def _fmt(value: Any, fmt: str = "{:.2f}") -> str:
    return "–" if value is None else fmt.format(value)


def bar_rows(rows: list[dict[str, Any]], scenario: str, n: int) -> dict[str, Any] | None:
    """The setting's bar: the best deployable classical row (collision-free first, then R̄) on the test episodes."""
    cands = [r for r in rows if r["algo"] in DEPLOYABLE and r["scenario"] == scenario and r["n"] == n]
    return min(cands, key=lambda r: (r["collisions"], -r["mean_reward"])) if cands else None


def bar_table(rows: list[dict[str, Any]], args: argparse.Namespace) -> str:
    """Every classical and reference row per setting with the string-stability and gap columns."""
    lines = ["| setting | controller | R̄ ± 95 % | R̄, first 50 | collisions | speed amplification | "
             "last-10-s mean abs. gap error (m) | min headway (m) | tuning platoon steps |",
             "|---|---|---|---|---|---|---|---|---|"]
    for scenario, n in _settings(args):
        bar = bar_rows(rows, scenario, n)
        for r in rows:
            if r["scenario"] != scenario or r["n"] != n or r["algo"] not in DEPLOYABLE + REFERENCES:
                continue
            name = f"**{r['method']}** (the bar)" if r is bar else r["method"]
            budget = r.get("tuning_platoon_steps")
            lines.append(
                f"| {scenario} N = {n} | {name} | {r['mean_reward']:.2f} ± {_fmt(r['reward_ci95'])} | "
                f"{r['mean_reward_paper']:.2f} | {r['collisions']} | {_fmt(r['speed_amplification'])} | "
                f"{_fmt(r['gap_error_last10'])} | {r['min_headway']:.1f} | "
                f"{'–' if budget is None else ('≤ ' if r.get('tuning', {}).get('bound') else '') + f'{budget:,}'} |")
    return "\n".join(lines)


def paired_gap(a: dict[str, Any], b: dict[str, Any]) -> tuple[float, float]:
    """Mean and 95 % half-width of ``R̄_a - R̄_b`` paired per test episode."""
    d = np.asarray(a["episode_rewards"]) - np.asarray(b["episode_rewards"])
    return float(d.mean()), float(1.96 * d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0


def gaps_table(rows: list[dict[str, Any]], args: argparse.Namespace) -> str:
    """Each learner row against the setting's bar, paired per episode; its string stability beside it."""
    settings = _settings(args)
    lines = ["| learner − bar, paired (R̄; amplification) | " + " | ".join(f"{sc} N = {n}" for sc, n in settings)
             + " |", "|---|" + "---|" * len(settings)]
    bars = {s: bar_rows(rows, *s) for s in settings}
    lines.append("| *the bar* | " + " | ".join(
        f"{bars[s]['method']}: {bars[s]['mean_reward']:.2f} ({_fmt(bars[s]['speed_amplification'])})"
        if bars[s] else "–" for s in settings) + " |")
    learners = [r for r in rows if r["algo"] not in DEPLOYABLE + REFERENCES]
    for m in dict.fromkeys(r["method"] for r in learners):
        cells = []
        for s in settings:
            sel = [r for r in _select(learners, m, *s) if len(r["episode_rewards"]) == args.episodes]
            bar = bars[s]
            if not sel or bar is None:
                cells.append("–")
                continue
            diffs = [paired_gap(r, bar) for r in sel]
            mean, ci = float(np.mean([d[0] for d in diffs])), diffs[0][1] if len(diffs) == 1 else float(
                np.std([d[0] for d in diffs]))
            amps = [r["speed_amplification"] for r in sel if r["speed_amplification"] is not None]
            cells.append(f"{mean:+.2f} ± {ci:.2f} ({_fmt(float(np.mean(amps)) if amps else None)})")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    references = [r for r in rows if r["algo"] in REFERENCES]
    for m in dict.fromkeys(r["method"] for r in references):
        cells = []
        for s in settings:
            sel = _select(references, m, *s)
            cells.append(f"{paired_gap(sel[0], bars[s])[0]:+.2f} ± {paired_gap(sel[0], bars[s])[1]:.2f} "
                         f"({_fmt(sel[0]['speed_amplification'])})" if sel and bars[s] else "–")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _mean_std(values: list[float | None], fmt: str = "{:.2f}") -> str:
    """``mean ± std`` over seeds (``mean`` alone for one; ``–`` for none: a missing metric is left out)."""
    present = [v for v in values if v is not None]
    if not present:
        return "–"
    if len(present) == 1:
        return fmt.format(present[0])
    return f"{fmt.format(float(np.mean(present)))} ± {fmt.replace('+', '').format(float(np.std(present)))}"


def early_table(rows: list[dict[str, Any]], args: argparse.Namespace) -> str:
    """``--early-budget``: each learner and setting, the same runs tested at the early budget (the model
    chosen among their checkpoints up to it) and at the full one; mean ± std over seeds."""
    runs = [r for r in rows if r.get("run") and not r.get("previous") and r.get("early")]
    if not runs:
        return ""
    early = runs[0]["early"]["steps"]
    head = (f"| learner | setting | seeds | R̄ at {early:,} | R̄ at {args.budget:g} × 1M | change per seed | "
            f"test collisions ({early:,} → full) | speed amplification ({early:,} → full) | periodic evaluations "
            f"after {early:,}: episodes with a collision | chosen model's platoon steps, per seed |\n"
            "|---|---|---|---|---|---|---|---|---|---|")
    lines = []
    for method in dict.fromkeys(r["method"] for r in runs):
        for scenario, n in _settings(args):
            sel = [r for r in runs if r["method"] == method and r["scenario"] == scenario and r["n"] == n]
            if not sel:
                continue
            e = [r["early"] for r in sel]
            chosen = ", ".join(f"{r['model_steps']:,}" if r.get("model_steps") is not None else Path(r["model"]).stem
                               for r in sel)
            lines.append(
                f"| {method} | {scenario} N = {n} | {len(sel)} | {_mean_std([x['mean_reward'] for x in e])} | "
                f"{_mean_std([r['mean_reward'] for r in sel])} | "
                f"{_mean_std([r['mean_reward'] - x['mean_reward'] for r, x in zip(sel, e)], '{:+.2f}')} | "
                f"{sum(x['collisions'] for x in e)} → {sum(r['collisions'] for r in sel)} | "
                f"{_mean_std([x['speed_amplification'] for x in e])} → "
                f"{_mean_std([r['speed_amplification'] for r in sel])} | "
                f"{sum(x['later_eval_collisions'] for x in e)} of {sum(x['later_eval_episodes'] for x in e)} | "
                f"{chosen} |")
    return head + "\n" + "\n".join(lines)


def previous_table(previous: list[dict[str, Any]], args: argparse.Namespace) -> str:
    """The earlier page's learner rows (their own episodes, mean ± std over their seeds), for continuity."""
    if not previous:
        return ""
    settings = _settings(args)
    episodes = sorted({r.get("episodes") for r in previous}, key=str)
    lines = [f"| R̄ on {', '.join(map(str, episodes))} test episodes (seeds {args.eval_seed}+) | "
             + " | ".join(f"{sc} N = {n}" for sc, n in settings) + " |", "|---|" + "---|" * len(settings)]
    for m in dict.fromkeys(r["method"] for r in previous):
        cells = []
        for s in settings:
            sel = _select(previous, m, *s)
            collisions = sum(r["collisions"] for r in sel) / len(sel) if sel else 0
            cells.append((_cell([r["mean_reward"] for r in sel]) + (f" ({collisions:.3g} coll.)" if collisions
                                                                     else "")) if sel else "–")
        seeds = len({r["seed"] for r in previous if r["method"] == m})
        lines.append(f"| {m} ({seeds} seed{'s' if seeds > 1 else ''}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


# -- figures -----------------------------------------------------------------------------------------------
def curves(rows: list[dict[str, Any]], scenario: str, n: int, path: Path) -> Path | None:
    """Fig. 3: periodic-evaluation R̄ over platoon steps, mean over seeds, per learner."""
    fig, axes = _figure(1, size=(7.0, 4.0))
    ax, drawn = axes[0, 0], False
    rows = [r for r in rows if r.get("curve")]  # rows of an older results.json may carry no curve
    for algo in dict.fromkeys(r["algo"] for r in rows):
        series = [r["curve"] for r in rows if r["algo"] == algo and r["scenario"] == scenario and r["n"] == n]
        if not series:
            continue
        length = min(len(s) for s in series)
        steps = np.array([s[i][0] for i in range(length) for s in series[:1]])
        values = np.array([[s[i][1] for i in range(length)] for s in series])
        label = LABELS[algo] + (f" (mean of {len(series)} seeds; band: min to max)" if len(series) > 1 else " (1 seed)")
        ax.plot(steps, values.mean(axis=0), label=label)
        if len(series) > 1:
            ax.fill_between(steps, values.min(axis=0), values.max(axis=0), alpha=0.2)
        drawn = True
    if not drawn:
        return None
    ax.set_xlabel("platoon steps")
    ax.set_ylabel("R̄ of the periodic evaluation (10 episodes)")
    ax.set_title(f"{scenario}, N = {n}, τ = 0.5 s")
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def size_transfer(models: dict[tuple[str, int], str], args: argparse.Namespace) -> tuple[str, list]:
    """Each per-setting DAMARL model (one shared policy) evaluated on every platoon size of the table."""
    lines = ["| trained on → evaluated on | " + " | ".join(f"N = {n}" for n in args.sizes) + " |",
             "|---|" + "---|" * len(args.sizes)]
    records = []
    for (scenario, n), path in sorted(models.items()):
        loaded = load_model(path)
        digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
        cells = []
        for m in args.sizes:
            env = dict(scoring_env(loaded), n_vehicles=m)
            metrics = cached_evaluation({"model": digest}, loaded.policy, env, args)
            records.append({"scenario": scenario, "trained_n": n, "evaluated_n": m,
                            **{k: metrics[k] for k in SUMMARY_KEYS}})
            cells.append(f"{metrics['mean_reward']:.1f} ({metrics['collisions']})")
        lines.append(f"| {scenario}, N = {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines), records


def _choice_score(r: dict[str, Any]) -> tuple[float, float]:
    """How a run's row ranks among seeds: fewest collisions, then best R̄, on its validation episodes
    (the test episodes stay unseen); on the test episodes where it has none (``--select best``)."""
    m = r.get("validation") or r
    return m["collisions"], -m["mean_reward"]


def _best_by(rows: list[dict[str, Any]], key: Callable[[dict[str, Any]], Any]) -> dict[Any, dict[str, Any]]:
    """Per ``key(row)``: the row that ranks first by :func:`_choice_score`."""
    best: dict[Any, dict[str, Any]] = {}
    for r in rows:
        k = key(r)
        if k not in best or _choice_score(r) < _choice_score(best[k]):
            best[k] = r
    return best


def best_runs(rows: list[dict[str, Any]]) -> dict[tuple[str, str, int], dict[str, Any]]:
    """Per (algo, scenario, N): the seed with the fewest collisions, then the best R̄ (:func:`_choice_score`);
    a ``--previous`` row only while its model file is there (its run folder may be gone)."""
    kept = [r for r in rows if r.get("run") and not (r.get("previous") and not Path(r["model"]).is_file())]
    return _best_by(kept, lambda r: (r["algo"], r["scenario"], r["n"]))


def from_scratch(run_dir: Path) -> bool:
    """Whether a run trained from scratch: no warm start (demonstrations, teacher term), no ``init_model``."""
    config = read_yaml(run_dir / "config.yml")
    return not config.get("init_model") and not (config.get("warm_start") or {}).get("controller")


def best_per_setting(rows: list[dict[str, Any]]) -> dict[tuple[str, int], dict[str, Any]]:
    """Per (scenario, N): the best from-scratch run of this invocation among every learner
    (:func:`_choice_score`), what ``--ship-best`` copies to ``best-{scenario}-n{N}.zip``."""
    kept = [r for r in rows if r.get("run") and not r.get("previous") and from_scratch(Path(r["run"]))]
    return _best_by(kept, lambda r: (r["scenario"], r["n"]))


def ship_model(row: dict[str, Any], stem: Path) -> None:
    """Copy a run row's model and its run config to ``stem``.zip / ``stem``.yml (each written whole:
    a copy to a temporary name, then a rename)."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    for source, suffix in ((Path(row["model"]), ".zip"), (Path(row["run"]) / "config.yml", ".yml")):
        target = stem.with_suffix(suffix)
        tmp = target.with_name(target.name + ".tmp")
        shutil.copyfile(source, tmp)
        tmp.replace(target)


def episode_model(best: dict[tuple[str, str, int], dict[str, Any]], algo: str, scenario: str, n: int,
                  args: argparse.Namespace) -> Path | None:
    """The model whose episode Fig. 4 draws: the best run's, else ``--ship``'s copy (or the repository's
    ``models/``, wherever the script is run from)."""
    if (algo, scenario, n) in best:
        return Path(best[(algo, scenario, n)]["model"])
    shipped = (args.ship or SCRIPTS.parent / "models") / f"{algo}-{scenario}-n{n}.zip"
    return shipped if shipped.is_file() else None


# -- the grid on many workers ---------------------------------------------------------------------------
def grid_worker(args: argparse.Namespace) -> int:
    """``--worker``: train the cells claimed from the grid's study (:mod:`sb3_cacc.tuning.grid`: why an
    Optuna storage, how a cell is claimed, how a killed worker's cell comes back) until none is left.
    Exit status 0 when every cell of the grid is done, 1 when some failed, 2 for an unusable storage."""
    import optuna

    from sb3_cacc.tuning.grid import GridError, grid_study_name, run_grid_worker
    from sb3_cacc.tuning.storage import StorageError, open_storage, redacted_logging

    cells = {cell_key(c): c for c in grid(args)}
    configs = {key: cell_config(c, args)[3].to_dict() for key, c in cells.items()}
    name = grid_study_name("reproduce", configs)
    storage = args.storage or str(args.runs / "grid.journal")
    try:
        handle = open_storage(storage, args.heartbeat_interval, args.grace_period, args.max_retry)
    except StorageError as e:
        print(f"reproduce_paper.py: error: {e}", file=sys.stderr)
        return 2
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # the worker's own lines say what happens
    fields = {key: {"algo": a, "scenario": sc, "n": n, "seed": seed} for key, (a, sc, n, seed) in cells.items()}
    print(f"worker {os.getpid()}: grid of {len(cells)} cells, study {args.study_name or name} on {handle.masked}",
          file=sys.stderr, flush=True)
    try:
        with redacted_logging(handle.secrets):
            report = run_grid_worker(handle, args.study_name or name, fields,
                                     run_cell=lambda key: train_cell(cells[key], args),
                                     is_done=lambda key: run_status(cell_dir(cells[key], args)) == "finished",
                                     fingerprint=name, poll_interval=args.poll_interval)
    except GridError as e:
        print(f"reproduce_paper.py: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        signum = getattr(e, "signum", signal.SIGINT)
        print(f"worker {os.getpid()}: stopped by {signal.Signals(signum).name}", file=sys.stderr)
        return 128 + signum
    print(f"worker {os.getpid()}: trained {len(report.ran)} cell(s), found {len(report.found_done)} done; "
          f"grid: {len(report.done)}/{len(cells)} done", file=sys.stderr)
    if report.pending:
        print(f"not done: {', '.join(report.pending)} (their errors are in the workers' logs; a new worker queues "
              "them again)", file=sys.stderr)
        return 1
    print("grid done; build the page: the same flags with --no-train (instead of --worker / --workers)",
          file=sys.stderr)
    return 0


def worker_argv(argv: list[str]) -> list[str]:
    """The flags of each worker ``--workers K`` starts: the same, with ``--worker`` for ``--workers K``."""
    out, skip = [], False
    for a in argv:
        if skip or a.startswith("--workers="):
            skip = False
            continue
        skip = a == "--workers"
        if not skip:
            out.append(a)
    return out + ([] if "--worker" in out else ["--worker"])


def start_workers(k: int) -> int:
    """``--workers K``: K worker processes of this machine on one study, each printing to this terminal.
    SIGTERM is passed on to them, Ctrl-C reaches them from the terminal (each queues its cell again and
    stops). The first non-zero exit status (a negative one: killed by that signal), else 0."""
    cmd = [sys.executable, str(Path(__file__).resolve()), *worker_argv(sys.argv[1:])]
    procs: list[subprocess.Popen] = []

    def stop(signum: int, frame: Any) -> None:
        for proc in procs:
            proc.send_signal(signum)

    old = signal.signal(signal.SIGTERM, stop)
    try:
        for i in range(k):
            procs.append(subprocess.Popen(cmd))
            print(f"worker {i}: pid {procs[-1].pid}", file=sys.stderr, flush=True)
            time.sleep(1.0 if i < k - 1 else 0.0)  # stagger the starts (the first creates the study)
        try:
            codes = [proc.wait() for proc in procs]
        except KeyboardInterrupt:  # the workers got it too: let them save and queue their cells
            codes = [proc.wait() for proc in procs] + [128 + signal.SIGINT]
    finally:
        signal.signal(signal.SIGTERM, old)
    return next((c for c in codes if c), 0)


def main() -> None:
    args = parse_args()
    set_torch_threads(args.threads)
    if args.print_commands:
        print_commands(args)
        return
    if args.status:
        grid_status(args)
        return
    if args.workers is not None:
        raise SystemExit(start_workers(args.workers))
    if args.worker:
        raise SystemExit(grid_worker(args))
    args.out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []  # measured by this invocation on the --episodes test episodes
    previous: list[dict[str, Any]] = []  # earlier pages' rows: shown apart
    missing: list[str] = []  # --no-train: cells without a finished run
    for scenario in args.scenarios:
        for n in args.sizes:
            for algo in (a for a in args.algos if trains_setting(args, a, scenario, n)):
                for seed in args.seeds:
                    r = run_one(algo, scenario, n, seed, args)
                    if r is None:
                        cell = (algo, scenario, n, seed)
                        missing.append(f"{cell_key(cell)} ({run_status(cell_dir(cell, args)) or 'no run'})")
                        continue
                    rows.append(r)
                    print(f"{r['method']} {scenario} N={n} seed {seed}: R̄ {r['mean_reward']:.1f}, "
                          f"collisions {r['collisions']}/{r['episodes']} ({r['train_seconds'] / 60:.1f} min)",
                          flush=True)
            rows += in_learner_order(shipped_rows(args, scenario, n), previous_shipped_rows(args, scenario, n))
            previous += previous_rows(args, scenario, n)
            rows += controllers(scenario, n, args)
    table1, table2 = tables(rows, args)
    bars, gaps, old = bar_table(rows, args), gaps_table(rows, args), previous_table(previous, args)
    early = early_table(rows, args)
    for name, text in (("table1.md", table1), ("table2.md", table2), ("bar.md", bars), ("gaps.md", gaps)):
        (args.out / name).write_text(text + "\n")
    figures = []
    drawn = [r for r in rows + previous if r.get("curve")]  # the learners whose rows carry their curves
    suffix = "-".join(dict.fromkeys(r["algo"] for r in drawn if not r.get("previous")))
    for scenario in args.scenarios:
        for n in args.sizes:
            path = args.out / f"curves_{scenario}_n{n}.png"
            if args.keep_figures:  # the kept figure, and the curves this invocation's rows carry beside it
                figures += [path.name] if path.exists() else []
                fresh = [r for r in drawn if not r.get("previous")]
                extra = args.out / f"curves_{scenario}_n{n}_{suffix}.png"
                if fresh and curves(fresh, scenario, n, extra):
                    figures.append(extra.name)
            elif curves(drawn, scenario, n, path):
                figures.append(path.name)
    best = best_runs(rows)
    figure_n, episodes = 8 if 8 in args.sizes else args.sizes[0], []
    for algo, scenario in dict.fromkeys((r["algo"], r["scenario"]) for r in rows if r.get("run")):
        # Fig. 4: one episode of each trained learner at the figure size (kept figures stay).
        name = f"episode_{algo}_{scenario}_n{figure_n}.png"
        if args.keep_figures and (args.out / name).exists():
            continue
        model = episode_model(best, algo, scenario, figure_n, args)
        if model is not None:
            loaded = load_model(model)
            trace = record_episode(loaded.policy, seed=args.eval_seed, **scoring_env(loaded))
            plot_episode(trace, args.out / name,
                         title=f"{LABELS[algo]}, {scenario}, N = {figure_n} (seed {args.eval_seed})")
            episodes.append(name)
    figures += sorted(p.name for p in args.out.glob("episode_*.png")) if args.keep_figures else episodes
    for (algo, scenario, n), r in best.items():
        if args.ship and algo in args.ship_algos:
            ship_model(r, args.ship / f"{algo}-{scenario}-n{n}")
    if args.ship_best:
        for (scenario, n), r in best_per_setting(rows).items():
            ship_model(r, args.ship_best / f"best-{scenario}-n{n}")
            print(f"--ship-best: {args.ship_best / f'best-{scenario}-n{n}.zip'} <- {r['model']}", flush=True)
    transfer_models = {(r["scenario"], r["n"]): r["model"] for r in rows if r["algo"] == "damarl" and r.get("shipped")}
    transfer_models.update({(a_s_n[1], a_s_n[2]): r["model"] for a_s_n, r in best.items() if a_s_n[0] == "damarl"})
    transfer, transfer_rows = size_transfer(transfer_models, args) if transfer_models else ("", [])
    (args.out / "size_transfer.md").write_text(transfer + "\n")
    (args.out / "results.json").write_text(json.dumps({"budget": args.budget, "seeds": args.seeds,
                                                       "episodes": args.episodes, "eval_seed": args.eval_seed,
                                                       "paper_episodes": args.paper_episodes,
                                                       "overrides": args.overrides, "rows": rows,
                                                       "previous_rows": previous,
                                                       "size_transfer": transfer_rows}, indent=1))
    hours = sum(r.get("train_seconds", 0.0) for r in rows + previous) / 3600
    (args.out / "README.md").write_text(results_page(args, table1, table2, figures, rows + previous, hours, transfer,
                                                     bars, gaps, old, missing, early))
    if args.readme:
        update_readme(args.readme, args, table2, gaps)
    print("\n" + bars + "\n\n" + table2 + "\n\n" + gaps)
    print(f"\ntraining wall clock: {hours:.2f} h in all; figures: {', '.join(figures)}")
    if missing:
        print(f"\n--no-train: {len(missing)} of {len(grid(args))} cells have no finished run and are left out of the "
              f"page (it says so): {', '.join(missing)}. Train them (this command without --no-train, --worker, "
              "or --print-commands) and run this again.", file=sys.stderr)


README_START, README_END = "<!-- reproduce_paper:start -->", "<!-- reproduce_paper:end -->"


def readme_block(args: argparse.Namespace, table2: str, gaps: str) -> str:
    """What goes between the README's results markers: Table II and the learners' gaps to the bar."""
    return (f"{README_START}\n<!-- generated by scripts/reproduce_paper.py; do not edit by hand -->\n\n"
            f"{args.episodes} test episodes (seeds {args.eval_seed}+) per model and controller; a cell is R̄ ± the "
            f"95 % interval of the mean over episodes (one model: the shipped one, or mean ± std over seeds where "
            f"several were trained). Budget {'at most ' if args.no_train else ''}{args.budget:g} × 1M platoon steps "
            f"per learned model.\n\n{table2}\n\nEach learner against the best classical controller of the setting "
            f"(the bar), paired per test episode; speed amplification in brackets (≤ 1: string-stable):\n\n"
            f"{gaps}\n{README_END}")


def discussion(args: argparse.Namespace) -> str:
    """The hand-written part of the results page (``discussion.md`` beside it), if there is one."""
    path = args.out / "discussion.md"
    return "\n" + path.read_text().strip() + "\n" if path.exists() else ""


def update_readme(path: Path, args: argparse.Namespace, table2: str, gaps: str) -> None:
    text = path.read_text()
    start, end = text.find(README_START), text.find(README_END)
    if start < 0 or end < start:
        raise SystemExit(f"{path} has no {README_START} … {README_END} block to fill; add the two markers first")
    path.write_text(text[:start] + readme_block(args, table2, gaps) + text[end + len(README_END):])


def command_line(args: argparse.Namespace) -> str:
    """The invocation that rebuilds the page, as the page shows it."""
    specs = getattr(args, "algo_specs", args.algos)  # --algos as given (ALGO@SCENARIO:N kept)
    return " ".join(["python scripts/reproduce_paper.py", f"--budget {args.budget:g}",
                     "--seeds " + " ".join(map(str, args.seeds)), "--scenarios " + " ".join(args.scenarios),
                     "--sizes " + " ".join(map(str, args.sizes)), "--algos" + "".join(" " + a for a in specs),
                     *(["--set " + " ".join(args.overrides)] if args.overrides else []),
                     *([f"--recipes {args.recipes}"] if args.recipes != SCRIPTS / "recipes" else []),
                     *([f"--teacher-gains {args.teacher_gains}"]
                       if args.teacher_gains != SCRIPTS / "teacher_gains.yaml" else []),
                     *([f"--controller-gains {args.controller_gains}"]
                       if args.controller_gains != SCRIPTS / "controller_gains.yaml" else []),
                     *(["--models " + " ".join(args.models)] if args.models else []),
                     *(["--previous " + " ".join(map(str, args.previous))] if args.previous else []),
                     *([f"--early-budget {args.early_budget:g}"] if args.early_budget is not None else []),
                     *(["--no-train"] if args.no_train else []),
                     *([f"--runs {args.runs}"] if args.runs != Path("runs/reproduce") else []),
                     *([f"--select {args.select}"] if args.select != "validation" else []),
                     f"--episodes {args.episodes}", f"--eval-seed {args.eval_seed}",
                     *([f"--paper-episodes {args.paper_episodes}"] if args.paper_episodes != 50 else []),
                     *(["--keep-figures"] if args.keep_figures else []),
                     *([f"--ship {args.ship}"] if args.ship else []),
                     *([f"--ship-best {args.ship_best}"] if getattr(args, "ship_best", None) else []),
                     *(["--ship-algos " + " ".join(args.ship_algos)]
                       if args.ship and args.ship_algos != ["damarl", "maddpg"] else []),
                     *([f"--readme {args.readme}"] if args.readme else [])])


def results_page(args: argparse.Namespace, table1: str, table2: str, figures: list[str], rows: list[dict[str, Any]],
                 hours: float, transfer: str = "", bars: str = "", gaps: str = "", old: str = "",
                 missing: list[str] | None = None, early: str = "") -> str:
    """The generated part of the results page: command, protocol, tables, times, figures; ``missing``:
    the cells of the grid left out for want of a finished run (``--no-train``); ``early``: the
    :func:`early_table` of ``--early-budget``."""
    times = "\n".join(f"| {r['method']}{' (previous page)' if r.get('previous') else ''} | {r['scenario']} | "
                      f"{r['n']} | {r['seed']} | {r['timesteps']:,} | {r['train_seconds'] / 60:.1f} |"
                      for r in rows if r.get("run"))
    paper = "\n".join(f"| {m} | {sc} | {v['headway']} / {v['velocity']} | {v['collisions']} | "
                      + " / ".join(str(v["R"][n]) for n in (5, 8, 10)) + " |" for (m, sc), v in PAPER.items())
    last = args.eval_seed + args.episodes - 1
    previous_section = f"""
## The previous page (50 test episodes, three seeds per learner)

The learner rows of the earlier page, as they were measured: mean ± std over each learner's training
seeds on the 50 test episodes {args.eval_seed} … {args.eval_seed + 49}. Their run folders are gone, so
only the shipped model of each setting (the best seed on the validation episodes) is in the tables
above, on all {args.episodes} test episodes; these rows are kept for continuity, not mixed in.

{old}
""" if old else ""
    early_section = f"""
## The full budget against {args.early_budget:g} × 1M of the same runs (`--early-budget`)

Each trained run tested twice on the {args.episodes} test episodes: its model chosen on the validation
episodes among its checkpoints up to {args.early_budget:g} × 1M platoon steps (what a run of that budget
would have tested, up to the replay buffer's size and the evaluation schedule), and the model chosen from
the whole run (the rows above). Mean ± std over seeds; "change per seed" is full − early of each run.
The periodic evaluations after the early budget (their episodes summed over seeds) tell collisions late
in training.

{early}
""" if early else ""
    left_out = (f"\n**Left out: {len(missing)} cells of the grid had no finished run** (status in brackets), so "
                f"their rows are missing below: {', '.join(missing)}.\n" if missing else "")
    return f"""# Results (generated by scripts/reproduce_paper.py)

```bash
{command_line(args)}
```
{left_out}
**Protocol.** Every row of the tables below is measured on the same {args.episodes} test episodes, seeds
{args.eval_seed} … {last} (never used in training, tuning or model choice), τ = 0.5 s, `liu2024`,
deterministic actions. A cell with one model or controller is R̄ ± the 95 % interval of the mean over the
episodes (1.96 std / √{args.episodes}); where several seeds were trained, mean ± std over seeds. "R̄, first
50" is the paper's protocol (seeds {args.eval_seed} … {args.eval_seed + args.paper_episodes - 1}), kept for
continuity: it is an easy block (the tuned controllers score 0.9–2.8 better there than on the 500).
Validation episodes (model choice) are seeds 1,000,000+, the classical gains' tuning episodes seeds
5000+. Learned models: {"at most " if args.no_train else ""}{args.budget:g} × the paper's 1M platoon steps.

## The bar: classical controllers and optimal-control references

Per setting, every classical row and the references. *Tuning platoon steps* is the search each tuned
row's gains had (trials × episodes × steps simulated; learners choose among ≤ 13 saved models on 50
validation episodes). **The bar** is the best deployable classical controller on the test episodes
(collision-free first, then R̄). LQR and MPC are references, not deployable controllers: centralised, full
state (every gap, speed and queued command), the known linear model (`sb3_cacc.optimal_control`).

{bars}

## Learners against the bar

Paired per test episode: mean of (learner's R̄ − the bar's R̄) ± its 95 % interval, and the learner's
speed amplification (median over episodes of the last vehicle's RMS speed error over the first's; ≤ 1
is string-stable) in brackets.

{gaps}
{early_section}
## Table II: R̄ per setting

{table2}

## Table I: N = 8

{table1}
{previous_section}
## The paper's numbers (docs/spec.md §10.3)

| method | scenario | avg headway / velocity | collisions | R̄, N = 5 / 8 / 10 |
|---|---|---|---|---|
{paper}

## One shared policy on other platoon sizes

Each per-setting DAMARL model (a policy shared by all agents) evaluated on every size, the same
{args.episodes} test episodes: R̄ (collisions).

{transfer}

## Training wall clock on this machine ({hours:.2f} h in all)

| method | scenario | N | seed | platoon steps | minutes |
|---|---|---|---|---|---|
{times}
{discussion(args)}
## Figures

""" + "\n".join(f"![{f}]({f})" for f in figures) + "\n"


if __name__ == "__main__":
    main()
