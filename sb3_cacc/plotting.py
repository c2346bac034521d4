"""PNG figures in the paper's style, drawn with matplotlib's Agg canvas (no display needed).

- :func:`plot_episode`: headway and velocity of each vehicle over one episode (the paper's Fig. 4);
- :func:`plot_curves`: learning curves of a run folder (Fig. 3), from ``eval_log.csv`` and
  ``train_log.csv``, every drawn element named in the legend;
- :func:`plot_compare`: the ``compare`` results (CSV) as bars of R̄ and collisions per setting.

Every function writes the file atomically and returns its path.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import numpy as np

from .utils import atomic_write_bytes


def _figure(rows: int, cols: int = 1, size: tuple[float, float] = (7.0, 6.0)) -> tuple[Any, Any]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    return fig, axes


def _save(fig: Any, path: str | Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    path = Path(path)
    atomic_write_bytes(path, buffer.getvalue())
    return path


def plot_episode(trace: dict[str, Any], path: str | Path, title: str = "") -> Path:
    """Fig. 4: gaps (top) and speeds (bottom, leader dashed) of every vehicle over an episode.

    ``trace`` is :func:`sb3_cacc.evaluation.record_episode`'s output.
    """
    return _save(episode_figure(trace, title), path)


def episode_figure(trace: dict[str, Any], title: str = "") -> Any:
    """The figure of :func:`plot_episode` (a matplotlib ``Figure``), not yet written.

    One legend for both panels, below them (it covers no line): the vehicles' colours, the leader
    (drawn in the velocity panel only, and named so) and a collision. The axes show plain values,
    never an offset (``+1.5e1``), and span at least :data:`MIN_SPAN` so that a platoon holding its
    speed reads as flat, not as noise."""
    fig, axes = _figure(2, size=(7.5, 6.4))
    t, h, v = np.asarray(trace["time"]), np.asarray(trace["headway"]), np.asarray(trace["velocity"])
    ax_h, ax_v = axes[0, 0], axes[1, 0]
    for i in range(h.shape[1]):
        ax_h.plot(t, h[:, i], lw=1.2, label=f"CAV {i + 1}")
        ax_v.plot(t, v[:, i], lw=1.2, label=f"CAV {i + 1}")
    handles = list(ax_h.get_lines())
    if "leader" in trace and len(trace["leader"]):
        handles += ax_v.plot(t, np.asarray(trace["leader"]).reshape(len(t), -1)[:, 0], "k--", lw=1.0,
                             label="leader (velocity)")
    step = trace.get("collision_step")
    if step is not None:
        for ax in (ax_h, ax_v):
            line = ax.axvline(t[min(step, len(t) - 1)], color="red", ls=":", lw=1.0, label="collision")
        handles.append(line)
    ax_h.set_ylabel("headway (m)")
    ax_v.set_ylabel("velocity (m/s)")
    ax_v.set_xlabel("time (s)")
    ax_h.set_title(title or "Headway and velocity of each vehicle")
    for ax, key in ((ax_h, "headway"), (ax_v, "velocity")):
        ax.grid(alpha=0.3)
        ax.ticklabel_format(axis="y", useOffset=False, style="plain")
        low, high = ax.get_ylim()
        if high - low < MIN_SPAN[key]:
            mid = (high + low) / 2
            ax.set_ylim(mid - MIN_SPAN[key] / 2, mid + MIN_SPAN[key] / 2)
    fig.legend(handles=handles, fontsize=7, ncol=min(6, len(handles)), loc="outside lower center")
    return fig


MIN_SPAN = {"headway": 2.0, "velocity": 1.0}
"""The smallest y-range of :func:`episode_figure`'s panels (m, m/s)."""


def _read_rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _running_mean(y: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` values at every index (fewer at the start)."""
    c = np.concatenate([[0.0], np.cumsum(y)])
    i = np.arange(1, len(y) + 1)
    lo = np.maximum(i - window, 0)
    return (c[i] - c[lo]) / (i - lo)


def _per_step(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One point per distinct ``x`` (its last value): episodes that end at the same platoon step
    (every platoon of a short run) would otherwise draw a vertical segment."""
    keep = np.r_[x[1:] != x[:-1], True]
    return x[keep], y[keep]


def plot_curves(run_dir: str | Path, path: str | Path, window: int = 20) -> Path:
    """Fig. 3: average reward over training and the collision rate, against platoon steps.

    Drawn: every finished training episode (dots), their running mean over the last ``window``
    episodes (only once at least ``window`` episodes ended at 3 or more distinct steps: fewer
    would draw a mean of fewer episodes than the label says, or a vertical segment), and the
    periodic evaluations (deterministic policy) with ±1 standard deviation over their episodes.
    """
    return _save(curves_figure(run_dir, window), path)


def curves_figure(run_dir: str | Path, window: int = 20) -> Any:
    """The figure of :func:`plot_curves` (a matplotlib ``Figure``), not yet written."""
    run_dir = Path(run_dir)
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
        raise ValueError(f"window must be an integer >= 1 (episodes of the running mean), got {window!r}")
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run folder not found: {run_dir}")
    evals, episodes = _read_rows(run_dir / "eval_log.csv"), _read_rows(run_dir / "train_log.csv")
    if not evals and not episodes:
        raise ValueError(f"{run_dir} has no eval_log.csv or train_log.csv to plot (not a run folder, or no "
                         "episode finished yet)")
    fig, axes = _figure(2, size=(7.5, 6.0))
    ax_r, ax_c = axes[0, 0], axes[1, 0]
    notes = []
    if episodes:
        x = np.array([float(r["timesteps"]) for r in episodes])
        r = np.array([float(r["reward"]) for r in episodes])
        c = np.array([float(r["collision"]) for r in episodes])
        order = np.argsort(x, kind="stable")
        x, r, c = x[order], r[order], c[order]
        ax_r.plot(x, r, ".", color="tab:blue", alpha=0.35, ms=3, label=f"training episodes ({len(x)})")
        ax_c.plot(x, c, ".", color="tab:blue", alpha=0.35, ms=3, label="training episodes (0 or 1)")
        if len(x) >= window and len(np.unique(x)) >= 3:
            label = f"training, running mean of {window} episodes"
            ax_r.plot(*_per_step(x, _running_mean(r, window)), color="tab:blue", lw=1.5, label=label)
            ax_c.plot(*_per_step(x, _running_mean(c, window)), color="tab:blue", lw=1.5, label=label)
        else:
            notes.append(f"{len(x)} training episodes: too few for a running mean of {window}")
    if evals:
        x = np.array([float(r["timesteps"]) for r in evals])
        m = np.array([float(r["mean_reward"]) for r in evals])
        s = np.array([float(r["reward_std"]) for r in evals])
        c = np.array([float(r["collision_rate"]) for r in evals])
        n = evals[-1].get("episodes", "")
        label = f"evaluation, mean of {n} episodes" if n else "evaluation"
        if len(x) >= 2:
            ax_r.plot(x, m, "o-", color="tab:orange", lw=1.5, ms=3, label=label)
            ax_r.fill_between(x, m - s, m + s, color="tab:orange", alpha=0.2, label="evaluation ± 1 std")
            ax_c.plot(x, c, "o-", color="tab:orange", lw=1.5, ms=3, label=label)
        else:  # one evaluation: a point with its error bar, no line or band
            ax_r.errorbar(x, m, yerr=s, fmt="o", color="tab:orange", ms=4, capsize=3, label=f"{label} (± 1 std)")
            ax_c.plot(x, c, "o", color="tab:orange", ms=4, label=label)
    ax_r.set_ylabel("average reward R̄ per episode")
    ax_r.set_title(f"Learning curve: {run_dir.name}" + (f"\n({'; '.join(notes)})" if notes else ""),
                   fontsize=10)
    ax_c.set_ylabel("collision rate")
    ax_c.set_ylim(-0.05, 1.05)
    ax_c.set_xlabel("platoon steps")
    for ax in (ax_r, ax_c):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return fig


def plot_compare(csv_path: str | Path, path: str | Path) -> Path:
    """The ``compare`` table as bars: R̄ (top) and collisions (bottom) per method, grouped by setting;
    each bar labelled with its value (a zero-collision bar shows its 0)."""
    return _save(compare_figure(csv_path), path)


def compare_figure(csv_path: str | Path) -> Any:
    """The figure of :func:`plot_compare` (a matplotlib ``Figure``), not yet written."""
    csv_path = Path(csv_path)
    if not csv_path.is_file():
        raise FileNotFoundError(f"results file not found: {csv_path}")
    rows = _read_rows(csv_path)
    needed = {"method", "scenario", "n_vehicles", "mean_reward", "collisions"}
    if not rows or not needed <= set(rows[0]):
        raise ValueError(f"{csv_path} is not a `sb3_cacc compare` CSV (needs columns {', '.join(sorted(needed))})")
    methods = list(dict.fromkeys(r["method"] for r in rows))
    settings = list(dict.fromkeys((r["scenario"], r["n_vehicles"]) for r in rows))
    value = {(r["method"], r["scenario"], r["n_vehicles"]): r for r in rows}
    fig, axes = _figure(2, size=(max(6.0, 1.6 * len(settings) * max(1, len(methods)) / 2), 6.0))
    width = 0.8 / max(1, len(methods))
    x = np.arange(len(settings))
    for k, method in enumerate(methods):
        for ax, key, fmt in ((axes[0, 0], "mean_reward", "{:.1f}"), (axes[1, 0], "collisions", "{:.0f}")):
            cells = [(method, *s) for s in settings]
            ys = [float(value[c][key]) if c in value else np.nan for c in cells]
            bars = ax.bar(x + (k - (len(methods) - 1) / 2) * width, ys, width, label=method)
            # every bar carries its value: a zero-collision bar has no height but its "0" shows
            ax.bar_label(bars, labels=["" if np.isnan(y) else fmt.format(y) for y in ys], fontsize=7, padding=2)
    labels = [f"{s.capitalize()}\nN = {n}" for s, n in settings]
    episodes = rows[0].get("episodes", "")
    axes[1, 0].set_ylim(0, max(1.0, 1.15 * max(float(r["collisions"]) for r in rows)))
    axes[0, 0].margins(y=0.12)  # room for the value labels
    axes[0, 0].set_ylabel("average reward R̄")
    axes[1, 0].set_ylabel(f"collisions (of {episodes})" if episodes else "collisions")
    for ax in axes[:, 0]:
        ax.set_xticks(x, labels)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[0, 0].set_title("Comparison on the same seeds")
    return fig


__all__ = ["plot_episode", "plot_curves", "plot_compare", "episode_figure", "curves_figure", "compare_figure"]


def plot_delay_grid(cells: list[dict[str, Any]], path: str | Path, title: str = "") -> Path:
    """Heatmaps of R̄ over platoon size × delay, one panel per scenario and label (issue 14's
    results figure); each cell is annotated with its collisions, boxed where any occurred.

    ``cells``: dicts with ``label``, ``scenario``, ``n_vehicles``, ``delay`` (s), ``mean_reward``,
    ``collisions`` and ``episodes`` (what ``scripts/universal_grid.py`` writes).
    """
    panels = sorted({(c["label"], c["scenario"]) for c in cells})
    fig, axes = _figure(len(panels), 1, size=(7.0, 3.2 * len(panels)))
    for ax, (label, scenario) in zip(axes[:, 0], panels):
        mine = [c for c in cells if c["label"] == label and c["scenario"] == scenario]
        sizes = sorted({c["n_vehicles"] for c in mine})
        delays = sorted({c["delay"] for c in mine})
        grid = np.full((len(sizes), len(delays)), np.nan)
        for c in mine:
            grid[sizes.index(c["n_vehicles"]), delays.index(c["delay"])] = c["mean_reward"]
        image = ax.imshow(grid, aspect="auto", origin="lower", cmap="viridis")
        fig.colorbar(image, ax=ax, label="R̄ (mean reward)")
        for c in mine:
            i, j = sizes.index(c["n_vehicles"]), delays.index(c["delay"])
            text = f"{c['mean_reward']:.0f}\n{c['collisions']}/{c['episodes']}"
            box = {"edgecolor": "red", "facecolor": "none"} if c["collisions"] else None
            light = image.norm(c["mean_reward"]) > 0.6  # viridis: dark text on the bright end
            ax.text(j, i, text, ha="center", va="center", fontsize=6, color="black" if light else "white", bbox=box)
        ax.set_xticks(range(len(delays)), [f"{d:g}" for d in delays])
        ax.set_yticks(range(len(sizes)), [str(n) for n in sizes])
        ax.set_xlabel("action delay τ (s)")
        ax.set_ylabel("platoon size N")
        ax.set_title(f"{label}: {scenario} (cell: R̄, collisions / episodes)")
    if title:
        fig.suptitle(title)
    return _save(fig, path)
