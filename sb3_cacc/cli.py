"""The ``sb3_cacc`` command line: ``train``, ``evaluate``, ``compare``, ``plot``, ``tune``.

``main(argv) -> int`` is the entry point (console script ``sb3_cacc``). Exit codes: 0 success,
1 a failed run (training diverged, an I/O error), 2 bad input (one line on stderr, no
traceback), 130 interrupted by Ctrl-C and 143 by SIGTERM (``train``: after saving the model
and a checkpoint).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import signal
import sys
from pathlib import Path
from typing import Any, Sequence

from . import __version__
from .controllers import CONTROLLERS
from .envs.config import PRESETS, SCENARIOS
from .registry import ALGOS, DEFAULT_ALGO, describe, learner
from .run_config import EnvSettings, check_seed, evaluation_settings, parse_assignments, parse_value

PROG = "sb3_cacc"


class UserError(ValueError):
    """Bad input from the command line: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage dump) and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Formatter(argparse.RawDescriptionHelpFormatter):
    def __init__(self, prog: str) -> None:
        super().__init__(prog, max_help_position=30, width=100)


# -- arguments ----------------------------------------------------------------------------

def _env_flags(p: argparse.ArgumentParser, source: str) -> None:
    """The environment flags of evaluate / compare / plot episode; defaults come from ``source``."""
    g = p.add_argument_group("environment (each defaults to " + source + ")")
    g.add_argument("--scenario", choices=SCENARIOS, help="leader profile: catchup or slowdown (default: see above)")
    g.add_argument("--n-vehicles", type=int, metavar="N", help="vehicles (agents) per platoon; a shared-policy "
                                                                 "model drives any size (default: see above)")
    g.add_argument("--delay", metavar="SEC[,SEC...]",
                   help="action delay tau in seconds, one number or one per vehicle (comma-separated) "
                        "(default: see above)")
    g.add_argument("--preset", choices=tuple(PRESETS), help="physical constants and reward weights "
                                                             "(default: see above)")
    g.add_argument("--set", dest="set", action="append", nargs="+", default=[], metavar="KEY=VALUE",
                   help="any other env setting or preset field, e.g. horizon=100 sensor_delay=0.1 "
                        "(same keys as train's env.*; default: none)")


def _parse_delay(text: str | None) -> Any:
    if text is None:
        return None
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UserError(f"--delay must be seconds, one number or a comma-separated list, got {text!r}") from None
    if not values:
        raise UserError(f"--delay must be seconds, one number or a comma-separated list, got {text!r}")
    return values[0] if len(values) == 1 else values


def _seed(text: str) -> int:
    """argparse type of every ``--seed`` (argparse's error names the flag)."""
    try:
        return check_seed(int(text), "the seed")
    except ValueError as exc:
        msg = str(exc) if text.strip().lstrip("+-").isdigit() else f"the seed must be an integer, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None


def _positive(text: str) -> int:
    """argparse type of a count that must be >= 1 (``--window``)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value}")
    return value


def _flat(items: list[list[str]]) -> list[str]:
    return [x for group in items for x in group]


def _quiet_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="no progress bar on stderr (default: a bar of episodes done per policy and setting "
                             "when stderr is a terminal)")


def _progress(args: argparse.Namespace, total: int, desc: str) -> Any:
    """A tqdm bar of episodes on stderr, or a stand-in that draws nothing (``--quiet``, not a terminal).

    Its ``advance(episodes)`` is what :func:`sb3_cacc.evaluation.evaluate` calls (fractions of an
    episode add up to ``total``; the rounding of the sum is clamped).
    """
    from tqdm.auto import tqdm

    class _Bar(tqdm):
        def advance(self, episodes: float) -> None:
            self.update(min(episodes, self.total - self.n))

    return _Bar(total=total, desc=desc, unit="episode", file=sys.stderr, leave=False, dynamic_ncols=True,
                disable=args.quiet or not sys.stderr.isatty(), bar_format="{desc}: {percentage:3.0f}%|{bar}| "
                "{n:.1f}/{total} episodes [{elapsed}<{remaining}]")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, formatter_class=_Formatter, description=(
        "DAMARL for CACC platoons: five commands, train, evaluate, compare, plot and tune (Optuna).\n\n"
        "All step counts are platoon steps (one step of one platoon, all its vehicles together),\n"
        "as the paper counts them. Run `sb3_cacc COMMAND --help` for each command's flags."),
        epilog="quick start:\n  sb3_cacc train --algo damarl --n-vehicles 3 --timesteps 20000 --out runs/demo\n"
               "  sb3_cacc evaluate runs/demo/model.zip --episodes 10\n"
               "  sb3_cacc plot episode runs/demo/model.zip --out episode.png")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    # train
    t = sub.add_parser("train", formatter_class=_Formatter, help="train a model into a run folder",
                       description="Train a learner of --algo (default: " + DEFAULT_ALGO + ") into a run "
                                   "folder (config.yml, command.txt, metadata.json, model.zip,\ncheckpoints/, tb/, "
                                   "eval_log.csv, train_log.csv, "
                                   "final_eval.json, curves.png).\n\nConfig precedence: the algo's shipped "
                                   "YAML < --config FILE < the shortcut flags < --set.\n"
                                   "Ctrl-C (exit 130) or SIGTERM (exit 143) saves model.zip and a checkpoint; "
                                   "--resume DIR continues\nfrom the last checkpoint (a finished run: nothing "
                                   "to do, no file changes).")
    t.add_argument("--algo", choices=ALGOS, default=None,
                   help=describe() + f" (default: {DEFAULT_ALGO})")
    t.add_argument("--config", metavar="FILE",
                   help="YAML with any subset of the config keys, or the name of a shipped one (damarl_paper: "
                        "the paper's hyperparameters; damarl_tuned: the first tuning study's training reward and "
                        "filter ranges; damarl_tuned_full: the second's, with its faster critic) (default: none)")
    t.add_argument("--set", dest="set", action="append", nargs="+", default=[], metavar="KEY=VALUE",
                   help="override config keys: learner.batch_size=64 env.n_vehicles=3 env.overrides.w3=-0.5 "
                        "(env.w3 also works); see --show-config (default: none)")
    t.add_argument("--scenario", choices=SCENARIOS, help="= --set env.scenario=... (default: catchup)")
    t.add_argument("--n-vehicles", type=int, metavar="N", help="= --set env.n_vehicles=N (default: 8)")
    t.add_argument("--delay", metavar="SEC[,SEC...]",
                   help="action delay in seconds, one or per vehicle (default: the preset's, 0.5 s for liu2024)")
    t.add_argument("--preset", choices=tuple(PRESETS), help="= --set env.preset=... (default: liu2024)")
    t.add_argument("--timesteps", type=int, metavar="STEPS",
                   help="training length in PLATOON STEPS, the paper's unit (one step of one platoon); with "
                        "--resume the new total (default: 1000000)")
    t.add_argument("--seed", type=_seed, help="seed of model, noise and training platoons, 0 .. 2**32 - 1 "
                                              "(default: 0)")
    t.add_argument("--n-platoons", type=int, metavar="P", help="platoons simulated side by side (default: 8)")
    t.add_argument("--out", metavar="DIR",
                   help="run folder (default: runs/<algo>_<scenario>_N<n>_seed<seed>_<k>, first free k)")
    t.add_argument("--force", action="store_true", help="overwrite a run folder holding another run (default: off)")
    t.add_argument("--resume", metavar="DIR",
                   help="continue the run in DIR from its last checkpoint (replay buffer and counters); only "
                        "--timesteps may change (default: off)")
    t.add_argument("--resume-if-exists", action="store_true",
                   help="make the command re-runnable (a grid cell, a requeued job): if --out holds this run, "
                        "continue it when unfinished (interrupted or killed), do nothing when finished, start it "
                        "over when it failed; else train as without the flag (default: off)")
    t.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar with live reward and collision rate (default: on when stderr is a terminal)")
    t.add_argument("--plot", action=argparse.BooleanOptionalAction, default=True,
                   help="write curves.png (Fig. 3) into the run folder at the end (default: on)")
    t.add_argument("--threads", type=int, metavar="N",
                   help="torch CPU threads of this process (default: 1, so that several runs or tuning workers "
                        "side by side do not oversubscribe the cores; torch's own default uses every core "
                        "in every process)")
    t.add_argument("--show-config", action="store_true",
                   help="print the resolved config (every key --set accepts) and exit (default: off)")
    t.add_argument("-v", "--verbose", action="count", default=0, help="print SB3's training tables (default: off)")

    # evaluate
    e = sub.add_parser("evaluate", formatter_class=_Formatter, help="the paper's metrics for a model or controller",
                       description="Evaluate a model or a classical controller with the paper's metrics "
                                   "(docs/spec.md §10) on the\nsame seeds: episode e uses seed + e. Prints the table; "
                                   "--json writes all metrics.")
    e.add_argument("model", nargs="?", metavar="MODEL.zip", help="a saved model (safe loading, no unpickling)")
    e.add_argument("--controller", choices=tuple(CONTROLLERS),
                   help="evaluate a classical controller instead of a model (default: none)")
    _gains_flag(e)
    _env_flags(e, "the model's training setting; for controllers: catchup, 8 vehicles, liu2024, 0.5 s")
    e.add_argument("--episodes", type=int, default=50, help="episodes (default: 50)")
    e.add_argument("--seed", type=_seed, default=0, help="seed of the first episode (default: 0)")
    e.add_argument("--json", metavar="PATH", help="write the metrics as JSON (default: none)")
    e.add_argument("--plot", metavar="PNG", help="also plot the first episode as in Fig. 4 (default: none)")
    e.add_argument("--trust-pickle", action="store_true",
                   help="load with SB3's full load (unpickles: trusted files only) (default: off)")
    _quiet_flag(e)

    # compare
    c = sub.add_parser("compare", formatter_class=_Formatter, help="several models/controllers, one table",
                       description="Evaluate several models and controllers on the same seeds and settings; print "
                                   "one table\nin the layout of the paper's Table I (headway / velocity, "
                                   "collisions) and Table II\n(R̄ by platoon size).")
    c.add_argument("entries", nargs="+", metavar="ENTRY",
                   help=f"MODEL.zip, {', '.join(CONTROLLERS)}, or LABEL=either (e.g. DAMARL=runs/a/model.zip)")
    c.add_argument("--scenarios", default=",".join(SCENARIOS), metavar="LIST",
                   help=f"comma-separated scenarios (default: {','.join(SCENARIOS)})")
    c.add_argument("--n-vehicles", metavar="LIST", help="platoon size(s), comma-separated, e.g. 5,8,10 "
                                                          "(default: the first model's, else 8)")
    c.add_argument("--delay", metavar="SEC[,SEC...]", help="action delay for all (default: the first model's, else "
                                                            "the preset's)")
    c.add_argument("--preset", choices=tuple(PRESETS), help="preset for all (default: the first model's, else liu2024)")
    c.add_argument("--set", dest="set", action="append", nargs="+", default=[], metavar="KEY=VALUE",
                   help="env settings for all, e.g. horizon=100 (default: none)")
    c.add_argument("--episodes", type=int, default=50, help="episodes per setting (default: 50)")
    c.add_argument("--seed", type=_seed, default=0, help="seed of the first episode (default: 0)")
    c.add_argument("--csv", metavar="PATH", help="write the results, one row per method and setting (default: none)")
    c.add_argument("--markdown", metavar="PATH", help="write the table as markdown (default: none)")
    c.add_argument("--plot", metavar="PNG", help="also plot the results as bars (default: none)")
    c.add_argument("--trust-pickle", action="store_true", help="full SB3 load for the models (default: off)")
    _quiet_flag(c)

    # plot
    p = sub.add_parser("plot", formatter_class=_Formatter, help="figures: episode (Fig. 4), curves (Fig. 3), compare",
                       description="Write PNG figures.")
    psub = p.add_subparsers(dest="figure", metavar="FIGURE", parser_class=_Parser)
    psub.required = True
    pe = psub.add_parser("episode", formatter_class=_Formatter, help="headway and velocity per vehicle (Fig. 4)",
                         description="Headway and velocity of each vehicle over one episode (the paper's Fig. 4).")
    pe.add_argument("model", nargs="?", metavar="MODEL.zip", help="a saved model")
    pe.add_argument("--controller", choices=tuple(CONTROLLERS),
                    help="plot a classical controller instead of a model (default: none)")
    _gains_flag(pe)
    _env_flags(pe, "the model's training setting; for controllers: catchup, 8 vehicles, liu2024, 0.5 s")
    pe.add_argument("--seed", type=_seed, default=0, help="episode seed (default: 0)")
    pe.add_argument("--out", required=True, metavar="PNG", help="output file (required)")
    pe.add_argument("--trust-pickle", action="store_true", help="full SB3 load (default: off)")
    pc = psub.add_parser("curves", formatter_class=_Formatter, help="learning curves of a run folder (Fig. 3)",
                         description="Average reward and collision rate over training (the paper's Fig. 3).")
    pc.add_argument("run_dir", metavar="RUN_DIR", help="a run folder of `sb3_cacc train`")
    pc.add_argument("--out", metavar="PNG", help="output file (default: RUN_DIR/curves.png)")
    pc.add_argument("--window", type=_positive, default=20,
                    help="running mean over this many episodes, >= 1 (default: 20)")
    pb = psub.add_parser("compare", formatter_class=_Formatter, help="compare results as bars",
                         description="Bars of R̄ and collisions from `sb3_cacc compare --csv`.")
    pb.add_argument("csv", metavar="RESULTS.csv", help="the CSV of `sb3_cacc compare --csv`")
    pb.add_argument("--out", required=True, metavar="PNG", help="output file (required)")

    # tune (sb3_cacc.tuning)
    from .tuning import add_tune_parser

    add_tune_parser(sub)
    return parser


# -- train --------------------------------------------------------------------------------

_TRAIN_SHORTCUTS = {"scenario": "env.scenario", "n_vehicles": "env.n_vehicles", "delay": "env.delay",
                    "preset": "env.preset", "timesteps": "timesteps", "seed": "seed", "n_platoons": "n_platoons"}


def _default_out(cfg: Any) -> Path:
    base = Path("runs") / f"{cfg.algo}_{cfg.env.scenario}_N{cfg.env.n_vehicles}_seed{cfg.seed}"
    k = 1
    while Path(f"{base}_{k}").exists():
        k += 1
    return Path(f"{base}_{k}")


def cmd_train(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from .run_config import config_to_yaml, load_train_config
    from .run_folder import continuation, finished_steps, prepare_run_dir, read_run_config, resume_notes
    from .training import train
    from .utils import set_torch_threads

    set_torch_threads(args.threads)
    if args.resume_if_exists and (args.resume or args.force or not args.out):
        raise UserError("--resume-if-exists goes with --out DIR and the run's flags, not with --resume or --force")
    overrides: dict[str, Any] = {}
    for name, key in _TRAIN_SHORTCUTS.items():
        value = getattr(args, name)
        if value is not None:
            overrides[key] = value if name != "delay" else _parse_delay(value)
    overrides.update(parse_assignments(_flat(args.set)))
    if args.resume:
        changed = [f"--{n.replace('_', '-')}" for n in ("algo", "config", *_TRAIN_SHORTCUTS)
                   if n != "timesteps" and getattr(args, n) is not None] + (["--set"] if args.set else [])
        changed += ["--out"] if args.out else []
        changed += ["--force"] if args.force else []
        if changed:
            raise UserError(f"--resume continues a run as configured; {', '.join(changed)} cannot change it "
                            "(only --timesteps can)")
        out = Path(args.resume)
        cfg = read_run_config(out)
        if args.timesteps is not None:
            cfg.timesteps = args.timesteps
            cfg.validate()
    else:
        cfg = load_train_config(args.algo or DEFAULT_ALGO, args.config, overrides)
        out = Path(args.out) if args.out else _default_out(cfg)
    if args.show_config:
        sys.stdout.write(config_to_yaml(cfg))
        return 0
    resume, force = bool(args.resume), args.force
    if args.resume_if_exists:
        action = continuation(out, cfg)  # refuses a folder holding another run
        if action == "done":
            print(f"{out} already holds this run, finished; nothing to do, no file changed", file=sys.stderr)
            return 0
        resume, force = action == "resume", action == "restart"
    if not resume and not force:
        prepare_run_dir(out, cfg)  # refuse a folder holding another run before saying anything
    if args.resume:
        done = finished_steps(out, cfg.timesteps)
        if done is not None:
            print(f"{out} already finished at {done} platoon steps (of {cfg.timesteps}); nothing to do, no file "
                  f"changed. To train further: {PROG} train --resume {shlex.quote(str(out))} --timesteps N",
                  file=sys.stderr)
            return 0
    if resume:
        for note in resume_notes(out):
            print(f"{PROG}: {out}: {note}", file=sys.stderr)
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    command = shlex.join([PROG, *argv])
    compiling = ""
    if cfg.compiles_updates():
        why = " (auto: a run of >= 100k platoon steps; learner.compile_updates=false for the eager update)" \
            if cfg.learner.compile_updates == "auto" else ""
        compiling = f"; the update runs through torch.compile{why}: its first step compiles (~1 min)"
    extension = (" with the predictive gain action (our extension, not the paper's method)"
                 if cfg.env.predictive_gain_action else "")
    print(f"{'resuming' if resume else 'training'} {cfg.algo}{extension} for {cfg.timesteps} platoon steps "
          f"-> {out}{compiling}", file=sys.stderr)
    try:
        model = train(cfg, out, progress_bar=progress, verbose=args.verbose, resume=resume, force=force,
                      command=command)
    except KeyboardInterrupt as exc:
        signum = getattr(exc, "signum", signal.SIGINT)
        why = "interrupted" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}"
        if (out / "checkpoints" / "latest.json").is_file():
            print(f"\n{PROG}: {why}; model saved to {out / 'model.zip'}; continue with: "
                  f"{PROG} train --resume {shlex.quote(str(out))}", file=sys.stderr)
        else:
            print(f"\n{PROG}: {why} before training started; nothing saved", file=sys.stderr)
        return 128 + signum
    from .steps import platoon_steps

    if args.plot:
        from .plotting import plot_curves

        try:
            plot_curves(out, out / "curves.png")
        except ValueError:
            pass  # too short for any finished episode
    final = out / "final_eval.json"
    done = platoon_steps(model)
    print(f"done: {done} platoon steps{_overshoot(cfg, model, done)}; model: {out / 'model.zip'}",
          file=sys.stderr)
    if final.is_file():
        metrics = json.loads(final.read_text())
        print(format_table([(cfg.algo, metrics)], _describe(cfg.env.scored(), metrics["episodes"], cfg.eval_seed)))
    return 0


def _overshoot(cfg: Any, model: Any, done: int) -> str:
    """Why a run trained past ``--timesteps``: it moves all its platoons one step at a time and,
    on-policy, in whole rollouts, and stops at the first such multiple at or above the request."""
    if done <= cfg.timesteps:
        return ""
    spec = learner(cfg.algo)
    if spec.family == "nc":
        n, what = cfg.a2c.n_steps, "a2c.n_steps"
    elif spec.on_policy:
        n, what = int(model.n_steps), "n_steps"
    else:
        n, what = 1, ""
    unit = f"whole rollouts of {what}={n} steps x {cfg.n_platoons} platoons" if n > 1 else \
        f"steps of all {cfg.n_platoons} platoons at once"
    return (f" (--timesteps {cfg.timesteps} rounded up: training moves in {unit} = {n * cfg.n_platoons} platoon "
            "steps)")


# -- evaluate -----------------------------------------------------------------------------

def _settings(args: argparse.Namespace, base: EnvSettings) -> EnvSettings:
    """``base`` with the command's environment flags applied (:func:`~sb3_cacc.run_config.evaluation_settings`)."""
    return evaluation_settings(base, scenario=getattr(args, "scenario", None),
                               n_vehicles=getattr(args, "n_vehicles", None),
                               delay=_parse_delay(getattr(args, "delay", None)), preset=getattr(args, "preset", None),
                               overrides=parse_assignments(_flat(getattr(args, "set", []) or [])))


def _checker(loaded: Any) -> Any:
    """The ``check`` of :func:`~sb3_cacc.evaluation.evaluate`: ``loaded`` must fit the env it is given."""
    from .loading import check_compatible

    return lambda env: check_compatible(loaded, env)


def _episodes(episodes: int, seed: int) -> str:
    return f"{episodes} episodes, seeds {seed}..{seed + episodes - 1}"


def _describe(settings: EnvSettings, episodes: int, seed: int) -> str:
    return f"{settings.describe()}; {_episodes(episodes, seed)}"


def _write_csv(path: str | Path, rows: list[dict[str, Any]]) -> None:
    """``rows`` as a CSV file (header from the first row), written atomically."""
    import csv
    import io

    from .utils import atomic_write_text

    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buffer.getvalue())


def format_table(rows: list[tuple[str, dict[str, Any]]], caption: str = "") -> str:
    """A markdown table of the paper's metrics, one row per (label, metrics)."""
    head = "| policy | collisions (episodes) | avg headway (m) | avg velocity (m/s) | R̄ (mean reward, no unit) |"
    lines = ([caption, ""] if caption else []) + [head, "|---|---:|---:|---:|---:|"]
    for label, m in rows:
        lines.append(f"| {label} | {m['collisions']} / {m['episodes']} | {m['avg_headway']:.1f} | "
                     f"{m['avg_velocity']:.1f} | {m['mean_reward']:.1f} |")
    return "\n".join(lines)


def _gains_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--gains", nargs="+", default=[], metavar="KEY=VALUE",
                        help="the controller's gains, e.g. k_p=0.71 k_d=1.9 alpha=1.0 (default: the class defaults)")


def _load_policy(args: argparse.Namespace) -> Any:
    """The model or controller of ``evaluate`` / ``plot episode``, with ``--gains`` for a controller."""
    from .loading import load_policy

    if args.gains and args.controller is None:
        raise UserError("--gains sets a controller's gains: use it with --controller")
    gains = {key: parse_value(value) for key, value in parse_assignments(args.gains, flag="--gains").items()}
    for key, value in gains.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise UserError(f"--gains {key}={value!r}: a gain must be a finite number")
    return load_policy(args.model, args.controller, trust_pickle=args.trust_pickle, controller_kwargs=gains)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from .evaluation import evaluate, record_episode
    from .utils import atomic_write_json

    if (args.model is None) == (args.controller is None):
        raise UserError("give either MODEL.zip or --controller {ovm,linear,predictive}")
    if args.episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {args.episodes}")
    loaded = _load_policy(args)
    settings = _settings(args, loaded.default_settings())
    kwargs = settings.env_kwargs()
    with _progress(args, args.episodes, loaded.label) as bar:
        metrics = evaluate(loaded.policy, n_episodes=args.episodes, seed=args.seed, n_platoons=min(args.episodes, 50),
                           progress=bar.advance, check=_checker(loaded), **kwargs)
    print(format_table([(loaded.label, metrics)], _describe(settings, args.episodes, args.seed)))
    if args.json:
        out = dict(metrics, policy=loaded.label, model=args.model, controller=args.controller,
                   settings=_jsonable(settings.env_kwargs()))
        atomic_write_json(args.json, out)
    if args.plot:
        from .plotting import plot_episode

        trace = record_episode(loaded.policy, seed=args.seed, **kwargs)
        plot_episode(trace, args.plot, title=f"{loaded.label}: {settings.scenario}, seed {args.seed}")
    return 0


# -- compare ------------------------------------------------------------------------------

STRUCTURAL = ("delay_aware", "ovm_filter", "gain_action", "predictive_gain_action", "predictive_gain_box",
              "alpha_range", "beta_range", "comm_range")
"""Env settings that belong to a method (its observation/action spaces), not to the comparison."""


def _list(text: str | None, kind: type, flag: str) -> list[Any]:
    if text is None:
        return []
    try:
        return [kind(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UserError(f"{flag} must be a comma-separated list, got {text!r}") from None


def cmd_compare(args: argparse.Namespace) -> int:
    from .evaluation import evaluate
    from .loading import parse_entry
    from .utils import atomic_write_text

    methods = [parse_entry(e, trust_pickle=args.trust_pickle) for e in args.entries]
    labels = [m.label for m in methods]
    if len(set(labels)) != len(labels):
        raise UserError(f"two entries have the same label ({', '.join(labels)}); name them LABEL=ENTRY")
    scenarios = _list(args.scenarios, str, "--scenarios")
    for s in scenarios:
        if s not in SCENARIOS:
            raise UserError(f"scenario {s!r} is not known; allowed values: {', '.join(SCENARIOS)}")
    first = next((m for m in methods if m.is_model), methods[0])
    common = first.default_settings()
    sizes = _list(args.n_vehicles, int, "--n-vehicles") if args.n_vehicles else [common.n_vehicles]
    if args.episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {args.episodes}")
    results: list[dict[str, Any]] = []
    for scenario in scenarios:
        for n in sizes:
            setting = evaluation_settings(common, scenario=scenario, n_vehicles=n, delay=_parse_delay(args.delay),
                                          preset=args.preset, overrides=parse_assignments(_flat(args.set)))
            for method in methods:
                own = method.default_settings()
                settings = EnvSettings(**{**vars(setting), **{k: getattr(own, k) for k in STRUCTURAL}})
                with _progress(args, args.episodes, f"{method.label} ({scenario}, N={n})") as bar:
                    m = evaluate(method.policy, n_episodes=args.episodes, seed=args.seed,
                                 n_platoons=min(args.episodes, 50), progress=bar.advance, check=_checker(method),
                                 **settings.env_kwargs())
                delay = settings.effective_delay()
                results.append({"method": method.label, "scenario": scenario, "n_vehicles": n,
                                "delay": delay if not isinstance(delay, list) else ",".join(map(str, delay)),
                                "preset": settings.preset, **{k: m[k] for k in (
                                    "episodes", "collisions", "avg_headway", "avg_velocity", "mean_reward",
                                    "reward_std", "collision_rate", "min_headway")}})
    table = compare_table(results, labels, scenarios, sizes, args.episodes)
    caption = setting.describe(setting=False)  # the delay, preset and overrides of every setting
    print(f"{', '.join(scenarios)}; N = {', '.join(map(str, sizes))}; {caption}; {args.episodes} episodes per "
          f"setting, seeds {args.seed}..{args.seed + args.episodes - 1}\n")
    print(table)
    if args.markdown:
        atomic_write_text(args.markdown, table + "\n")
    if args.csv:
        _write_csv(args.csv, results)
    if args.plot:
        import tempfile

        from .plotting import plot_compare

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(args.csv) if args.csv else Path(tmp) / "results.csv"
            if not args.csv:
                _write_csv(path, results)
            plot_compare(path, args.plot)
    return 0


def compare_table(results: list[dict[str, Any]], labels: list[str], scenarios: list[str], sizes: list[int],
                  episodes: int) -> str:
    """Markdown in the layout of the paper's Tables I and II: methods as columns; per scenario the
    rows avg headway (m) / velocity (m/s) and collisions (episodes with one, per N when several),
    then R̄ (the paper's mean episode reward, dimensionless) for N = a / b / c."""
    value = {(r["method"], r["scenario"], r["n_vehicles"]): r for r in results}
    lines = ["| | " + " | ".join(labels) + " |", "|---|" + "---:|" * len(labels)]
    for scenario in scenarios:
        name = scenario.capitalize()
        for n in sizes:
            at = f" (N = {n})" if len(sizes) > 1 else ""
            cells = [f"{value[(m, scenario, n)]['avg_headway']:.1f} / {value[(m, scenario, n)]['avg_velocity']:.1f}"
                     for m in labels]
            lines.append(f"| {name}{at} avg headway (m) / velocity (m/s) | " + " | ".join(cells) + " |")
            cells = [str(value[(m, scenario, n)]["collisions"]) for m in labels]
            lines.append(f"| {name}{at} collisions (of {episodes}) | " + " | ".join(cells) + " |")
        cells = [" / ".join(f"{value[(m, scenario, n)]['mean_reward']:.1f}" for n in sizes) for m in labels]
        lines.append(f"| {name} R̄ (mean episode reward, no unit), N = {' / '.join(map(str, sizes))} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


# -- plot ---------------------------------------------------------------------------------

def cmd_plot(args: argparse.Namespace) -> int:
    from . import plotting

    if args.figure == "episode":
        from .evaluation import record_episode

        if (args.model is None) == (args.controller is None):
            raise UserError("give either MODEL.zip or --controller {ovm,linear,predictive}")
        loaded = _load_policy(args)
        settings = _settings(args, loaded.default_settings())
        trace = record_episode(loaded.policy, seed=args.seed, check=_checker(loaded), **settings.env_kwargs())
        path = plotting.plot_episode(trace, args.out, title=f"{loaded.label}: {settings.scenario}, "
                                                            f"N = {settings.n_vehicles}, seed {args.seed}")
    elif args.figure == "curves":
        path = plotting.plot_curves(args.run_dir, args.out or Path(args.run_dir) / "curves.png", window=args.window)
    else:
        path = plotting.plot_compare(args.csv, args.out)
    print(f"wrote {path}", file=sys.stderr)
    return 0


# -- entry point --------------------------------------------------------------------------

def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text.strip("'\"") if isinstance(exc, KeyError) else text


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (0, 1 failed run, 2 bad input, 130 Ctrl-C)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, usage errors
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    from .common.guards import TrainingDivergedError

    try:
        if args.command == "train":
            return cmd_train(args, argv)
        if args.command == "evaluate":
            return cmd_evaluate(args)
        if args.command == "compare":
            return cmd_compare(args)
        if args.command == "tune":
            from .tuning import run_tune

            return run_tune(args)
        return cmd_plot(args)
    except TrainingDivergedError as exc:
        print(f"{PROG}: error: training diverged: {_one_line(exc)}; the last checkpoint is intact", file=sys.stderr)
        return 1
    except (ValueError, FileNotFoundError, IsADirectoryError, NotADirectoryError) as exc:
        print(f"{PROG}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\n{PROG}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        print(f"{PROG}: error: {_one_line(exc)}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
