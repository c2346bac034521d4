"""The ``sb3_cacc tune`` subcommand: :func:`add_tune_parser` registers it, :func:`run_tune` runs it."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import Any

from ..registry import DEFAULT_ALGO, describe, names
from .runner import TuneError, TuneSettings, load_space, train_command, tune
from .storage import StorageError, mask_url, open_storage, redact, redacted_logging, secrets_of

STORAGE_ENV = "SB3_CACC_TUNE_STORAGE"
"""Environment variable read when ``--storage`` is not given (keeps a password off the command line)."""

DESCRIPTION = """\
Tune reward weights, filter gain ranges and (optionally) learner hyperparameters with Optuna.
Every trial trains with its sampled settings and is scored on the preset's published reward
(R̄ of docs/spec.md §10) on held-out seeds, collisions as a constraint (or, with --multi-objective,
safety / tracking / comfort as a Pareto front). Run the same command in several processes or
on several machines against one --storage to share the study; --n-trials is the study's budget.
"""


def _seed(text: str) -> int:
    """argparse type of ``--seed`` (as ``train``'s)."""
    from ..run_config import check_seed

    try:
        return check_seed(int(text), "the seed")
    except ValueError as exc:
        msg = str(exc) if text.strip().lstrip("+-").isdigit() else f"the seed must be an integer, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None


def add_tune_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``tune`` on an ``argparse`` subparsers object; its handler is :func:`run_tune`."""
    p = subparsers.add_parser("tune", help="tune reward weights, filter gains, learner hyperparameters (Optuna)",
                              description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    task = p.add_argument_group("the task (default: the search space's study section, then the built-in)")
    task.add_argument("--algo", choices=names(tunable=True), help="learner to tune: "
                      + describe(names(tunable=True)) + f" (default {DEFAULT_ALGO})")
    task.add_argument("--scenario", choices=("catchup", "slowdown"), help="scenario (default catchup)")
    task.add_argument("--n-vehicles", type=int, help="vehicles per platoon (default 8)")
    task.add_argument("--delay", type=float, help="action delay τ in seconds (default: the preset's, 0.5)")
    task.add_argument("--timesteps", type=int, help="platoon steps of training per trial (default 100000)")
    task.add_argument("--config", dest="config_file", metavar="FILE",
                      help="base train config of every trial (default: the algo's shipped config)")
    task.add_argument("--set", dest="overrides", action="append", nargs="+", metavar="KEY=VALUE",
                      help="override keys of the base train config, as train's --set (several per flag, and the "
                           "flag repeatable), e.g. learner.net_arch=[16] learner.batch_size=64 (default: none)")
    study = p.add_argument_group("the study")
    study.add_argument("--search-space", metavar="FILE", help="search-space YAML (default tuning/search_space.yaml)")
    study.add_argument("--n-trials", type=int, help="global budget: finished trials over all workers (default 50)")
    study.add_argument("--study-name", help="default {algo}-{scenario}-n{n_vehicles}")
    study.add_argument("--storage", metavar="URL",
                       help=f"journal file or SQLAlchemy URL (postgresql://user@host/db); default "
                            f"${STORAGE_ENV}, else OUT/study.journal")
    study.add_argument("--seed", type=_seed, help="sampler seed (trial k uses seed + k) and training seed (default 0)")
    study.add_argument("--out", metavar="DIR", help="best config and report folder (default runs/tune/STUDY)")
    study.add_argument("--threads", type=int, metavar="N",
                       help="torch CPU threads of this worker (default 1: several workers side by side do not "
                            "oversubscribe the cores)")
    study.add_argument("--multi-objective", action="store_true", default=None,
                       help="Pareto front of collisions, tracking reward and RMS acceleration (default: off, "
                            "single objective R̄ with collisions as a constraint)")
    study.add_argument("--baseline", action="store_true", default=None,
                       help="also score the base config itself: its values of the tuned keys are enqueued as a "
                            "trial (once per study), so the study ranks what it finds against where it started "
                            "(default: off)")
    study.add_argument("--pruner", choices=("median", "none"),
                       help="pruner of intermediate evaluations (default median)")
    score = p.add_argument_group("scoring")
    score.add_argument("--eval-episodes", type=int, help="episodes of each trial's final evaluation (default 20)")
    score.add_argument("--eval-seed", type=int, help="seed of the held-out evaluation episodes (default 10000)")
    score.add_argument("--n-evaluations", type=int, help="intermediate evaluations for pruning (default 2)")
    score.add_argument("--intermediate-episodes", type=int,
                       help="episodes of each intermediate evaluation (default 10)")
    score.add_argument("--prune-warmup", type=float, metavar="FRACTION",
                       help="fraction of each trial's training before the pruner may stop it (default 0.5; "
                            "0 = from the first evaluation, as studies before 2026-12-25)")
    score.add_argument("--trial-seeds", type=int, metavar="K",
                       help="training seeds per trial (seed, seed + 1, ...); a trial scores their mean R̄, "
                            "at K times the cost, when one seed's spread hides the effects (default 1)")
    score.add_argument("--max-collisions", type=int, help="constraint: collisions allowed (default 0)")
    workers = p.add_argument_group("workers (RDB storages)")
    workers.add_argument("--heartbeat-interval", type=int, help="seconds between heartbeats (default 60)")
    workers.add_argument("--grace-period", type=int, help="seconds without heartbeat before a trial is failed "
                                                          "and retried (default 180)")
    p.add_argument("--report", metavar="STUDY",
                   help="print STUDY's trials, best trial and importances; save plots (default: run the study)")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output, repeatable (default: quiet)")
    return p


_FIELDS = ("algo", "scenario", "n_vehicles", "delay", "timesteps", "config_file", "search_space", "n_trials",
           "study_name", "storage", "seed", "out", "multi_objective", "baseline", "pruner", "eval_episodes",
           "eval_seed", "n_evaluations", "intermediate_episodes", "prune_warmup", "trial_seeds", "max_collisions",
           "heartbeat_interval", "grace_period")


def _explicit(args: argparse.Namespace) -> dict[str, Any]:
    from ..run_config import parse_assignments

    values = {name: getattr(args, name, None) for name in _FIELDS}
    if values["storage"] is None and os.environ.get(STORAGE_ENV):
        values["storage"] = os.environ[STORAGE_ENV]
    try:
        items = [item for group in args.overrides or [] for item in group]
        values["overrides"] = parse_assignments(items) if items else None
    except ValueError as e:
        raise TuneError(str(e)) from None
    return values


def _report(args: argparse.Namespace, explicit: dict[str, Any]) -> int:
    import optuna

    from .report import report

    name = args.report
    out = Path(explicit["out"]) if explicit["out"] else Path("runs") / "tune" / name
    url = explicit["storage"] or str(out / "study.journal")
    if "://" not in url and not Path(url.removeprefix("journal:")).is_file():
        raise TuneError(f"no study journal at {url} (pass --storage or --out)")
    handle = open_storage(url)
    with redacted_logging(handle.secrets):
        try:
            study = optuna.load_study(study_name=name, storage=handle.storage)
        except KeyError:
            names = [s.study_name for s in optuna.get_all_study_summaries(handle.storage, include_best_trial=False)]
            raise TuneError(f"no study named {name!r} in {handle.masked}"
                            + (f"; studies there: {', '.join(names)}" if names else "")) from None
        print(report(study, out))
    return 0


def run_tune(args: argparse.Namespace) -> int:
    """Handle ``sb3_cacc tune``; returns the exit status (2 with one ``sb3_cacc: error:`` line on bad input)."""
    from ..utils import set_torch_threads

    set_torch_threads(getattr(args, "threads", None))
    optuna_logging(args.verbose)
    explicit: dict[str, Any] = {}
    try:
        explicit = _explicit(args)
        if args.report:
            return _report(args, explicit)
        space = load_space(explicit.get("search_space"))
        settings = TuneSettings.resolve(explicit, dict(space.study))
        result = tune(settings, space)
    except (TuneError, StorageError) as e:
        print(f"sb3_cacc: error: {redact(str(e), secrets_of(explicit.get('storage')))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sb3_cacc: interrupted; run the same command again to continue the study", file=sys.stderr)
        return 130
    except Exception as e:  # a database dropping out mid-study, ...: one clean line, never the password
        url = explicit.get("storage")
        msg = redact(str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__, secrets_of(url))
        print(f"sb3_cacc: error: {type(e).__name__}: {msg} (storage {mask_url(url) or 'default'})", file=sys.stderr)
        return 1
    study = result.study
    finished = sum(t.state.name in ("COMPLETE", "PRUNED") for t in study.get_trials(deepcopy=False))
    print(f"study {study.study_name}: {finished}/{settings.n_trials} trials finished ({result.n_run} here)")
    if result.best_config is not None:
        print(f"best config: {result.best_config}  (train it: {train_command(settings.algo, result.best_config)})")
    else:
        print("no complete trial satisfies the collision constraint yet; no best config written")
    return 0


def optuna_logging(verbose: int) -> None:
    """Optuna's INFO lines (one per trial) plus ours, on stderr."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.DEBUG if verbose > 1 else optuna.logging.INFO)
    log = logging.getLogger("sb3_cacc.tuning")
    if not log.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("[%(levelname).1s %(asctime)s] %(message)s"))
        log.addHandler(handler)
        log.propagate = False
    log.setLevel(logging.DEBUG if verbose else logging.INFO)


def main(argv: list[str] | None = None) -> int:
    """``python -m sb3_cacc.tuning``: the ``tune`` subcommand on its own."""
    parser = argparse.ArgumentParser(prog="sb3_cacc")
    add_tune_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["tune", *(sys.argv[1:] if argv is None else argv)])
    return run_tune(args)
