"""scripts/reproduce_paper.py on many workers: ``--print-commands`` (one re-runnable ``sb3_cacc train``
per cell), ``--worker`` / ``--workers K`` on a journal file or PostgreSQL (cells claimed from one
Optuna study, each trained once), a worker killed with SIGKILL mid-cell whose cell another worker
resumes, and ``--no-train`` building the page from the finished cells; the claiming logic
(:mod:`sb3_cacc.tuning.grid`) in this process, with a dead worker's trial and a failing cell.

The grids are tiny: MADDPG, 3 vehicles, 300 platoon steps a cell (800 where a worker is killed
mid-cell), a 16-unit network, 4 platoons, 50-step episodes, the package configs (an empty
``--recipes`` folder).
"""

from __future__ import annotations

import importlib.util
import json
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from conftest import REPO, script_env
from optuna.trial import TrialState

from sb3_cacc.cli import main as cli_main
from sb3_cacc.run_config import config_to_yaml
from sb3_cacc.tuning import open_storage
from sb3_cacc.tuning.grid import CELL_ATTR, GRID_ATTR, GridError, open_grid_study, run_grid_worker
from sb3_cacc.tuning.storage import WORKER_ATTR

SCRIPT = REPO / "scripts" / "reproduce_paper.py"
TINY_SET = ["learner.net_arch=[16]", "learner.learning_starts=100", "n_platoons=4", "learner.batch_size=32",
            "env.horizon=50", "eval_episodes=1", "final_eval_episodes=0", "checkpoint_freq=100", "log_freq=0"]


@pytest.fixture(scope="module")
def reproduce():
    spec = importlib.util.spec_from_file_location("reproduce_paper_grid", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["reproduce_paper_grid"] = module
    spec.loader.exec_module(module)
    return module


def grid_flags(tmp_path: Path, seeds: list[int], steps: int = 300) -> list[str]:
    (tmp_path / "recipes").mkdir(exist_ok=True)  # no recipe: the package's maddpg config
    return ["--budget", f"{steps / 1_000_000:g}", "--eval-freq", "100", "--seeds", *map(str, seeds),
            "--scenarios", "catchup", "--sizes", "3", "--algos", "maddpg", "--recipes", str(tmp_path / "recipes"),
            "--runs", str(tmp_path / "runs"), "--set", *TINY_SET]


def keys(seeds: list[int]) -> list[str]:
    return [f"maddpg-catchup-n3-s{s}" for s in seeds]


def run_script(reproduce, monkeypatch, capsys, *flags: str) -> tuple[str, str]:
    """The script in this process (no new interpreter to import torch into); its stdout and stderr."""
    monkeypatch.setattr(sys, "argv", [str(SCRIPT), *flags])
    reproduce.main()
    return capsys.readouterr()


def start_worker(flags: list[str], log: Path, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(SCRIPT), *flags], stdout=log.open("w"), stderr=subprocess.STDOUT,
                            cwd=cwd, env=script_env())


def wait(procs: list[subprocess.Popen], logs: list[Path], timeout: float = 300) -> list[int]:
    deadline, codes = time.monotonic() + timeout, []
    for proc in procs:
        try:
            codes.append(proc.wait(timeout=max(deadline - time.monotonic(), 1)))
        except subprocess.TimeoutExpired:
            for p in procs:
                p.kill()
            pytest.fail("workers did not finish: " + "".join(log.read_text()[-2000:] for log in logs))
    return codes


def grid_study(storage: str, cells: list[str]) -> optuna.Study:
    """The study of the grid of ``cells`` in ``storage`` (the module's tests share one server)."""
    opened = open_storage(storage).storage
    (summary,) = [s for s in optuna.get_all_study_summaries(opened) if s.user_attrs.get(GRID_ATTR, {}).get("cells")
                  == cells]
    assert summary.study_name.startswith("reproduce-")
    return optuna.load_study(study_name=summary.study_name, storage=opened)


def assert_each_cell_trained_once(study: optuna.Study, runs: Path, cells: list[str]) -> None:
    complete = [t for t in study.trials if t.state == TrialState.COMPLETE]
    assert sorted(t.user_attrs[CELL_ATTR] for t in complete) == sorted(cells), "one COMPLETE trial per cell"
    assert all(t.params == {CELL_ATTR: t.user_attrs[CELL_ATTR]} for t in complete)
    for key in cells:
        meta = json.loads((runs / key / "metadata.json").read_text())
        assert meta["status"] == "finished" and meta["num_timesteps"] == 300, key
        assert (runs / key / "command.txt").read_text().count("\n") == 1, f"{key} trained more than once"


# -- --print-commands, one of them run, --no-train ----------------------------------------------------------
@pytest.mark.slow  # trains one cell, evaluates it and the classical rows (~10 s)
def test_print_commands_give_each_cell_and_no_train_builds_the_page_from_the_finished_ones(
        reproduce, monkeypatch, capsys, tmp_path: Path) -> None:
    flags = grid_flags(tmp_path, [0, 1])
    out, err = run_script(reproduce, monkeypatch, capsys, *flags, "--print-commands")
    lines = out.splitlines()
    assert len(lines) == 2 and "2 cells, 0 finished" in err
    args = reproduce.parse_args()  # the same argv
    for line, cell, key in zip(lines, reproduce.grid(args), keys([0, 1])):
        argv = shlex.split(line)
        assert argv[:2] == ["sb3_cacc", "train"] and argv[-1] == "--resume-if-exists"
        assert argv[argv.index("--out") + 1] == str(tmp_path / "runs" / key)
        assert cli_main([*argv[1:], "--show-config"]) == 0  # exactly the config the script trains
        assert capsys.readouterr().out == config_to_yaml(reproduce.cell_config(cell, args)[3])
    first = shlex.split(lines[0])[1:]
    assert cli_main(first) == 0
    assert cli_main(first) == 0  # again: finished, nothing to do
    assert "nothing to do" in capsys.readouterr().err
    run = tmp_path / "runs" / keys([0])[0]
    assert (run / "command.txt").read_text().count("\n") == 1
    out, _ = run_script(reproduce, monkeypatch, capsys, *flags, "--status")
    assert out.splitlines()[:3] == [f"{keys([0])[0]}: finished, 300 of 300 platoon steps",
                                    f"{keys([1])[0]}: not started, 0 of 300 platoon steps",
                                    "# 2 cells: finished 1, not started 1; 300 of 600 platoon steps (50.0 %)"]
    # the not-started cell priced at the finished one's speed (same learner and size); no worker training now
    assert re.fullmatch(r"# left: ~\d+\.\d worker-hours at the speed each learner and size has trained at so far",
                        out.splitlines()[3])
    other = tmp_path / "runs" / keys([1])[0]  # a worker killed after its checkpoint at 200 (status still running)
    (other / "checkpoints").mkdir(parents=True)
    (other / "metadata.json").write_text(json.dumps({"status": "running", **dead_worker()}))
    (other / "checkpoints" / "latest.json").write_text(json.dumps({"num_timesteps": 200}))
    out, _ = run_script(reproduce, monkeypatch, capsys, *flags, "--status")
    assert out.splitlines()[1:3] == [f"{keys([1])[0]}: killed, 200 of 300 platoon steps",
                                     "# 2 cells: finished 1, killed 1; 500 of 600 platoon steps (83.3 %)"]
    shutil.rmtree(other)
    assert json.loads((run / "metadata.json").read_text())["status"] == "finished"

    page = tmp_path / "page"
    out, err = run_script(reproduce, monkeypatch, capsys, *flags, "--no-train", "--episodes", "2", "--val-episodes",
                          "1", "--paper-episodes", "2", "--out", str(page), "--eval-cache", str(tmp_path / "cache"),
                          "--controller-gains", str(tmp_path / "none.yaml"), "--early-budget", "0.0002")
    assert f"1 of 2 cells have no finished run and are left out of the page (it says so): {keys([1])[0]} (no run)" \
        in err
    rows = json.loads((page / "results.json").read_text())["rows"]
    assert [(r["algo"], r["seed"]) for r in rows if r.get("run")] == [("maddpg", 0)]
    # --early-budget: the same run tested as a 200-step run would have been (checkpoints 100 and 200 only)
    early = rows[0]["early"]
    assert early["steps"] == 200 and Path(early["model"]).name in ("model_100_steps.zip", "model_200_steps.zip")
    assert early["validation"]["candidates"] == [str(run / "checkpoints" / f"model_{k}_steps.zip") for k in (100, 200)]
    assert early["later_eval_episodes"] == 1  # the evaluation at 300 (eval_episodes=1)
    assert early["model_steps"] in (100, 200) and rows[0]["model_steps"] in (100, 200, 300)  # from sb3_cacc.json
    text = (page / "README.md").read_text()
    assert "## The full budget against 0.0002 × 1M of the same runs" in text and "--early-budget 0.0002" in text
    assert "| MADDPG | catchup N = 3 | 1 |" in text
    assert f"Left out: 1 cells of the grid had no finished run** (status in brackets), so their rows are " \
           f"missing below: {keys([1])[0]} (no run)" in (page / "README.md").read_text()


def test_worker_argv_swaps_workers_for_worker(reproduce) -> None:
    assert reproduce.worker_argv(["--seeds", "0", "--workers", "3", "--storage", "j"]) == [
        "--seeds", "0", "--storage", "j", "--worker"]
    assert reproduce.worker_argv(["--workers=2", "--worker"]) == ["--worker"]


# -- the claiming logic (sb3_cacc.tuning.grid), in this process ---------------------------------------------
def dead_worker() -> dict:
    """The identity of a worker of this host whose process is gone."""
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return {"host": socket.gethostname(), "pid": int(proc.stdout), "start": None}


def test_a_dead_local_workers_cell_is_queued_again_and_no_cell_runs_twice(tmp_path: Path) -> None:
    handle = open_storage(str(tmp_path / "grid.journal"), max_retry=1)
    cells = {k: {"i": i} for i, k in enumerate(["a", "b", "c", "d"])}
    finished = {"b"}  # its run folder holds a finished run: never queued
    study = open_grid_study(handle, "g", cells, finished.__contains__, "fp")
    assert [t.user_attrs[CELL_ATTR] for t in study.trials] == ["a", "c", "d"]
    assert all(t.state == TrialState.WAITING and t.user_attrs["i"] == cells[t.user_attrs[CELL_ATTR]]["i"]
               for t in study.trials)
    open_grid_study(handle, "g", cells, finished.__contains__, "fp")  # a second worker queues nothing more
    assert len(study.trials) == 3
    with pytest.raises(GridError, match="another grid"):
        open_grid_study(handle, "g", {"a": {}}, finished.__contains__, "fp")

    claimed = study.ask()  # a worker claims "a" and dies
    claimed.set_user_attr(WORKER_ATTR, dead_worker())
    ran: list[str] = []

    def run_cell(key: str) -> None:
        ran.append(key)
        if key == "d":
            raise RuntimeError("diverged")
        finished.add(key)

    report = run_grid_worker(handle, "g", cells, run_cell, finished.__contains__, "fp", poll_interval=0.01,
                             log=lambda line: None)
    assert sorted(ran) == ["a", "c", "d"] and ran.count("a") == 1
    assert report.ran == ["c", "a"] and report.errors == ["d"] and report.pending == ["d"] and not report.finished
    states = [(t.user_attrs[CELL_ATTR], t.state) for t in study.get_trials()]
    assert states == [("a", TrialState.FAIL), ("c", TrialState.COMPLETE), ("d", TrialState.FAIL),
                      ("a", TrialState.COMPLETE)]
    assert study.trials[3].system_attrs["failed_trial"] == 0 and study.trials[3].params == {CELL_ATTR: "a"}

    ran.clear()  # a new worker queues the failed cell again, and only it
    report = run_grid_worker(handle, "g", cells, lambda key: finished.add(key) or ran.append(key),
                             finished.__contains__, "fp", poll_interval=0.01, log=lambda line: None)
    assert ran == ["d"] and report.finished and report.done == ["a", "b", "c", "d"]


def test_an_interrupted_cell_is_queued_again_without_a_traceback(tmp_path: Path) -> None:
    """Ctrl-C / SIGTERM in a cell (training raises KeyboardInterrupt): the cell is queued again and
    the interrupt propagates, and Optuna's log holds no traceback for it (an error's stays)."""
    import logging

    handle = open_storage(str(tmp_path / "grid.journal"))
    cells = {"a": {}, "b": {}}
    records: list[logging.LogRecord] = []
    collect = logging.Handler()
    collect.emit = records.append  # type: ignore[method-assign]
    optuna_logger = logging.getLogger("optuna")
    optuna_logger.addHandler(collect)
    lines: list[str] = []

    def run_cell(key: str) -> None:
        raise RuntimeError("diverged") if key == "a" else KeyboardInterrupt("SIGTERM")

    try:
        with pytest.raises(KeyboardInterrupt):
            run_grid_worker(handle, "g", cells, run_cell, lambda key: False, poll_interval=0.01, log=lines.append)
    finally:
        optuna_logger.removeHandler(collect)
    tracebacks = [r for r in records if r.exc_info]
    assert [type(r.exc_info[1]).__name__ for r in tracebacks if r.exc_info] == ["RuntimeError"]
    failed = [r.getMessage() for r in records if "failed with value" in r.getMessage()]
    assert failed == ["Trial 0 failed with value None."]  # the error's second line stays, the interrupt's goes
    assert "cell b: interrupted; queued again" in lines
    study = optuna.load_study(study_name="g", storage=handle.storage)
    assert [(t.user_attrs[CELL_ATTR], t.state) for t in study.get_trials()][-1] == ("b", TrialState.WAITING)
    assert not [f for h in optuna_logger.handlers for f in h.filters if type(f).__name__ == "_NoInterruptTraceback"]


# -- workers on one study ------------------------------------------------------------------------------------
@pytest.mark.slow  # two worker processes
def test_two_local_workers_on_a_journal_train_each_cell_once(reproduce, monkeypatch, capfd, tmp_path: Path) -> None:
    """``--workers 2`` (its code in this process, which has imported the script already: one interpreter less)."""
    journal = str(tmp_path / "grid.journal")
    monkeypatch.setattr(sys, "argv", [str(SCRIPT), *grid_flags(tmp_path, [0, 1, 2]), "--workers", "2", "--storage",
                                      journal, "--poll-interval", "0.2"])
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    code = reproduce.start_workers(2)
    err = capfd.readouterr().err
    assert code == 0, err[-3000:]
    study = grid_study(journal, keys([0, 1, 2]))
    assert_each_cell_trained_once(study, tmp_path / "runs", keys([0, 1, 2]))
    assert not [t for t in study.trials if t.state != TrialState.COMPLETE]
    assert err.count("grid done") == 2  # each worker says so
    assert {t.user_attrs[WORKER_ATTR]["pid"] for t in study.trials} <= {int(pid) for pid in re.findall(
        r"worker \d: pid (\d+)", err)}


@pytest.mark.slow
@pytest.mark.postgres
def test_two_workers_on_postgresql_train_each_cell_once(postgres, tmp_path: Path) -> None:
    flags = [*grid_flags(tmp_path, [0, 1, 2]), "--worker", "--storage", postgres.url, "--poll-interval", "0.2"]
    logs = [tmp_path / f"worker{i}.log" for i in range(2)]
    procs = [start_worker(flags, log, tmp_path) for log in logs]
    assert wait(procs, logs) == [0, 0], "".join(log.read_text()[-2000:] for log in logs)
    study = grid_study(postgres.url, keys([0, 1, 2]))
    assert_each_cell_trained_once(study, tmp_path / "runs", keys([0, 1, 2]))
    assert {t.user_attrs[WORKER_ATTR]["pid"] for t in study.trials} <= {p.pid for p in procs}
    for log in logs:
        assert postgres.password not in log.read_text()


@pytest.mark.slow
@pytest.mark.postgres
def test_a_killed_workers_cell_is_resumed_by_another(postgres, tmp_path: Path) -> None:
    """The victim is killed with SIGKILL after its cell's first checkpoint; the next worker fails the
    dead worker's trial (no heartbeat for the 3-s grace period; on a journal, its pid is gone:
    ``test_a_dead_local_workers_cell_is_queued_again``), trains the other cell, resumes the killed
    one in its run folder, and exits 0."""
    storage = postgres.url
    flags = [*grid_flags(tmp_path, [0, 1], steps=800), "--worker", "--storage", storage, "--heartbeat-interval", "1",
             "--grace-period", "3", "--poll-interval", "0.2"]
    logs = [tmp_path / "victim.log", tmp_path / "rescuer.log"]
    victim = start_worker(flags, logs[0], tmp_path)
    deadline, key = time.monotonic() + 90, None
    while key is None and time.monotonic() < deadline and victim.poll() is None:
        time.sleep(0.02)  # the run folders, not the study: a cell takes ~1 s
        for cell in keys([0, 1]):
            run = tmp_path / "runs" / cell
            try:
                meta = json.loads((run / "metadata.json").read_text())
            except (OSError, ValueError):
                continue
            if meta.get("status") == "running" and meta.get("pid") == victim.pid \
                    and (run / "checkpoints" / "latest.json").is_file():
                victim.send_signal(signal.SIGKILL)
                key = cell
                break
    victim.wait()
    assert key is not None, "the victim never reached a checkpoint: " + logs[0].read_text()[-2000:]
    (killed,) = [t for t in grid_study(storage, keys([0, 1])).trials if t.state == TrialState.RUNNING]
    assert killed.user_attrs[CELL_ATTR] == key and killed.user_attrs[WORKER_ATTR]["pid"] == victim.pid
    rescuer = start_worker(flags, logs[1], tmp_path)
    assert wait([rescuer], logs[1:]) == [0], logs[1].read_text()[-3000:]

    study = grid_study(storage, keys([0, 1]))
    failed = [t for t in study.trials if t.state == TrialState.FAIL]
    assert [t.number for t in failed] == [killed.number]
    complete = {t.user_attrs[CELL_ATTR]: t for t in study.trials if t.state == TrialState.COMPLETE}
    assert sorted(complete) == keys([0, 1])
    assert complete[key].system_attrs.get("failed_trial") == killed.number
    assert complete[key].user_attrs[WORKER_ATTR]["pid"] == rescuer.pid
    run = tmp_path / "runs" / key
    assert json.loads((run / "metadata.json").read_text())["num_timesteps"] == 800
    assert (run / "command.txt").read_text().count("\n") == 2  # started by the victim, resumed by the rescuer
    # the cell's training time is the run's own clock, across the kill (eval_log.csv's wall_time goes on)
    wall = float((run / "eval_log.csv").read_text().strip().splitlines()[-1].split(",")[8])
    assert json.loads((run / "reproduce.json").read_text())["train_seconds"] >= wall > 0
    (other,) = set(keys([0, 1])) - {key}
    assert (tmp_path / "runs" / other / "command.txt").read_text().count("\n") == 1


def test_status_prices_the_work_left_at_each_learners_speed(reproduce) -> None:
    """``--status``'s estimate: an unfinished cell's steps at its learner and size's seconds per
    platoon step so far, else the learner's at another size, else the grid's."""
    hour = 3600.0
    progress = [(("x", "catchup", 5, 0), 1_000_000, hour),  # finished: 3.6 ms per platoon step
                (("x", "catchup", 5, 1), 400_000, 0.4 * hour),  # 600k left at that speed: 0.6 h
                (("x", "catchup", 8, 0), 0, 0.0),  # no clock at N = 8: the learner's speed, 1 h
                (("y", "catchup", 5, 0), 0, 0.0)]  # another learner without a clock: the grid's, 1 h
    assert reproduce.time_left(progress, 1_000_000, workers=2) == (
        "left: ~2.6 worker-hours at the speed each learner and size has trained at so far (2 cells priced at "
        "another size's or learner's); ~1.3 h on the 2 workers training now")
    assert reproduce.time_left([(c, 0, 0.0) for c, _, _ in progress], 1_000_000, workers=0) is None  # no clock yet

