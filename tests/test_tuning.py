"""Tuning (issue 6) on the default journal storage: search spaces, the objective, budgets, retries, reports.

Trials are tiny (2 vehicles, 50-step episodes, 200 platoon steps, 2 evaluation episodes); the
PostgreSQL tests are in ``test_tuning_postgres.py``.
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import optuna
import pytest
import yaml
from conftest import REPO, TUNE_TINY_SET
from optuna.trial import TrialState

from sb3_cacc.controllers import LinearController
from sb3_cacc.run_config import TrainConfig
from sb3_cacc.tuning import (Objective, ObjectiveSettings, SearchSpaceError, TrialEvalCallback, TuneError,
                             TuneSettings, eval_env_kwargs, load_search_space, mask_url, open_storage,
                             parse_search_space, redact, report, scored_metrics, tune)
from sb3_cacc.tuning.command import main as tune_main
from sb3_cacc.tuning import runner
from sb3_cacc.tuning.runner import DEFAULT_SEARCH_SPACE, base_config, tunable_keys
from sb3_cacc.tuning.storage import WORKER_ATTR

TINY = dict(algo="maddpg", n_vehicles=2, timesteps=200, eval_episodes=2, n_evaluations=1, intermediate_episodes=2,
            n_startup_trials=2, overrides=TUNE_TINY_SET)
TINY_FLAGS = ["--algo", "maddpg", "--n-vehicles", "2", "--timesteps", "200", "--eval-episodes", "2",
              "--n-evaluations", "1"] + [a for k, v in TUNE_TINY_SET.items() for a in ("--set", f"{k}={v}")]
SMALL_SPACE = {"params": {"env.w3": {"type": "float", "low": -1.0, "high": -0.05},
                          "env.reward_scale": {"type": "float", "low": 5.0, "high": 30.0, "log": True},
                          "env.alpha_range": {"type": "range", "low": [0.0, 0.2], "high": [0.5, 1.5]}}}


def write_space(path: Path, data: dict) -> str:
    path.write_text(yaml.safe_dump(data))
    return str(path)


def run_cli(args: list[str], capsys) -> tuple[int, str, str]:
    code = tune_main(args)
    out, err = capsys.readouterr()
    return code, out, err


def error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("sb3_cacc: error:")]
    assert len(lines) == 1, err
    return lines[0]


# -- search spaces -------------------------------------------------------------------------------
@pytest.mark.parametrize("path", sorted((REPO / "tuning").glob("search_space*.yaml")), ids=lambda p: p.name)
def test_shipped_search_spaces_are_valid(path):
    space = load_search_space(path)
    space.check_keys(tunable_keys())
    TuneSettings.resolve({}, dict(space.study))
    assert {"env.w1", "env.w2", "env.w3", "env.reward_scale", "env.alpha_range", "env.beta_range"} <= set(space.keys)


def test_default_search_space_is_found():
    assert DEFAULT_SEARCH_SPACE == REPO / "tuning" / "search_space.yaml"


@pytest.mark.parametrize("spec, message", [
    ({"type": "float", "low": 1.0, "high": 0.5}, "empty range"),
    ({"type": "float", "low": 0.5, "high": 0.5}, "empty range"),
    ({"type": "int", "low": 4, "high": 2}, "empty range"),
    ({"type": "int", "low": 1.5, "high": 2}, "must be an integer"),
    ({"type": "float", "low": -1.0, "high": 1.0, "log": True}, "log scale needs 0 < low"),
    ({"type": "float", "low": 0, "high": 1, "hi": 2}, "unknown field(s) hi"),
    ({"type": "gauss", "low": 0, "high": 1}, "type must be one of"),
    ({"type": "categorical", "choices": []}, "non-empty list"),
    ({"type": "range", "low": [0.0, 0.8], "high": [0.5, 1.5]}, "overlaps"),
    ({"type": "range", "low": [0.3, 0.1], "high": [0.5, 1.5]}, "empty range"),
    ({"type": "range", "low": 0.0, "high": [0.5, 1.5]}, "interval [min, max]"),
    ({"type": "float", "low": "a", "high": 1}, "finite number"),
])
def test_bad_param_specs(spec, message):
    with pytest.raises(SearchSpaceError, match=None) as info:
        parse_search_space({"params": {"env.w1": spec}}, "space.yaml")
    assert message in str(info.value) and "env.w1" in str(info.value)
    assert "\n" not in str(info.value)


def test_unknown_and_fixed_keys_are_refused():
    space = parse_search_space({"params": {"env.w4": {"type": "float", "low": 0, "high": 1}}}, "s.yaml")
    with pytest.raises(SearchSpaceError, match="unknown parameter 'env.w4'"):
        space.check_keys(tunable_keys())
    space = parse_search_space({"params": {"env.n_vehicles": {"type": "int", "low": 2, "high": 4}}}, "s.yaml")
    with pytest.raises(SearchSpaceError, match="cannot be tuned"):
        space.check_keys(tunable_keys())
    with pytest.raises(SearchSpaceError, match="unknown section"):
        parse_search_space({"params": {}, "parms": {}}, "s.yaml")
    with pytest.raises(SearchSpaceError, match="non-empty 'params'"):
        parse_search_space({"study": {}}, "s.yaml")


def test_suggest_and_round_trip():
    space = parse_search_space(SMALL_SPACE)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    trial = study.ask()
    values = space.suggest(trial)
    low, high = values["env.alpha_range"]
    assert 0.0 <= low <= 0.2 and 0.5 <= high <= 1.5
    assert space.values_from_params(trial.params) == values


# -- the objective --------------------------------------------------------------------------------
def test_evaluation_ignores_the_tuned_reward():
    settings = TuneSettings(**dict(TINY, overrides=dict(TUNE_TINY_SET, **{"env.w1": "-3", "env.reward_divisor": "2"})))
    cfg = base_config(settings)
    kwargs = eval_env_kwargs(cfg.env.env_kwargs())
    assert "w1" not in kwargs and "reward_divisor" not in kwargs and kwargs["horizon"] == 50
    assert cfg.env.overrides["w1"] == -3.0  # ...while training uses it
    # the filter's gain ranges define the policy's actions: the evaluation keeps the trained ones
    settings = TuneSettings(**dict(TINY, algo="damarl",
                                   overrides=dict(TUNE_TINY_SET, **{"env.alpha_range": "[0.2,1.5]"})))
    kwargs = eval_env_kwargs(base_config(settings).env.env_kwargs())
    assert kwargs["ovm_filter"] is True and kwargs["alpha_range"] == (0.2, 1.5)


def test_tracking_reward_is_mean_reward_without_comfort():
    kwargs = dict(scenario="catchup", n_vehicles=2, horizon=50)
    from sb3_cacc.evaluation import evaluate

    full = scored_metrics(evaluate(LinearController(), n_episodes=3, seed=5, **kwargs), kwargs)
    no_comfort = evaluate(LinearController(), n_episodes=3, seed=5, w3=0.0, **kwargs)["mean_reward"]
    assert math.isclose(full["tracking_reward"], no_comfort, rel_tol=1e-9, abs_tol=1e-9)
    assert full["tracking_reward"] >= full["mean_reward"]


class FakeTrial:
    """Enough of optuna.Trial for TrialEvalCallback."""

    def __init__(self, prune: bool) -> None:
        self.prune, self.reports = prune, []

    def report(self, value, step):
        self.reports.append((step, value))

    def should_prune(self):
        return self.prune


@pytest.mark.parametrize("prune, n_evaluations", [(False, None), (True, None), (False, 2)])
def test_trial_eval_callback_reports_and_prunes(prune, n_evaluations):
    from sb3_cacc.callbacks import platoon_steps
    from sb3_cacc.training import train

    cfg = base_config(TuneSettings(**dict(TINY, timesteps=240)))
    trial = FakeTrial(prune)
    cb = TrialEvalCallback(trial, eval_env_kwargs(cfg.env.env_kwargs()), eval_every=80, n_episodes=2,
                           n_evaluations=n_evaluations)
    model = train(cfg, callbacks=[cb])
    steps = [s for s, _ in trial.reports]
    assert cb.is_pruned is prune
    # the objective's n_evaluations = 2 evaluations at 1/3 and 2/3: none at the end, where pruning wastes the run
    assert steps == ([80] if prune else [80, 160] if n_evaluations else [80, 160, 240])
    assert all(math.isfinite(v) for _, v in trial.reports)
    assert platoon_steps(model) == (80 if prune else 240)


def test_trial_eval_callback_reports_but_never_prunes_the_baseline():
    from sb3_cacc.training import train

    cfg = base_config(TuneSettings(**dict(TINY, timesteps=160)))
    trial = FakeTrial(prune=True)
    cb = TrialEvalCallback(trial, eval_env_kwargs(cfg.env.env_kwargs()), eval_every=80, n_episodes=2, prune=False)
    train(cfg, callbacks=[cb])
    assert [s for s, _ in trial.reports] == [80, 160] and not cb.is_pruned


def fake_train(result):
    """A ``train`` that returns a controller (or raises) instead of training."""
    def train(cfg, callbacks=()):
        if isinstance(result, Exception):
            raise result
        return result
    return train


class NaNPolicy(LinearController):
    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        actions, _ = super().predict(observation, state, episode_start, deterministic)
        return np.full_like(actions, np.nan), None


@pytest.mark.parametrize("model", ["nan-actions", "diverged-error"])
def test_diverged_trials_are_pruned_not_complete(tmp_path, model):
    from sb3_cacc.callbacks import TrainingDivergedError

    result = NaNPolicy() if model == "nan-actions" else TrainingDivergedError("NaN in the critic loss")
    space = parse_search_space(SMALL_SPACE)
    res = tune(TuneSettings(**dict(TINY, n_trials=2, n_evaluations=0, out=str(tmp_path))), space,
               train_fn=fake_train(result))
    states = [t.state for t in res.study.trials]
    assert states == [TrialState.PRUNED] * 2
    assert res.best_config is None


class CrashPolicy(LinearController):
    """The first vehicle brakes, everybody behind it accelerates: a collision within 50 steps."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        from sb3_cacc.envs.core import PRESENCE_INDEX

        obs = np.asarray(observation)
        tokens = obs.reshape(obs.shape[0], self.n_tokens, -1)
        u = np.where(tokens[:, 1, PRESENCE_INDEX] > 0, self.preset.u_max, self.preset.u_min)
        return u[:, None].astype(np.float32), None


def test_infeasible_trial_is_never_best(tmp_path):
    space = parse_search_space(SMALL_SPACE)
    settings = TuneSettings(**dict(TINY, n_trials=2, n_evaluations=0, out=str(tmp_path)))
    res = tune(settings, space, train_fn=fake_train(CrashPolicy()))
    assert [t.state for t in res.study.trials] == [TrialState.COMPLETE] * 2
    assert all(t.constraints == {"collisions": 2.0} for t in res.study.trials)
    assert res.best_config is None and not (tmp_path / "best_config.yaml").exists()


# -- studies on the default storage ---------------------------------------------------------------
def test_tiny_study_completes_writes_best_config_and_continues(tmp_path, capsys):
    space = write_space(tmp_path / "space.yaml", SMALL_SPACE)
    out = tmp_path / "out"

    def args_for(n_trials):
        return TINY_FLAGS + ["--n-trials", str(n_trials), "--search-space", space, "--out", str(out),
                             "--study-name", "tiny"]

    args = args_for(2)
    code, stdout, err = run_cli(args, capsys)
    assert code == 0, err
    assert (out / "study.journal").is_file(), "the default storage is a journal file in --out"
    best = yaml.safe_load((out / "best_config.yaml").read_text())
    cfg = TrainConfig.from_dict(best)  # ready to train
    assert cfg.algo == "maddpg" and cfg.env.n_vehicles == 2 and cfg.timesteps == 200
    summary = json.loads((out / "best_trial.json").read_text())
    assert cfg.env.overrides["w3"] == summary["params"]["env.w3"]
    assert list(cfg.env.alpha_range) == [summary["params"]["env.alpha_range.low"],
                                         summary["params"]["env.alpha_range.high"]]
    # the same command again: the budget is spent, nothing runs
    code, stdout, _ = run_cli(args, capsys)
    assert code == 0 and "2/2 trials finished (0 here)" in stdout
    # a larger budget on the same storage continues the study
    code, stdout, _ = run_cli(args_for(3), capsys)
    assert code == 0 and "3/3 trials finished (1 here)" in stdout
    study = optuna.load_study(study_name="tiny", storage=open_storage(str(out / "study.journal")).storage)
    assert [t.number for t in study.trials] == [0, 1, 2]
    assert all(t.state == TrialState.COMPLETE for t in study.trials)
    assert {"mean_reward", "collisions", "rms_acceleration", "tracking_reward", WORKER_ATTR} <= set(
        study.trials[0].user_attrs)


@pytest.mark.slow  # two studies
def test_seeded_study_is_reproducible(tmp_path):
    space = parse_search_space(SMALL_SPACE)
    params = []
    for run in ("a", "b"):
        res = tune(TuneSettings(**dict(TINY, n_trials=3, seed=7, out=str(tmp_path / run))), space,
                   train_fn=fake_train(LinearController()))
        params.append([t.params for t in res.study.trials])
    assert params[0] == params[1]
    assert len({json.dumps(p, sort_keys=True) for p in params[0]}) == 3


def test_joining_with_another_definition_is_refused(tmp_path, capsys):
    space = write_space(tmp_path / "space.yaml", SMALL_SPACE)
    args = TINY_FLAGS + ["--n-trials", "1", "--search-space", space, "--out", str(tmp_path), "--study-name", "s"]
    assert run_cli(args, capsys)[0] == 0
    code, _, err = run_cli(args + ["--timesteps", "300"], capsys)
    assert code == 2 and "defined with other settings (timesteps" in error_line(err)


def forget_objective_setting(journal: Path, study_name: str, key: str) -> None:
    """Rewrite a stored study's definition as a worker from before objective setting ``key`` wrote it."""
    study = optuna.load_study(study_name=study_name, storage=open_storage(str(journal)).storage)
    stored = study.user_attrs["definition"]
    del stored["objective"][key]
    study.set_user_attr("definition", stored)


def test_study_stored_before_prune_warmup_existed_is_joined_with_its_own_values_only(tmp_path, capsys):
    space = write_space(tmp_path / "space.yaml", SMALL_SPACE)
    args = TINY_FLAGS + ["--n-trials", "1", "--search-space", space, "--out", str(tmp_path), "--study-name", "old",
                         "--prune-warmup", "0"]
    assert run_cli(args, capsys)[0] == 0
    forget_objective_setting(tmp_path / "study.journal", "old", "prune_warmup")
    assert run_cli(args[:-2] + ["--prune-warmup", "0", "--n-trials", "2"], capsys)[0] == 0
    code, _, err = run_cli(args[:-2] + ["--n-trials", "3"], capsys)  # the new default, 0.5
    assert code == 2 and "objective.prune_warmup (study: 0.0, this worker: 0.5)" in error_line(err)


def test_baseline_enqueues_the_base_configs_own_values_once(tmp_path):
    space = parse_search_space(SMALL_SPACE)
    settings = TuneSettings(**dict(TINY, n_trials=2, baseline=True, out=str(tmp_path)))
    res = tune(settings, space, train_fn=fake_train(LinearController()))
    first = res.study.trials[0]
    # the liu2024 preset's w3 and C, and the filter's default gain range [0, 1]
    assert first.params == {"env.w3": -0.2, "env.reward_scale": 15.0, "env.alpha_range.low": 0.0,
                            "env.alpha_range.high": 1.0}
    assert first.user_attrs[runner.BASELINE_ATTR] is True and first.state == TrialState.COMPLETE
    res = tune(TuneSettings(**dict(TINY, n_trials=3, baseline=True, out=str(tmp_path))), space,
               train_fn=fake_train(LinearController()))
    assert sum(runner.BASELINE_ATTR in t.user_attrs for t in res.study.trials) == 1
    assert "COMPLETE (baseline)" in report(res.study)
    narrow = parse_search_space({"params": {"env.w3": {"type": "float", "low": -1.0, "high": -0.5}}})
    with pytest.raises(TuneError, match=r"base config's env.w3 = -0.2 is outside the search space"):
        tune(TuneSettings(**dict(TINY, n_trials=1, baseline=True, out=str(tmp_path / "narrow"))), narrow,
             train_fn=fake_train(LinearController()))


def pruned_at(settings: TuneSettings, steps: tuple[int, int]) -> list[bool]:
    """After one good complete trial, whether the pruner stops a bad one at each of ``steps``."""
    study = optuna.create_study(direction="maximize", pruner=runner.make_pruner(settings))
    good = study.ask()
    for step in steps:
        good.report(0.0, step)
    study.tell(good, 0.0)
    bad = study.ask()
    decisions = []
    for step in steps:
        bad.report(-100.0, step)
        decisions.append(bad.should_prune())
    return decisions


def test_pruner_waits_for_the_warmup_fraction_of_the_training():
    settings = TuneSettings(**dict(TINY, timesteps=100, prune_warmup=0.5, n_startup_trials=1))
    # 30 < 0.5 * 100 platoon steps: too early to judge; at 60 the bad trial is pruned
    assert pruned_at(settings, (30, 60)) == [False, True]
    with pytest.raises(TuneError, match="prune_warmup must be a fraction"):
        TuneSettings(**dict(TINY, prune_warmup=1.0)).check()


def test_trial_seeds_train_each_seed_and_score_their_mean(tmp_path):
    class Recorder:
        """A ``train`` that records each call's seed and callback, and returns a policy per seed."""

        def __init__(self) -> None:
            self.calls = []

        def __call__(self, cfg, callbacks=()):
            self.calls.append((cfg.seed, [cb.step_offset for cb in callbacks]))
            return LinearController() if cfg.seed % 2 == 0 else CrashPolicy()

    space = parse_search_space(SMALL_SPACE)
    recorder = Recorder()
    settings = TuneSettings(**dict(TINY, n_trials=1, trial_seeds=2, seed=4, max_collisions=2, out=str(tmp_path)))
    res = tune(settings, space, train_fn=recorder)
    # seeds 4 and 5, seed k's evaluations reported from k * timesteps on
    assert recorder.calls == [(4, [0]), (5, [200])]
    trial = res.study.trials[0]
    seeds = trial.user_attrs["mean_reward_seeds"]
    assert len(seeds) == 2 and seeds[0] > seeds[1]  # the crashing policy of seed 5 scores worse
    assert math.isclose(trial.value, float(np.mean(seeds)))
    assert trial.user_attrs["collisions"] == 2.0  # summed: seed 5 crashes in both episodes
    with pytest.raises(TuneError, match="trial_seeds must be an integer >= 1"):
        TuneSettings(**dict(TINY, trial_seeds=0)).check()


def test_trial_seeds_stretch_the_pruners_steps_and_old_studies_keep_one_seed(tmp_path, capsys):
    settings = TuneSettings(**dict(TINY, timesteps=100, prune_warmup=0.5, n_startup_trials=1, trial_seeds=2))
    # 60: past half of the first seed's training, but only a quarter of the trial's; 160 is past half
    assert pruned_at(settings, (60, 160)) == [False, True]
    # a study stored before trial_seeds existed ran one seed per trial
    space = write_space(tmp_path / "space.yaml", SMALL_SPACE)
    args = TINY_FLAGS + ["--search-space", space, "--out", str(tmp_path), "--study-name", "old"]
    assert run_cli(args + ["--n-trials", "1"], capsys)[0] == 0
    forget_objective_setting(tmp_path / "study.journal", "old", "trial_seeds")
    assert run_cli(args + ["--n-trials", "2"], capsys)[0] == 0
    code, _, err = run_cli(args + ["--n-trials", "3", "--trial-seeds", "2"], capsys)
    assert code == 2 and "objective.trial_seeds (study: 1, this worker: 2)" in error_line(err)


@pytest.mark.slow  # a study and its plots
def test_multi_objective_pareto_front_and_report(tmp_path, capsys):
    space = write_space(tmp_path / "space.yaml", SMALL_SPACE)
    out = tmp_path / "mo"
    args = TINY_FLAGS + ["--n-trials", "3", "--search-space", space, "--out", str(out), "--study-name", "mo",
                         "--multi-objective"]
    code, _, err = run_cli(args, capsys)
    assert code == 0, err
    study = optuna.load_study(study_name="mo", storage=open_storage(str(out / "study.journal")).storage)
    assert study.metric_names == ["collisions", "tracking_reward", "rms_acceleration"]
    assert [d.name for d in study.directions] == ["MINIMIZE", "MAXIMIZE", "MINIMIZE"]
    assert (out / "best_config.yaml").is_file()
    front = {int(p.stem.split("_")[1]) for p in (out / "pareto").glob("trial_*.yaml")}
    assert front == {t.number for t in study.best_trials}
    code, stdout, err = run_cli(["--report", "mo", "--out", str(out)], capsys)
    assert code == 0, err
    assert "Pareto front" in stdout and "parameter importances" in stdout
    for name in ("history", "pareto_front", "importances"):
        assert (out / "report" / f"{name}.png").stat().st_size > 0
    assert len((out / "report" / "trials.csv").read_text().splitlines()) == 4


def test_report_single_objective(tmp_path):
    space = parse_search_space(SMALL_SPACE)
    res = tune(TuneSettings(**dict(TINY, n_trials=3, out=str(tmp_path))), space,
               train_fn=fake_train(LinearController()))
    text = report(res.study, tmp_path)
    assert "best trial: #" in text and "COMPLETE" in text
    assert (tmp_path / "report" / "history.png").is_file()


def test_report_of_a_missing_study(tmp_path, capsys):
    space = parse_search_space(SMALL_SPACE)
    tune(TuneSettings(**dict(TINY, n_trials=1, out=str(tmp_path), study_name="here")), space,
         train_fn=fake_train(LinearController()))
    code, _, err = run_cli(["--report", "nothere", "--out", str(tmp_path)], capsys)
    assert code == 2 and "no study named 'nothere'" in error_line(err) and "studies there: here" in err


def test_dead_local_worker_trial_is_failed_and_retried_once(tmp_path):
    handle = open_storage(str(tmp_path / "study.journal"))
    study = optuna.create_study(study_name="s", storage=handle.storage)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    import socket

    me = socket.gethostname()
    trial = study.ask()
    trial.suggest_float("x", 0, 1)
    trial.set_user_attr(WORKER_ATTR, {"host": me, "pid": dead.pid, "start": None})
    alive = study.ask()  # a running trial of a live worker (this process) is left alone
    alive.set_user_attr(WORKER_ATTR, {"host": me, "pid": os.getpid(), "start": None})
    assert handle.fail_stale_trials(study) == [0]
    waiting = study.get_trials(states=(TrialState.WAITING,))
    assert len(waiting) == 1 and waiting[0].params == trial.params
    retry = study.ask()  # the retry is the next trial asked for
    assert retry.number == waiting[0].number == 2 and retry.params == trial.params
    retry.set_user_attr(WORKER_ATTR, {"host": me, "pid": dead.pid, "start": None})
    assert handle.fail_stale_trials(study) == [2]
    assert study.get_trials(states=(TrialState.WAITING,)) == [], "retried once only"
    assert [t.state for t in study.trials] == [TrialState.FAIL, TrialState.RUNNING, TrialState.FAIL]


@pytest.mark.slow  # worker subprocesses
def test_local_workers_share_the_budget(tmp_path):
    """The launcher's N local workers on one journal file finish exactly --n-trials trials."""
    space = write_space(tmp_path / "space.yaml", dict(SMALL_SPACE, study={"poll_interval": 0.5}))
    out = tmp_path / "out"
    env = dict(os.environ, PYTHON=sys.executable)
    cmd = ["bash", str(REPO / "tuning" / "launch_workers.sh"), "2", *TINY_FLAGS, "--n-trials", "4",
           "--search-space", space, "--out", str(out), "--study-name", "shared"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    study = optuna.load_study(study_name="shared", storage=open_storage(str(out / "study.journal")).storage)
    assert sorted(t.state.name for t in study.trials) == ["COMPLETE"] * 4
    # Both workers ran to the end on the one budget: 4 trials in all, not 4 each. (Which worker
    # ran how many depends on timing: a fast moment lets the first take all 4 before the second
    # has imported torch, so the count per worker is not asserted.)
    assert "worker 0: done" in proc.stderr and "worker 1: done" in proc.stderr
    assert {t.user_attrs[WORKER_ATTR]["host"] for t in study.trials} == {socket.gethostname()}


# -- bad input and secrets --------------------------------------------------------------------------
def test_unknown_parameter_is_one_line_error(tmp_path, capsys):
    space = write_space(tmp_path / "space.yaml", {"params": {"env.w9": {"type": "float", "low": 0, "high": 1}}})
    code, _, err = run_cli(TINY_FLAGS + ["--search-space", space, "--out", str(tmp_path)], capsys)
    assert code == 2 and "unknown parameter 'env.w9'" in error_line(err)


def test_empty_range_is_one_line_error(tmp_path, capsys):
    space = write_space(tmp_path / "space.yaml", {"params": {"env.w3": {"type": "float", "low": -0.1, "high": -0.5}}})
    code, _, err = run_cli(TINY_FLAGS + ["--search-space", space, "--out", str(tmp_path)], capsys)
    assert code == 2 and "env.w3 has an empty range [-0.1, -0.5]" in error_line(err)


def test_unreachable_database_is_one_line_error_without_password(tmp_path, capsys):
    pytest.importorskip("psycopg2")
    url = "postgresql://tuner:Sup3rSecret@127.0.0.1:1/optuna"
    space = write_space(tmp_path / "space.yaml", SMALL_SPACE)
    code, out, err = run_cli(TINY_FLAGS + ["--search-space", space, "--storage", url, "--out", str(tmp_path)], capsys)
    line = error_line(err)
    assert code == 2 and "cannot reach the study database postgresql://tuner:***@127.0.0.1:1/optuna" in line
    assert "Sup3rSecret" not in out + err
    for path in tmp_path.rglob("*"):
        assert not path.is_file() or b"Sup3rSecret" not in path.read_bytes(), path


def test_bad_settings_are_one_line_errors(tmp_path, capsys):
    space = write_space(tmp_path / "space.yaml", dict(SMALL_SPACE, study={"n_trails": 3}))
    code, _, err = run_cli(TINY_FLAGS + ["--search-space", space], capsys)
    assert code == 2 and "unknown study setting(s) n_trails" in error_line(err)
    code, _, err = run_cli(TINY_FLAGS + ["--search-space", str(tmp_path / "missing.yaml")], capsys)
    assert code == 2 and "cannot read search space" in error_line(err)
    code, _, err = run_cli(TINY_FLAGS + ["--set", "learner.batch_sise=3", "--search-space",
                                         write_space(tmp_path / "ok.yaml", SMALL_SPACE)], capsys)
    assert code == 2 and "unknown config key 'learner.batch_sise'" in error_line(err)


@pytest.mark.parametrize("url, masked", [
    ("postgresql://u:p%40ss@db.example:5432/optuna", "postgresql://u:***@db.example:5432/optuna"),
    ("postgresql+psycopg2://u:s3cr3t@h/db", "postgresql+psycopg2://u:***@h/db"),
    ("postgresql://u@h/db", "postgresql://u@h/db"),
    ("runs/study.journal", "runs/study.journal"),
])
def test_mask_url(url, masked):
    assert mask_url(url) == masked


def test_redact_handles_encoded_passwords():
    from sb3_cacc.tuning.storage import secrets_of

    secrets = secrets_of("postgresql://u:p%40ss@h/db")
    assert redact("password p@ss or p%40ss", secrets) == "password *** or ***"


def test_objective_settings_directions():
    assert ObjectiveSettings().directions == ["maximize"]
    assert ObjectiveSettings(multi_objective=True).names == ["collisions", "tracking_reward", "rms_acceleration"]
    assert Objective is not None and TuneError is not None


def test_tune_is_a_subcommand_of_the_cli(tmp_path, capsys):
    from sb3_cacc.cli import main

    space = write_space(tmp_path / "space.yaml", {"params": {"env.w9": {"type": "float", "low": 0, "high": 1}}})
    assert main(["tune", *TINY_FLAGS, "--search-space", space, "--out", str(tmp_path)]) == 2
    assert "unknown parameter 'env.w9'" in error_line(capsys.readouterr().err)
    assert main(["tune", "--help"]) == 0
    assert "--multi-objective" in capsys.readouterr().out


def test_rdb_storage_retries_a_concurrent_schema_creation(monkeypatch):
    # Several workers on a fresh database create its tables at once; all but one hit a duplicate.
    from sb3_cacc.tuning import storage as storage_module

    calls = []

    class Flaky:
        def __init__(self, *args, **kwargs):
            calls.append(1)
            if len(calls) < 3:
                raise RuntimeError('duplicate key value violates unique constraint "alembic_version_pkc"')

    monkeypatch.setattr(storage_module.optuna.storages, "RDBStorage", Flaky)
    monkeypatch.setattr(storage_module.time, "sleep", lambda s: None)
    assert isinstance(storage_module._rdb_storage("sqlite://", {}, 60, 180, None), Flaky)
    assert len(calls) == 3

    def broken(*args, **kwargs):
        raise RuntimeError("connection refused")

    monkeypatch.setattr(storage_module.optuna.storages, "RDBStorage", broken)
    with pytest.raises(RuntimeError, match="connection refused"):
        storage_module._rdb_storage("sqlite://", {}, 60, 180, None)


def test_tune_set_takes_several_assignments_like_train():
    """Issue 29: ``tune --set`` takes several KEY=VALUE per flag, as ``train --set`` does, and repeats."""
    from sb3_cacc.cli import build_parser
    from sb3_cacc.tuning.command import _explicit

    args = build_parser().parse_args(["tune", "--set", "learner.net_arch=[16]", "learner.batch_size=8",
                                      "--set", "env.horizon=50"])
    assert _explicit(args)["overrides"] == {"learner.net_arch": "[16]", "learner.batch_size": "8",
                                            "env.horizon": "50"}
