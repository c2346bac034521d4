"""Figures say what they draw: every element of the learning curves is in the legend, a short
run draws no running mean it cannot have and no vertical segment, the leader is in Fig. 4's legend."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from sb3_cacc.callbacks import EPISODE_FIELDS, EVAL_FIELDS
from sb3_cacc.controllers import OVMController
from sb3_cacc.evaluation import record_episode
from sb3_cacc.plotting import curves_figure, episode_figure, plot_curves


def write_run(folder: Path, episodes: list[tuple[int, float, int]], evals: list[tuple[int, float, float]]) -> Path:
    folder.mkdir()
    with open(folder / "train_log.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(EPISODE_FIELDS)
        for k, (steps, reward, collision) in enumerate(episodes):
            w.writerow([steps, k % 8, reward, 50, collision])
    with open(folder / "eval_log.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=EVAL_FIELDS)
        w.writeheader()
        for steps, mean, std in evals:
            w.writerow(dict(timesteps=steps, mean_reward=mean, reward_std=std, collisions=0, episodes=8,
                            collision_rate=0.0, avg_headway=20, avg_velocity=15, wall_time=1))
    return folder


def legend_texts(fig) -> list[str]:
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend()] + list(fig.legends)
    return [t.get_text() for legend in legends for t in legend.get_texts()]


def test_short_run_draws_no_running_mean_and_no_vertical_segment(tmp_path: Path) -> None:
    """8 platoons ending their first episodes at the same step, one evaluation."""
    run = write_run(tmp_path / "run", [(400, -30.0 - k, 1) for k in range(8)], [(400, -25.0, 2.0)])
    fig = curves_figure(run, window=20)
    texts = legend_texts(fig)
    assert not any("mean of 20" in t for t in texts)
    assert any("training episodes (8)" in t for t in texts) and any("± 1 std" in t for t in texts)
    for ax in fig.axes:
        for line in ax.get_lines():
            x = np.asarray(line.get_xdata(), dtype=float)
            if line.get_linestyle() not in ("None", "") and len(x) > 1:
                assert len(np.unique(x)) > 1, "a line drawn at one x is a vertical segment"
    assert "too few" in fig.axes[0].get_title()
    plot_curves(run, tmp_path / "curves.png")  # and it writes


def test_long_run_names_its_running_mean_and_band(tmp_path: Path) -> None:
    episodes = [(50 * (k // 4 + 1), -30.0 + 0.1 * k, k % 2) for k in range(80)]
    run = write_run(tmp_path / "run", episodes, [(500, -25.0, 2.0), (1000, -20.0, 1.0)])
    texts = legend_texts(curves_figure(run, window=20))
    assert "training, running mean of 20 episodes" in texts and "evaluation ± 1 std" in texts
    assert "evaluation, mean of 8 episodes" in texts


def test_episode_plot_legend_has_the_leader() -> None:
    trace = record_episode(OVMController(), seed=0, n_vehicles=3, horizon=50)
    texts = legend_texts(episode_figure(trace))
    assert "leader (velocity)" in texts and "CAV 1" in texts


def test_episode_plot_legend_covers_no_line_and_axes_show_no_offset() -> None:
    """Issue 29: a platoon holding 15 m/s (±0.004) drew ticks 0-0.008 with an offset "+1.5e1", and
    the legend sat on CAV 1's line in the headway panel, listing the leader that panel does not draw."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    t = np.arange(1, 51) * 0.1
    trace = {"time": t, "headway": np.column_stack([20 + 0.01 * t, 20 - 0.01 * t]),
             "velocity": np.column_stack([15 + 0.004 * np.sin(t), 15 - 0.004 * np.sin(t)]),
             "leader": np.full(len(t), 15.0), "collision_step": None}
    fig = episode_figure(trace)
    FigureCanvasAgg(fig).draw()
    ax_h, ax_v = fig.axes
    assert ax_h.get_legend() is None and ax_v.get_legend() is None and len(fig.legends) == 1
    legend_box = fig.legends[0].get_window_extent()
    for ax in (ax_h, ax_v):
        assert not legend_box.overlaps(ax.get_window_extent()), "the legend sits on a panel"
        assert ax.yaxis.get_offset_text().get_text() == ""
        low, high = ax.get_ylim()
        assert high - low >= 1.0
    assert float(ax_v.get_yticklabels()[len(ax_v.get_yticklabels()) // 2].get_text()) == pytest.approx(15, abs=1)


def test_compare_bars_show_every_value_zero_collisions_too(tmp_path: Path) -> None:
    from sb3_cacc.plotting import compare_figure

    rows = [dict(method=m, scenario="catchup", n_vehicles=3, episodes=20, collisions=c, mean_reward=r)
            for m, c, r in (("DAMARL", 0, -177.0), ("ovm", 20, -85.0), ("linear", 3, -15.2))]
    path = tmp_path / "results.csv"
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    fig = compare_figure(path)
    ax_r, ax_c = fig.axes
    assert sorted(t.get_text() for t in ax_c.texts) == ["0", "20", "3"]
    assert sorted(t.get_text() for t in ax_r.texts) == ["-15.2", "-177.0", "-85.0"]
