"""Distributed tuning on a real PostgreSQL server (started by conftest's ``postgres`` fixture, see ``pg_server.py``).

Three worker processes share one study; one of them is killed with SIGKILL in the middle of a
trial. Heartbeats are short here (1 s, grace 3 s) so the dead worker's trial is failed and
retried within seconds. Every byte the workers print or write, and every attribute of the study
and its trials, is searched for the database password.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
import yaml
from conftest import TUNE_TINY_SET
from optuna.trial import TrialState

from sb3_cacc.tuning import open_storage
from sb3_cacc.tuning.storage import WORKER_ATTR

pytestmark = [pytest.mark.postgres, pytest.mark.slow]  # three worker subprocesses per test

SPACE = {"study": {"poll_interval": 0.5, "heartbeat_interval": 1, "grace_period": 3},
         "params": {"env.w3": {"type": "float", "low": -1.0, "high": -0.05},
                    "env.reward_scale": {"type": "float", "low": 5.0, "high": 30.0, "log": True}}}


def worker_cmd(url: str, study: str, out: Path, space: Path, n_trials: int, timesteps: int) -> list[str]:
    flags = ["--algo", "maddpg", "--n-vehicles", "2", "--timesteps", str(timesteps), "--eval-episodes", "2",
             "--n-evaluations", "1", "--n-trials", str(n_trials), "--study-name", study, "--storage", url,
             "--search-space", str(space), "--out", str(out)]
    flags += [a for k, v in TUNE_TINY_SET.items() for a in ("--set", f"{k}={v}")]
    return [sys.executable, "-m", "sb3_cacc.tuning", *flags]


def start_workers(n: int, cmd_for, tmp_path: Path) -> list[tuple[subprocess.Popen, Path]]:
    workers = []
    for i in range(n):
        log = tmp_path / f"worker{i}.log"
        proc = subprocess.Popen(cmd_for(i), stdout=log.open("w"), stderr=subprocess.STDOUT, cwd=tmp_path)
        workers.append((proc, log))
        time.sleep(0.3)
    return workers


def wait_all(workers, timeout: float) -> list[int]:
    deadline = time.monotonic() + timeout
    codes = []
    for proc, log in workers:
        try:
            codes.append(proc.wait(timeout=max(deadline - time.monotonic(), 1)))
        except subprocess.TimeoutExpired:
            for p, _ in workers:
                p.kill()
            pytest.fail(f"workers did not finish in {timeout} s; log: {log.read_text()[-3000:]}")
    return codes


def assert_no_password(server, tmp_path: Path, study: optuna.Study) -> None:
    secret = server.password
    for path in tmp_path.rglob("*"):
        if path.is_file():
            assert secret.encode() not in path.read_bytes(), f"password in {path}"
    attrs = [study.user_attrs, study._storage.get_study_system_attrs(study._study_id)]
    attrs += [a for t in study.trials for a in (t.user_attrs, t.system_attrs)]
    assert secret not in json.dumps(attrs, default=str)


def load(server, name: str, storage=None) -> optuna.Study:
    """The study ``name`` on ``server``, through ``storage`` when given (a loop that polls passes one:
    each new storage is an engine with its own connections, and 50 of them exhaust the server)."""
    return optuna.load_study(study_name=name, storage=storage or open_storage(server.url).storage)


def test_three_workers_share_the_budget(postgres, tmp_path):
    space = tmp_path / "space.yaml"
    space.write_text(yaml.safe_dump(SPACE))
    n_trials = 5
    cmd_for = lambda i: worker_cmd(postgres.url, "shared", tmp_path / f"out{i}", space, n_trials, 200)  # noqa: E731
    codes = wait_all(start_workers(3, cmd_for, tmp_path), timeout=240)
    logs = "".join((tmp_path / f"worker{i}.log").read_text() for i in range(3))
    assert codes == [0, 0, 0], logs[-3000:]
    study = load(postgres, "shared")
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * n_trials, "exactly the budget, no extra"
    assert sorted(t.number for t in study.trials) == list(range(n_trials))
    assert len({json.dumps(t.params, sort_keys=True) for t in study.trials}) == n_trials, "no duplicated trial"
    assert len({t.user_attrs[WORKER_ATTR]["pid"] for t in study.trials}) >= 2, "the work was shared"
    for i in range(3):
        assert (tmp_path / f"out{i}" / "best_config.yaml").is_file()
    assert "***@127.0.0.1" in (tmp_path / "out0" / "tune.yml").read_text()
    assert_no_password(postgres, tmp_path, study)


def test_killed_worker_trial_fails_and_is_retried(postgres, tmp_path):
    space = tmp_path / "space.yaml"
    space.write_text(yaml.safe_dump(SPACE))
    n_trials = 4
    # the victim's trials are long (it is killed in its first), the others' short
    cmd_for = lambda i: worker_cmd(postgres.url, "killed", tmp_path / f"out{i}", space, n_trials, 200)  # noqa: E731
    workers = start_workers(3, cmd_for, tmp_path)
    victim = workers[1][0]
    deadline = time.monotonic() + 120
    victim_trial = None
    storage = open_storage(postgres.url).storage  # one for the whole poll
    while victim_trial is None and time.monotonic() < deadline:
        time.sleep(0.1)
        try:
            running = load(postgres, "killed", storage).get_trials(states=(TrialState.RUNNING,))
        except KeyError:  # the study is not created yet
            continue
        # Kill it mid-training: once its trial has every parameter (not between two suggest calls).
        mine = [t for t in running if t.user_attrs.get(WORKER_ATTR, {}).get("pid") == victim.pid
                and len(t.params) == len(SPACE["params"])]
        if mine:
            victim_trial = mine[0].number
    assert victim_trial is not None, "the victim never ran a trial"
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    codes = wait_all([w for w in workers if w[0] is not victim], timeout=240)
    logs = "".join(log.read_text() for _, log in workers)
    assert codes == [0, 0], logs[-3000:]

    study = load(postgres, "killed")
    by_state = {s: [t for t in study.trials if t.state == s] for s in TrialState}
    assert len(by_state[TrialState.COMPLETE]) + len(by_state[TrialState.PRUNED]) == n_trials, logs[-3000:]
    assert [t.number for t in by_state[TrialState.FAIL]] == [victim_trial]
    assert not by_state[TrialState.RUNNING] and not by_state[TrialState.WAITING]
    retries = [t for t in study.trials if t.system_attrs.get("failed_trial") == victim_trial]
    assert len(retries) == 1 and retries[0].state == TrialState.COMPLETE
    assert retries[0].params == study.trials[victim_trial].params
    assert retries[0].user_attrs[WORKER_ATTR]["pid"] != victim.pid
    assert_no_password(postgres, tmp_path, study)
