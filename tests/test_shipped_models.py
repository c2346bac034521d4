"""Every model shipped in models/ loads from a fresh checkout (safe loader) and acts."""

import re

import pytest
import yaml
from conftest import REPO

from sb3_cacc.cli import main
from sb3_cacc.loading import load_model
from sb3_cacc.evaluation import evaluate

MODELS_DIR = REPO / "models"
MODELS = sorted(MODELS_DIR.glob("*.zip"))


# The attention (DAMARL) models take seconds each: one of them runs in the fast subset, the rest are slow.
FAST_MODEL = MODELS_DIR / "damarl-catchup-n5.zip"
SLOW_PREFIXES = ("damarl-", "best-")
MODEL_PARAMS = [pytest.param(p, id=str(p.relative_to(MODELS_DIR).with_suffix("")),
                             marks=pytest.mark.slow if p.stem.startswith(SLOW_PREFIXES) and p != FAST_MODEL else ())
                for p in MODELS]


@pytest.mark.parametrize("path", MODEL_PARAMS)
def test_shipped_model_loads_and_evaluates(path, capsys):
    loaded = load_model(path)
    size = path.stem.rsplit("-n", 1)[-1]
    if size.isdigit():  # a per-setting model (damarl-universal has its slot count instead)
        assert loaded.metadata["env_config"]["n_vehicles"] == int(size)
    assert path.with_suffix(".yml").is_file(), "each shipped model comes with its run config"
    metrics = evaluate(loaded.policy, n_episodes=2, seed=123, **loaded.default_settings().env_kwargs())
    assert metrics["episodes"] == 2
    assert main(["evaluate", str(path), "--episodes", "2"]) == 0
    assert "avg headway" in capsys.readouterr().out


def _from_scratch_test_metrics(path):
    """The model's metrics on the results page's first 50 test episodes (seeds 100000+), after checking
    that its run config trained DAMARL from scratch (no warm start, no teacher term)."""
    config = yaml.safe_load(path.with_suffix(".yml").read_text())
    assert config["algo"] == "damarl" and not (config.get("warm_start") or {}).get("controller"), "from scratch"
    loaded = load_model(path)
    return evaluate(loaded.policy, n_episodes=50, seed=100_000, **loaded.default_settings().env_kwargs())


# docs/spec.md §10.3: the paper's DAMARL R̄ per setting; a shipped DAMARL model must do at least as well.
PAPER_DAMARL = {("catchup", 5): -16.0, ("catchup", 8): -36.6, ("catchup", 10): -43.4,
                ("slowdown", 5): -22.8, ("slowdown", 8): -60.3, ("slowdown", 10): -48.4}
DAMARL_MODELS = [p for p in MODELS
                 if re.fullmatch(r"damarl-(catchup|slowdown)-n\d+", p.stem) and p.parent == MODELS_DIR]


@pytest.mark.slow  # 50 episodes per model
@pytest.mark.parametrize("path", DAMARL_MODELS, ids=[p.stem for p in DAMARL_MODELS])
def test_shipped_damarl_model_meets_the_paper(path):
    # The bar, on the results page's 50 held-out episodes (seeds 100000+, never trained on),
    # for models trained from scratch (no warm start, no teacher term).
    _, scenario, size = path.stem.split("-")
    n = int(size[1:])
    metrics = _from_scratch_test_metrics(path)
    assert metrics["collisions"] == 0
    assert metrics["mean_reward"] >= PAPER_DAMARL[(scenario, n)]


def test_every_setting_has_a_shipped_damarl_model():
    if not MODELS:
        pytest.skip("no models shipped")
    assert {p.stem for p in DAMARL_MODELS} == {f"damarl-{s}-n{n}" for s, n in PAPER_DAMARL}


# models/best-{scenario}-n{N}.zip: the package's best learned controller of each setting (issue 27; the
# DAMARL-gains recipes, docs/results/README.md). From scratch, collision-free and string-stable on the
# page's held-out episodes; how far each is from the classical bar is measured on the page, not here.
BEST_MODELS = sorted(MODELS_DIR.glob("best-*.zip"))


@pytest.mark.slow  # 50 episodes per model
@pytest.mark.parametrize("path", BEST_MODELS, ids=[p.stem for p in BEST_MODELS])
def test_shipped_best_model_is_from_scratch_safe_and_string_stable(path):
    assert not yaml.safe_load(path.with_suffix(".yml").read_text()).get("init_model"), "no start from another model"
    metrics = _from_scratch_test_metrics(path)
    assert metrics["collisions"] == 0
    assert metrics["speed_amplification"] <= 1.0
