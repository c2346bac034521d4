"""The networked A2C family (sb3_cacc.nc): IA2C, ConseNet, NeurComm, and the OVM gain action."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
import torch as th

from sb3_cacc.callbacks import read_csv
from sb3_cacc.cli import main
from sb3_cacc.envs import core, make_vec_env, parallel_env
from sb3_cacc.evaluation import evaluate
from sb3_cacc.loading import load_model as load_for_evaluation
from sb3_cacc.nc.algo import NC_CLASSES, ConseNet, IA2C, NeurComm, load_nc_model
from sb3_cacc.nc.policies import consensus_matrix, consensus_update, nstep_returns, spatial_weights
from sb3_cacc.run_config import load_train_config

CLASSES = [IA2C, ConseNet, NeurComm]
TINY_NET = dict(n_fc=8, n_lstm=8, n_steps=10)
EASY = dict(n_vehicles=2, gain_action=True, delay_aware=False, delay=0.0, horizon=100)


# -- the maths against hand-computed cases --------------------------------------------------

def test_spatial_discount_hand_computed() -> None:
    # α = 0.5, rewards (1, 2, 4): r̃_0 = 1 + 0.5·2 + 0.25·4, r̃_1 = 0.5·1 + 2 + 0.5·4, r̃_2 = 0.25·1 + 0.5·2 + 4
    np.testing.assert_allclose(spatial_weights(3, 0.5) @ np.array([1.0, 2.0, 4.0]), [3.0, 4.5, 5.25])
    np.testing.assert_array_equal(spatial_weights(3, 0.0), np.eye(3))
    env = make_vec_env(n_platoons=1, seed=0, n_vehicles=3, gain_action=True, delay_aware=False)
    model = IA2C(env, spatial_discount=0.5, reward_norm=2.0, **TINY_NET)
    shaped = model.shaped_rewards(np.array([[[1.0, 2.0, 4.0]]]))  # (T, P, N), divided by reward_norm first
    np.testing.assert_allclose(shaped.numpy()[0, 0], [1.5, 2.25, 2.625])


def test_nstep_returns_hand_computed() -> None:
    # γ = 0.5, r = (1, 2, 3), the second step ends the episode, V(s_3) = 10:
    # R_2 = 3 + 0.5·10 = 8, R_1 = 2 (no bootstrap past the end), R_0 = 1 + 0.5·2 = 2
    rewards = th.tensor([1.0, 2.0, 3.0]).reshape(3, 1, 1)
    dones = th.tensor([False, True, False]).reshape(3, 1)
    out = nstep_returns(rewards, dones, th.tensor([[10.0]]), gamma=0.5)
    np.testing.assert_allclose(out.reshape(-1).numpy(), [2.0, 2.0, 8.0])


def test_consensus_hand_computed() -> None:
    m = consensus_matrix(4, (-1, 1))
    np.testing.assert_allclose(m, [[1 / 2, 1 / 2, 0, 0], [1 / 3, 1 / 3, 1 / 3, 0], [0, 1 / 3, 1 / 3, 1 / 3],
                                   [0, 0, 1 / 2, 1 / 2]])
    env = make_vec_env(n_platoons=1, seed=0, n_vehicles=3, gain_action=True, delay_aware=False)
    model = ConseNet(env, **TINY_NET)
    policy = model.policy
    pi_before = policy.pi.weight.detach().clone()
    with th.no_grad():
        for p in policy.consensus_parameters():
            p.copy_(th.tensor([0.0, 3.0, 6.0]).reshape(3, *([1] * (p.dim() - 1))).expand_as(p))
    consensus_update(policy.consensus_parameters(), th.as_tensor(consensus_matrix(3, model.offsets)))
    for p in policy.consensus_parameters():  # agent 0: mean(0, 3); agent 1: mean(0, 3, 6); agent 2: mean(3, 6)
        np.testing.assert_allclose(p.detach().reshape(3, -1).numpy(), np.array([[1.5], [3.0], [4.5]]) *
                                   np.ones((1, p[0].numel())), rtol=1e-6)
    assert th.equal(policy.pi.weight, pi_before)  # the actor is each agent's own


def test_consenet_averages_after_every_update() -> None:
    env = make_vec_env(n_platoons=2, seed=0, n_vehicles=3, gain_action=True, delay_aware=False, horizon=30)
    model = ConseNet(env, seed=0, **TINY_NET)
    model.learn(20)  # one update of 10 VecEnv steps x 2 platoons
    m = th.as_tensor(consensus_matrix(3, model.offsets), dtype=th.float32)
    for p in model.policy.consensus_parameters():  # a second averaging changes less than the first would
        again = th.einsum("ij,j...->i...", m, p.detach())
        spread = (p.detach() - p.detach().mean(0)).abs().max()
        assert (again - again.mean(0)).abs().max() < spread
    assert not th.equal(model.policy.pi.weight[0], model.policy.pi.weight[1])
    assert ConseNet(env, **TINY_NET).share_parameters is False
    with pytest.raises(ValueError, match="per-agent critics"):
        ConseNet(env, share_parameters=True)


# -- communication respects the neighbourhood ----------------------------------------------

@pytest.mark.parametrize("cls", [NeurComm, IA2C])
@pytest.mark.parametrize("share", [True, False])
def test_one_step_of_communication_stays_in_the_neighbourhood(cls, share) -> None:
    env = make_vec_env(n_platoons=2, seed=0, n_vehicles=5, gain_action=True, delay_aware=False)
    policy = cls(env, seed=0, share_parameters=share, **TINY_NET).policy
    g = th.Generator().manual_seed(0)
    obs = th.randn(2, 5, env.observation_space.shape[0], generator=g)
    h, c = th.randn(2, 5, 8, generator=g), th.randn(2, 5, 8, generator=g)
    fp = th.softmax(th.randn(2, 5, 4, generator=g), -1)

    def outputs(o, hh, ff):
        out, v, h1, _ = policy.step(o, hh, c, ff)
        return th.cat([out, v[..., None], h1], -1).detach()

    base = outputs(obs, h, fp)
    for what in ("obs", "h", "fp"):  # change agent 3's observation / hidden state (message) / fingerprint
        o2, h2, f2 = obs.clone(), h.clone(), fp.clone()
        {"obs": o2, "h": h2, "fp": f2}[what][:, 3] += 1.0
        changed = outputs(o2, h2, f2)
        assert th.equal(changed[:, :2], base[:, :2]), what  # agents 0 and 1 are not 3's neighbours (range 1)
        heard = {2, 4} if what == "fp" or cls is NeurComm else set()  # fingerprints; NeurComm's messages
        expected = heard | ({3} if what != "fp" else set())  # an agent does not read its own fingerprint
        assert {i for i in range(5) if not th.equal(changed[:, i], base[:, i])} == expected, what


# -- learning, saving, loading --------------------------------------------------------------

@pytest.mark.parametrize("cls", CLASSES)
def test_tiny_run_learns_on_an_easy_setting(cls) -> None:
    """Two vehicles, no delay, 100-step episodes, discrete OVM gains: 8000 platoon steps (~2 s)
    raise the stochastic policy's R̄ on held-out episodes clearly (measured: -115 → -94 / -94 / -89)."""
    env = make_vec_env(n_platoons=16, seed=0, **EASY)
    model = cls(env, seed=0, n_fc=16, n_lstm=16, n_steps=20, learning_rate=3e-3, entropy_coef=0.01, reward_norm=50.0)
    before = evaluate(model, n_episodes=16, deterministic=False, seed=100, **EASY)["mean_reward"]
    model.learn(8000)
    after = evaluate(model, n_episodes=16, deterministic=False, seed=100, **EASY)["mean_reward"]
    assert model.num_timesteps == 8000
    assert after > before + 10, (before, after)


def _rollout_actions(model, env_kwargs, steps=8, deterministic=True):
    env = make_vec_env(n_platoons=3, seed=5, **env_kwargs)
    model.bind(env)
    obs, out = env.reset(), []
    for _ in range(steps):
        th.manual_seed(1)  # the same sampling noise for both models
        actions, _ = model.predict(obs, deterministic=deterministic)
        out.append(actions)
        obs, *_ = env.step(actions)
    return np.stack(out)


@pytest.mark.parametrize("cls", CLASSES)
@pytest.mark.parametrize("action_type", ["discrete", "continuous"])
def test_save_load_gives_identical_actions(cls, action_type, tmp_path) -> None:
    kwargs = dict(n_vehicles=3, delay_aware=False, horizon=40, gain_action=action_type == "discrete")
    env = make_vec_env(n_platoons=2, seed=0, **kwargs)
    model = cls(env, seed=0, action_type=action_type, **TINY_NET)
    model.learn(200)
    model.save(tmp_path / "m.zip")
    with zipfile.ZipFile(tmp_path / "m.zip") as zf:
        assert set(zf.namelist()) == {"sb3_cacc.json", "policy.pth", "optimizer.pth"}  # no pickled "data"
        meta = json.loads(zf.read("sb3_cacc.json"))
    assert meta["algo"] == cls.algo_name and meta["num_timesteps"] == 200 and meta["env_config"]["n_vehicles"] == 3
    loaded = load_nc_model(tmp_path / "m.zip")
    for deterministic in (True, False):
        np.testing.assert_array_equal(_rollout_actions(model, kwargs, deterministic=deterministic),
                                      _rollout_actions(loaded, kwargs, deterministic=deterministic))
    safe = load_for_evaluation(tmp_path / "m.zip")  # what `sb3_cacc evaluate` uses
    assert type(safe.policy) is cls and safe.metadata["algo"] == cls.algo_name
    np.testing.assert_array_equal(_rollout_actions(model, kwargs), _rollout_actions(safe.policy, kwargs))


def test_resume_goes_on_with_counters_and_optimizer(tmp_path) -> None:
    kwargs = dict(n_vehicles=3, gain_action=True, delay_aware=False, horizon=40)
    env = make_vec_env(n_platoons=2, seed=0, **kwargs)
    model = NeurComm(env, seed=0, **TINY_NET)
    model.learn(100)
    model.save(tmp_path / "m")
    again = NeurComm.load(tmp_path / "m.zip", env=make_vec_env(n_platoons=2, seed=1, **kwargs))
    assert again.num_timesteps == 100
    state = again.optimizer.state_dict()["state"]
    assert state and all(th.equal(state[k]["square_avg"], model.optimizer.state_dict()["state"][k]["square_avg"])
                         for k in state)
    again.learn(100, reset_num_timesteps=False)
    assert again.num_timesteps == 200
    with pytest.raises(ValueError, match="holds a NeurComm model"):
        IA2C.load(tmp_path / "m.zip")


def test_bad_zip_and_bad_settings_are_refused(tmp_path) -> None:
    env = make_vec_env(n_platoons=1, seed=0, n_vehicles=3, delay_aware=False)  # acceleration action
    with pytest.raises(ValueError, match="gain_action=True"):
        IA2C(env)  # discrete OVM gains need the (α, β) action
    model = IA2C(env, action_type="continuous", **TINY_NET)
    model.save(tmp_path / "m.zip")
    with zipfile.ZipFile(tmp_path / "m.zip") as zf, zipfile.ZipFile(tmp_path / "bad.zip", "w") as bad:
        bad.writestr("sb3_cacc.json", zf.read("sb3_cacc.json"))
        bad.writestr("policy.pth", b"not a tensor file")
    with pytest.raises(ValueError, match="not plain tensor data"):
        load_nc_model(tmp_path / "bad.zip")
    with pytest.raises(ValueError, match="env.gain_action"):
        load_train_config("ia2c", overrides={"env.gain_action": "false"})
    with pytest.raises(ValueError, match="share_parameters"):
        load_train_config("consenet", overrides={"a2c.share_parameters": "true"})
    cfg = load_train_config("neurcomm", overrides={"env.gain_action": "false", "a2c.action_type": "continuous"})
    assert cfg.a2c.action_type == "continuous" and set(NC_CLASSES) == {"IA2C", "ConseNet", "NeurComm"}


# -- the OVM gain action --------------------------------------------------------------------

def test_gain_action_executes_the_ovm_command() -> None:
    kwargs = dict(n_vehicles=3, gain_action=True, delay=0.0)
    env = make_vec_env(n_platoons=1, seed=3, **kwargs)
    env.reset()
    base = env.pipeline.base
    h, v, vl = base.h.copy(), base.v.copy(), base.predecessor_speeds().copy()
    gains = np.array([[0.5, 0.0], [0.0, 0.5], [0.5, 0.5]])
    env.step(gains)
    p = env.config.preset
    expected = np.clip(core.ovm_acceleration(h, v, vl, gains[:, 0], gains[:, 1], p), p.u_min, p.u_max)
    np.testing.assert_allclose(env.last_info["command"], expected)
    pz = parallel_env(**kwargs)
    pz.reset(seed=3)
    _, rewards, *_ = pz.step({a: gains[i] for i, a in enumerate(pz.agents)})
    np.testing.assert_allclose(list(rewards.values()), env.last_info["reward"][0])
    with pytest.raises(ValueError, match="choose one"):
        make_vec_env(n_platoons=1, gain_action=True, ovm_filter=True)


def test_gain_action_views_agree_with_delay() -> None:
    from pettingzoo.test import parallel_api_test

    parallel_api_test(parallel_env(n_vehicles=3, gain_action=True), num_cycles=20)
    kwargs = dict(n_vehicles=3, gain_action=True, delay=0.5, delay_aware=True)
    env, pz = make_vec_env(n_platoons=1, seed=4, **kwargs), parallel_env(**kwargs)
    obs, pz_obs = env.reset(), pz.reset(seed=4)[0]
    rng = np.random.default_rng(0)
    for _ in range(12):
        np.testing.assert_allclose(obs, np.stack([pz_obs[a] for a in pz.agents]))
        gains = rng.choice([0.0, 0.5], size=(3, 2))
        obs, *_ = env.step(gains)
        pz_obs, rewards, *_ = pz.step({a: gains[i] for i, a in enumerate(pz.agents)})
        np.testing.assert_allclose(list(rewards.values()), env.last_info["reward"][0])


# -- the command line -----------------------------------------------------------------------

def test_cli_trains_ia2c_and_evaluates_the_zip(tmp_path, capsys) -> None:
    out = tmp_path / "run"
    assert main(["train", "--algo", "ia2c", "--n-vehicles", "3", "--n-platoons", "2", "--timesteps", "120",
                 "--set", "env.horizon=30", "a2c.n_steps=10", "a2c.n_fc=8", "a2c.n_lstm=8", "eval_freq=60",
                 "eval_episodes=2", "checkpoint_freq=60", "final_eval_episodes=2", "log_freq=40", "--no-progress",
                 "--no-plot", "--out", str(out)]) == 0
    for name in ("config.yml", "model.zip", "best_model.zip", "eval_log.csv", "final_eval.json",
                 "checkpoints/latest.json", "diagnostics.csv"):
        assert (out / name).exists(), name
    rows = read_csv(out / "diagnostics.csv")  # the fixed-interval log works for this learner family too
    assert [int(r["timesteps"]) for r in rows] == [40, 80, 120] and "train/value_loss" in rows[-1]
    assert main(["evaluate", str(out / "model.zip"), "--episodes", "3", "--json", str(tmp_path / "e.json")]) == 0
    metrics = json.loads((tmp_path / "e.json").read_text())
    assert metrics["episodes"] == 3 and metrics["settings"]["gain_action"] is True
    assert main(["train", "--resume", str(out), "--timesteps", "180", "--no-progress", "--no-plot"]) == 0
    assert json.loads((out / "metadata.json").read_text())["num_timesteps"] == 180
    assert "| run |" in capsys.readouterr().out


def test_same_seed_same_training_and_any_platoon_size() -> None:
    kwargs = dict(n_vehicles=3, gain_action=True, delay_aware=False, horizon=40)
    params = []
    for _ in range(2):
        model = NeurComm(make_vec_env(n_platoons=2, seed=0, **kwargs), seed=3, **TINY_NET)
        model.learn(100)
        params.append(th.cat([p.detach().reshape(-1) for p in model.policy.parameters()]))
    assert th.equal(params[0], params[1])
    bigger = dict(kwargs, n_vehicles=6)  # a shared network drives another platoon size
    metrics = evaluate(model, n_episodes=2, **bigger)
    assert metrics["episodes"] == 2
    with pytest.raises(ValueError, match="cannot drive platoons of 6"):
        evaluate(ConseNet(make_vec_env(n_platoons=1, seed=0, **kwargs), **TINY_NET), n_episodes=1, **bigger)


# -- SB3's callbacks ---------------------------------------------------------------------------

def _weights(model) -> th.Tensor:
    return th.cat([p.detach().reshape(-1) for p in model.policy.parameters()])


@pytest.mark.parametrize("cls", CLASSES)
def test_sb3_eval_and_checkpoint_callbacks_run(cls, tmp_path) -> None:
    """SB3's EvalCallback and CheckpointCallback on the A2C family (they call get_env,
    get_vec_normalize_env, predict, save, the logger and num_timesteps), evaluating on the VecEnv
    that sb3_cacc.evaluation.evaluate builds; a deterministic evaluation leaves training alone."""
    import warnings

    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback

    from sb3_cacc.envs.config import metric_env_kwargs

    kwargs = dict(EASY, horizon=20)

    def tiny():
        return cls(make_vec_env(n_platoons=2, seed=0, **kwargs), seed=0, **TINY_NET)

    model = tiny()
    assert model.get_vec_normalize_env() is None
    eval_env = make_vec_env(n_platoons=1, seed=100, **metric_env_kwargs(kwargs))
    evaluation = EvalCallback(eval_env, n_eval_episodes=2, eval_freq=5, log_path=str(tmp_path),
                              best_model_save_path=str(tmp_path))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "not wrapped with a Monitor", no "not the same type"
        model.learn(40, callback=[evaluation, CheckpointCallback(10, str(tmp_path / "ckpt"))])
    assert evaluation.evaluations_timesteps == [10, 20, 30, 40]  # every 5 VecEnv steps of 2 platoons
    assert np.isfinite(evaluation.last_mean_reward) and evaluation.best_mean_reward > -np.inf
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == ["rl_model_20_steps.zip", "rl_model_40_steps.zip"]
    best = cls.load(tmp_path / "best_model.zip")
    assert best.predict(eval_env.reset(), deterministic=True)[0].shape == (2, 2)
    alone = tiny().learn(40)
    assert th.equal(_weights(model), _weights(alone))


def test_set_random_seed_replays_training() -> None:
    """SB3's set_random_seed: Python, NumPy, torch, the action space and the env (from the next reset)."""
    def run(seed):
        model = ConseNet(make_vec_env(n_platoons=2, seed=None, **EASY), seed=0, **TINY_NET)
        model.set_random_seed(seed)
        return _weights(model.learn(40)), model.action_space.sample()

    (w1, a1), (w2, a2), (w3, _) = run(5), run(5), run(6)
    assert th.equal(w1, w2) and np.array_equal(a1, a2)
    assert not th.equal(w1, w3)
    spaces = make_vec_env(n_platoons=1, **EASY)
    acting_only = ConseNet(None, n_agents=2, observation_space=spaces.observation_space,
                           action_space=spaces.action_space)
    acting_only.set_random_seed(1)  # no env: the rest is seeded
    assert acting_only.get_vec_normalize_env() is None
