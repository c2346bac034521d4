"""Every model shipped in models/ loads from a fresh checkout (safe loader) and acts."""

from pathlib import Path

import pytest

from sb3_cacc.cli import main
from sb3_cacc.loading import load_model
from sb3_cacc.evaluation import evaluate

MODELS = sorted((Path(__file__).resolve().parents[1] / "models").glob("*.zip"))


@pytest.mark.parametrize("path", MODELS, ids=[p.stem for p in MODELS])
def test_shipped_model_loads_and_evaluates(path, capsys):
    loaded = load_model(path)
    assert loaded.metadata["env_config"]["n_vehicles"] == int(path.stem.rsplit("-n", 1)[1])
    assert path.with_suffix(".yml").is_file(), "each shipped model comes with its run config"
    metrics = evaluate(loaded.policy, n_episodes=2, seed=123, **loaded.default_settings().env_kwargs())
    assert metrics["episodes"] == 2
    assert main(["evaluate", str(path), "--episodes", "2"]) == 0
    assert "avg headway" in capsys.readouterr().out
