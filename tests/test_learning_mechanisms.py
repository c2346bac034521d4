"""The from-scratch recipe's mechanisms (docs/learner.md, "Learning from scratch"): n-step
returns, the critic of the executed command and its differentiable filter, clipped commands in
the queue, evaluation with the preset's reward, the collision cost-to-go default, diagnostics."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from conftest import PAPER_RULE
from sb3_cacc import MATD3
from sb3_cacc.envs import core, make_vec_env, resolve_config
from sb3_cacc.matd3.buffers import PlatoonReplayBuffer
from sb3_cacc.matd3.executed import ExecutedCommand


# -- n-step returns ------------------------------------------------------------------------

def _filled_buffer(size: int, steps: int, n_steps: int, gamma: float, n_platoons: int = 2, n_agents: int = 3,
                   seed: int = 0) -> tuple[PlatoonReplayBuffer, dict[str, np.ndarray]]:
    """A buffer after ``steps`` adds of random rewards and random episode ends; obs encode (t, slot)."""
    rng = np.random.default_rng(seed)
    n_envs = n_platoons * n_agents
    obs_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    act_space = spaces.Box(-1, 1, (1,), np.float32)
    buf = PlatoonReplayBuffer(size, obs_space, act_space, "cpu", n_envs=n_envs, n_agents=n_agents,
                              n_steps=n_steps, gamma=gamma)
    log = {"r": np.zeros((steps, n_envs)), "done": np.zeros((steps, n_platoons), bool),
           "trunc": np.zeros((steps, n_platoons), bool)}
    for t in range(steps):
        slots = np.arange(n_envs)
        obs = np.stack([np.full(n_envs, t), slots], axis=1).astype(np.float32)
        next_obs = obs + np.array([0.5, 0.0], np.float32)  # next obs of step t: (t + 0.5, slot)
        reward = rng.normal(size=n_envs).astype(np.float32)
        end = rng.random(n_platoons) < 0.15
        trunc = end & (rng.random(n_platoons) < 0.5)
        done = np.repeat(end, n_agents)
        infos = [{"TimeLimit.truncated": bool(np.repeat(trunc, n_agents)[k])} for k in range(n_envs)]
        buf.add(obs, next_obs, np.zeros((n_envs, 1), np.float32), reward, done, infos)
        log["r"][t], log["done"][t], log["trunc"][t] = reward, end, trunc
    return buf, log


def _brute_force(log: dict[str, np.ndarray], t: int, p: int, n_agents: int, n_steps: int, gamma: float,
                 first: int, stored: int) -> tuple[np.ndarray, int, bool]:
    """Discounted reward sum, window length and termination flag from step ``t`` (``first`` =
    oldest step still stored, ``stored`` = steps added so far)."""
    ret, length = np.zeros(n_agents), 0
    for j in range(n_steps):
        s = t + j
        if s >= stored:
            break
        ret += gamma**j * log["r"][s, p * n_agents : (p + 1) * n_agents]
        length += 1
        if log["done"][s, p]:
            break
    last = t + length - 1
    return ret, length, bool(log["done"][last, p] and not log["trunc"][last, p])


@pytest.mark.parametrize("size,steps", [(50, 37), (20, 57)])  # not full; full and wrapped around
@pytest.mark.parametrize("n_steps", [1, 4])
def test_n_step_returns_match_brute_force(size, steps, n_steps):
    gamma, n_agents = 0.9, 3
    buf, log = _filled_buffer(size, steps, n_steps, gamma, n_agents=n_agents)
    first = max(0, steps - size)
    inds = np.arange(buf.buffer_size if buf.full else buf.pos)
    np.random.seed(1)
    s = buf._get_samples(inds)
    for b in range(len(inds)):
        t, slot0 = int(s.observations[b, 0, 0]), int(s.observations[b, 0, 1])
        p = slot0 // n_agents
        ret, length, term = _brute_force(log, t, p, n_agents, n_steps, gamma, first, steps)
        np.testing.assert_allclose(s.rewards[b].numpy(), ret, rtol=1e-5, atol=1e-5)
        assert s.next_observations[b, 0, 0].item() == t + length - 1 + 0.5, "next obs after the window"
        assert bool(s.dones[b, 0]) == term, "termination bootstraps nothing, truncation does"
        if n_steps == 1:
            assert s.discounts is None
        else:
            assert s.discounts[b, 0].item() == pytest.approx(gamma**length)


def test_n_step_target_uses_the_window_discount():
    """MATD3's TD target is s·r + (1 - d) γ^L Q'(x', a') with the buffer's per-row γ^L, not γ."""
    env = make_vec_env(n_platoons=2, n_vehicles=2, delay=0.3, seed=0)
    model = MATD3("MlpPolicy", env, n_steps=4, learning_starts=30, batch_size=8, buffer_size=1000, seed=0,
                  reward_scale=0.5, target_policy_noise=0.0, policy_kwargs={"net_arch": [8]})
    model.learn(40)
    assert model.replay_buffer.n_steps == 4 and model.n_steps == 4
    data = model.replay_buffer.sample(64)
    assert (data.discounts < 0.99 + 1e-6).all() and (data.discounts > 0.99**4 - 1e-6).all()
    with th.no_grad():
        next_q = th.stack(model.critic_target(data.next_observations, model.actor_target(data.next_observations)))
        expected = 0.5 * data.rewards + (1 - data.dones) * data.discounts * next_q.min(dim=0).values
    th.testing.assert_close(model.td_targets(data), expected)
    one_step = data._replace(discounts=None)
    assert not th.allclose(model.td_targets(one_step), expected), "γ instead of γ^L gives another target"


# -- the critic of the executed command -----------------------------------------------------

def _random_filter_inputs(rng, m):
    state = np.stack([rng.uniform(0.5, 60, m), rng.uniform(0, 30, m), rng.uniform(0, 30, m)], axis=1)
    scaled = rng.uniform(-1, 1, (m, 3))
    return state, scaled


def test_differentiable_filter_equals_the_env_filter():
    config = resolve_config("catchup", 4, "liu2024", ovm_filter=True, alpha_range=(0.1, 0.9), beta_range=(0.0, 0.6))
    f = ExecutedCommand(config)
    rng = np.random.default_rng(0)
    state, scaled = _random_filter_inputs(rng, 5000)
    a = f.low + 0.5 * (scaled + 1) * (f.high - f.low)
    u_env, ovm_env = core.ovm_filter(state[:, 0], state[:, 1], state[:, 2], a[:, 0], a[:, 1], a[:, 2], config.preset)
    u_env = np.clip(u_env, config.preset.u_min, config.preset.u_max)
    u_t, ovm_t = f.branch(th.as_tensor(scaled), th.as_tensor(state))
    np.testing.assert_array_equal(ovm_t.numpy(), ovm_env)
    np.testing.assert_allclose(u_t.numpy(), u_env, rtol=0, atol=1e-12)
    assert f(th.as_tensor(scaled), th.as_tensor(state)).shape == (5000, 1)


def test_differentiable_filter_gradients_follow_the_branch():
    config = resolve_config("catchup", 2, "liu2024", ovm_filter=True)
    f = ExecutedCommand(config)
    rng = np.random.default_rng(1)
    state, scaled = _random_filter_inputs(rng, 400)
    x = th.tensor(scaled, requires_grad=True)
    u_star, use_ovm = f.branch(x, th.as_tensor(state))
    u_star.sum().backward()
    g = x.grad.numpy()
    ovm = use_ovm.numpy()
    assert ovm.any() and (~ovm).any()
    assert np.all(g[~ovm, :2] == 0) and np.all(g[~ovm, 2] != 0), "policy branch: only û moves u*"
    assert np.all(g[ovm, 2] == 0), "OVM branch: û does not move u*"
    inside = ovm & (np.abs(u_star.detach().numpy()) < config.preset.u_max)
    assert np.any(g[inside, :2] != 0), "OVM branch: α, β move u* where it is not clipped"


def test_executed_commands_and_filter_states_are_stored():
    env = make_vec_env(n_platoons=2, n_vehicles=3, delay=0.3, ovm_filter=True, seed=0)
    model = MATD3("AttentionPolicy", env, critic_action="executed", n_steps=4, learning_starts=60, batch_size=16,
                  buffer_size=1000, seed=0)
    assert model.critic.q_networks[0][0].in_features == 3 * (env.observation_space.shape[0] + 1)
    model.learn(100)
    buf = model.replay_buffer
    rows = slice(0, buf.pos)
    proposal = model.policy.unscale_action(buf.actions[rows].reshape(-1, 3))
    st = buf.states[rows].reshape(-1, 3).astype(np.float64)
    u, _ = core.ovm_filter(st[:, 0], st[:, 1], st[:, 2], proposal[:, 0], proposal[:, 1], np.clip(proposal[:, 2], -2, 2),
                           env.config.preset)
    u = np.clip(u, -2, 2) / 2.0
    np.testing.assert_allclose(buf.executed[rows].reshape(-1), u, atol=2e-4)
    assert np.abs(buf.executed[rows]).max() <= 1.0
    # the next state of row t is the state of row t + 1 (no episode ended in 50 steps)
    np.testing.assert_allclose(buf.next_states[: buf.pos - 1], buf.states[1 : buf.pos], rtol=1e-6)


def test_queue_holds_clipped_commands():
    """u* enters the delay queue clipped to [u_min, u_max]: the pending features stay in ±1."""
    env = make_vec_env(n_platoons=2, n_vehicles=3, delay=0.5, ovm_filter=True, seed=0)
    obs = env.reset()
    cols = env.observation_space.layout()["columns"]
    pending = [i for i, c in enumerate(cols) if c.startswith("pending_")]
    width = len(cols)
    for _ in range(10):  # α = β = 1 on a first gap of 60-80 m asks for far more than u_max
        obs, *_ = env.step(np.tile([1.0, 1.0, 2.0], (env.num_envs, 1)))
        own = obs.reshape(env.num_envs, -1, width)[:, 0]
        assert np.abs(own[:, pending]).max() <= 1.0 + 1e-6
    assert np.abs(env.last_info["command"]).max() <= 2.0


def test_executed_critic_refuses_an_env_without_the_filter_state():
    from sb3_cacc.wrappers import make_supersuit_vec_env

    venv = make_supersuit_vec_env(n_platoons=1, seed=0, n_vehicles=2, delay=0.2, ovm_filter=True)
    with pytest.raises(ValueError, match="filter's state"):
        MATD3("MlpPolicy", venv, critic_action="executed")
    with pytest.raises(ValueError, match="critic_action"):
        MATD3("MlpPolicy", make_vec_env(n_platoons=1, n_vehicles=2), critic_action="filtered")


# -- diagnostics, evaluation and training defaults ---------------------------------------------

def test_actor_reg_and_saturation_diagnostics():
    from stable_baselines3.common.logger import Logger

    env = make_vec_env(n_platoons=2, n_vehicles=2, delay=0.2, ovm_filter=True, seed=0)
    model = MATD3("AttentionPolicy", env, critic_action="executed", actor_reg=0.5, reward_scale=0.1,
                  learning_starts=40, batch_size=8, buffer_size=1000, seed=0)
    model.learn(60)
    model.set_logger(Logger(None, []))
    model.train(gradient_steps=4, batch_size=8)
    values = model.logger.name_to_value
    assert {f"train/actor_saturation_{d}" for d in range(3)} <= set(values)
    assert all(0.0 <= values[f"train/actor_saturation_{d}"] <= 1.0 for d in range(3))
    assert {"train/agent_0_q_mean", "train/agent_1_q_mean", "train/critic_loss"} <= set(values)


@pytest.mark.parametrize("algo", ["damarl", "maddpg", "td3"])
def test_training_never_rewards_a_crash_by_default(algo):
    from sb3_cacc.run_config import load_train_config
    from sb3_cacc.training import train_env_kwargs

    cfg = load_train_config(algo)
    kwargs = train_env_kwargs(cfg)
    assert kwargs["collision_cost_to_go"] is True
    assert kwargs["cost_to_go_discount"] == cfg.learner.gamma
    preset = resolve_config(**kwargs).preset
    assert preset.collision_cost_to_go
    # a crash at step 10 costs far more than the worst tracking reward over the rest of the episode
    assert core.collision_rewards(10, preset) < 90 * preset.collision_penalty


def test_default_damarl_config_is_the_from_scratch_recipe(monkeypatch):
    from sb3_cacc.common import acceleration
    from sb3_cacc.run_config import load_train_config
    from sb3_cacc.model_io import build_model
    from sb3_cacc.training import make_train_env

    cfg = load_train_config("damarl", overrides={"env.n_vehicles": "3", "n_platoons": "2"})
    assert not cfg.warm_start.enabled
    model = build_model(cfg, make_train_env(cfg))
    assert (model.critic_action, model.n_steps, model.reward_scale, model.actor_reg) == ("executed", 6, 0.1, 0.01)
    # auto: compiled for the config's 1M platoon steps where a C++ compiler is found, eager for a short run
    assert model.compile_updates == "auto"
    monkeypatch.setattr(acceleration, "has_cxx_compiler", lambda: True)
    assert cfg.compiles_updates()
    assert not load_train_config("damarl", overrides={"timesteps": "99999"}).compiles_updates()
    monkeypatch.setattr(acceleration, "has_cxx_compiler", lambda: False)
    assert not cfg.compiles_updates()
    assert not load_train_config("td3").compiles_updates()  # auto is damarl/maddpg's; SB3's learners accept it
    cfg = load_train_config("damarl", overrides={"env.n_vehicles": "3", "n_platoons": "2",
                                                 "learner.compile_updates": "false"})
    assert build_model(cfg, make_train_env(cfg)).compile_updates is False
    with pytest.raises(ValueError, match="compile_updates must be true, false or auto"):
        load_train_config("damarl", overrides={"learner.compile_updates": "sometimes"})
    with pytest.raises(ValueError, match="compile_updates"):
        load_train_config("td3", overrides={"learner.compile_updates": "true"})


def test_train_scores_with_the_presets_reward(tmp_path):
    """Reward overrides train the model but never leak into eval_log.csv, best_model.zip's choice
    or final_eval.json: those are R̄ with the preset's own reward, as `sb3_cacc evaluate` scores."""
    from sb3_cacc.evaluation import evaluate
    from sb3_cacc.matd3 import safe_load
    from sb3_cacc.run_config import load_train_config
    from sb3_cacc.training import train

    cfg = load_train_config("damarl", overrides={
        "env.n_vehicles": "2", "env.overrides.horizon": "40", "env.overrides.reward_divisor": "150",
        "env.overrides.w3": "-5", "n_platoons": "2", "timesteps": "80", "eval_freq": "40", "eval_episodes": "2",
        "final_eval_episodes": "3", "checkpoint_freq": "0", "learner.learning_starts": "40",
        "learner.batch_size": "8"})
    train(cfg, tmp_path / "run")
    final = json.loads((tmp_path / "run" / "final_eval.json").read_text())
    assert "reward_divisor" not in final["settings"] and "w3" not in final["settings"]
    model = safe_load(tmp_path / "run" / "model.zip")
    paper = evaluate(model, n_episodes=3, seed=cfg.eval_seed, n_vehicles=2, horizon=40, delay=0.5,
                     ovm_filter=True, delay_aware=True)
    assert final["mean_reward"] == pytest.approx(paper["mean_reward"], rel=1e-9)
    trained = evaluate(model, n_episodes=3, seed=cfg.eval_seed, n_vehicles=2, horizon=40, delay=0.5,
                       ovm_filter=True, delay_aware=True, reward_divisor=150.0, w3=-5.0)
    assert trained["mean_reward"] != pytest.approx(paper["mean_reward"], rel=1e-3)
    # best_model.zip was chosen on R̄ with the preset's reward: its eval_log value is that R̄
    from sb3_cacc.callbacks import read_csv

    logged = max(float(r["mean_reward"]) for r in read_csv(tmp_path / "run" / "eval_log.csv"))
    best = evaluate(safe_load(tmp_path / "run" / "best_model.zip"), n_episodes=2, seed=cfg.eval_seed, n_vehicles=2,
                    horizon=40, delay=0.5, ovm_filter=True, delay_aware=True)
    assert logged == pytest.approx(best["mean_reward"], rel=1e-9)


def test_cli_run_writes_tensorboard_scalars_and_diagnostics(tmp_path):
    """Without -v, `sb3_cacc train` writes the learner's scalars every log_freq platoon steps."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from sb3_cacc.callbacks import read_csv
    from sb3_cacc.cli import main

    out = tmp_path / "run"
    assert main(["train", "--n-vehicles", "2", "--timesteps", "160", "--n-platoons", "2", "--out", str(out),
                 "--no-progress", "--no-plot", "--threads", "1", "--set", "eval_freq=0", "final_eval_episodes=0",
                 "checkpoint_freq=0", "log_freq=40", "learner.learning_starts=40", "learner.batch_size=8",
                 "learner.buffer_size=500", "env.overrides.horizon=30"]) == 0
    rows = read_csv(out / "diagnostics.csv")
    assert [int(r["timesteps"]) for r in rows] == [40, 80, 120, 160]
    for key in ("train/critic_loss", "train/actor_saturation_2", "train/agent_1_q_mean", "rollout/collision_rate",
                "rollout/filter_override_rate"):
        assert rows[-1][key] != "", key
    events = EventAccumulator(str(out / "tb")).Reload()
    tags = set(events.Tags()["scalars"])
    assert {"train/critic_loss", "train/actor_loss", "rollout/collision_rate", "rollout/platoon_ep_rew_mean"} <= tags
    assert [e.step for e in events.Scalars("train/critic_loss")][-1] == 160, "TensorBoard steps are platoon steps"


# -- per-agent target normalisation (issue 27) -------------------------------------------------

def test_normalize_targets_balances_the_agents_scales(tmp_path):
    """σ_i tracks each agent's TD-target std; the critic's error and the actor's Q are divided by it;
    off by default, the loss is the plain MSE; the statistics survive save/load."""
    from stable_baselines3.common.logger import Logger

    env = make_vec_env(n_platoons=2, n_vehicles=2, delay=0.2, ovm_filter=True, seed=0)
    plain = MATD3("AttentionPolicy", env, learning_starts=40, batch_size=8, buffer_size=1000, seed=0, **PAPER_RULE)
    assert plain._target_scale(th.ones(4, 2)) is None
    model = MATD3("AttentionPolicy", env, normalize_targets=True, learning_starts=40, batch_size=8,
                  buffer_size=1000, seed=0, **PAPER_RULE)
    g = th.Generator().manual_seed(0)
    targets = th.randn(4096, 2, generator=g) * th.tensor([30.0, 1.0]) - th.tensor([50.0, 5.0])
    scale = model._target_scale(targets)
    np.testing.assert_allclose(scale.numpy(), targets.std(dim=0).numpy(), rtol=1e-2)
    for _ in range(1500):  # the running statistics follow a change of scale
        scale = model._target_scale(targets * 0.1)
    np.testing.assert_allclose(scale.numpy(), (targets * 0.1).std(dim=0).numpy(), rtol=5e-2)

    obs = th.as_tensor(env.reset()).reshape(2, 2, -1)
    actions = th.zeros(2, 2, 3)
    target = th.tensor([[-60.0, -5.0], [-40.0, -4.0]])
    q = model.critic(obs, actions)
    loss, _ = model._critic_loss(obs, actions, target, None, scale)
    expected = sum((((qk - target) / scale) ** 2).mean() for qk in q)
    assert th.allclose(loss, expected)
    loss_plain, _ = model._critic_loss(obs, actions, target, None)
    assert th.allclose(loss_plain, sum(((qk - target) ** 2).mean() for qk in q))

    model.learn(60)
    model.set_logger(Logger(None, []))
    model.train(gradient_steps=4, batch_size=8)
    values = model.logger.name_to_value
    assert {"train/agent_0_target_std", "train/agent_1_target_std"} <= set(values)
    # the actor's objective: its own Q by default, each Q over its scale with actor_objective="normalized"
    own, _ = model._actor_loss(obs, actions, None, None)
    weighted, _ = model._actor_loss(obs, actions, None, None, scale)
    pi = model.actor(obs)
    q_own = model.critic.q1_own(obs, actions, pi)
    assert th.allclose(own, -q_own.mean()) and th.allclose(weighted, -(q_own / scale).mean())
    with pytest.raises(ValueError, match="set normalize_targets=True"):
        MATD3("AttentionPolicy", env, actor_objective="normalized")
    with pytest.raises(ValueError, match="allowed: own, normalized, platoon"):
        MATD3("AttentionPolicy", env, normalize_targets=True, actor_objective="selfless")
    model.save(tmp_path / "m.zip")
    loaded = MATD3.load(tmp_path / "m.zip", env=env)
    assert loaded.normalize_targets and th.equal(loaded._target_moments, model._target_moments)


def test_platoon_objective_credits_each_action_with_every_agents_value():
    """actor_objective="platoon": the loss is -mean_i Q_i(x, μ(o)) with all actions from the actor, so
    agent 0's action gets a gradient from agent 1's value too (with "own" only through its own Q)."""
    env = make_vec_env(n_platoons=2, n_vehicles=2, delay=0.2, ovm_filter=False, seed=0)
    model = MATD3("AttentionPolicy", env, actor_objective="platoon", learning_starts=40, batch_size=8,
                  buffer_size=1000, seed=0, **PAPER_RULE)
    obs = th.as_tensor(env.reset()).reshape(2, 2, -1)
    buffer_actions = th.full((2, 2, 1), 0.3)
    loss, _ = model._actor_loss(obs, buffer_actions, None, None)
    pi = model.actor(obs)
    assert th.allclose(loss, -model.critic(obs, pi)[0].mean())  # the buffer's actions play no part
    model.actor_objective = "own"
    assert not th.allclose(model._actor_loss(obs, buffer_actions, None, None)[0], loss)
    model.learn(60)  # trains end to end


# -- critic warm-up before the actor learns (issue 27, P17) ---------------------------------------

@pytest.mark.parametrize("accelerated", [True, False])
def test_actor_learning_starts_trains_the_critic_first(accelerated):
    """Before ``actor_learning_starts`` platoon steps the updates leave the actor alone and train
    the critic; after it the actor learns, in the reference update and the accelerated one."""
    env = make_vec_env(n_platoons=2, n_vehicles=2, delay=0.2, ovm_filter=True, seed=0)
    model = MATD3("AttentionPolicy", env, learning_starts=20, actor_learning_starts=100, batch_size=8,
                  buffer_size=1000, seed=0, **PAPER_RULE)
    model.accelerated = accelerated
    actor0 = [p.detach().clone() for p in model.actor.parameters()]
    critic0 = [p.detach().clone() for p in model.critic.parameters()]
    model.learn(60)  # platoon steps 2..60: every update before actor_learning_starts
    assert all(th.equal(a, p) for a, p in zip(actor0, model.actor.parameters()))
    assert not all(th.equal(c, p) for c, p in zip(critic0, model.critic.parameters()))
    model.learn(60, reset_num_timesteps=False)  # platoon steps 62..120
    assert not all(th.equal(a, p) for a, p in zip(actor0, model.actor.parameters()))
    with pytest.raises(ValueError, match="actor_learning_starts must be >= 0"):
        MATD3("AttentionPolicy", env, actor_learning_starts=-1)
