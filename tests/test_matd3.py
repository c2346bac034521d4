"""MATD3 / MADDPG: platoon buffer, CTDE structure, determinism, SB3 integration, bad input, learning."""

import numpy as np
import pytest
import torch as th
from conftest import PAPER_RULE, TINY_ATTENTION, TINY_ENV, TINY_MLP
from gymnasium import spaces
from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper

from sb3_cacc import MADDPG, MATD3
from sb3_cacc.envs import make_vec_env
from sb3_cacc.matd3 import PlatoonReplayBuffer, safe_load
from sb3_cacc.wrappers import make_supersuit_vec_env


def tiny_model(cls=MATD3, policy="MlpPolicy", env=None, **kwargs):
    env = env if env is not None else make_vec_env(seed=0, **TINY_ENV)
    kwargs.setdefault("policy_kwargs", TINY_ATTENTION if policy == "AttentionPolicy" else TINY_MLP)
    return cls(policy, env, **{**PAPER_RULE, "learning_starts": 40, "batch_size": 16, "seed": 0, "device": "cpu",
                               **kwargs})


# -- the buffer ---------------------------------------------------------------------------------
def test_buffer_samples_whole_platoons():
    n_platoons, n = 4, 3
    obs_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    act_space = spaces.Box(-1, 1, (1,), np.float32)
    buf = PlatoonReplayBuffer(100, obs_space, act_space, "cpu", n_envs=n_platoons * n, n_agents=n)
    slots = np.arange(n_platoons * n)
    for t in range(30):
        obs = np.stack([np.full(slots.size, t), slots], axis=1).astype(np.float32)  # (t, slot)
        buf.add(obs, obs + 1000, (slots % n)[:, None] / 10.0, slots * 1.0 + t, np.zeros(slots.size),
                [{} for _ in slots])
    assert buf.buffer_size * buf.n_platoons == 100  # capacity counts platoon transitions
    for _ in range(5):
        data = buf.sample(64)
        o = data.observations.numpy()
        assert o.shape == (64, n, 2)
        assert np.all(o[:, :, 0] == o[:, :1, 0])  # one time step per row
        first = o[:, 0, 1]
        assert np.all(first % n == 0)
        assert np.all(o[:, :, 1] == first[:, None] + np.arange(n))  # all agents of one platoon, in order
        assert np.allclose(data.rewards.numpy(), o[:, :, 1] + o[:, :, 0])  # per-agent rewards
        assert np.allclose(data.next_observations.numpy(), o + 1000)
        assert np.allclose(data.actions.numpy()[..., 0], np.arange(n) / 10.0)


def test_buffer_rejects_bad_platoon_size():
    box = spaces.Box(-1, 1, (1,), np.float32)
    with pytest.raises(ValueError, match="not a multiple of the platoon size 2"):
        PlatoonReplayBuffer(10, box, box, "cpu", n_envs=3, n_agents=2)


# -- centralized critics, decentralized actors ---------------------------------------------------
@pytest.mark.parametrize("share", [True, False])
@pytest.mark.parametrize("policy", ["MlpPolicy", "AttentionPolicy"])
def test_critic_sees_every_agent_actor_only_its_own(policy, share):
    model = tiny_model(policy=policy, share_parameters=share)
    obs = th.as_tensor(model.env.reset()).reshape(2, 3, -1)
    actions = th.rand(2, 3, model.action_space.shape[0]) * 2 - 1
    with th.no_grad():
        q = model.critic(obs, actions)[0]
        for j in range(3):
            changed = actions.clone()
            changed[:, j] = -changed[:, j]
            q2 = model.critic(obs, changed)[0]
            assert th.all(q2 != q), f"changing agent {j}'s action must change every Q_i"
        # q1_own with the buffer's own actions is the plain Q_1
        assert th.allclose(model.critic.q1_own(obs, actions, actions), q, atol=1e-6)
        a = model.actor(obs)
        for j in range(3):
            other = obs.clone()
            other[:, j] += th.randn_like(other[:, j])
            a2 = model.actor(other)
            keep = [i for i in range(3) if i != j]
            assert th.equal(a2[:, keep], a[:, keep]), "agent i's action depends on o_i only"
            assert not th.equal(a2[:, j], a[:, j])


def test_per_agent_parameters_differ_and_are_batched():
    model = tiny_model(share_parameters=False)
    stack = model.actor.net
    first = next(iter(stack.params.values()))
    assert first.shape[0] == 3 and not th.equal(first[0], first[1])
    obs = th.as_tensor(model.env.reset()).reshape(2, 3, -1)
    same = obs[:, :1].expand(-1, 3, -1)  # the same observation for every agent
    a = model.actor(same)
    assert not th.allclose(a[:, 0], a[:, 1])


def test_maddpg_is_a_configuration():
    model = tiny_model(MADDPG)
    assert model.critic.n_critics == 1 and len(model.critic.q_networks) == 1
    assert model.policy_delay == 1 and model.target_policy_noise == 0.0
    assert model.policy_class.__name__ == "MlpPolicy"
    assert issubclass(MADDPG, MATD3)
    model.learn(80)
    assert model._n_updates > 0


# -- SB3 integration -------------------------------------------------------------------------------
class Recorder(BaseCallback):
    def __init__(self):
        super().__init__()
        self.actions, self.rewards = [], []

    def _on_step(self):
        self.actions.append(self.locals["actions"].copy())
        self.rewards.append(self.locals["rewards"].copy())
        return True


@pytest.mark.parametrize("make_env", [make_vec_env, make_supersuit_vec_env], ids=["native", "supersuit"])
def test_seeded_training_is_deterministic(make_env):
    runs = []
    for _ in range(2):
        model = tiny_model(policy="AttentionPolicy", env=make_env(seed=3, **TINY_ENV))
        rec = Recorder()
        model.learn(120, callback=rec)
        obs = model.env.reset()
        runs.append((np.array(rec.actions), np.array(rec.rewards), model.predict(obs, deterministic=True)[0]))
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


def test_native_and_supersuit_give_the_same_episodes():
    rewards = []
    for make_env in (make_vec_env, make_supersuit_vec_env):
        model = tiny_model(env=make_env(seed=5, **TINY_ENV))
        rec = Recorder()
        model.learn(100, callback=rec)
        rewards.append(np.array(rec.rewards))
    np.testing.assert_allclose(rewards[0], rewards[1], rtol=1e-6)


def test_counters_count_platoon_steps():
    model = tiny_model()
    model.learn(100)  # 2 platoons: 50 VecEnv steps
    assert model.num_timesteps == 100
    assert model._n_updates == 100 - 40  # one gradient step per platoon step after learning_starts
    assert model._episode_num == 2 * (50 // 30)  # platoon episodes of 30 steps


def test_supersuit_adapter_marks_truncation():
    env = make_supersuit_vec_env(seed=0, **TINY_ENV)
    env.reset()
    for _ in range(30):
        _, _, dones, infos = env.step(np.stack([env.action_space.sample() * 0 for _ in range(env.num_envs)]))
    assert dones.all()
    assert all(info["TimeLimit.truncated"] for info in infos)
    assert all("terminal_observation" in info and "episode" in info for info in infos)


def test_logging_callbacks_eval_progress_bar(tmp_path):
    model = tiny_model(policy="AttentionPolicy")
    model.set_logger(configure(str(tmp_path), ["csv"]))
    eval_cb = EvalCallback(make_vec_env(seed=100, **TINY_ENV), n_eval_episodes=2, eval_freq=20, verbose=0)
    model.learn(130, callback=[eval_cb, CheckpointCallback(25, str(tmp_path / "ckpt"))], log_interval=1,
                progress_bar=True)
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    for key in ("rollout/platoon_ep_rew_mean", "rollout/agent_0_ep_rew_mean", "rollout/agent_2_ep_rew_mean",
                "rollout/collision_rate", "rollout/filter_override_rate", "train/critic_loss", "train/actor_loss",
                "train/agent_1_q_mean", "train/critic_learning_rate", "eval/mean_reward"):
        assert key in header, key
    assert eval_cb.last_mean_reward < 0
    assert list((tmp_path / "ckpt").glob("*.zip"))


def test_independent_td3_works_out_of_the_box():
    env = make_vec_env(seed=0, **TINY_ENV)
    model = TD3("MlpPolicy", env, learning_starts=20, batch_size=16, policy_kwargs=TINY_MLP, seed=0, device="cpu")
    model.learn(60)  # SB3 counts slot steps here
    assert model.predict(env.reset(), deterministic=True)[0].shape == (6, 3)


# -- bad input -----------------------------------------------------------------------------------
def test_num_envs_not_multiple_of_platoon_size():
    import gymnasium as gym

    env = DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 3)
    with pytest.raises(ValueError, match="num_envs=3 .*not a multiple of the platoon size n_agents=2"):
        MATD3("MlpPolicy", env, n_agents=2)
    with pytest.raises(ValueError, match="cannot tell the platoon size"):
        MATD3("MlpPolicy", env)


class NaNAfter(VecEnvWrapper):
    def __init__(self, venv, steps):
        super().__init__(venv)
        self.left = steps

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        self.left -= 1
        if self.left <= 0:
            obs = obs.copy()
            obs[1, 0] = np.nan
        return obs, rewards, dones, infos


def test_nan_observation_stops_training_checkpoint_intact(tmp_path):
    model = tiny_model(env=NaNAfter(make_vec_env(seed=0, **TINY_ENV), steps=45))
    ckpt = CheckpointCallback(10, str(tmp_path))
    with pytest.raises(FloatingPointError, match="NaN or inf in observations"):
        model.learn(200, callback=ckpt)
    last = max(tmp_path.glob("*.zip"), key=lambda p: int(p.stem.split("_")[-2]))
    loaded = safe_load(last)
    assert all(th.isfinite(p).all() for p in loaded.policy.parameters())
    assert np.isfinite(loaded.predict(make_vec_env(seed=0, **TINY_ENV).reset())[0]).all()


def test_nan_loss_stops_training_parameters_untouched():
    model = tiny_model()
    model.learn(60)
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.replay_buffer.rewards[:] = np.nan
    with pytest.raises(FloatingPointError, match="critic loss"):
        model.train(gradient_steps=1, batch_size=16)
    after = model.policy.state_dict()
    assert all(th.equal(before[k], after[k]) for k in before)


# -- learning ------------------------------------------------------------------------------------
def mean_platoon_reward(model, env, episodes: int = 4) -> float:
    """R̄ (docs/spec.md §10) on a tiny task: per-step reward summed over agents, averaged over steps."""
    obs, total, steps = env.reset(), 0.0, 0
    n = env.n_agents
    horizon = env.config.preset.horizon
    for _ in range(horizon * episodes // env.n_platoons):
        obs, rewards, _, _ = env.step(model.predict(obs, deterministic=True)[0])
        total += rewards.sum()
        steps += env.n_platoons
    return total / steps if n else 0.0


@pytest.mark.slow
def test_matd3_learns_a_small_catchup_task():
    """2 vehicles, 6 s catchup with a 40-50 m first gap: R̄ of the untrained policy is about -38;
    3000 platoon steps reach about -21 (seeds 0 and 1)."""
    env_kwargs = dict(n_platoons=4, n_vehicles=2, horizon=60, delay=0.0, scenario="catchup",
                      catchup_gap_factor=(2.0, 2.5))
    model = MATD3("MlpPolicy", make_vec_env(seed=0, **env_kwargs), learning_rate=1e-3, critic_learning_rate=1e-3,
                  gradient_steps=8, learning_starts=500, batch_size=64, policy_kwargs=dict(net_arch=[64, 64]),
                  seed=0, device="cpu")
    before = mean_platoon_reward(model, make_vec_env(seed=1000, **env_kwargs))
    model.learn(3000)
    after = mean_platoon_reward(model, make_vec_env(seed=1000, **env_kwargs))
    assert after > before + 0.3 * abs(before), (before, after)
