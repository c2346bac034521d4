"""Figures say what they draw: every element of the learning curves is in the legend, a short
run draws no running mean it cannot have and no vertical segment, the leader is in Fig. 4's legend."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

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
    return [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]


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
    assert "leader" in texts and "CAV 1" in texts
