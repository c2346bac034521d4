"""The command line as a user drives it: ``main(argv)`` in process, and the ``sb3_cacc`` script
in a subprocess where signals matter (Ctrl-C). Tiny runs: 2 vehicles, 50-step episodes,
``net_arch=[16]``, a few hundred platoon steps."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
import yaml
from conftest import default_signals, script_env

from sb3_cacc.cli import build_parser, main
from sb3_cacc.loading import read_metadata
from sb3_cacc.run_config import TrainConfig

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TINY = ["--n-vehicles", "2", "--n-platoons", "2", "--set", "learner.net_arch=[16]", "learner.learning_starts=100",
        "learner.batch_size=32", "env.horizon=50", "eval_freq=200", "eval_episodes=2", "checkpoint_freq=200",
        "final_eval_episodes=4"]
EVAL_TINY = ["--episodes", "3"]
JSON_KEYS = {"episodes", "collisions", "avg_headway", "avg_velocity", "mean_reward"}


def run_cli(*argv: str) -> int:
    return main([str(a) for a in argv])


def assert_png(path: Path) -> None:
    import matplotlib.image

    assert path.is_file(), path
    assert path.read_bytes()[:8] == PNG_MAGIC
    image = matplotlib.image.imread(path)
    assert image.shape[0] > 100 and image.shape[1] > 100


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "td3_run"
    assert run_cli("train", "--algo", "td3", "--timesteps", "400", *TINY, "--out", out) == 0
    return out


@pytest.fixture(scope="module")
def damarl_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "damarl_run"
    assert run_cli("train", "--algo", "damarl", "--timesteps", "300", *TINY, "--out", out) == 0
    return out


# -- train ------------------------------------------------------------------------------------

def test_train_writes_complete_run_folder(run_dir: Path) -> None:
    for name in ("config.yml", "command.txt", "metadata.json", "model.zip", "best_model.zip", "eval_log.csv",
                 "train_log.csv", "final_eval.json", "checkpoints/latest.json"):
        assert (run_dir / name).is_file(), name
    assert list((run_dir / "tb").glob("events.out.tfevents.*"))
    cfg = TrainConfig.from_dict(yaml.safe_load((run_dir / "config.yml").read_text()))
    assert (cfg.algo, cfg.timesteps, cfg.env.n_vehicles, cfg.env.overrides) == ("td3", 400, 2, {"horizon": 50})
    assert cfg.learner.net_arch == [16]
    assert "sb3_cacc train --algo td3" in (run_dir / "command.txt").read_text()
    meta = json.loads((run_dir / "metadata.json").read_text())
    assert meta["status"] == "finished" and meta["num_timesteps"] == 400
    assert {"sb3_cacc", "python", "torch", "stable_baselines3"} <= set(meta["versions"])
    evals = list(csv.DictReader(open(run_dir / "eval_log.csv")))
    assert [int(r["timesteps"]) for r in evals] == [200, 400]
    latest = json.loads((run_dir / "checkpoints/latest.json").read_text())
    assert latest["num_timesteps"] == 400
    assert (run_dir / "checkpoints" / latest["model"]).is_file()
    assert (run_dir / "checkpoints" / latest["replay_buffer"]).is_file()
    final = json.loads((run_dir / "final_eval.json").read_text())
    assert JSON_KEYS <= set(final) and final["episodes"] == 4
    model_meta = read_metadata(run_dir / "model.zip")
    assert model_meta["algo"] == "TD3" and model_meta["num_timesteps"] == 400
    assert model_meta["env_config"]["n_vehicles"] == 2
    assert_png(run_dir / "curves.png")


def test_train_damarl_and_evaluate(damarl_dir: Path, tmp_path: Path, capsys) -> None:
    meta = read_metadata(damarl_dir / "model.zip")
    assert meta["algo"] == "MATD3" and meta["env_config"]["ovm_filter"] and meta["num_timesteps"] == 300
    out = tmp_path / "e.json"
    assert run_cli("evaluate", damarl_dir / "model.zip", *EVAL_TINY, "--json", out) == 0
    assert JSON_KEYS <= set(json.loads(out.read_text()))


def test_show_config_lists_the_resolved_config(capsys) -> None:
    assert run_cli("train", "--algo", "maddpg", "--n-vehicles", "3", "--set", "env.w3=-0.5", "--show-config") == 0
    data = yaml.safe_load(capsys.readouterr().out)
    assert data["algo"] == "maddpg" and data["env"]["n_vehicles"] == 3
    assert data["env"]["overrides"] == {"w3": -0.5} and data["env"]["ovm_filter"] is False


# -- evaluate ---------------------------------------------------------------------------------

def test_evaluate_prints_table_and_writes_json(run_dir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "metrics.json"
    assert run_cli("evaluate", run_dir / "model.zip", *EVAL_TINY, "--json", out) == 0
    text = capsys.readouterr().out
    assert "collisions" in text and "avg headway" in text and "R̄" in text
    assert "N = 2" in text and "horizon=50" in text  # the training settings are the defaults
    metrics = json.loads(out.read_text())
    assert JSON_KEYS <= set(metrics) and metrics["episodes"] == 3
    assert metrics["settings"]["n_vehicles"] == 2


def test_evaluate_is_safe_by_default_and_matches_trusted_load(run_dir: Path, tmp_path: Path) -> None:
    safe, trusted = tmp_path / "safe.json", tmp_path / "trusted.json"
    assert run_cli("evaluate", run_dir / "model.zip", *EVAL_TINY, "--json", safe) == 0
    assert run_cli("evaluate", run_dir / "model.zip", *EVAL_TINY, "--json", trusted, "--trust-pickle") == 0
    assert json.loads(safe.read_text())["mean_reward"] == json.loads(trusted.read_text())["mean_reward"]


def test_evaluate_overrides_platoon_size_and_delay(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "m.json"
    assert run_cli("evaluate", run_dir / "model.zip", "--n-vehicles", "3", "--delay", "0.5,0.3,0.5",
                   "--scenario", "slowdown", *EVAL_TINY, "--json", out) == 0
    settings = json.loads(out.read_text())["settings"]
    assert settings["n_vehicles"] == 3 and settings["delay"] == [0.5, 0.3, 0.5]
    assert settings["scenario"] == "slowdown"


def test_evaluate_controller_without_model(tmp_path: Path, capsys) -> None:
    out = tmp_path / "ovm.json"
    assert run_cli("evaluate", "--controller", "ovm", "--n-vehicles", "2", "--set", "horizon=50", *EVAL_TINY,
                   "--json", out) == 0
    assert "ovm" in capsys.readouterr().out
    metrics = json.loads(out.read_text())
    assert JSON_KEYS <= set(metrics) and metrics["controller"] == "ovm"


def test_evaluate_controller_with_gains(tmp_path: Path, capsys) -> None:
    out = tmp_path / "pred.json"
    assert run_cli("evaluate", "--controller", "predictive", "--gains", "k_p=0.5", "k_v=0.2", "--n-vehicles", "3",
                   "--set", "horizon=50", *EVAL_TINY, "--json", out) == 0
    metrics = json.loads(out.read_text())
    assert metrics["settings"]["delay_aware"] is True  # it predicts with the queued commands
    assert run_cli("evaluate", "--controller", "predictive", "--gains", "k_z=1", *EVAL_TINY) == 2
    assert "do not fit the predictive controller" in capsys.readouterr().err
    assert run_cli("evaluate", "--controller", "ovm", "--gains", "nonsense", *EVAL_TINY) == 2
    assert "--gains expects KEY=VALUE" in capsys.readouterr().err
    assert run_cli("evaluate", "--gains", "k_p=1") == 2


# -- compare and plots ------------------------------------------------------------------------

def test_compare_table_csv_markdown_and_bars(run_dir: Path, tmp_path: Path, capsys) -> None:
    csv_path, md, png = tmp_path / "r.csv", tmp_path / "r.md", tmp_path / "bars.png"
    assert run_cli("compare", f"TD3={run_dir / 'model.zip'}", "ovm", "linear", "--n-vehicles", "2,3",
                   "--episodes", "2", "--csv", csv_path, "--markdown", md, "--plot", png) == 0
    table = md.read_text()
    assert "| | TD3 | ovm | linear |" in table
    assert "Catchup (N = 2) collisions (of 2)" in table
    assert "Slowdown R̄ (mean episode reward, no unit), N = 2 / 3" in table
    assert table.strip() in capsys.readouterr().out
    rows = list(csv.DictReader(open(csv_path)))
    assert len(rows) == 3 * 2 * 2  # methods x scenarios x sizes
    assert {r["method"] for r in rows} == {"TD3", "ovm", "linear"}
    assert_png(png)
    png2 = tmp_path / "bars2.png"
    assert run_cli("plot", "compare", csv_path, "--out", png2) == 0
    assert_png(png2)


def test_compare_same_seeds_same_numbers(tmp_path: Path) -> None:
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    for path in (a, b):
        assert run_cli("compare", "ovm", "--n-vehicles", "2", "--set", "horizon=30", "--episodes", "2",
                       "--scenarios", "catchup", "--csv", path) == 0
    assert a.read_text() == b.read_text()


def test_plot_episode_and_curves(run_dir: Path, tmp_path: Path) -> None:
    assert run_cli("plot", "episode", run_dir / "model.zip", "--out", tmp_path / "ep.png") == 0
    assert_png(tmp_path / "ep.png")
    assert run_cli("plot", "episode", "--controller", "linear", "--n-vehicles", "3", "--set", "horizon=40",
                   "--scenario", "slowdown", "--out", tmp_path / "lin.png") == 0
    assert_png(tmp_path / "lin.png")
    assert run_cli("plot", "curves", run_dir, "--out", tmp_path / "curves.png") == 0
    assert_png(tmp_path / "curves.png")
    assert run_cli("evaluate", "--controller", "ovm", "--n-vehicles", "2", "--set", "horizon=30", "--episodes", "1",
                   "--plot", tmp_path / "ev.png") == 0
    assert_png(tmp_path / "ev.png")


# -- interruption and resume ------------------------------------------------------------------

@pytest.mark.slow  # a training subprocess, interrupted and resumed
def test_ctrl_c_saves_and_resume_continues_to_the_total(tmp_path: Path) -> None:
    """The user's path: Ctrl-C (SIGINT) on the running script, then ``--resume``."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sb3_cacc.cli", "train", "--algo", "td3", "--timesteps", "1000000", *TINY,
           "--set", "checkpoint_freq=100", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=script_env(), text=True,
                            preexec_fn=default_signals)
    latest = out / "checkpoints" / "latest.json"
    deadline = time.monotonic() + 90
    while not latest.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    assert latest.exists(), proc.communicate(timeout=30)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=180)  # saving after the signal; generous for a loaded machine
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "--resume" in err
    assert json.loads((out / "metadata.json").read_text())["status"] == "interrupted"
    interrupted = read_metadata(out / "model.zip")["num_timesteps"]
    assert json.loads(latest.read_text())["num_timesteps"] == interrupted > 0

    target = (interrupted // 2 + 150) * 2  # a multiple of n_platoons, beyond the interruption
    assert run_cli("train", "--resume", out, "--timesteps", target) == 0
    assert read_metadata(out / "model.zip")["num_timesteps"] == target
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "finished" and meta["num_timesteps"] == target
    steps = [int(r["timesteps"]) for r in csv.DictReader(open(out / "eval_log.csv"))]
    assert steps == sorted(steps) and steps[-1] > interrupted
    assert yaml.safe_load((out / "config.yml").read_text())["timesteps"] == target
    assert (out / "command.txt").read_text().count("\n") == 2  # started, resumed


def test_resume_keeps_replay_buffer_and_counters(tmp_path: Path) -> None:
    """In process: a callback interrupts at 200 steps; resume loads buffer and counters."""
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_cacc.callbacks import platoon_steps
    from sb3_cacc.run_config import load_train_config
    from sb3_cacc.training import train

    at_interrupt = []

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            if platoon_steps(self.model) >= 200:
                at_interrupt.append((platoon_steps(self.model), self.model.replay_buffer.size()))
                raise KeyboardInterrupt
            return True

    cfg = load_train_config("damarl", overrides={
        "env.n_vehicles": 2, "env.horizon": 50, "n_platoons": 2, "timesteps": 400, "learner.net_arch": [16],
        "learner.learning_starts": 50, "learner.batch_size": 16, "eval_freq": 0, "final_eval_episodes": 0,
        "learner.policy_kwargs.features_extractor_kwargs": {"encoder_arch": [8], "attention_dim": 8,
                                                            "decoder_arch": [8]}})
    with pytest.raises(KeyboardInterrupt):
        train(cfg, tmp_path, callbacks=[Interrupt()])
    seen = []

    class Record(BaseCallback):
        def _on_training_start(self) -> None:
            seen.append((platoon_steps(self.model), self.model.replay_buffer.size()))

        def _on_step(self) -> bool:
            return True

    model = train(cfg, tmp_path, callbacks=[Record()], resume=True)
    assert seen == at_interrupt and seen[0][0] == 200 and seen[0][1] > 90  # counters and the buffer
    assert platoon_steps(model) == 400


# -- bad input --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def bad_files(tmp_path_factory) -> dict[str, Path]:
    from stable_baselines3 import TD3

    from sb3_cacc.envs import make_vec_env

    root = tmp_path_factory.mktemp("bad")
    corrupt = root / "corrupt.zip"
    corrupt.write_bytes(b"PK\x03\x04 definitely not a zip archive")
    other = root / "other.zip"
    with zipfile.ZipFile(other, "w") as zf:
        zf.writestr("hello.txt", "not a model")
    plain = root / "plain_sb3.zip"
    TD3("MlpPolicy", make_vec_env(n_platoons=1, n_vehicles=2), policy_kwargs={"net_arch": [8]}).save(plain)
    truncated = root / "truncated.zip"
    data = (root / "plain_sb3.zip").read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    config = root / "bad.yml"
    config.write_text("learner:\n  batchsize: 3\n")
    return {"corrupt": corrupt, "other": other, "plain": plain, "truncated": truncated, "config": config,
            "root": root}


BAD_INPUT = {
    "missing zip": ["evaluate", "{root}/nope.zip"],
    "corrupt zip": ["evaluate", "{corrupt}"],
    "truncated zip": ["evaluate", "{truncated}"],
    "zip that is no model": ["evaluate", "{other}"],
    "plain SB3 zip": ["evaluate", "{plain}"],
    "run folder instead of zip": ["evaluate", "{root}"],
    "unknown algo": ["train", "--algo", "dqn"],  # discrete actions: not offered
    "unknown scenario": ["train", "--scenario", "merge"],
    "unknown preset": ["evaluate", "--controller", "ovm", "--preset", "paper"],
    "unknown controller": ["evaluate", "--controller", "pid"],
    "unknown --set key": ["train", "--set", "learner.batchsize=64"],
    "unknown env key on evaluate": ["evaluate", "--controller", "ovm", "--set", "horizn=10"],
    "wrong --set type": ["train", "--set", "seed=abc"],
    "--set without =": ["train", "--set", "seed"],
    "delay list of wrong length": ["evaluate", "--controller", "ovm", "--n-vehicles", "2", "--delay", "0.1,0.2,0.3"],
    "delay list of wrong length (train)": ["train", "--n-vehicles", "3", "--delay", "0.1,0.2"],
    "delay not a number": ["train", "--delay", "half"],
    "model and controller": ["evaluate", "{plain}", "--controller", "ovm"],
    "neither model nor controller": ["evaluate"],
    "missing config file": ["train", "--config", "{root}/none.yml"],
    "unknown key in config file": ["train", "--config", "{config}"],
    "resume of no run": ["train", "--resume", "{root}/no_run"],
    "resume with other settings": ["train", "--resume", "{root}", "--n-vehicles", "3"],
    "plot curves of no run": ["plot", "curves", "{root}"],
    "plot compare of no csv": ["plot", "compare", "{config}", "--out", "{root}/x.png"],
    "no command": [],
}


@pytest.mark.parametrize("argv", BAD_INPUT.values(), ids=BAD_INPUT.keys())
def test_bad_input_is_one_line_error(argv, bad_files, capsys) -> None:
    argv = [a.format(**bad_files) for a in argv]
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0] and "Traceback" not in err, err


NAMED_BAD_INPUT = {  # issue 29: each one line naming the flag or key, before any "training ..." line
    "train --seed -1": (["train", "--seed", "-1"], "argument --seed: the seed must be an integer in [0, 2**32 - 1]"),
    "train --set seed=-1": (["train", "--set", "seed=-1"], "seed (--seed) must be an integer in [0, 2**32 - 1]"),
    "evaluate --seed -1": (["evaluate", "--controller", "ovm", "--seed", "-1"], "argument --seed:"),
    "compare --seed 2**32": (["compare", "ovm", "--seed", str(2**32)], "argument --seed:"),
    "--gains alpha=abc": (["evaluate", "--controller", "ovm", "--gains", "alpha=abc"],
                          "--gains alpha='abc': a gain must be a finite number"),
    "--gains alpha=nan": (["evaluate", "--controller", "ovm", "--gains", "alpha=.nan"], "--gains alpha=nan"),
    "learning_rate=nan": (["train", "--set", "learner.learning_rate=nan"],
                          "learner.learning_rate must be a finite number, got nan"),
    "noise_std=inf": (["train", "--set", "learner.noise_std=.inf"], "learner.noise_std must be a finite number"),
    "plot curves --window -3": (["plot", "curves", "{root}", "--window", "-3"],
                                "argument --window: must be an integer >= 1, got -3"),
    "plot curves --window 0": (["plot", "curves", "{root}", "--window", "0"], "argument --window:"),
    "tune --seed -1": (["tune", "--seed", "-1"], "argument --seed:"),
}


@pytest.mark.parametrize("argv, message", NAMED_BAD_INPUT.values(), ids=NAMED_BAD_INPUT.keys())
def test_bad_input_names_the_flag(argv, message, bad_files, capsys) -> None:
    code = main([a.format(**bad_files) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in err, err


def test_plot_curves_window_is_checked_in_python_too(run_dir: Path) -> None:
    from sb3_cacc.plotting import curves_figure

    for bad in (0, -3, 2.5):
        with pytest.raises(ValueError, match="window must be an integer >= 1"):
            curves_figure(run_dir, window=bad)


@pytest.mark.slow  # one subprocess per bad input
def test_bad_input_from_the_script_has_no_traceback(bad_files) -> None:
    proc = subprocess.run([sys.executable, "-m", "sb3_cacc.cli", "evaluate", str(bad_files["corrupt"])],
                          capture_output=True, text=True, env=script_env(), timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "not a valid sb3_cacc model zip" in proc.stderr


def test_out_folder_with_another_run_needs_force(run_dir: Path, tmp_path: Path, capsys) -> None:
    base = ["train", "--algo", "td3", "--timesteps", "400", *TINY]
    assert main([*base[:-1], "final_eval_episodes=4", "--seed", "1", "--out", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert "different run" in err and "seed" in err and len(err.strip().splitlines()) == 1
    assert main([*base, "--out", str(run_dir)]) == 2  # the same run: --resume or --force
    assert "--resume" in capsys.readouterr().err
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert main([*base, "--out", str(other)]) == 2
    assert "holds no sb3_cacc run" in capsys.readouterr().err
    forced = tmp_path / "forced"
    assert main(["train", "--algo", "td3", "--timesteps", "100", *TINY, "--out", str(forced)]) == 0
    (forced / "notes.txt").write_text("kept")
    assert main(["train", "--algo", "td3", "--timesteps", "100", "--seed", "3", *TINY, "--out", str(forced)]) == 2
    assert main(["train", "--algo", "td3", "--timesteps", "100", "--seed", "3", *TINY, "--out", str(forced),
                 "--force"]) == 0
    assert yaml.safe_load((forced / "config.yml").read_text())["seed"] == 3
    assert (forced / "notes.txt").read_text() == "kept"  # --force removes run files only


@pytest.mark.parametrize("algo, message", [("td3", "non-finite rewards at platoon step 60"),  # FiniteGuard
                                            ("maddpg", "NaN or inf in rewards from the env at platoon step 60")])
def test_training_divergence_is_a_one_line_error(algo: str, message: str, tmp_path: Path, capsys,
                                                 monkeypatch) -> None:
    """SB3's TD3 is stopped by the run's FiniteGuard; MATD3 checks its own data (checked once)."""
    import numpy as np

    from sb3_cacc.envs.vec_env import CACCVecEnv

    step = CACCVecEnv.step_wait

    def poisoned(self):
        obs, rewards, dones, infos = step(self)
        if self._lengths[0] >= 30:
            rewards = rewards.copy()
            rewards[0] = np.nan
        return obs, rewards, dones, infos

    monkeypatch.setattr(CACCVecEnv, "step_wait", poisoned)
    out = tmp_path / "nan"
    assert main(["train", "--algo", algo, "--timesteps", "200", *TINY, "--set", "checkpoint_freq=20",
                 "--out", str(out)]) == 1
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error" in line]
    assert "Traceback" not in err and len(errors) == 1
    assert "diverged" in errors[0] and message in errors[0]
    assert json.loads((out / "metadata.json").read_text())["status"] == "failed"
    latest = json.loads((out / "checkpoints/latest.json").read_text())
    assert latest["num_timesteps"] == 40 and (out / "checkpoints" / latest["model"]).is_file()
    assert not (out / "model.zip").exists()


# -- help -------------------------------------------------------------------------------------

def _parsers():
    """Every (sub)parser: train / evaluate / compare / plot / tune."""
    parser = build_parser()
    todo, seen = [("sb3_cacc", parser)], []
    while todo:
        name, p = todo.pop()
        seen.append((name, p))
        for action in p._actions:
            if hasattr(action, "choices") and isinstance(action.choices, dict):
                todo += [(f"{name} {k}", sub) for k, sub in action.choices.items()]
    return seen


@pytest.mark.parametrize("name,parser", _parsers(), ids=[n for n, _ in _parsers()])
def test_help_explains_every_flag_with_its_default(name, parser, capsys) -> None:
    assert main([*name.split()[1:], "--help"]) == 0
    text = capsys.readouterr().out
    for action in parser._actions:
        if action.dest in ("help", "version") or not action.option_strings:
            continue
        assert action.help, f"{name}: {action.option_strings} has no help"
        assert "default" in action.help or "required" in action.help, f"{name}: {action.option_strings}"
        assert action.option_strings[-1] in text
    if name == "sb3_cacc train":
        assert "PLATOON STEPS" in text


def test_done_line_explains_steps_past_the_request(tmp_path: Path, capsys) -> None:
    """Issue 29: "done: 3008" for --timesteps 3001 said nothing of why (whole steps of all platoons)."""
    capsys.readouterr()
    assert run_cli("train", "--algo", "td3", "--timesteps", "101", *TINY, "--set", "eval_freq=0",
                   "final_eval_episodes=0", "--out", tmp_path / "run", "--no-plot") == 0
    err = capsys.readouterr().err
    assert ("done: 102 platoon steps (--timesteps 101 rounded up: training moves in steps of all 2 platoons at "
            "once = 2 platoon steps)") in err


def test_train_says_when_the_update_compiles(monkeypatch, tmp_path, capsys):
    """compile_updates auto (the default): a run of >= 100k platoon steps says it compiles, a shorter one
    says nothing of it (train() itself is stubbed: only the start line is checked)."""
    import sb3_cacc.training
    from sb3_cacc.common import acceleration

    def stop(*args, **kwargs):
        raise ValueError("stopped by the test")

    monkeypatch.setattr(sb3_cacc.training, "train", stop)
    monkeypatch.setattr(acceleration, "has_cxx_compiler", lambda: True)
    for steps, compiles in ((100_000, True), (99_999, False)):
        assert main(["train", "--timesteps", str(steps), "--out", str(tmp_path / str(steps)), "--no-plot"]) == 2
        err = capsys.readouterr().err
        assert f"training damarl for {steps} platoon steps" in err and "stopped by the test" in err
        assert ("torch.compile (auto: a run of >= 100k platoon steps" in err) is compiles, err
