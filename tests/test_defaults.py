"""One source of defaults (issue 28): ``MATD3("AttentionPolicy", env)`` and ``MADDPG(env=env)`` hold
the learner that ``sb3_cacc train --algo damarl`` / ``--algo maddpg`` trains (the shipped YAML's
``learner`` section, compared key by key), ``LearnerConfig``'s defaults are MATD3's, and the paper's
own hyperparameters ship as ``sb3_cacc/configs/damarl_paper.yaml``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
from conftest import REPO
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.utils import get_device

from sb3_cacc.cli import main
from sb3_cacc.matd3 import MADDPG, MATD3
from sb3_cacc.run_config import LearnerConfig, TrainConfig, default_config_path, load_train_config, read_yaml
from sb3_cacc.steps import resolve_n_steps
from sb3_cacc.training import make_train_env

ADDED_POLICY_KWARGS = ("n_agents", "share_parameters", "critic_action_dim", "n_critics")
"""Keywords the learner itself puts into ``policy_kwargs`` (not a user's)."""


def _noise(model: Any) -> tuple[str, float]:
    noise = model.action_noise
    assert isinstance(noise, NormalActionNoise), type(noise)
    sigma = np.unique(noise._sigma)
    assert sigma.size == 1
    return "normal", float(sigma[0])


READ: dict[str, Callable[[Any, Any], Any]] = {
    "policy": lambda m, _: next(k for k, v in m.policy_aliases.items() if v is m.policy_class),
    "train_freq": lambda m, _: m.train_freq.frequency if m.train_freq.unit.value == "step" else m.train_freq,
    "noise_type": lambda m, _: _noise(m)[0],
    "noise_std": lambda m, _: _noise(m)[1],
    "net_arch": lambda m, _: m.policy.net_arch,
    "n_steps": lambda m, _: m.n_steps,
    "policy_kwargs": lambda m, _: {k: v for k, v in m.policy_kwargs.items() if k not in ADDED_POLICY_KWARGS},
    "device": lambda m, _: m.device,
}
"""How to read a ``learner`` key off a model where it is not simply the attribute of that name."""
EXPECT: dict[str, Callable[[Any, Any], Any]] = {
    "n_steps": lambda value, env: resolve_n_steps(value, env),
    "device": lambda value, _: get_device(value),
}
"""What the model holds for a YAML value that the learner resolves (``auto``)."""
ATTRIBUTES = ("learning_rate", "critic_learning_rate", "buffer_size", "learning_starts", "batch_size", "gamma",
              "tau", "policy_delay", "target_policy_noise", "target_noise_clip", "gradient_steps",
              "share_parameters", "critic_action", "reward_scale", "actor_reg", "normalize_targets",
              "actor_objective", "actor_learning_starts", "compile_updates")


@pytest.mark.parametrize("algo, build", [("damarl", lambda env: MATD3("AttentionPolicy", env)),
                                         ("maddpg", lambda env: MADDPG(env=env))])
def test_the_class_defaults_are_the_shipped_config(algo: str, build: Callable[[Any], Any]) -> None:
    learner = read_yaml(default_config_path(algo))["learner"]
    env = make_train_env(load_train_config(algo, overrides={"env.n_vehicles": 3, "n_platoons": 2}))
    model = build(env)
    unknown = sorted(set(learner) - set(READ) - set(ATTRIBUTES))
    assert not unknown, f"{algo}.yaml has learner keys this test does not read yet: {unknown}"
    for key, value in learner.items():
        held = READ[key](model, env) if key in READ else getattr(model, key)
        expected = EXPECT.get(key, lambda v, _: v)(value, env)
        assert held == expected, f"{type(model).__name__}: {key} = {held!r}, {algo}.yaml: {value!r}"
    assert model.n_steps == 6  # auto = the 5-step action delay + 1


def test_learner_config_defaults_are_matd3s() -> None:
    """A config that leaves the learner out trains what ``MATD3("AttentionPolicy", env)`` trains."""
    learner = read_yaml(default_config_path("damarl"))["learner"]
    defaults = dataclasses.asdict(LearnerConfig())
    assert {k: defaults[k] for k in learner} == learner
    assert {k: v for k, v in defaults.items() if k not in learner} == {"lr_schedule": "constant", "algo_kwargs": {}}
    assert TrainConfig.from_dict({}).learner == load_train_config("damarl").learner


def test_maddpg_lists_matd3s_arguments() -> None:
    import inspect

    own = inspect.signature(MADDPG.__init__).parameters
    assert list(own) == list(inspect.signature(MATD3.__init__).parameters)
    assert not any(p.kind is p.VAR_KEYWORD for p in own.values())


PAPER = {"learning_rate": 5e-4, "critic_learning_rate": 2.5e-4, "buffer_size": 1_000_000, "learning_starts": 100,
         "batch_size": 256, "gradient_steps": -1, "critic_action": "proposal", "n_steps": 1, "reward_scale": 1.0,
         "actor_reg": 0.0, "gamma": 0.99}


@pytest.mark.parametrize("config", ["damarl_paper", "damarl_paper.yaml",
                                    str(default_config_path("damarl").parent / "damarl_paper.yaml")])
def test_the_paper_config_resolves_by_name_or_path(config: str) -> None:
    cfg = load_train_config("damarl", config)
    assert {k: getattr(cfg.learner, k) for k in PAPER} == PAPER
    assert cfg.env.collision_cost_to_go is False
    assert cfg.learner.policy == "AttentionPolicy" and cfg.env.ovm_filter and cfg.env.delay_aware


def test_a_missing_config_file_is_still_an_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="damarl_papr"):
        load_train_config("damarl", "damarl_papr")


def test_the_paper_config_trains(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    assert main(["train", "--algo", "damarl", "--config", "damarl_paper", "--n-vehicles", "2", "--n-platoons", "2",
                 "--timesteps", "160", "--set", "learner.buffer_size=1000", "learner.net_arch=[16]", "env.horizon=40",
                 "eval_freq=0", "checkpoint_freq=0", "final_eval_episodes=0", "--out", str(out)]) == 0
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "finished"
    saved = read_yaml(out / "config.yml")["learner"]
    assert (saved["critic_action"], saved["n_steps"], saved["gradient_steps"]) == ("proposal", 1, -1)
    model = MATD3.load(out / "model.zip", device="cpu")
    assert model.num_timesteps >= 160 and model._n_updates > 0


@pytest.mark.parametrize("algo", ["damarl", "maddpg"])
@pytest.mark.parametrize("noise", [{"learner.noise_type": "none"}, {"learner.noise_std": 0.0}])
def test_no_noise_config_is_no_noise(algo: str, noise: dict[str, Any]) -> None:
    """``noise_type: none`` / ``noise_std: 0`` explore without noise (it got the class's default
    Gaussian before); the shipped config keeps its Gaussian noise."""
    from sb3_cacc.model_io import build_model

    overrides = {"env.n_vehicles": 3, "n_platoons": 2}
    cfg = load_train_config(algo, overrides={**overrides, **noise})
    assert build_model(cfg, make_train_env(cfg)).action_noise is None
    shipped = load_train_config(algo, overrides=overrides)
    assert isinstance(build_model(shipped, make_train_env(shipped)).action_noise, NormalActionNoise)


@pytest.mark.parametrize("config, study_name, space, tuned_sections", [
    ("damarl_tuned", "damarl-catchup-n8", "search_space.yaml", {"env"}),
    ("damarl_tuned_full", "damarl-catchup-n8-full", "search_space_full.yaml", {"env", "learner"}),
])
def test_the_tuned_configs_are_the_best_trials_of_the_shipped_studies(config, study_name, space,
                                                                       tuned_sections) -> None:
    """``--config damarl_tuned`` / ``damarl_tuned_full`` hold exactly the best trial of the committed
    study journals (issue 31), and differ from the default only in what was tuned."""
    import optuna

    from sb3_cacc.tuning.runner import best_trials, config_value
    from sb3_cacc.tuning.space import load_search_space
    from sb3_cacc.tuning.storage import open_storage

    journal = REPO / "docs" / "results" / "tuning" / f"{study_name}.journal"
    study = optuna.load_study(study_name=study_name, storage=open_storage(str(journal)).storage)
    best = best_trials(study)[0]
    values = load_search_space(REPO / "tuning" / space).values_from_params(best.params)
    tuned = load_train_config("damarl", config).to_dict()
    assert {key: config_value(tuned, key) for key in values} == values
    default = load_train_config("damarl").to_dict()
    assert {k: v for k, v in tuned.items() if k not in tuned_sections} == \
        {k: v for k, v in default.items() if k not in tuned_sections}
    if "learner" in tuned_sections:  # only the tuned learner keys differ
        differ = {f"learner.{k}" for k, v in tuned["learner"].items() if default["learner"][k] != v}
        assert differ <= set(values)
