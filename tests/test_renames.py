"""Issue 28's renames (docs/learner.md#names-and-units): the new names work, the old ones still do —
with a DeprecationWarning that names the new key where a user wrote them (keywords, attributes,
``--config`` files, ``--set``), silently in the files this package wrote (run folders' ``config.yml``,
model metadata, study definitions)."""

from __future__ import annotations

import copy
import warnings

import pytest

from sb3_cacc.envs import make_vec_env
from sb3_cacc.envs.config import PRESETS, RENAMED_DELAY_FIELDS, resolve_config
from sb3_cacc.run_config import EnvSettings, config_to_yaml, load_train_config
from sb3_cacc.run_folder import continuation, read_run_config

SHORT = dict(n_vehicles=3, horizon=30)
RANDOM = {"delay": [0.0, 0.6], "sensor_delay": [0.0, 0.2], "comm_delay": [0.1, 0.3], "heterogeneous": True}


def _old_metadata(config: dict) -> dict:
    """``PlatoonConfig.to_dict()`` as the code before issue 28 wrote it."""
    old = {("max_delay" if k == "max_delay_steps" else k): v for k, v in config.items()}
    old["preset"] = {("reward_scale" if k == "reward_divisor" else k): v for k, v in config["preset"].items()}
    back = {new: o for o, new in RENAMED_DELAY_FIELDS.items()}
    old["delays"] = {back[k]: v for k, v in config["delays"].items()}
    old["randomize"] = {back.get(k, k): v for k, v in config["randomize"].items()}
    return old


def test_new_names_hold_the_values_in_their_units():
    config = resolve_config(delay=0.5, sensor_delay=0.2, comm_delay=0.1, max_delay=1.0, randomize=RANDOM,
                            reward_divisor=30.0, **SHORT)
    assert config.preset.reward_divisor == 30.0 and config.preset.collision_penalty == -1000.0 / 30.0
    assert (config.delays.delay_steps, config.delays.sensor_delay_steps, config.delays.comm_delay_steps) \
        == ((5,) * 3, (2,) * 3, (1,) * 3)
    assert config.max_delay_steps == 10
    r = config.randomize
    assert (r.delay_steps, r.sensor_delay_steps, r.comm_delay_steps) == ((0, 6), (0, 2), (1, 3))
    assert PRESETS["liu2024"].reward_divisor == 15.0 and PRESETS["chu2020"].reward_divisor == 1.0


def test_old_python_names_warn_and_mean_the_same():
    with pytest.warns(DeprecationWarning, match="reward_scale is deprecated, use reward_divisor") as record:
        old = make_vec_env(1, seed=0, reward_scale=30.0, **SHORT)
    assert record[0].filename == __file__  # the user's line: Python's default filter shows it in a script
    new = make_vec_env(1, seed=0, reward_divisor=30.0, **SHORT)
    assert old.config == new.config
    config = resolve_config(delay=0.3, max_delay=0.5, **SHORT)
    for attr, new_name, value in (("max_delay", "max_delay_steps", 5), ("action", "delay_steps", (3,) * 3),
                                  ("sensor", "sensor_delay_steps", (0,) * 3), ("comm", "comm_delay_steps", (0,) * 3)):
        owner = config if attr == "max_delay" else config.delays
        with pytest.warns(DeprecationWarning, match=f"{attr} is deprecated, use .*{new_name}"):
            assert getattr(owner, attr) == value
    drawn = resolve_config(randomize=RANDOM, **SHORT).randomize
    for attr, value in (("action", (0, 6)), ("sensor", (0, 2)), ("comm", (1, 3))):
        new = RENAMED_DELAY_FIELDS[attr]
        with pytest.warns(DeprecationWarning, match=f"Randomization.{attr} is deprecated, use Randomization.{new}"):
            assert getattr(drawn, attr) == value
    with pytest.warns(DeprecationWarning, match="use reward_divisor"):
        assert PRESETS["liu2024"].reward_scale == 15.0
    with pytest.warns(DeprecationWarning, match="overrides.reward_scale is deprecated, use env.overrides.reward_div"):
        settings = EnvSettings(overrides={"reward_scale": 30.0})
    assert settings.overrides == {"reward_divisor": 30.0}
    with pytest.raises(ValueError, match="reward_scale is the old name of reward_divisor"):
        resolve_config(reward_scale=30.0, reward_divisor=30.0)


@pytest.mark.parametrize("key", ["env.overrides.reward_scale", "env.reward_scale"])
def test_old_set_key_warns_and_sets_the_new(key):
    with pytest.warns(DeprecationWarning, match=f"{key} is deprecated, use env.overrides.reward_divisor"):
        cfg = load_train_config("damarl", overrides={key: "30"})
    assert cfg.env.overrides == {"reward_divisor": 30.0}
    assert cfg == load_train_config("damarl", overrides={"env.overrides.reward_divisor": "30"})


@pytest.mark.parametrize("text", ["env:\n  overrides:\n    reward_scale: 30\n", "env:\n  reward_scale: 30\n"])
def test_old_config_file_key_warns_and_loads_the_same(tmp_path, text):
    path = tmp_path / "old.yaml"
    path.write_text(text)
    with pytest.warns(DeprecationWarning, match="reward_scale is deprecated, use env.(overrides.)?reward_divisor"):
        cfg = load_train_config("ppo", path)
    assert cfg.env.overrides == {"reward_divisor": 30.0}


def test_old_run_folder_config_is_the_same_run(tmp_path):
    """ppo's shipped config overrides C: a run folder the old code wrote says ``reward_scale: 150.0``."""
    cfg = load_train_config("ppo")
    assert cfg.env.overrides == {"reward_divisor": 150.0}
    text = config_to_yaml(cfg)
    (tmp_path / "config.yml").write_text(text.replace("reward_divisor:", "reward_scale:"))
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # a file this package wrote: read silently
        assert read_run_config(tmp_path) == cfg
        assert continuation(tmp_path, cfg) == "restart"  # the same run (not "already holds a different run")


def test_old_model_metadata_reads_the_same():
    config = resolve_config(delay=[0.1, 0.3, 0.5], max_delay=0.8, randomize=RANDOM, reward_divisor=30.0,
                            **SHORT).to_dict()
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        new = EnvSettings.from_platoon_config(config)
        assert EnvSettings.from_platoon_config(_old_metadata(config)) == new
    assert new.overrides["reward_divisor"] == 30.0 and new.max_delay == pytest.approx(0.8)
    assert new.delay == [0.1, 0.3, 0.5] and new.randomize["delay"] == [0.0, 0.6]
    assert new.randomize["comm_delay"] == [0.1, 0.3]


def test_old_study_definition_matches():
    from sb3_cacc.tuning.runner import _renamed_definition

    base = load_train_config("ppo").to_dict()
    old = copy.deepcopy(base)
    old["env"]["overrides"] = {"reward_scale": 150.0}
    theirs = {"algo": "ppo", "base_config": old}
    assert _renamed_definition(theirs) == {"algo": "ppo", "base_config": base}


def test_search_space_old_key_tunes_the_new_silently():
    """A search space's key names a study's Optuna parameter: the shipped ones keep env.reward_scale."""
    from sb3_cacc.tuning.objective import Objective

    objective = Objective(load_train_config("damarl"), space=None, settings=None)  # type: ignore[arg-type]
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        cfg = objective.trial_config({"env.reward_scale": 20.0})
    assert cfg.env.overrides == {"reward_divisor": 20.0}
