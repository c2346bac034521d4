"""A run folder's life: SIGTERM stops a run as Ctrl-C does, checkpoints stay small and few,
resuming a finished run changes nothing, a killed write's temporary file goes on resume.
Tiny runs (2-3 vehicles, 50-step episodes, ``net_arch=[16]``, a few hundred platoon steps)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import default_signals, script_env

from sb3_cacc.cli import main
from sb3_cacc.run_config import load_train_config
from sb3_cacc.training import train

TINY = ["--n-vehicles", "2", "--n-platoons", "2", "--set", "learner.net_arch=[16]", "learner.learning_starts=100",
        "learner.batch_size=32", "env.horizon=50", "eval_freq=0", "checkpoint_freq=100", "final_eval_episodes=0"]


def snapshot(folder: Path) -> dict[str, tuple[int, str]]:
    """Every file under ``folder``: modification time and content hash."""
    return {str(p.relative_to(folder)): (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "td3_run"
    assert main(["train", "--algo", "td3", "--timesteps", "300", *TINY, "--set", "checkpoint_keep=2",
                 "--out", str(out), "--no-plot"]) == 0
    return out


@pytest.mark.slow  # a training subprocess
def test_sigterm_saves_and_marks_the_run_interrupted(tmp_path: Path) -> None:
    """What a scheduler or `timeout` sends: saved like Ctrl-C, exit 143, a resume hint, no traceback."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sb3_cacc.cli", "train", "--algo", "td3", "--timesteps", "1000000", *TINY,
           "--out", str(out)]
    env = script_env()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True,
                            preexec_fn=default_signals)
    started = out / "train_log.csv"  # opened when learn() starts
    deadline = time.monotonic() + 90
    while not started.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    assert started.exists(), proc.communicate(timeout=30)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=180)  # saving after the signal; generous for a loaded machine
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err and "SIGTERM" in err and "--resume" in err
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "interrupted" and meta["num_timesteps"] > 0
    assert (out / "model.zip").is_file() and (out / "checkpoints" / "latest.json").is_file()


def test_resuming_a_finished_run_changes_no_file(finished_run: Path, capsys) -> None:
    before = snapshot(finished_run)
    assert main(["train", "--resume", str(finished_run)]) == 0
    assert "already finished at 300 platoon steps" in capsys.readouterr().err
    from sb3_cacc.run_folder import read_run_config

    model = train(read_run_config(finished_run), finished_run, resume=True)  # the Python API too
    assert model.num_timesteps == 300 * 2  # SB3's TD3 counts agent slots
    assert snapshot(finished_run) == before


def test_checkpoints_keep_the_last_k_models(finished_run: Path) -> None:
    models = sorted(p.name for p in (finished_run / "checkpoints").glob("model_*_steps.zip"))
    assert models == ["model_200_steps.zip", "model_300_steps.zip"]  # checkpoint_keep=2 of 100, 200, 300
    # The buffer is one chain: the first checkpoint's rows, then each later checkpoint's new rows only.
    chain = ["replay_buffer_100_steps.pkl", "replay_buffer_200_steps.pkl", "replay_buffer_300_steps.pkl"]
    assert sorted(p.name for p in (finished_run / "checkpoints").glob("replay_buffer_*")) == chain
    latest = json.loads((finished_run / "checkpoints" / "latest.json").read_text())
    assert latest["replay_buffer_chain"] == chain and latest["replay_buffer"] == chain[-1]


def test_a_checkpoint_chain_saves_new_rows_and_loads_the_whole_buffer(finished_run: Path, tmp_path: Path) -> None:
    """Each checkpoint after a process's first writes the rows added since (a 1M-row buffer does
    not cost every checkpoint all its rows again); the chain loads back equal to the buffer the run
    ended with; files out of order are refused; a process's first checkpoint (a resume) and a
    full buffer write one whole file again."""
    from sb3_cacc.run_folder import load_checkpoint, read_run_config
    from sb3_cacc.training import make_train_env
    from sb3_cacc.utils import atomic_save_replay_buffer, load_replay_buffer

    checkpoints = finished_run / "checkpoints"
    latest = json.loads((checkpoints / "latest.json").read_text())
    cfg = read_run_config(finished_run)
    env = make_train_env(cfg)
    model = load_checkpoint(cfg, finished_run, env)
    whole = tmp_path / "whole.pkl"
    atomic_save_replay_buffer(model, whole)  # one file from row 0: what the chain must equal
    sizes = [(checkpoints / name).stat().st_size for name in latest["replay_buffer_chain"]]
    assert max(sizes) < 0.5 * whole.stat().st_size, sizes  # each file: 100 of the 300 platoon steps' rows
    again = load_checkpoint(cfg, finished_run, env)
    load_replay_buffer(again, whole)
    buffer = model.replay_buffer
    assert buffer.pos == 300 // 2 and not buffer.full  # 300 platoon steps of 2 platoons: a row per VecEnv step
    for key in ("observations", "next_observations", "actions", "rewards", "dones"):
        np.testing.assert_array_equal(getattr(buffer, key), getattr(again.replay_buffer, key))
    with pytest.raises(ValueError, match="not one replay buffer's chain"):
        load_replay_buffer(again, [checkpoints / n for n in latest["replay_buffer_chain"][::-1]])

    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    assert main(["train", "--resume", str(run), "--timesteps", "500"]) == 0
    resumed = json.loads((run / "checkpoints" / "latest.json").read_text())
    # the resumed process's first checkpoint (400) is whole again, 500 extends it; the old chain is gone
    assert resumed["replay_buffer_chain"] == ["replay_buffer_400_steps.pkl", "replay_buffer_500_steps.pkl"]
    assert sorted(p.name for p in (run / "checkpoints").glob("replay_buffer_*")) == resumed["replay_buffer_chain"]
    with pytest.raises(ValueError, match="not full"):
        buffer.full = True
        atomic_save_replay_buffer(model, tmp_path / "chunk.pkl", start=10)
    env.close()


def test_resume_removes_a_killed_writes_temporaries(finished_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    stale = [run / ".model.zip.k2j3h4.tmp.zip", run / "checkpoints" / ".replay_buffer_400_steps.pkl.x1.tmp.pkl"]
    for path in stale:
        path.write_bytes(b"half a file")
    assert main(["train", "--resume", str(run), "--timesteps", "400"]) == 0
    assert not any(p.exists() for p in stale)
    assert json.loads((run / "metadata.json").read_text())["num_timesteps"] == 400


def test_resume_without_the_replay_buffer_refills_it_first(finished_run: Path, tmp_path: Path) -> None:
    """An archived run folder (the buffer left out): resuming warns, then collects learning_starts
    platoon steps before training again, instead of training on a near-empty buffer."""
    from sb3_cacc.run_folder import load_checkpoint, read_run_config
    from sb3_cacc.training import make_train_env

    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    for buffer in (run / "checkpoints").glob("replay_buffer_*"):
        buffer.unlink()
    cfg = read_run_config(run)
    env = make_train_env(cfg)
    with pytest.warns(UserWarning, match="replay buffer .* is missing"):
        model = load_checkpoint(cfg, run, env)
    assert model.replay_buffer.size() == 0
    assert model.learning_starts == model.num_timesteps + 100 * 2  # SB3's TD3 counts agent slots (2 per platoon)
    env.close()


def test_replay_checkpoint_holds_only_the_filled_rows(tmp_path: Path) -> None:
    """The default buffer preallocates 1M rows; its checkpoint after 300 steps stays small, and
    loads back equal; an old full pickle (SB3's save_replay_buffer) still loads."""
    from sb3_cacc.model_io import build_model
    from sb3_cacc.training import make_train_env
    from sb3_cacc.utils import atomic_save_replay_buffer, load_replay_buffer

    cfg = load_train_config("damarl", overrides={
        "env.n_vehicles": 3, "env.horizon": 50, "n_platoons": 2, "timesteps": 300, "learner.net_arch": [16],
        "learner.learning_starts": 300, "eval_freq": 0, "final_eval_episodes": 0})
    model = train(cfg)  # no run folder; learning_starts = timesteps: collection only
    buffer = model.replay_buffer
    assert buffer.buffer_size >= 100_000 and buffer.pos == 150
    path = tmp_path / "buffer.pkl"
    atomic_save_replay_buffer(model, path)
    assert path.stat().st_size < 1_000_000, path.stat().st_size
    fresh = build_model(cfg, make_train_env(cfg))
    load_replay_buffer(fresh, path)
    for key in ("observations", "next_observations", "actions", "rewards", "dones"):
        np.testing.assert_array_equal(getattr(fresh.replay_buffer, key), getattr(buffer, key))
    assert fresh.replay_buffer.pos == buffer.pos and not fresh.replay_buffer.full

    small = load_train_config("damarl", overrides={  # an old-format checkpoint: SB3's full pickle
        "env.n_vehicles": 3, "env.horizon": 50, "n_platoons": 2, "timesteps": 100, "learner.buffer_size": 500,
        "learner.learning_starts": 100, "learner.net_arch": [16], "eval_freq": 0, "final_eval_episodes": 0})
    old = train(small)
    old.save_replay_buffer(tmp_path / "old.pkl")
    again = build_model(small, make_train_env(small))
    load_replay_buffer(again, tmp_path / "old.pkl")
    np.testing.assert_array_equal(again.replay_buffer.observations, old.replay_buffer.observations)


def test_train_uses_one_torch_thread_unless_told(capsys) -> None:
    """torch's default (every core in every process) oversubscribes runs side by side."""
    torch.set_num_threads(2)
    assert main(["train", "--show-config"]) == 0
    assert torch.get_num_threads() == 1
    assert main(["train", "--threads", "2", "--show-config"]) == 0
    assert torch.get_num_threads() == 2
    assert main(["train", "--threads", "0", "--show-config"]) == 2
    assert "--threads must be >= 1" in capsys.readouterr().err
    torch.set_num_threads(1)


def _tiny_damarl(**overrides):
    base = {"env.n_vehicles": 3, "env.horizon": 50, "n_platoons": 2, "timesteps": 200, "learner.net_arch": [16],
            "learner.learning_starts": 100, "learner.batch_size": 16, "eval_freq": 0, "final_eval_episodes": 0,
            "learner.buffer_size": 1000}
    return load_train_config("damarl", overrides={**base, **overrides})


def test_init_model_starts_from_the_saved_weights_and_checks_the_fit(tmp_path: Path, capsys) -> None:
    """``init_model`` (fine-tuning): the new run starts from the zip's weights and optimizer state
    with an empty buffer and counters at 0; a zip that does not fit gives a one-line error."""
    from sb3_cacc.model_io import build_model, init_from_model, save_model
    from sb3_cacc.training import make_train_env

    cfg = _tiny_damarl()
    trained = train(cfg)
    path = tmp_path / "trained.zip"
    save_model(trained, path, cfg, make_train_env(cfg))
    fresh = build_model(cfg, make_train_env(cfg))
    assert any(not torch.equal(a, b) for a, b in zip(fresh.policy.parameters(), trained.policy.parameters()))
    init_from_model(fresh, path)
    for a, b in zip(fresh.policy.parameters(), trained.policy.parameters()):
        assert torch.equal(a, b)
    state = fresh.critic.optimizer.state_dict()["state"]
    assert state and float(state[0]["step"]) == float(trained.critic.optimizer.state_dict()["state"][0]["step"])
    assert fresh.num_timesteps == 0 and fresh.replay_buffer.pos == 0

    # through the CLI: --set init_model=...; the run trains on from there
    out = tmp_path / "finetune"
    assert main(["train", "--timesteps", "100", "--n-vehicles", "3", "--n-platoons", "2", "--set",
                 f"init_model={path}", "learner.net_arch=[16]", "learner.learning_starts=50", "learner.batch_size=16",
                 "env.horizon=50", "eval_freq=0", "final_eval_episodes=0", "learner.buffer_size=1000",
                 "--out", str(out), "--no-plot"]) == 0
    assert "init_model" in (out / "config.yml").read_text()

    wrong = build_model(_tiny_damarl(**{"env.n_vehicles": 4}), make_train_env(_tiny_damarl(**{"env.n_vehicles": 4})))
    with pytest.raises(ValueError, match="does not fit this run's model") as info:
        init_from_model(wrong, path)
    assert "\n" not in str(info.value)
    capsys.readouterr()
    assert main(["train", "--timesteps", "100", "--n-vehicles", "3", "--set", f"init_model={tmp_path / 'none.zip'}",
                 "--out", str(tmp_path / "x"), "--no-plot"]) != 0
    err = capsys.readouterr().err
    assert "model not found" in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()  # checked before the run folder is made
    with pytest.raises(ValueError, match="init_model and warm_start"):
        _tiny_damarl(init_model=str(path), **{"warm_start.controller": "predictive"})


def test_an_error_after_training_marks_the_run_failed(tmp_path: Path, monkeypatch) -> None:
    """Issue 29: no error path leaves ``metadata.json`` at "running" (here: the final evaluation fails)."""
    import sb3_cacc.training as training

    def broken(*args, **kwargs):
        raise RuntimeError("evaluation broke\nsecond line")

    monkeypatch.setattr(training, "evaluate_model", broken)
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="evaluation broke"):
        train(_tiny_damarl(final_eval_episodes=2), out_dir=out)
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "failed" and meta["error"] == "RuntimeError: evaluation broke"


# -- issue 29: a killed run, a damaged buffer, file modes, the live train log ------------------

@pytest.mark.slow  # a training subprocess, killed
def test_sigkill_before_the_first_checkpoint_resumes_from_step_0(tmp_path: Path, capsys) -> None:
    """SIGKILL leaves no chance to save: train_log.csv has its rows already (written and flushed per
    episode, so `tail -f` works), metadata.json names the dead process, and --resume starts the run
    again from step 0 in its folder, saying what was lost."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sb3_cacc.cli", "train", "--algo", "td3", "--timesteps", "1000000", *TINY,
           "--set", "checkpoint_freq=100000", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=script_env(), text=True)
    log = out / "train_log.csv"
    deadline = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < deadline and \
            (not log.exists() or len(log.read_text().splitlines()) < 3):  # header + 2 episodes, while it runs
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate(timeout=30)
    proc.kill()
    proc.communicate(timeout=60)
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "running" and meta["pid"] == proc.pid
    assert not (out / "checkpoints" / "latest.json").exists()
    capsys.readouterr()
    assert main(["train", "--resume", str(out), "--timesteps", "200"]) == 0
    err = capsys.readouterr().err
    assert f"pid {proc.pid}" in err and "stopped without saving" in err and "are lost" in err
    assert "the run starts again from step 0" in err and "Traceback" not in err
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "finished" and meta["num_timesteps"] == 200 and "pid" not in meta


def test_resume_notes_count_the_steps_a_killed_run_lost(tmp_path: Path) -> None:
    from sb3_cacc.run_folder import resume_notes

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "metadata.json").write_text(json.dumps({"status": "running", "pid": 12345, "host": "h"}))
    (run / "checkpoints" / "latest.json").write_text(json.dumps({"num_timesteps": 2000}))
    (run / "train_log.csv").write_text("timesteps,platoon,reward,length,collision\n1200,0,-1,600,0\n3400,1,-1,600,0\n")
    (note,) = resume_notes(run)
    assert "pid 12345 on h" in note and "reach 3400" in note and "checkpoint 2000: 1400 platoon steps are lost" in note
    (run / "metadata.json").write_text(json.dumps({"status": "interrupted"}))
    assert resume_notes(run) == []


def test_a_corrupt_replay_buffer_is_a_one_line_error(finished_run: Path, tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    chain = json.loads((run / "checkpoints" / "latest.json").read_text())["replay_buffer_chain"]
    for kind, data, name in (("not gzip", b"garbage, not a pickle", chain[-1]),
                             ("bad gzip", b"\x1f\x8b garbage", chain[0])):
        (run / "checkpoints" / name).write_bytes(data)
        capsys.readouterr()
        assert main(["train", "--resume", str(run), "--timesteps", "400"]) == 2, kind
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert "Traceback" not in err and len(lines) == 2, err  # the "resuming ..." line, then the error
        assert "is unreadable" in lines[1] and "delete it" in lines[1] and "--force" in lines[1]


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_atomic_writes_follow_the_umask_like_open(tmp_path: Path, umask: int, mode: int) -> None:
    """Issue 29: mkstemp's 0600 made model.zip, config.yml, metadata.json and figures private."""
    from sb3_cacc.utils import atomic_write_text, atomic_write_with

    old = os.umask(umask)
    try:
        atomic_write_text(tmp_path / "a.json", "{}")
        atomic_write_with(tmp_path / "m.zip", lambda tmp: tmp.write_bytes(b"PK"), suffix=".zip")
        with open(tmp_path / "plain.txt", "w") as f:
            f.write("x")
    finally:
        os.umask(old)
    for name in ("a.json", "m.zip", "plain.txt"):
        assert (tmp_path / name).stat().st_mode & 0o777 == mode, name


def test_train_log_rows_are_on_disk_as_they_happen(tmp_path: Path, monkeypatch) -> None:
    from sb3_cacc.callbacks import EpisodeLog

    monkeypatch.setattr(EpisodeLog, "steps", property(lambda self: 100))
    log = EpisodeLog(n_agents=2, horizon=50, path=tmp_path / "train_log.csv")
    log._on_training_start()
    log.locals = {"infos": [{"episode": {"r": -1.0, "l": 50}, "TimeLimit.truncated": True},
                            {"episode": {"r": -1.0, "l": 50}}]}
    log._on_step()
    lines = (tmp_path / "train_log.csv").read_text().splitlines()  # before any close or checkpoint
    assert len(lines) == 2 and lines[1].startswith("100,0,")
    log._on_training_end()


def test_continuation_says_how_a_rerunnable_start_goes_on(tmp_path: Path, capsys) -> None:
    """``train --resume-if-exists`` and reproduce_paper.py's cells: start, resume, start over, nothing to do, refuse."""
    from sb3_cacc.run_config import config_to_yaml
    from sb3_cacc.run_folder import RunFolderError, continuation

    cfg = load_train_config("maddpg", overrides={"timesteps": 300})
    run = tmp_path / "run"
    assert continuation(run, cfg) == "start"
    run.mkdir()
    assert continuation(run, cfg) == "start"
    (run / "warm_start.json").write_text("{}")  # a start killed before config.yml: run files only
    assert continuation(run, cfg) == "restart"
    (run / "config.yml").write_text(config_to_yaml(cfg))
    assert continuation(run, cfg) == "restart"  # ... or before metadata.json

    def meta(**fields) -> None:
        (run / "metadata.json").write_text(json.dumps(fields))

    meta(status="interrupted", num_timesteps=100)
    assert continuation(run, cfg) == "resume"
    meta(status="running", pid=2**22 + 12345, host=os.uname().nodename)  # killed: the process is gone
    assert continuation(run, cfg) == "resume"
    meta(status="failed")
    assert continuation(run, cfg) == "restart"
    meta(status="finished", num_timesteps=300)
    (run / "model.zip").write_bytes(b"zip")
    assert continuation(run, cfg) == "done"
    assert continuation(run, load_train_config("maddpg", overrides={"timesteps": 600})) == "resume"  # a longer run
    with pytest.raises(RunFolderError, match="different run"):
        continuation(run, load_train_config("maddpg", overrides={"timesteps": 300, "seed": 1}))
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        meta(status="running", pid=live.pid, host=os.uname().nodename)
        with pytest.raises(RunFolderError, match=f"being trained by process {live.pid}"):
            continuation(run, cfg)
    finally:
        live.kill()
        live.wait()
    (run / "notes.txt").write_text("mine")
    (run / "config.yml").unlink()
    with pytest.raises(RunFolderError, match="holds no sb3_cacc run"):
        continuation(run, cfg)
    for flags in (["--resume", str(run)], ["--out", str(run), "--force"], []):
        assert main(["train", *flags, "--resume-if-exists"]) == 2
        assert "--resume-if-exists goes with --out DIR" in capsys.readouterr().err
