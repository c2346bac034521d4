"""Progress a user sees: training bars count platoon steps against a total in platoon steps (the
CLI's, ``train(progress_bar=True)``, and ``learn(callback=PlatoonProgressBarCallback())``);
evaluation reports episodes done. Tiny budgets: 2 vehicles, 50-step episodes, ``net_arch=[16]``."""

from __future__ import annotations

import io
import re

import pytest

from sb3_cacc.callbacks import PlatoonProgressBarCallback
from sb3_cacc.cli import main
from sb3_cacc.controllers import OVMController
from sb3_cacc.evaluation import evaluate
from sb3_cacc.run_config import load_train_config
from sb3_cacc.model_io import build_model
from sb3_cacc.steps import slot_factor
from sb3_cacc.training import make_train_env, train


def tiny(algo: str, timesteps: int = 120):
    return load_train_config(algo, overrides={
        "env.n_vehicles": 3, "env.horizon": 50, "n_platoons": 2, "timesteps": timesteps, "learner.net_arch": [16],
        "learner.learning_starts": timesteps, "learner.buffer_size": 1000, "eval_freq": 0,
        "final_eval_episodes": 0})


def last_count(text: str) -> tuple[int, int]:
    """The last ``n/total`` a tqdm bar drew."""
    counts = re.findall(r"(\d[\d,]*)/(\d[\d,]*)", text)
    assert counts, text
    n, total = counts[-1]
    return int(n.replace(",", "")), int(total.replace(",", ""))


@pytest.mark.parametrize("algo", ["td3", "damarl"])
def test_train_progress_bar_counts_platoon_steps(algo, capsys) -> None:
    """SB3's TD3 counts 3 agent slots per platoon step; the bar must still end at 120/120."""
    train(tiny(algo), progress_bar=True)
    assert last_count(capsys.readouterr().err) == (120, 120)


@pytest.mark.parametrize("algo", ["td3", "damarl"])
def test_learn_with_the_platoon_progress_callback(algo) -> None:
    cfg = tiny(algo)
    model = build_model(cfg, make_train_env(cfg))
    out = io.StringIO()
    model.learn(120 * slot_factor(model), callback=PlatoonProgressBarCallback(file=out))
    assert last_count(out.getvalue()) == (120, 120)


def test_matd3_learn_progress_bar_true_counts_platoon_steps(capsys) -> None:
    cfg = tiny("damarl")
    build_model(cfg, make_train_env(cfg)).learn(120, progress_bar=True)
    assert last_count(capsys.readouterr().err) == (120, 120)


def test_evaluate_progress_adds_up_to_the_episodes() -> None:
    """A running platoon counts 1/T per step, a collided one the rest of its episode at once."""
    seen: list[float] = []
    metrics = evaluate(OVMController(), n_episodes=5, n_platoons=3, progress=seen.append, n_vehicles=8,
                       scenario="catchup")
    assert metrics["collisions"] > 0  # the fixed-gain OVM controller collides with the delay
    assert sum(seen) == pytest.approx(5.0) and all(x >= 0 for x in seen)


def test_evaluate_and_compare_are_quiet_when_stderr_is_not_a_terminal(capsys) -> None:
    assert main(["evaluate", "--controller", "ovm", "--n-vehicles", "2", "--episodes", "2"]) == 0
    assert main(["compare", "ovm", "linear", "--scenarios", "catchup", "--n-vehicles", "2", "--episodes", "2"]) == 0
    err = capsys.readouterr().err
    assert "episodes [" not in err and "%|" not in err
