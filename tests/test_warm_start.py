"""The delay-compensating CACC teacher and the warm start of MATD3/MADDPG from it."""

import json

import numpy as np
import pytest
import torch as th

from conftest import PAPER_RULE
from sb3_cacc import MADDPG, MATD3
from sb3_cacc.controllers import LinearController, PredictiveController, make_controller
from sb3_cacc.envs import make_vec_env
from sb3_cacc.evaluation import evaluate
from sb3_cacc.run_config import load_train_config
from sb3_cacc.training import train
from sb3_cacc.warm_start import warm_start

TINY_ATTENTION = dict(net_arch=dict(pi=[], qf=[16]),
                      features_extractor_kwargs=dict(encoder_arch=[16], attention_dim=16, n_heads=2, decoder_arch=[16]))


def test_predictor_matches_the_state_k_steps_later():
    # Catchup: the leader holds v*, so the k-step prediction from the queued commands is exact.
    env = make_vec_env(n_platoons=2, n_vehicles=4, scenario="catchup", delay_aware=True, seed=1)
    ctrl = PredictiveController().bind(env)
    rng = np.random.default_rng(0)
    obs = env.reset()
    for _ in range(12):  # fill the queues with arbitrary commands
        obs, *_ = env.step(rng.uniform(-1.5, 1.5, size=(env.num_envs, 1)).astype(np.float32))
    state = ctrl.predicted_state(ctrl._decode(obs))
    for _ in range(5):  # k = 5 steps: exactly the queued commands run
        obs, *_ = env.step(rng.uniform(-1.5, 1.5, size=(env.num_envs, 1)).astype(np.float32))
    base = env.pipeline.base
    np.testing.assert_allclose(state.h, base.h.reshape(-1), atol=1e-4)
    np.testing.assert_allclose(state.v, base.v.reshape(-1), atol=1e-4)


def test_predictive_controller_without_pending_is_the_linear_law():
    env = make_vec_env(n_platoons=1, n_vehicles=3, scenario="slowdown", delay_aware=False, seed=2)
    obs = env.reset()
    for _ in range(7):
        obs, *_ = env.step(np.full((3, 1), 0.3, dtype=np.float32))
    a, _ = PredictiveController(k_v=0.0).bind(env).predict(obs)
    b, _ = LinearController().bind(env).predict(obs)
    np.testing.assert_allclose(a, np.clip(b, -2, 2), atol=1e-6)


def test_prediction_removes_the_delay_collisions():
    # Under τ = 0.5 s the linear law collides in catchup; the same law on the predicted state does not.
    env = dict(scenario="catchup", n_vehicles=8)  # delay-aware (the default): the queues are observed
    plain = evaluate(LinearController(), n_episodes=10, seed=7, **env)
    pred = evaluate(PredictiveController(), n_episodes=10, seed=7, **env)
    assert plain["collisions"] > 0
    assert pred["collisions"] == 0 and pred["mean_reward"] > -40


def test_make_controller_knows_predictive():
    assert isinstance(make_controller("predictive", k_v=0.1), PredictiveController)


def _damarl(env, **kwargs):
    return MATD3("AttentionPolicy", env, learning_starts=0, batch_size=32, seed=0, device="cpu",
                 policy_kwargs=TINY_ATTENTION, **{**PAPER_RULE, **kwargs})


@pytest.mark.slow  # a full warm start
def test_warm_start_clones_the_teacher():
    env = make_vec_env(n_platoons=4, n_vehicles=3, scenario="catchup", delay_aware=True, ovm_filter=True, seed=0)
    model = _damarl(env)
    teacher = PredictiveController(alpha=0.8, beta=0.9)
    before = evaluate(model, n_episodes=4, seed=50, scenario="catchup", n_vehicles=3, delay_aware=True,
                      ovm_filter=True)
    stats = warm_start(model, teacher, steps=400, actor_steps=400, critic_steps=20, seed=0)
    assert stats["demonstration_steps"] == 400 and model.replay_buffer.size() == 100  # 100 VecEnv steps
    assert stats["bc_loss"] < 0.02
    assert model.num_timesteps == 0  # demonstrations are not learner steps
    after = evaluate(model, n_episodes=4, seed=50, scenario="catchup", n_vehicles=3, delay_aware=True,
                     ovm_filter=True)
    ref = evaluate(teacher, n_episodes=4, seed=50, scenario="catchup", n_vehicles=3, delay_aware=True, ovm_filter=True)
    assert abs(after["mean_reward"] - ref["mean_reward"]) < abs(before["mean_reward"] - ref["mean_reward"])
    # The target actor is the cloned actor (up to the rounding of the critic warm-up's Polyak steps).
    for a, b in zip(model.actor.parameters(), model.actor_target.parameters()):
        assert th.allclose(a, b, atol=1e-6)


def test_teacher_regularised_learning_runs_and_is_not_saved(tmp_path):
    env = make_vec_env(n_platoons=2, n_vehicles=3, scenario="catchup", horizon=40, delay_aware=True,
                       ovm_filter=True, seed=0)
    model = _damarl(env)
    warm_start(model, PredictiveController(), steps=100, actor_steps=20, critic_steps=10, q_weight=2.5, seed=0)
    assert model.teacher is not None and model.teacher_q_weight == 2.5
    model.learn(60)
    assert model.num_timesteps == 60
    model.save(tmp_path / "m.zip")
    loaded = MATD3.load(tmp_path / "m.zip", device="cpu")
    assert getattr(loaded, "teacher", None) is None


def test_maddpg_warm_start_without_pending_actions():
    env = make_vec_env(n_platoons=2, n_vehicles=3, scenario="slowdown", horizon=40, delay_aware=False, seed=0)
    model = MADDPG("MlpPolicy", env, learning_starts=0, batch_size=16, seed=0, device="cpu",
                   policy_kwargs=dict(net_arch=[16]), **PAPER_RULE)
    stats = warm_start(model, LinearController(), steps=80, actor_steps=50, critic_steps=5, seed=0)
    assert np.isfinite(stats["bc_loss"])


def test_warm_start_needs_a_multi_agent_learner():
    from stable_baselines3 import TD3

    env = make_vec_env(n_platoons=1, n_vehicles=2, seed=0)
    with pytest.raises(ValueError, match="multi-agent learner"):
        warm_start(TD3("MlpPolicy", env, policy_kwargs=dict(net_arch=[8])), PredictiveController())


def test_config_validation():
    cfg = load_train_config("damarl", overrides={"warm_start.controller": "predictive",
                                                 "warm_start.controller_kwargs.k_v": "0.2"})
    assert cfg.warm_start.enabled and cfg.warm_start.controller_kwargs == {"k_v": 0.2}
    with pytest.raises(ValueError, match="warm_start.controller='pid' is not known"):
        load_train_config("damarl", overrides={"warm_start.controller": "pid"})
    with pytest.raises(ValueError, match="do not fit the predictive controller"):
        load_train_config("damarl", overrides={"warm_start.controller": "predictive",
                                               "warm_start.controller_kwargs": {"k_z": 1}})
    with pytest.raises(ValueError, match="multi-agent learner"):
        load_train_config("td3", overrides={"warm_start.controller": "linear", "learner.critic_learning_rate": "null"})
    with pytest.raises(ValueError, match="unknown config key 'warm_start.step'"):
        load_train_config("damarl", overrides={"warm_start.step": "3"})


def test_train_with_warm_start_writes_its_record_and_evaluates_the_clone(tmp_path):
    overrides = {"env.scenario": "catchup", "env.n_vehicles": 3, "env.horizon": 40, "timesteps": 40,
                 "n_platoons": 2, "eval_freq": 20, "eval_episodes": 2, "checkpoint_freq": 0,
                 "final_eval_episodes": 0, "learner.learning_starts": 0, "learner.batch_size": 16,
                 "learner.net_arch": {"pi": [], "qf": [16]},
                 "learner.policy_kwargs": {"features_extractor_kwargs": TINY_ATTENTION["features_extractor_kwargs"]},
                 "warm_start.controller": "predictive", "warm_start.steps": 40, "warm_start.actor_steps": 10,
                 "warm_start.critic_steps": 5, "warm_start.q_weight": 1.0}
    cfg = load_train_config("damarl", overrides=overrides)
    train(cfg, out_dir=tmp_path / "run")
    record = json.loads((tmp_path / "run" / "warm_start.json").read_text())
    assert record["demonstration_steps"] == 40 and record["teacher"].startswith("PredictiveController")
    rows = (tmp_path / "run" / "eval_log.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["0", "20", "40"]  # the clone is evaluated before learning
