"""Classical controllers and the evaluation metrics (docs/spec.md §3, §10)."""

import numpy as np
import pytest

from sb3_cacc.controllers import LinearController, OVMController, make_controller
from sb3_cacc.envs import core, make_vec_env, parallel_env
from sb3_cacc.evaluation import METRIC_KEYS, evaluate, record_episode


@pytest.mark.parametrize("scenario", ["catchup", "slowdown"])
def test_fixed_gain_ovm_is_collision_free_without_delay(scenario):
    # The original environment gives 0 collisions for α = β = 0.5 as well.
    result = evaluate(OVMController(0.5, 0.5), n_episodes=50, seed=0, preset="chu2020", scenario=scenario)
    assert result["episodes"] == 50
    assert result["collisions"] == 0
    assert result["min_headway"] > 1.0


def test_controller_decodes_the_true_state():
    env = parallel_env(preset="chu2020", scenario="slowdown", n_vehicles=4)
    obs, _ = env.reset(seed=3)
    for _ in range(20):  # move away from the uniform initial state
        obs, *_ = env.step({a: np.array([0.3 * i - 0.5]) for i, a in enumerate(env.agents)})
    ctrl = OVMController(0.7, 0.3).bind(env)
    actions, _ = ctrl.predict(np.stack([obs[a] for a in env.possible_agents]))
    base = env.unwrapped.pipeline.base
    expected = core.ovm_acceleration(base.h[0], base.v[0], base.predecessor_speeds()[0], 0.7, 0.3, base.preset)
    np.testing.assert_allclose(actions[:, 0], expected, rtol=1e-5, atol=1e-5)


def test_linear_controller_uses_predecessor_acceleration():
    env = make_vec_env(n_platoons=1, n_vehicles=3, preset="chu2020", scenario="catchup")
    obs = env.reset()
    obs, *_ = env.step(np.array([[1.0], [0.0], [0.0]]))
    ctrl = LinearController(k_p=0.0, k_d=0.0, k_a=1.0).bind(env)
    actions, _ = ctrl.predict(obs)
    # Vehicle 2 follows vehicle 1, which applied 1 m/s²; vehicle 1 follows the leader (no token).
    np.testing.assert_allclose(actions[:, 0], [0.0, 1.0, 0.0], atol=1e-6)


def test_make_controller_rejects_unknown_names():
    assert isinstance(make_controller("linear"), LinearController)
    with pytest.raises(ValueError, match="allowed values: 'ovm', 'linear'"):
        make_controller("pid")


def test_controllers_run_under_delay_and_filter():
    # Unaware of the delay; with the filter on they hand their command over as û.
    for kwargs in ({"delay": 0.5}, {"delay": 0.5, "ovm_filter": True}):
        result = evaluate(OVMController(), n_episodes=4, seed=1, n_vehicles=5, **kwargs)
        assert set(METRIC_KEYS) <= set(result)


class _Constant:
    def __init__(self, value):
        self.value = value

    def predict(self, obs, deterministic=True):
        return np.full((len(obs), 1), self.value, dtype=np.float32), None


def test_mean_reward_freezes_after_a_collision():
    # Full throttle into a slower leader collides; every step after it counts -N G / C (docs/spec.md §10).
    result = evaluate(_Constant(2.0), n_episodes=3, seed=0, preset="liu2024", scenario="catchup", n_vehicles=2,
                      delay=0.0)
    p = make_vec_env(n_platoons=1, n_vehicles=2).config.preset
    assert result["collisions"] == 3
    for reward, step in zip(result["episode_rewards"], result["collision_steps"]):
        assert step is not None
        frozen = (p.horizon - step - 1) * 2 * p.collision_penalty  # steps after the collision step
        assert reward * p.horizon < frozen  # the pre-collision steps only add negative reward
        assert reward * p.horizon >= frozen + 2 * p.collision_penalty + step * 2 * -1e4


def test_evaluation_is_reproducible_and_independent_of_batching():
    a = evaluate(OVMController(0.4, 0.6), n_episodes=6, seed=5, n_vehicles=3, delay=0.0, n_platoons=6)
    b = evaluate(OVMController(0.4, 0.6), n_episodes=6, seed=5, n_vehicles=3, delay=0.0, n_platoons=4)
    assert a["episode_rewards"] == pytest.approx(b["episode_rewards"], rel=1e-12)
    assert a["avg_headway"] == pytest.approx(b["avg_headway"], rel=1e-12)


def test_evaluate_matches_a_manual_parallel_env_rollout():
    ctrl = OVMController(0.5, 0.5)
    result = evaluate(ctrl, n_episodes=1, seed=11, preset="chu2020", scenario="slowdown", n_vehicles=3)
    env = parallel_env(preset="chu2020", scenario="slowdown", n_vehicles=3, reward_shaping=False)
    obs, _ = env.reset(seed=11)
    ctrl.bind(env)
    total, headways, late = 0.0, [], []
    while env.agents:
        actions, _ = ctrl.predict(np.stack([obs[a] for a in env.agents]))
        obs, rewards, _, _, infos = env.step(dict(zip(env.agents, actions)))
        total += sum(rewards.values())
        headways += [i["headway"] for i in infos.values()]
        late += [abs(i["headway"] - 20.0) for i in infos.values()]
    assert result["mean_reward"] == pytest.approx(total / 600, rel=1e-9)
    assert result["avg_headway"] == pytest.approx(np.mean(headways), rel=1e-9)
    # the standing gap error: |h - h*| over the vehicles and the last 10 s (100 steps)
    assert result["gap_error_last10"] == pytest.approx(np.mean(late[-100 * 3:]), rel=1e-9)
    assert result["reward_ci95"] is None  # one episode: no interval


def test_record_episode_shapes():
    trace = record_episode(LinearController(), seed=0, n_vehicles=4, delay=0.0)
    assert trace["headway"].shape == (600, 4) and trace["velocity"].shape == (600, 4)
    assert trace["leader"].shape == (600,) and trace["collision_step"] is None
    assert trace["time"][-1] == pytest.approx(60.0)


def test_evaluate_rejects_bad_episode_counts():
    with pytest.raises(ValueError, match="n_episodes"):
        evaluate(OVMController(), n_episodes=0)
