"""Every recipe in scripts/recipes loads as a train config and has a row label on the results page."""

import sys

import pytest
import yaml
from conftest import REPO

from sb3_cacc.run_config import load_train_config

RECIPES = sorted((REPO / "scripts" / "recipes").glob("*.yaml"))


@pytest.mark.parametrize("path", RECIPES, ids=[p.stem for p in RECIPES])
def test_recipe_loads_and_has_a_label(path):
    algo = (yaml.safe_load(path.read_text()) or {}).get("algo") or path.stem  # reproduce_paper.cell_config's rule
    config = load_train_config(algo, path)
    assert config.algo == algo
    sys.path.insert(0, str(REPO / "scripts"))
    try:
        import reproduce_paper
    finally:
        sys.path.remove(str(REPO / "scripts"))
    assert path.stem in reproduce_paper.LABELS, f"add a label for --algos {path.stem} to reproduce_paper.LABELS"
