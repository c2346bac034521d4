"""scripts/tuning_study.py: the published study summary (issue 31) from a study's trials."""

from __future__ import annotations

import importlib.util
import json
from datetime import datetime, timedelta

import optuna
import pytest
from conftest import REPO
from optuna.distributions import FloatDistribution
from optuna.trial import TrialState, create_trial


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("tuning_study", REPO / "scripts" / "tuning_study.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


T0 = datetime(2026, 12, 25, 6, 0, 0)


def trial(state, value=None, steps=None, x=0.0):
    return create_trial(state=state, value=value, params={"x": x}, distributions={"x": FloatDistribution(-1, 1)},
                        intermediate_values=steps or {},
                        user_attrs={"worker": "host:1", "collisions": 0.0})


def make_study(trials):
    study = optuna.create_study(direction="maximize")
    study.add_trials(trials)
    return study


def test_active_hours_is_the_union_of_trial_intervals(script):
    study = make_study([])
    spans = [(0, 30), (10, 40), (100, 130)]  # two overlapping workers, then a pause, then one more trial
    for start, stop in spans:
        t = trial(TrialState.COMPLETE, value=0.0)
        t.datetime_start, t.datetime_complete = T0 + timedelta(minutes=start), T0 + timedelta(minutes=stop)
        study.add_trial(t)
    assert script.active_hours(study.get_trials()) == pytest.approx((40 + 30) / 60)


def test_spearman(script):
    assert script.spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert script.spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert script.spearman([1, 1, 2], [1, 2, 3]) == pytest.approx(0.8660254)  # ties share their rank
    assert script.spearman([1, 2], [1, 2]) is None
    assert script.spearman([1, 1, 1], [1, 2, 3]) is None


def test_summarize_study_counts_best_and_what_the_pruning_evaluations_predicted(script):
    trials = [trial(TrialState.COMPLETE, value=v, steps={10: early, 20: v}, x=x)
              for v, early, x in ((-20.0, -400.0, 0.1), (-25.0, -30.0, 0.2), (-30.0, -20.0, 0.3))]
    trials.append(trial(TrialState.PRUNED, value=-450.0, steps={10: -450.0}, x=0.9))
    trials.append(trial(TrialState.FAIL, x=0.5))
    trials[1].user_attrs["baseline"] = True  # sb3_cacc tune --baseline: the base config's own trial
    summary = script.summarize_study(make_study(trials), "journal")
    assert summary["baseline"] == {"number": 1, "state": "complete", "params": {"x": 0.2}, "value": -25.0,
                                   "rank": 2, "of": 3}
    assert summary["n_trials"] == 4 and summary["states"] == {"complete": 3, "pruned": 1, "fail": 1}
    assert summary["best"]["number"] == 0 and summary["best"]["params"] == {"x": 0.1}
    assert "worker" not in summary["best"]["metrics"]
    early, final = summary["pruning_evaluations"]
    assert early == {"step": 10, "spearman_with_final": pytest.approx(-1.0), "n_complete": 3, "pruned_here": 1}
    assert final["spearman_with_final"] == pytest.approx(1.0) and final["pruned_here"] == 0
    json.dumps(summary)  # what study.json holds


def test_aggregate_is_mean_and_population_std_over_seeds(script):
    rows = [{"mean_reward": -20.0, "collisions": 0, "speed_amplification": 0.8, "gap": -1.0},
            {"mean_reward": -22.0, "collisions": 2, "speed_amplification": None, "gap": -3.0}]
    agg = script.aggregate(rows)
    assert agg["seeds"] == 2 and agg["runs"] == rows
    assert agg["mean_reward"] == {"mean": -21.0, "std": 1.0}
    assert agg["collisions"] == {"mean": 1.0, "std": 1.0}
    assert agg["speed_amplification"] == {"mean": 0.8, "std": 0.0}  # the run without one is left out


def test_a_refresh_without_runs_keeps_the_published_comparisons(script, tmp_path):
    from sb3_cacc.tuning.storage import open_storage

    journal = str(tmp_path / "s.journal")
    study = optuna.create_study(study_name="s", storage=open_storage(journal).storage, direction="maximize")
    study.add_trials([trial(TrialState.COMPLETE, value=v, x=x) for v, x in ((-20.0, 0.1), (-25.0, 0.2))])
    out = tmp_path / "out"
    out.mkdir()
    comparison = {"protocol": "p", "catchup-n8": {"tuned": {"seeds": 3}, "default": {"seeds": 3}}}
    # the layout of the first published study.json: one top-level comparison of its winner
    (out / "study.json").write_text(json.dumps({"studies": [{"name": "s"}], "winner": "s", "comparison": comparison}))
    script.main(["--study", "s", journal, "--out", str(out)])
    data = json.loads((out / "study.json").read_text())
    assert data["comparison"] == comparison and data["studies"][0]["comparison"] == comparison
    assert data["n_trials"] == 2 and data["best_params"] == {"x": 0.1}
    assert (out / "s" / "trials.csv").is_file()
