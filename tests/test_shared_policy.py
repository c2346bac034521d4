"""The shared-policy wrapper and every SB3 learner on it (issue 16): each algorithm trains a tiny
budget through the CLI and its zip evaluates through the safe loader; episode ends per slot are
the VecEnv's; platoon-step counts; another platoon size; a plain-SB3 zip is refused. Tiny runs:
2 vehicles, 2 platoons, 20-step episodes, 8-unit networks, 80 platoon steps."""

from __future__ import annotations

import importlib.util
import json
import sys

import numpy as np
import pytest

from sb3_cacc.callbacks import platoon_steps, read_csv
from sb3_cacc.cli import main
from sb3_cacc.envs import make_vec_env
from sb3_cacc.loading import load_model, read_metadata
from sb3_cacc.steps import slot_factor
from sb3_cacc.run_config import load_train_config
from sb3_cacc.sb3_algos import ON_POLICY, SB3_ALGOS, SafeSB3Model
from sb3_cacc.wrappers import SharedPolicyVecEnv

HAS_CONTRIB = importlib.util.find_spec("sb3_contrib") is not None
ALGOS = [pytest.param(algo, marks=[pytest.mark.skipif(package == "sb3_contrib" and not HAS_CONTRIB,
                                                      reason="sb3-contrib is not installed")]
                      + ([pytest.mark.slow] if algo == "recurrent_ppo" else []))  # the LSTM: seconds
         for algo, (package, _) in SB3_ALGOS.items()]
TINY_ATTENTION = ("{features_extractor_class: AttentionExtractor, features_extractor_kwargs: "
                  "{encoder_arch: [8], attention_dim: 8, n_heads: 2, decoder_arch: [8]}}")


def tiny_overrides(algo: str) -> dict[str, str]:
    """80 platoon steps on 2 platoons: on-policy rollouts of 10 steps (20 platoon steps each)."""
    out = {"env.n_vehicles": "2", "n_platoons": "2", "env.horizon": "20", "eval_freq": "40", "eval_episodes": "2",
           "checkpoint_freq": "40", "final_eval_episodes": "2", "log_freq": "40", "learner.net_arch": "[8]",
           "learner.policy_kwargs": TINY_ATTENTION, "learner.batch_size": "8", "learner.device": "cpu"}
    if algo in ON_POLICY:
        out["learner.algo_kwargs.n_steps"] = "10"
    else:
        out["learner.learning_starts"] = "20"
    if algo == "recurrent_ppo":
        out["learner.policy_kwargs.lstm_hidden_size"] = "8"
    return out


def cli_args(overrides: dict[str, str]) -> list[str]:
    return ["--set", *(f"{k}={v}" for k, v in overrides.items())]


@pytest.mark.parametrize("algo", ALGOS)
def test_each_learner_trains_through_the_cli_and_loads_safely(algo, tmp_path, monkeypatch, capsys):
    out = tmp_path / algo
    assert main(["train", "--algo", algo, "--timesteps", "80", "--no-progress", "--no-plot", "--out", str(out),
                 *cli_args(tiny_overrides(algo))]) == 0
    cls_name = SB3_ALGOS[algo][1]
    meta = read_metadata(out / "model.zip")
    assert (meta["algo"], meta["num_timesteps"], meta["sb3_num_timesteps"]) == (cls_name, 80, 160)
    assert meta["policy_kwargs"]["features_extractor_class"] == {
        "__class__": "sb3_cacc.common.torch_layers.AttentionExtractor"}
    assert read_metadata(out / "best_model.zip")["algo"] == cls_name  # best_model.zip is an sb3_cacc model too
    latest = json.loads((out / "checkpoints" / "latest.json").read_text())
    assert latest["num_timesteps"] == 80
    assert (latest["replay_buffer"] is None) == (algo in ON_POLICY)
    assert json.loads((out / "metadata.json").read_text())["num_timesteps"] == 80
    assert [int(r["timesteps"]) for r in read_csv(out / "eval_log.csv")] == [40, 80]

    trusted = load_model(out / "model.zip", trust_pickle=True).policy

    def no_unpickling(*args, **kwargs):
        raise AssertionError("the safe loader called SB3's load")

    monkeypatch.setattr(type(trusted), "load", classmethod(no_unpickling))
    loaded = load_model(out / "model.zip")
    safe = loaded.policy
    assert isinstance(safe, SafeSB3Model)
    obs = SharedPolicyVecEnv(make_vec_env(n_platoons=2, seed=3, **loaded.default_settings().env_kwargs())).reset()
    np.testing.assert_array_equal(safe.predict(obs, deterministic=True)[0],
                                  trusted.predict(obs, deterministic=True)[0])
    capsys.readouterr()
    # the safe loader's model on another platoon size (3 vehicles), as `evaluate` runs it
    assert main(["evaluate", str(out / "model.zip"), "--episodes", "2", "--n-vehicles", "3"]) == 0
    assert f"| {algo} | " in capsys.readouterr().out


@pytest.mark.parametrize("algo", ALGOS)
def test_shipped_config_builds_the_attention_learner(algo):
    from sb3_cacc.common.torch_layers import AttentionExtractor
    from sb3_cacc.model_io import build_model
    from sb3_cacc.training import make_train_env

    cfg = load_train_config(algo, overrides={"env.n_vehicles": "2", "n_platoons": "2", "learner.device": "cpu"})
    env = make_train_env(cfg)
    model = build_model(cfg, env)
    assert isinstance(env, SharedPolicyVecEnv) and slot_factor(model) == 2
    attention = any(isinstance(m, AttentionExtractor) for m in model.policy.modules())
    assert attention == (algo != "td3")  # td3.yaml keeps its MLP baseline (the extractor is a --set away)
    assert model.predict(env.reset(), deterministic=True)[0].shape == (4, env.action_space.shape[0])


def test_episode_ends_per_slot_are_the_vecenvs():
    """Slot 0 brakes, slot 1 accelerates: platoon 0 crashes (terminated), the others reach the horizon
    (truncated); the wrapper returns what the VecEnv returns, plus the platoon's episode statistics."""
    kwargs = dict(n_platoons=3, n_vehicles=3, horizon=40, delay=0.5, seed=0)
    plain, wrapped = make_vec_env(**kwargs), SharedPolicyVecEnv(make_vec_env(**kwargs))
    assert (wrapped.num_envs, wrapped.slot_factor, wrapped.observation_space) == (9, 3, plain.observation_space)
    np.testing.assert_array_equal(plain.reset(), wrapped.reset())
    actions = np.zeros((9, 1), dtype=np.float32)
    actions[0], actions[1] = -2.0, 2.0
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(85):
        a, b = plain.step(actions), wrapped.step(actions)
        for x, y in zip(a[:3], b[:3]):
            np.testing.assert_array_equal(x, y)
        for k, (ia, ib) in enumerate(zip(a[3], b[3])):
            assert ia.keys() == ib.keys() - {"platoon_episode"}
            if not ia:
                continue
            np.testing.assert_array_equal(ia["terminal_observation"], ib["terminal_observation"])
            assert ia["TimeLimit.truncated"] == ib["TimeLimit.truncated"] and ia["episode"] == ib["episode"]
            p = k // 3
            stats = ib["platoon_episode"]
            assert stats["platoon"] == p and stats["l"] == ia["episode"]["l"]
            assert stats["r"] == pytest.approx(sum(a[3][j]["episode"]["r"] for j in range(3 * p, 3 * p + 3)))
            assert stats["collision"] == (not ia["TimeLimit.truncated"])
            ends["truncated" if ia["TimeLimit.truncated"] else "terminated"] += 1
        assert (b[2].reshape(3, 3) == b[2].reshape(3, 3)[:, :1]).all()  # a platoon ends for all its slots
    assert ends["terminated"] >= 3 and ends["truncated"] >= 6


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_platoon_steps_are_vecenv_steps_times_platoons(algo, tmp_path, capfd):
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_cacc.training import train

    seen = []

    class Record(BaseCallback):
        def _on_step(self) -> bool:
            seen.append((self.n_calls, platoon_steps(self.model)))
            return True

    cfg = load_train_config(algo, overrides=dict(tiny_overrides(algo), eval_freq="0", final_eval_episodes="0",
                                                 timesteps="80"))
    model = train(cfg, tmp_path / "run", callbacks=[Record()], progress_bar=True)
    assert seen == [(calls, calls * 2) for calls in range(1, 41)]
    assert platoon_steps(model) == 80 and model.num_timesteps == 80 * 2  # SB3 counts agent slots
    assert "80/80" in capfd.readouterr().err  # the progress bar
    assert [int(r["timesteps"]) for r in read_csv(tmp_path / "run" / "diagnostics.csv")] == [40, 80]
    episodes = read_csv(tmp_path / "run" / "train_log.csv")
    assert [int(r["timesteps"]) for r in episodes] == [40, 40, 80, 80]  # 20-step episodes of both platoons


def test_on_policy_run_resumes_without_a_replay_buffer(tmp_path):
    from sb3_cacc.training import train

    cfg = load_train_config("ppo", overrides=dict(tiny_overrides("ppo"), eval_freq="0", final_eval_episodes="0",
                                                  timesteps="40"))
    train(cfg, tmp_path / "run")
    cfg.timesteps = 80
    model = train(cfg, tmp_path / "run", resume=True)
    assert platoon_steps(model) == 80
    assert json.loads((tmp_path / "run" / "metadata.json").read_text())["status"] == "finished"


def test_python_api_trains_ppo_and_acts_on_another_platoon_size():
    from stable_baselines3 import PPO

    from sb3_cacc.common.torch_layers import AttentionExtractor
    from sb3_cacc.evaluation import evaluate

    env = SharedPolicyVecEnv(make_vec_env(n_platoons=2, n_vehicles=2, horizon=20, seed=0))
    model = PPO("MlpPolicy", env, n_steps=10, batch_size=8, seed=0, device="cpu", policy_kwargs=dict(
        net_arch=[8], features_extractor_class=AttentionExtractor,
        features_extractor_kwargs=dict(encoder_arch=[8], attention_dim=8, n_heads=2, decoder_arch=[8])))
    model.learn(env.agent_steps(40))
    assert env.platoon_steps(model.num_timesteps) == 40
    big = SharedPolicyVecEnv(make_vec_env(n_platoons=2, n_vehicles=4, horizon=20, seed=1))
    obs = big.reset()
    actions = model.predict(obs, deterministic=True)[0]
    assert actions.shape == (8, 1)
    np.testing.assert_allclose(model.predict(obs[5:6], deterministic=True)[0][0], actions[5], rtol=1e-5, atol=1e-6)
    metrics = evaluate(model, n_episodes=2, n_vehicles=4, horizon=20)
    assert metrics["episodes"] == 2


def test_a_plain_sb3_zip_gets_the_one_line_refusal(tmp_path, capsys):
    from stable_baselines3 import PPO

    plain = tmp_path / "plain_ppo.zip"
    PPO("MlpPolicy", SharedPolicyVecEnv(make_vec_env(n_platoons=1, n_vehicles=2)), n_steps=8, batch_size=8,
        policy_kwargs={"net_arch": [8]}, device="cpu").save(plain)
    assert main(["evaluate", str(plain), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"sb3_cacc: error: {plain} is not an sb3_cacc model (an SB3 model without sb3_cacc metadata)"


@pytest.mark.parametrize("algo,overrides,message", [
    ("ppo", {"learner.algo_kwargs.n_stepz": "8"}, r"PPO takes no argument 'n_stepz'; it takes .*n_steps"),
    ("sac", {"learner.algo_kwargs.seed": "1"}, "learner.algo_kwargs cannot set seed"),
    ("sac", {"learner.algo_kwargs.gamma": "0.9"}, "learner.algo_kwargs sets gamma: use learner.gamma instead"),
    ("ppo", {"learner.n_steps": "4"}, r"ppo's rollout length is learner.algo_kwargs.n_steps"),
    ("ppo", {"learner.policy_kwargs.activation_fn": "Softsign"}, r"activation_fn='Softsign' is not known"),
    ("a2c", {"learner.share_parameters": "false"}, "a2c always shares one policy"),
    ("damarl", {"learner.algo_kwargs.n_epochs": "3"}, "learner.algo_kwargs is for the SB3 learners"),
])
def test_bad_learner_settings_get_one_line(algo, overrides, message):
    with pytest.raises(ValueError, match=message) as info:
        load_train_config(algo, overrides=overrides)
    assert "\n" not in str(info.value)


def test_contrib_learner_without_sb3_contrib_says_how_to_install(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "sb3_contrib", None)  # import fails as if not installed
    assert main(["train", "--algo", "tqc", "--show-config"]) == 2
    assert capsys.readouterr().err.strip() == ("sb3_cacc: error: algo tqc needs sb3-contrib: pip install "
                                              "'sb3_cacc[contrib]' (or pip install sb3-contrib)")
