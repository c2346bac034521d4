"""The training-only collision cost-to-go (a collision never pays by ending the episode early)."""

import numpy as np
import pytest

from sb3_cacc.envs import make_vec_env, parallel_env
from sb3_cacc.evaluation import evaluate


def _crash(env):
    """Full throttle into the leader until the collision; returns (collision step count, rewards)."""
    env.reset(seed=0)
    t = 0
    while True:
        t += 1
        _, rewards, terms, _, _ = env.step({a: np.array([2.0]) for a in env.agents})
        if any(terms.values()):
            return t, np.array(list(rewards.values()))


@pytest.mark.parametrize("gamma", [0.99, 0.9, 1.0])
def test_collision_costs_the_discounted_frozen_tail(gamma):
    env = parallel_env(n_vehicles=2, delay=0.0, collision_cost_to_go=True, cost_to_go_discount=gamma)
    t, rewards = _crash(env)
    p = env.unwrapped.config.preset
    remaining = p.horizon - t + 1  # the collision step and every step after it
    expected = -p.collision_reward / p.reward_divisor * sum(gamma**k for k in range(remaining))
    np.testing.assert_allclose(rewards, expected, rtol=1e-12)


def test_default_collision_reward_is_minus_g_over_c():
    env = parallel_env(n_vehicles=2, delay=0.0)
    _, rewards = _crash(env)
    np.testing.assert_allclose(rewards, -1000 / 15)


def test_vec_env_uses_each_platoons_own_step_count():
    env = make_vec_env(n_platoons=3, n_vehicles=2, delay=0.0, collision_cost_to_go=True, seed=0)
    p = env.config.preset
    env.reset()
    since_reset = np.zeros(3, dtype=int)
    seen = []
    for _ in range(1200):  # platoons collide at different steps, reset and collide again
        _, rewards, dones, _ = env.step(np.full((6, 1), 2.0))
        since_reset += 1
        for k in np.flatnonzero(dones[::2]):
            remaining = p.horizon - since_reset[k] + 1
            expected = p.collision_penalty * (1 - 0.99**remaining) / (1 - 0.99)
            np.testing.assert_allclose(rewards[2 * k : 2 * k + 2], expected, rtol=1e-6)  # float32 rewards
            seen.append(int(since_reset[k]))
            since_reset[k] = 0
    assert len(set(seen)) > 1  # different collision steps were checked


class _Throttle:
    def predict(self, obs, deterministic=True):
        return np.full((len(obs), 1), 2.0, dtype=np.float32), None


def test_evaluation_ignores_the_training_only_cost():
    a = evaluate(_Throttle(), n_episodes=2, n_vehicles=2, delay=0.0)
    b = evaluate(_Throttle(), n_episodes=2, n_vehicles=2, delay=0.0, collision_cost_to_go=True)
    assert a["mean_reward"] == b["mean_reward"] and a["collisions"] == 2


def test_models_are_scored_with_the_presets_own_reward():
    # A model trained with tuned weights and training-only terms is evaluated on the paper's R̄,
    # in the env it trained in otherwise (here: a shorter horizon).
    from sb3_cacc.envs import resolve_config
    from sb3_cacc.loading import LoadedPolicy

    trained = resolve_config("slowdown", 3, "liu2024", w3=-2.0, reward_divisor=30.0, collision_cost_to_go=True,
                             horizon=100, reward_shaping=True)
    settings = LoadedPolicy(None, "m", {"env_config": trained.to_dict()}).default_settings()
    scored = resolve_config(**settings.env_kwargs())
    assert scored.preset.horizon == 100 and scored.scenario == "slowdown" and scored.n_vehicles == 3
    assert (scored.preset.w3, scored.preset.reward_divisor) == (-0.2, 15.0)
    assert not scored.preset.collision_cost_to_go and not scored.reward_shaping
