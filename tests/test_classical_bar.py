"""The classical bar of the results page: tuned controllers with their budget, the 500-episode
protocol's rows (on a tiny case), the bar and the paired gaps."""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import REPO

from sb3_cacc.tuning.controllers import ControllerTuning, tune_controller


@pytest.fixture(scope="module")
def reproduce():
    spec = importlib.util.spec_from_file_location("reproduce_paper_bar", REPO / "scripts" / "reproduce_paper.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["reproduce_paper_bar"] = module
    spec.loader.exec_module(module)
    return module


def test_tuned_controller_records_its_budget_and_resumes(tmp_path: Path) -> None:
    tuning = ControllerTuning("predictive_tuned", "catchup", 3, n_trials=3, episodes=2, seed=5000)
    storage = str(tmp_path / "studies.journal")
    first = tune_controller(tuning, storage)
    assert first["trials"] == 3 and set(first["gains"]) == {"k_p", "k_d", "k_a", "k_v"}
    assert 0 < first["tuning_platoon_steps"] <= 3 * 2 * 600
    assert tune_controller(tuning, storage) == first  # a finished study is read back, not run again
    more = tune_controller(ControllerTuning("predictive_tuned", "catchup", 3, n_trials=4, episodes=2), storage)
    assert more["trials"] == 4 and more["tuning_platoon_steps"] > first["tuning_platoon_steps"]
    with pytest.raises(ValueError, match="not tunable"):
        ControllerTuning("mpc").env_kwargs()


def _args(tmp_path: Path, episodes: int = 4) -> argparse.Namespace:
    gains = tmp_path / "gains.yaml"
    gains.write_text(yaml.safe_dump({"predictive_tuned": {"catchup-n3": {
        "gains": {"k_p": 0.4, "k_d": 1.0, "k_a": 1.0, "k_v": 0.2}, "objective": -10.0, "trials": 7, "episodes": 2,
        "seed": 5000, "tuning_platoon_steps": 8400}}}))
    return argparse.Namespace(episodes=episodes, paper_episodes=2, eval_seed=100000, runs=tmp_path / "runs",
                              controller_gains=gains, teacher_gains=tmp_path / "none.yaml", scenarios=["catchup"],
                              sizes=[3], models=[])


def test_protocol_rows_on_a_tiny_case(reproduce, tmp_path: Path, monkeypatch) -> None:
    args = _args(tmp_path)
    rows = reproduce.controllers("catchup", 3, args)
    by = {r["algo"]: r for r in rows}
    assert set(by) == {"ovm", "linear", "predictive_tuned", "predictive", "lqr", "mpc"}  # no preview in catchup
    for r in rows:
        assert r["episodes"] == 4 and len(r["episode_rewards"]) == 4 and r["paper_episodes"] == 2
        assert "speed_amplification" in r and "gap_error_last10" in r and r["reward_ci95"] is not None
        assert r["mean_reward_paper"] == pytest.approx(np.mean(r["episode_rewards"][:2]), abs=1e-3)
    assert by["predictive_tuned"]["tuning_platoon_steps"] == 8400
    assert by["predictive"]["tuning_platoon_steps"] == 120 * 30 * 600
    assert by["lqr"]["reference"] and by["mpc"]["reference"]
    # the bar: a deployable row, collision-free first, then the best R̄; never a reference
    bar = reproduce.bar_rows(rows, "catchup", 3)
    deployable = [r for r in rows if r["algo"] in reproduce.DEPLOYABLE]
    assert bar["algo"] in reproduce.DEPLOYABLE
    assert (bar["collisions"], -bar["mean_reward"]) == min((r["collisions"], -r["mean_reward"]) for r in deployable)
    table = reproduce.bar_table(rows, args)
    assert f"**{bar['method']}** (the bar)" in table and "8,400" in table
    # cached: a second pass evaluates nothing
    monkeypatch.setattr(reproduce, "evaluate", lambda *a, **k: pytest.fail("evaluated again"))
    assert [r["mean_reward"] for r in reproduce.controllers("catchup", 3, args)] == [r["mean_reward"] for r in rows]


def test_paired_gaps_to_the_bar(reproduce, tmp_path: Path) -> None:
    args = _args(tmp_path, episodes=3)

    def row(algo: str, rewards: list[float], collisions: int = 0) -> dict:
        return {"method": algo, "algo": algo, "scenario": "catchup", "n": 3, "collisions": collisions,
                "mean_reward": float(np.mean(rewards)), "episode_rewards": rewards, "speed_amplification": 0.9,
                "reward_ci95": 0.1}

    rows = [row("predictive_tuned", [-10.0, -12.0, -11.0]), row("linear_tuned", [-9.0, -9.0, -9.0], collisions=1),
            row("damarl", [-11.0, -12.5, -12.0])]
    assert reproduce.bar_rows(rows, "catchup", 3)["algo"] == "predictive_tuned"  # linear_tuned collided
    mean, half = reproduce.paired_gap(rows[2], rows[0])
    d = np.array([-1.0, -0.5, -1.0])
    assert mean == pytest.approx(d.mean()) and half == pytest.approx(1.96 * d.std(ddof=1) / np.sqrt(3))
    gaps = reproduce.gaps_table(rows, args)
    assert "| damarl | -0.83 ± " in gaps and "predictive_tuned: -11.00" in gaps
