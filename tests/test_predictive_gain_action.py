"""The predictive gain action (issue 27's structured, filter-free action; our extension): the
policy picks the gains of the delay-compensating law, the env applies the law on the predicted state."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_cacc.cli import main
from sb3_cacc.controllers import PredictiveController
from sb3_cacc.envs import make_vec_env, parallel_env
from sb3_cacc.envs.pipeline import PREDICTIVE_GAIN_RANGES
from sb3_cacc.evaluation import evaluate

GAINS = dict(k_p=0.5, k_d=1.5, k_a=0.6, k_v=0.3)


class ConstantGains:
    """A policy that always picks the same gains."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.tile(np.array(list(GAINS.values()), dtype=np.float32), (len(obs), 1)), None


@pytest.mark.parametrize("scenario", ["catchup", "slowdown"])
@pytest.mark.parametrize("delay", [dict(delay=0.0), dict(delay=0.5), dict(delay=[0.2, 0.5, 0.3, 0.0], max_delay=0.6)])
def test_constant_gains_are_the_predictive_controller(scenario, delay):
    """One law, one prediction: the env's command for constant gains is the controller's on the
    delay-aware observation (the prediction holds the leader in both: slowdown's leader above v_max).
    Per-vehicle delays need the padded layout, whose masks tell the controller each k_i."""
    kw = dict(scenario=scenario, n_vehicles=4, delay_aware=True, **delay)
    a = evaluate(PredictiveController(**GAINS), n_episodes=4, seed=0, **kw)
    b = evaluate(ConstantGains(), n_episodes=4, seed=0, predictive_gain_action=True, **kw)
    np.testing.assert_allclose(a["episode_rewards"], b["episode_rewards"], atol=1e-5)


def test_gains_are_clipped_to_the_generic_box_and_views_agree():
    from pettingzoo.test import parallel_api_test

    env = make_vec_env(n_platoons=1, seed=2, n_vehicles=3, predictive_gain_action=True)
    low, high = np.array(PREDICTIVE_GAIN_RANGES).T
    np.testing.assert_array_equal(env.action_space.low, low)
    np.testing.assert_array_equal(env.action_space.high, high)
    parallel_api_test(parallel_env(n_vehicles=3, predictive_gain_action=True), num_cycles=20)
    pz = parallel_env(n_vehicles=3, predictive_gain_action=True)
    obs, pz_obs = env.reset(), pz.reset(seed=2)[0]
    rng = np.random.default_rng(0)
    for _ in range(10):
        np.testing.assert_allclose(obs, np.stack([pz_obs[a] for a in pz.agents]), atol=1e-6)
        gains = rng.uniform(-0.5, 3.0, size=(3, 4)).astype(np.float32)  # beyond the box on purpose
        obs, *_ = env.step(gains)
        pz_obs, rewards, *_ = pz.step({a: gains[i] for i, a in enumerate(pz.agents)})
        np.testing.assert_allclose(list(rewards.values()), env.last_info["reward"][0])
        assert np.all(np.abs(env.last_info["command"]) <= 2.0)
    with pytest.raises(ValueError, match="without ovm_filter"):
        make_vec_env(n_platoons=1, predictive_gain_action=True, ovm_filter=True)


def test_damarl_trains_on_the_predictive_gain_action(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--algo", "damarl", "--n-vehicles", "3", "--n-platoons", "2", "--timesteps", "300",
                 "--set", "env.predictive_gain_action=true", "env.ovm_filter=false", "learner.critic_action=proposal",
                 "env.horizon=50", "learner.learning_starts=100", "learner.net_arch={pi: [], qf: [16]}",
                 "eval_freq=0", "final_eval_episodes=2", "--no-progress", "--no-plot", "--out", str(out)]) == 0
    assert main(["evaluate", str(out / "model.zip"), "--episodes", "2"]) == 0
    capsys.readouterr()  # the executed-command critic belongs to the filter: a one-line error
    assert main(["train", "--algo", "damarl", "--n-vehicles", "3", "--timesteps", "10", "--set",
                 "env.predictive_gain_action=true", "env.ovm_filter=false", "--no-progress", "--no-plot",
                 "--out", str(tmp_path / "bad")]) != 0
    assert "use critic_action='proposal'" in capsys.readouterr().err


class ConstantLogGains(ConstantGains):
    """The same gains as actions of the ``wide`` box: ``(ln k_p, ln k_d, k_a, k_v)``."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        a = np.array([np.log(GAINS["k_p"]), np.log(GAINS["k_d"]), GAINS["k_a"], GAINS["k_v"]], dtype=np.float32)
        return np.tile(a, (len(obs), 1)), None


@pytest.mark.parametrize("scenario", ["catchup", "slowdown"])
def test_wide_box_is_the_tuners_search_space_with_log_feedback_gains(scenario):
    """The ``wide`` box: the classical tuner's ranges (one definition), ``k_p``/``k_d`` as logarithms;
    constant log gains are the controller with those gains, in both env views."""
    from sb3_cacc.envs.pipeline import PREDICTIVE_GAIN_BOXES
    from sb3_cacc.tuning.controllers import GAIN_RANGES

    assert tuple(GAIN_RANGES.values()) == PREDICTIVE_GAIN_BOXES["wide"]
    env = make_vec_env(n_platoons=1, n_vehicles=3, predictive_gain_action=True, predictive_gain_box="wide")
    np.testing.assert_allclose(env.action_space.low, [np.log(0.02), np.log(0.05), 0.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(env.action_space.high, [np.log(4.0), np.log(10.0), 2.0, 1.0], rtol=1e-6)
    kw = dict(scenario=scenario, n_vehicles=4, delay_aware=True)
    a = evaluate(PredictiveController(**GAINS), n_episodes=4, seed=0, **kw)
    b = evaluate(ConstantLogGains(), n_episodes=4, seed=0, predictive_gain_action=True, predictive_gain_box="wide",
                 **kw)
    np.testing.assert_allclose(a["episode_rewards"], b["episode_rewards"], atol=1e-5)
    pz = parallel_env(n_vehicles=3, predictive_gain_action=True, predictive_gain_box="wide")
    assert pz.config.predictive_gain_box == "wide"
    np.testing.assert_allclose(pz.action_space(pz.possible_agents[0]).low, env.action_space.low)
    closing = make_vec_env(n_platoons=1, n_vehicles=3, predictive_gain_action=True, predictive_gain_box="closing")
    np.testing.assert_allclose(closing.action_space.low[0], np.log(0.2), rtol=1e-6)  # k_p's floor closes gaps
    np.testing.assert_allclose(closing.action_space.high, env.action_space.high)
    with pytest.raises(ValueError, match="predictive_gain_box='narrow'.*'generic', 'wide', 'closing'"):
        make_vec_env(n_platoons=1, predictive_gain_action=True, predictive_gain_box="narrow")
