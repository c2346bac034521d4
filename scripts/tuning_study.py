"""Publish an Optuna study of ``sb3_cacc tune`` and its re-trained winner against the defaults.

    python scripts/tuning_study.py \\
        --study damarl-catchup-n8 docs/results/tuning/damarl-catchup-n8.journal \\
        --tuned runs/tune31/tuned-catchup-n8-s30{0,1,2} --default runs/tune31/default-catchup-n8-s30{0,1,2} \\
        --out docs/results/tuning

For each ``--study NAME STORAGE`` (repeatable): the trials by state, the wall-clock the study ran
(the union of its trials' intervals, so the pauses between sessions do not count) and its
core-hours (the sum of the trials' durations: every worker trains on one core), the best trial's
value and parameters, the parameter importances and Optuna's figures (optimisation history,
importances, intermediate values; ``OUT/NAME/*.png`` and ``trials.csv``), and how well each
intermediate (pruning) evaluation predicted the final score (Spearman's rank correlation over the
complete trials).

``--tuned`` and ``--default`` are run folders of ``sb3_cacc train`` (the winner's config and the
default config, fresh seeds, the published rows' budget; any settings, compared per setting).
Each is scored as the results page scores a run (``scripts/score_runs.py``: the model chosen
among its checkpoints on 50 validation episodes, then 500 test episodes, seeds 100000+, cached).
``OUT/study.json`` holds the studies,
``n_trials`` and ``best_params`` (of the first study unless ``--winner`` names another), and the
two configs' test R̄, collisions and speed amplification per seed and as mean ± std over seeds
(population std, as the page's), as the ``comparison`` of the winner's study. A study's
comparison already in ``OUT/study.json`` is kept when this run scores none for it, so the
summary can be refreshed (a study resumed, another one re-trained) without the run folders of
the earlier comparisons.
"""

from __future__ import annotations

import argparse
import json
import sys
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.trial import FrozenTrial, TrialState

SCRIPTS = Path(__file__).resolve().parent
sys.path.insert(0, str(SCRIPTS))

from sb3_cacc.tuning.runner import BASELINE_ATTR, best_trials  # noqa: E402
from sb3_cacc.tuning.report import importances, save_plots, write_trials_csv  # noqa: E402
from sb3_cacc.tuning.storage import open_storage  # noqa: E402
from sb3_cacc.utils import atomic_write_json  # noqa: E402

CONFIG_KEYS = ("mean_reward", "collisions", "speed_amplification", "gap")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--study", nargs=2, action="append", required=True, metavar=("NAME", "STORAGE"),
                   help="a study and its storage (journal file or URL); repeatable")
    p.add_argument("--winner", metavar="NAME", help="the study whose best trial was re-trained (default: the first)")
    p.add_argument("--tuned", type=Path, nargs="*", default=[], help="run folders of the winner's config")
    p.add_argument("--default", type=Path, nargs="*", default=[], help="run folders of the default config")
    p.add_argument("--out", type=Path, default=Path("docs/results/tuning"), help="output folder")
    p.add_argument("--episodes", type=int, default=500, help="test episodes per run (default 500)")
    p.add_argument("--eval-cache", type=Path, default=Path("runs/reproduce/evaluations"),
                   help="evaluation cache, shared with the results page (default runs/reproduce/evaluations)")
    return p.parse_args(argv)


def active_hours(trials: list[FrozenTrial]) -> float:
    """Hours in which at least one trial ran: the union of the trials' [start, complete] intervals."""
    spans = sorted((t.datetime_start, t.datetime_complete) for t in trials
                   if t.datetime_start is not None and t.datetime_complete is not None)
    total, end = 0.0, None
    for start, stop in spans:
        if end is None or start > end:
            total, end = total + (stop - start).total_seconds(), stop
        elif stop > end:
            total, end = total + (stop - end).total_seconds(), stop
    return total / 3600


def spearman(x: list[float], y: list[float]) -> float | None:
    """Spearman's rank correlation (average ranks for ties); ``None`` with fewer than 3 pairs."""
    if len(x) < 3:
        return None

    def ranks(v: list[float]) -> np.ndarray:
        a = np.asarray(v, dtype=float)
        order = a.argsort(kind="stable")
        r = np.empty(len(a))
        r[order] = np.arange(len(a), dtype=float)
        for value in np.unique(a):  # ties share their mean rank
            r[a == value] = r[a == value].mean()
        return r

    rx, ry = ranks(x), ranks(y)
    if rx.std() == 0 or ry.std() == 0:
        return None
    return float(np.corrcoef(rx, ry)[0, 1])


def summarize_study(study: optuna.Study, storage: str) -> dict[str, Any]:
    """The study's counts, time, best trial, importances and how its pruning evaluations predicted the end."""
    trials = study.get_trials(deepcopy=False)
    counts = {s.name.lower(): n for s in TrialState if (n := sum(t.state == s for t in trials))}
    finished = [t for t in trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    definition = dict(study.user_attrs.get("definition", {}))
    definition.pop("base_config", None)
    out: dict[str, Any] = {
        "name": study.study_name, "storage": storage, "definition": definition,
        "n_trials": len(finished), "states": counts,
        "wall_clock_hours": round(active_hours(trials), 3),
        "core_hours": round(sum(t.duration.total_seconds() for t in trials if t.duration is not None) / 3600, 3),
        "first_trial_start": min((t.datetime_start for t in trials if t.datetime_start), default=None),
    }
    ranked = best_trials(study)  # the tuner's own choice: feasible (collision constraint), best first
    if ranked:
        best = ranked[0]
        out["best"] = {"number": best.number, "value": best.values[0], "params": best.params,
                       "metrics": {k: v for k, v in best.user_attrs.items() if k != "worker"}}
    baseline = [t for t in trials if t.user_attrs.get(BASELINE_ATTR)]
    if baseline:  # the base config scored as a trial (sb3_cacc tune --baseline): where the study started
        t = baseline[0]
        values = sorted((c.values[0] for c in complete), reverse=True)
        out["baseline"] = {"number": t.number, "state": t.state.name.lower(), "params": t.params,
                           "value": t.values[0] if t.values else None,
                           "rank": values.index(t.values[0]) + 1 if t.state == TrialState.COMPLETE else None,
                           "of": len(values)}
    out["importances"] = importances(study)
    steps = sorted({s for t in complete for s in t.intermediate_values})
    def reached(step: int) -> list[FrozenTrial]:
        return [t for t in complete if step in t.intermediate_values]

    out["pruning_evaluations"] = [
        {"step": s, "spearman_with_final": spearman([t.intermediate_values[s] for t in reached(s)],
                                                     [t.values[0] for t in reached(s)]),
         "n_complete": len(reached(s)),
         "pruned_here": sum(t.state == TrialState.PRUNED and max(t.intermediate_values, default=None) == s
                            for t in trials)}
        for s in steps]
    if isinstance(out["first_trial_start"], datetime):
        out["first_trial_start"] = out["first_trial_start"].isoformat(timespec="seconds")
    return out


def aggregate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-seed rows and, for each metric, mean and std over seeds (population std, as the page's)."""
    summary: dict[str, Any] = {"seeds": len(rows), "runs": rows}
    for key in CONFIG_KEYS:
        values = [r[key] for r in rows if r.get(key) is not None]
        if values:
            summary[key] = {"mean": float(np.mean(values)), "std": float(np.std(values))}
    return summary


def score_runs(runs: list[Path], args: argparse.Namespace) -> list[dict[str, Any]]:
    import score_runs as scorer  # the page's protocol (validation choice, 500 test episodes, the bar)

    sargs = scorer.parse_args([str(r) for r in runs] + ["--episodes", str(args.episodes),
                                                        "--eval-cache", str(args.eval_cache)])
    rows = []
    for run in runs:
        r = scorer.score(run, sargs)
        rows.append({"run": run.name, "setting": f"{r['scenario']}-n{r['n']}", "model": r["model"],
                     "mean_reward": r["mean_reward"],
                     "collisions": r["collisions"], "episodes": r["episodes"],
                     "speed_amplification": r["speed_amplification"], "gap": r["gap"],
                     "bar_reward": r["bar_reward"]})
        print(f"{run.name}: R̄ {r['mean_reward']:.2f} ({r['collisions']}/{r['episodes']}), "
              f"amp. {r['speed_amplification']}, gap to the bar {r['gap']:+.2f}", flush=True)
    return rows


def previous_comparisons(path: Path) -> dict[str, Any]:
    """``{study: comparison}`` of an earlier ``study.json`` (also the layout before studies held
    their own: one top-level ``comparison`` of its ``winner``); ``{}`` when there is none."""
    if not path.is_file():
        return {}
    data = json.loads(path.read_text())
    kept = {s["name"]: s["comparison"] for s in data.get("studies", []) if s.get("comparison")}
    if data.get("comparison") and data.get("winner"):
        kept.setdefault(data["winner"], data["comparison"])
    return kept


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    from sb3_cacc.utils import set_torch_threads

    set_torch_threads(1)
    studies = []
    for name, url in args.study:
        handle = open_storage(url)
        study = optuna.load_study(study_name=name, storage=handle.storage)
        summary = summarize_study(study, handle.masked)
        folder = args.out / name
        save_plots(study, folder, html=False)
        write_trials_csv(study, folder / "trials.csv")
        summary["figures"] = sorted(p.name for p in folder.glob("*.png"))
        studies.append(summary)
        best = summary.get("best", {})
        print(f"{name}: {summary['n_trials']} finished ({summary['states']}), "
              f"{summary['wall_clock_hours']:.2f} h, {summary['core_hours']:.2f} core-h, "
              f"best #{best.get('number')} {best.get('value')}", flush=True)
    winner = next((s for s in studies if s["name"] == (args.winner or studies[0]["name"])), None)
    if winner is None:
        raise SystemExit(f"error: --winner {args.winner} is none of the --study names")
    kept = previous_comparisons(args.out / "study.json")
    for summary in studies:
        if summary["name"] in kept:
            summary["comparison"] = kept[summary["name"]]
            print(f"{summary['name']}: the re-trained comparison kept from {args.out / 'study.json'}")
    if args.tuned or args.default:
        tuned, default = score_runs(args.tuned, args), score_runs(args.default, args)
        winner["comparison"] = {
            "protocol": f"each run's model chosen on 50 validation episodes (seeds 1000000+) among its checkpoints, "
                        f"then {args.episodes} test episodes (seeds 100000+), as the results page",
            **{setting: {"tuned": aggregate([r for r in tuned if r["setting"] == setting]),
                         "default": aggregate([r for r in default if r["setting"] == setting])}
               for setting in dict.fromkeys(r["setting"] for r in tuned + default)},
        }
    result: dict[str, Any] = {"studies": studies, "winner": winner["name"], "n_trials": winner["n_trials"],
                              "best_params": winner.get("best", {}).get("params"),
                              "comparison": winner.get("comparison")}
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.out / "study.json", result)
    print(f"wrote {args.out / 'study.json'}")


if __name__ == "__main__":
    main()
