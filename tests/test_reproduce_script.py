"""scripts/reproduce_paper.py's bookkeeping: rows of earlier pages (``--previous``) and the curves
kept in results.json, so a page can be rebuilt after its run folders are gone."""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from pathlib import Path

import pytest
from conftest import REPO

from sb3_cacc.run_config import load_train_config


@pytest.fixture(scope="module")
def reproduce():
    spec = importlib.util.spec_from_file_location("reproduce_paper", REPO / "scripts" / "reproduce_paper.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["reproduce_paper"] = module
    spec.loader.exec_module(module)
    return module


def _row(algo: str, seed: int, reward: float, n: int = 5) -> dict:
    return {"method": algo.upper(), "algo": algo, "scenario": "catchup", "n": n, "seed": seed,
            "run": f"runs/{algo}-{seed}", "model": f"runs/{algo}-{seed}/model.zip", "mean_reward": reward,
            "collisions": 0, "curve": [[10, reward]]}


def _page(path: Path, rows: list[dict], episodes: int = 50) -> Path:
    path.write_text(json.dumps({"episodes": episodes, "eval_seed": 100000, "rows": rows}))
    return path


def test_previous_rows_take_each_learner_and_setting_from_the_last_file_that_has_it(reproduce, tmp_path: Path) -> None:
    old = _page(tmp_path / "old.json", [_row("damarl", 0, -15.0), _row("maddpg", 0, -300.0),
                                       _row("maddpg", 1, -310.0)])
    new = _page(tmp_path / "new.json", [_row("maddpg", s, -16.0 - s) for s in (0, 1, 2)])
    args = argparse.Namespace(previous=[old, new], algos=[], episodes=50, eval_seed=100000)
    rows = reproduce.previous_rows(args, "catchup", 5)
    assert sorted((r["algo"], r["seed"], r["mean_reward"]) for r in rows) == [
        ("damarl", 0, -15.0), ("maddpg", 0, -16.0), ("maddpg", 1, -17.0), ("maddpg", 2, -18.0)]
    assert all(r["previous"] for r in rows)
    assert reproduce.previous_rows(args, "catchup", 8) == []  # another setting
    other = _page(tmp_path / "n8.json", [_row("maddpg", 0, -20.0, n=8)])  # a learner's other setting only:
    args.previous = [old, new, other]  # its N = 5 rows stay those of new.json
    assert [r["mean_reward"] for r in reproduce.previous_rows(args, "catchup", 5) if r["algo"] == "maddpg"] == [
        -16.0, -17.0, -18.0]
    assert [r["mean_reward"] for r in reproduce.previous_rows(args, "catchup", 8)] == [-20.0]
    args.algos = ["damarl"]  # trained in this invocation: not taken from the files
    assert {r["algo"] for r in reproduce.previous_rows(args, "catchup", 5)} == {"maddpg"}


def test_previous_rows_keep_the_episodes_they_were_measured_on(reproduce, tmp_path: Path) -> None:
    other = _page(tmp_path / "other.json", [_row("damarl", 0, -15.0)], episodes=50)
    args = argparse.Namespace(previous=[other], algos=[], episodes=500, eval_seed=100000)
    rows = reproduce.previous_rows(args, "catchup", 5)
    assert [(r["episodes"], r["previous"]) for r in rows] == [(50, True)]
    assert "50 test episodes" in reproduce.previous_table(rows, argparse.Namespace(
        scenarios=["catchup"], sizes=[5], eval_seed=100000))


def test_rows_keep_their_curve_and_best_runs_skip_missing_models(reproduce, tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "eval_log.csv").write_text("timesteps,mean_reward\n10000,-300.5\n20000,-20.25\n")
    assert reproduce.eval_curve(run) == [[10000, -300.5], [20000, -20.25]]
    assert reproduce.eval_curve(tmp_path / "missing") == []
    here = dict(_row("maddpg", 0, -16.0), model=str(run / "eval_log.csv"), previous=True)  # a file that exists
    gone = dict(_row("maddpg", 1, -15.0), previous=True)  # its run folder is gone
    best = reproduce.best_runs([here, gone])
    assert best[("maddpg", "catchup", 5)]["seed"] == 0


def test_episode_figure_model_falls_back_to_the_shipped_model(reproduce, tmp_path: Path) -> None:
    ship = tmp_path / "models"
    ship.mkdir()
    (ship / "neurcomm-catchup-n8.zip").write_bytes(b"zip")
    args = argparse.Namespace(ship=ship)
    best = {("maddpg", "catchup", 8): dict(_row("maddpg", 0, -16.0, n=8))}
    assert reproduce.episode_model(best, "maddpg", "catchup", 8, args) == Path("runs/maddpg-0/model.zip")
    assert reproduce.episode_model(best, "neurcomm", "catchup", 8, args) == ship / "neurcomm-catchup-n8.zip"
    assert reproduce.episode_model(best, "consenet", "catchup", 8, args) is None  # neither: no figure


def _shipped(algo: str, reward: float, n: int = 5, episodes: int = 500) -> dict:
    return {"method": algo.upper(), "algo": algo, "scenario": "catchup", "n": n, "seed": 0, "shipped": True,
            "model": f"models/gone/{algo}-catchup-n{n}.zip", "episodes": episodes, "mean_reward": reward,
            "collisions": 0, "episode_rewards": [reward] * episodes}


def test_previous_shipped_rows_on_the_same_test_episodes_join_the_tables(reproduce, tmp_path: Path) -> None:
    path = tmp_path / "ws.json"
    path.write_text(json.dumps({"episodes": 500, "eval_seed": 100000, "paper_episodes": 50, "rows": [
        _shipped("damarl_ws", -16.0), _shipped("damarl_ws", -17.0, n=8), _row("maddpg", 0, -20.0)]}))
    args = argparse.Namespace(previous=[path], algos=[], models=[], episodes=500, eval_seed=100000, paper_episodes=50)
    rows = reproduce.previous_shipped_rows(args, "catchup", 5)
    assert rows == [_shipped("damarl_ws", -16.0)]  # as measured: no "previous" mark, the table's row
    assert reproduce.previous_rows(args, "catchup", 5)[0]["algo"] == "maddpg"  # a trained run's row: shown apart
    for other in (dict(vars(args), episodes=50), dict(vars(args), eval_seed=0), dict(vars(args), algos=["damarl_ws"])):
        assert reproduce.previous_shipped_rows(argparse.Namespace(**other), "catchup", 5) == []
    model = tmp_path / "damarl-catchup-n5.zip"  # given to --models: measured now, not taken from the file
    model.write_bytes(b"zip")
    assert reproduce.previous_shipped_rows(argparse.Namespace(**dict(vars(args), models=[f"damarl_ws={model}"])),
                                           "catchup", 5) == []
    measured = [_shipped("damarl", -15.0), _shipped("maddpg", -15.5), _shipped("damarl_universal", -16.5)]
    ordered = reproduce.in_learner_order(measured, rows)  # where --models damarl_ws=... would have put it
    assert [r["algo"] for r in ordered] == ["damarl", "maddpg", "damarl_ws", "damarl_universal"]


def test_the_warm_start_rows_come_from_their_previous_file(reproduce) -> None:
    # models/warmstart/ left the tree: the page's DAMARL (warm start) row is its rows in results.json
    page = json.loads((REPO / "docs" / "results" / "results.json").read_text())
    kept = json.loads((REPO / "docs" / "results" / "previous" / "damarl-warmstart.json").read_text())
    assert kept["rows"] == [r for r in page["rows"] if r["algo"] == "damarl_ws"] and len(kept["rows"]) == 6
    assert not (REPO / "models" / "warmstart").exists()
    args = argparse.Namespace(previous=[REPO / "docs" / "results" / "previous" / "damarl-warmstart.json"], algos=[],
                              models=[], episodes=page["episodes"], eval_seed=page["eval_seed"],
                              paper_episodes=page["paper_episodes"])
    assert [r["mean_reward"] for r in reproduce.previous_shipped_rows(args, "slowdown", 10)] == [
        r["mean_reward"] for r in kept["rows"] if (r["scenario"], r["n"]) == ("slowdown", 10)]


# -- the recipes (scripts/recipes) -----------------------------------------------------------------

RECIPES = sorted((REPO / "scripts" / "recipes").glob("*.yaml"))


@pytest.mark.parametrize("path", RECIPES, ids=[p.stem for p in RECIPES])
def test_recipe_loads_and_has_a_label(reproduce, path: Path) -> None:
    """Every recipe loads as a train config of the learner it names and has a row label on the page."""
    algo = reproduce.recipe_learner(path.stem, path)
    assert load_train_config(algo, path).algo == algo
    assert path.stem in reproduce.LABELS, f"add a label for --algos {path.stem} to reproduce_paper.LABELS"


def test_algos_may_name_the_settings_a_learner_trains(reproduce) -> None:
    algos, settings = reproduce.parse_algo_specs(
        ["damarl", "gains@catchup", "closing@slowdown:5", "large@slowdown:8,10", "closing@catchup:10"],
        ["catchup", "slowdown"], [5, 8, 10])
    assert algos == ["damarl", "gains", "closing", "large"]
    assert settings["damarl"] is None
    assert settings["gains"] == {("catchup", 5), ("catchup", 8), ("catchup", 10)}
    assert settings["closing"] == {("slowdown", 5), ("catchup", 10)}
    args = argparse.Namespace(algos=algos, algo_settings=settings, scenarios=["catchup", "slowdown"],
                              sizes=[5, 8, 10], seeds=[0])
    cells = reproduce.grid(args)
    assert ("large", "slowdown", 8, 0) in cells and ("large", "slowdown", 5, 0) not in cells
    assert ("large", "catchup", 8, 0) not in cells and ("damarl", "catchup", 8, 0) in cells
    assert len(cells) == 6 + 3 + 2 + 2
    for bad, message in (("x@slowdwn", "not in --scenarios"), ("x@slowdown:7", "not in --sizes"),
                         ("x@slowdown:eight", "integers")):
        with pytest.raises(ValueError, match=message):
            reproduce.parse_algo_specs([bad], ["catchup", "slowdown"], [5, 8, 10])


def _run_row(tmp_path: Path, algo: str, seed: int, val: float, test: float, **config) -> dict:
    run = tmp_path / f"{algo}-{seed}"
    run.mkdir()
    (run / "config.yml").write_text(json.dumps({"algo": "damarl", "seed": seed, "init_model": None, **config}))
    (run / "model.zip").write_bytes(f"{algo}{seed}".encode())
    return dict(_row(algo, seed, test), run=str(run), model=str(run / "model.zip"),
                validation={"collisions": 0, "mean_reward": val, "episodes": 50})


def test_ship_best_takes_each_settings_best_from_scratch_run_on_validation(reproduce, tmp_path: Path) -> None:
    rows = [_run_row(tmp_path, "a", 0, val=-14.0, test=-15.0),
            _run_row(tmp_path, "a", 1, val=-14.5, test=-13.0),  # better on the test episodes: not the choice
            _run_row(tmp_path, "b", 0, val=-13.0, test=-14.0, warm_start={"controller": "predictive"}),
            _run_row(tmp_path, "c", 0, val=-12.0, test=-14.0, init_model="models/other.zip")]
    assert reproduce.best_runs(rows)[("a", "catchup", 5)]["seed"] == 0  # chosen on validation, not test
    best = reproduce.best_per_setting(rows)
    assert list(best) == [("catchup", 5)] and best[("catchup", 5)]["run"] == rows[0]["run"]
    reproduce.ship_model(best[("catchup", 5)], tmp_path / "models" / "best-catchup-n5")
    assert (tmp_path / "models" / "best-catchup-n5.zip").read_bytes() == b"a0"
    assert json.loads((tmp_path / "models" / "best-catchup-n5.yml").read_text())["seed"] == 0
    assert not list((tmp_path / "models").glob("*.tmp"))
