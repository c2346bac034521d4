"""``sb3_cacc tune --report STUDY``: a table of trials, the best trial, importances, and plots.

Plots are Optuna's own: PNG through ``optuna.visualization.matplotlib`` (always), HTML through
``optuna.visualization`` when plotly is installed. ``trials.csv`` holds one row per trial.
"""

from __future__ import annotations

import csv
import io
import math
import warnings
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState

from .objective import BASELINE_ATTR, METRIC_ATTRS
from .runner import best_trials


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return str(value)


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(len(header))]
    line = lambda r: "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip()  # noqa: E731
    return "\n".join([line(header), line(["-" * w for w in widths])] + [line(r) for r in rows])


def _duration(t: FrozenTrial) -> str:
    d = t.duration
    return "-" if d is None else f"{d.total_seconds():.1f}s"


def trials_table(study: optuna.Study) -> str:
    trials = study.get_trials(deepcopy=False)
    names = study.metric_names or [f"value{i}" for i in range(len(study.directions))]
    params = sorted({p for t in trials for p in t.params})
    metrics = [m for m in ("collisions", "rms_acceleration") if m not in names]
    header = ["#", "state", *names, *metrics, "duration", *params]
    rows = []
    for t in trials:
        values = list(t.values) if t.values else [None] * len(names)
        retry_of = t.system_attrs.get("failed_trial")
        note = "" if retry_of is None else f" (retry of {retry_of})"
        note += " (baseline)" if t.user_attrs.get(BASELINE_ATTR) else ""
        rows.append([str(t.number), t.state.name + note, *map(_fmt, values),
                     *(_fmt(t.user_attrs.get(m)) for m in metrics), _duration(t),
                     *(_fmt(t.params.get(p)) for p in params)])
    return _table(rows, header)


def importances(study: optuna.Study) -> dict[str, float] | None:
    """Parameter importances of the (first) objective; ``None`` with fewer than two complete trials."""
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if len({tuple(sorted(t.params.items())) for t in complete}) < 2:
        return None
    target = None if len(study.directions) == 1 else (lambda t: t.values[1])
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return optuna.importance.get_param_importances(study, target=target)
    except (RuntimeError, ValueError, ZeroDivisionError):
        return None


def save_plots(study: optuna.Study, out_dir: Path, html: bool = True) -> list[Path]:
    """Optuna's history, importance, intermediate-value and (multi-objective) Pareto-front plots
    (PNG, and HTML when plotly is installed and ``html``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna.visualization as vis
    import optuna.visualization.matplotlib as vis_mpl

    out_dir.mkdir(parents=True, exist_ok=True)
    multi = len(study.directions) > 1
    names = study.metric_names or [f"value{i}" for i in range(len(study.directions))]
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    kwargs_first = {"target": (lambda t: t.values[1]), "target_name": names[1]} if multi else {}
    plots: dict[str, tuple[Any, dict[str, Any]]] = {
        "history": ("plot_optimization_history", kwargs_first),
        "intermediate_values": ("plot_intermediate_values", {}),
    }
    if importances(study) is not None:
        plots["importances"] = ("plot_param_importances", kwargs_first)
    if multi and complete:
        plots["pareto_front"] = ("plot_pareto_front", {"target_names": names})
    written = []
    for name, (func, kwargs) in plots.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                getattr(vis_mpl, func)(study, **kwargs)
                fig = plt.gcf()
                fig.set_size_inches(8, 5)
                fig.tight_layout()
                fig.savefig(out_dir / f"{name}.png", dpi=100)
                written.append(out_dir / f"{name}.png")
            except (ValueError, RuntimeError, ZeroDivisionError):
                pass
            finally:
                plt.close("all")
            if not html:
                continue
            try:
                getattr(vis, func)(study, **kwargs).write_html(out_dir / f"{name}.html")
                written.append(out_dir / f"{name}.html")
            except ImportError:  # plotly is optional
                pass
            except (ValueError, RuntimeError, ZeroDivisionError):
                pass
    return written


def write_trials_csv(study: optuna.Study, path: Path) -> None:
    from ..utils import atomic_write_text

    trials = study.get_trials(deepcopy=False)
    params = sorted({p for t in trials for p in t.params})
    names = study.metric_names or [f"value{i}" for i in range(len(study.directions))]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["number", "state", *names, *METRIC_ATTRS, "duration_s", "retry_of", *params])
    for t in trials:
        values = list(t.values) if t.values else [""] * len(names)
        w.writerow([t.number, t.state.name, *values, *(t.user_attrs.get(m, "") for m in METRIC_ATTRS),
                    "" if t.duration is None else t.duration.total_seconds(),
                    t.system_attrs.get("failed_trial", ""), *(t.params.get(p, "") for p in params)])
    atomic_write_text(path, buf.getvalue())


def report(study: optuna.Study, out_dir: Path | None = None) -> str:
    """The report's text; with ``out_dir``, also ``report/*.png|html`` and ``report/trials.csv`` there."""
    trials = study.get_trials(deepcopy=False)
    counts = {s.name: sum(t.state == s for t in trials) for s in TrialState}
    lines = [f"study {study.study_name}: {len(trials)} trials ("
             + ", ".join(f"{n.lower()} {c}" for n, c in counts.items() if c) + ")",
             "objectives: " + ", ".join(f"{n} ({d.name.lower()})" for n, d in zip(
                 study.metric_names or ["value"] * len(study.directions), study.directions)), "",
             trials_table(study), ""]
    best = best_trials(study)
    if not best:
        lines.append("best trial: none yet (no complete trial that satisfies the collision constraint)")
    else:
        label = "best trial" if len(best) == 1 and len(study.directions) == 1 else \
            f"Pareto front: trials {', '.join(str(t.number) for t in best)}; first"
        b = best[0]
        lines.append(f"{label}: #{b.number}, values {_fmt(list(b.values))}")
        lines += [f"  {k} = {_fmt(v)}" for k, v in sorted(b.params.items())]
        metrics = {k: v for k, v in b.user_attrs.items() if k in METRIC_ATTRS}
        if metrics:
            lines.append("  metrics: " + ", ".join(f"{k}={_fmt(v)}" for k, v in metrics.items()))
    imp = importances(study)
    lines.append("")
    if imp is None:
        lines.append("parameter importances: need at least two complete trials with different parameters")
    else:
        lines.append("parameter importances:")
        lines += [f"  {k:<32} {v:.3f}" for k, v in imp.items()]
    if out_dir is not None:
        folder = Path(out_dir) / "report"
        written = save_plots(study, folder)
        write_trials_csv(study, folder / "trials.csv")
        lines += ["", f"plots and trials.csv written to {folder}: " + ", ".join(p.name for p in written)]
    return "\n".join(lines)


__all__ = ["report", "trials_table", "importances", "save_plots", "write_trials_csv"]
