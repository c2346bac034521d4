"""Replays of Chu et al.'s recorded episodes (docs/spec.md §11) through every view of the environment.

Each episode's initial state goes in through ``reset(options=...)`` and its raw commands through
``step``; gaps, speeds, applied accelerations, rewards and the collision step must match to
1e-9, observations (the five features of each agent's own token) to float32 precision. Views:
the PettingZoo env (shaping on → ``rewards_train``, off → ``rewards_eval``), the factory and
``ActionDelay`` with delay 0 (bit for bit the undelayed env, docs/spec.md §7), and the batched VecEnv
with one or several platoons (slots platoon-major).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import reset_options

from sb3_cacc.envs import CACCParallelEnv, make_vec_env, parallel_env, resolve_config
from sb3_cacc.wrappers import ActionDelay

ATOL = 1e-9


def own_features(obs: dict, agents) -> np.ndarray:
    """``(N, 5)``: the five features of each agent's own (first) token."""
    return np.array([obs[a][:6][:5] for a in agents])


def float32_close(actual: np.ndarray, recorded) -> None:
    """Observations are float32: equal to the float32 rounding of the recorded float64 value."""
    expected = np.asarray(recorded, dtype=np.float64).astype(np.float32)
    assert actual.dtype == np.float32
    np.testing.assert_allclose(actual, expected, rtol=2e-7, atol=1e-6)


def replay(env, ep, reward_key: str) -> None:
    """Replay ``ep`` through a PettingZoo parallel env and compare every recorded quantity."""
    agents = env.possible_agents
    assert len(agents) == ep["n_vehicles"]
    obs, _ = env.reset(options=reset_options(ep))
    float32_close(own_features(obs, agents), ep["initial_obs"])
    collision_step = None
    for t, command in enumerate(ep["commands"]):
        assert env.agents, f"episode ended before recorded step {t}"
        obs, rewards, terms, truncs, infos = env.step({a: np.array([c]) for a, c in zip(agents, command)})
        for key, rec in (("headway", "headways"), ("velocity", "velocities"), ("acceleration", "accelerations")):
            np.testing.assert_allclose([infos[a][key] for a in agents], ep[rec][t], rtol=0, atol=ATOL,
                                       err_msg=f"{key} at step {t}")
        np.testing.assert_allclose([rewards[a] for a in agents], ep[reward_key][t], rtol=0, atol=ATOL,
                                   err_msg=f"{reward_key} at step {t}")
        float32_close(own_features(obs, agents), ep["obs"][t])
        if any(terms.values()):
            assert all(terms.values()) and all(infos[a]["collision"] for a in agents)
            collision_step = t
        if t < len(ep["commands"]) - 1:
            assert not any(terms.values()) and not any(truncs.values())
    assert collision_step == ep["collision_step"]
    if collision_step is None:  # the recording ran to the horizon
        assert all(truncs.values()) and len(ep["commands"]) == env.unwrapped.config.preset.horizon
    assert env.agents == []


def make_env(ep, shaping: bool, how: str):
    kwargs = dict(preset="chu2020", scenario=ep["scenario"], n_vehicles=ep["n_vehicles"], reward_shaping=shaping)
    if how == "factory":
        return parallel_env(**kwargs)
    if how == "factory-delay0":
        return parallel_env(delay=0.0, sensor_delay=0.0, comm_delay=0.0, **kwargs)
    if how == "base":
        return CACCParallelEnv(resolve_config(**kwargs))
    if how == "ActionDelay0":
        return ActionDelay(CACCParallelEnv(resolve_config(**kwargs)), delay=0.0)
    raise AssertionError(how)


@pytest.mark.parametrize("how, shaping", [("factory", True), ("factory", False), ("factory-delay0", True),
                                          ("base", False), ("ActionDelay0", True)],
                         ids=["factory-train", "factory-eval", "factory-delay0-train", "base-eval",
                              "ActionDelay0-train"])
def test_parallel_env_replays_reference(episode, shaping, how):
    env = make_env(episode, shaping, how)
    replay(env, episode, "rewards_train" if shaping else "rewards_eval")


def test_reference_covers_both_scenarios_and_collisions(reference):
    assert len(reference) == 5
    assert {e["scenario"] for e in reference} == {"catchup", "slowdown"}
    assert any(e["collision_step"] is not None for e in reference)
    assert any(e["collision_step"] is None for e in reference)
    for e in reference:
        assert e["preset"] == "chu2020"
        assert len(e["leader_velocities"]) == 601
        assert len(e["commands"]) == len(e["headways"]) == len(e["obs"]) == len(e["rewards_eval"])


def test_replay_reset_twice_is_identical(reference):
    """Replaying twice through the same env object (state fully reset by options) gives the same."""
    ep = reference[0]
    env = parallel_env(preset="chu2020", scenario=ep["scenario"], n_vehicles=ep["n_vehicles"])
    replay(env, ep, "rewards_train")
    replay(env, ep, "rewards_train")


# -- the batched VecEnv ---------------------------------------------------------------------

def vec_replay(episodes: list[dict], shaping: bool, n_copies: int = 1) -> None:
    """Replay ``episodes`` (all with the same N) in one VecEnv, platoon ``p`` ← ``episodes[p % len]``."""
    n = episodes[0]["n_vehicles"]
    plan = [episodes[p % len(episodes)] for p in range(len(episodes) * n_copies)]
    n_platoons = len(plan)
    env = make_vec_env(n_platoons=n_platoons, seed=0, preset="chu2020", scenario=plan[0]["scenario"],
                       n_vehicles=n, reward_shaping=shaping)
    assert env.num_envs == n_platoons * n
    # One options dict per slot; slot p * N + i belongs to platoon p.
    env.set_options([reset_options(plan[s // n]) for s in range(env.num_envs)])
    obs = env.reset()
    assert obs.shape == (env.num_envs, env.observation_space.shape[0]) and obs.dtype == np.float32
    for p, ep in enumerate(plan):
        float32_close(obs[p * n : (p + 1) * n, :5], ep["initial_obs"])
    reward_key = "rewards_train" if shaping else "rewards_eval"
    ended = [False] * n_platoons
    horizon = max(len(ep["commands"]) for ep in plan)
    for t in range(horizon):
        # Platoons whose recording has ended get a zero command; they have reset and are ignored.
        actions = np.zeros((env.num_envs, 1))
        for p, ep in enumerate(plan):
            if not ended[p]:
                actions[p * n : (p + 1) * n, 0] = ep["commands"][t]
        obs, rewards, dones, infos = env.step(actions)
        assert rewards.dtype == np.float32 and dones.shape == (env.num_envs,)
        for p, ep in enumerate(plan):
            if ended[p]:
                continue
            sl = slice(p * n, (p + 1) * n)
            for key, rec in (("headway", "headways"), ("velocity", "velocities"),
                             ("acceleration", "accelerations")):
                np.testing.assert_allclose(env.last_info[key][p], ep[rec][t], rtol=0, atol=ATOL,
                                           err_msg=f"platoon {p} {key} at step {t}")
            np.testing.assert_allclose(env.last_info["reward"][p], ep[reward_key][t], rtol=0, atol=ATOL,
                                       err_msg=f"platoon {p} reward at step {t}")
            # SB3 VecEnvs return float32 rewards: exactly the float32 rounding of the recorded value.
            np.testing.assert_array_equal(rewards[sl], np.asarray(ep[reward_key][t]).astype(np.float32))
            last = t == len(ep["commands"]) - 1
            assert bool(env.last_info["collision"][p]) == (t == ep["collision_step"])
            assert list(dones[sl]) == [last] * n, f"platoon {p} done flags at step {t}"
            if last:
                final = np.array([infos[s]["terminal_observation"] for s in range(sl.start, sl.stop)])
                float32_close(final[:, :5], ep["obs"][t])
                for s in range(sl.start, sl.stop):
                    assert infos[s]["TimeLimit.truncated"] == (ep["collision_step"] is None)
                    assert infos[s]["episode"]["l"] == len(ep["commands"])
                    np.testing.assert_allclose(infos[s]["episode"]["r"],
                                               sum(r[s - sl.start] for r in ep[reward_key]), rtol=1e-12)
                ended[p] = True
            else:
                float32_close(obs[sl, :5], ep["obs"][t])
    assert all(ended)


@pytest.mark.parametrize("shaping", [True, False], ids=["train", "eval"])
def test_vec_env_one_platoon_replays_reference(episode, shaping):
    vec_replay([episode], shaping)


@pytest.mark.parametrize("shaping", [True, False], ids=["train", "eval"])
def test_vec_env_several_platoons_replay_reference(reference, shaping):
    """The three 8-vehicle episodes side by side (twice each): per-platoon options, independent ends."""
    eight = [e for e in reference if e["n_vehicles"] == 8]
    assert len(eight) == 3
    vec_replay(eight, shaping, n_copies=2)


def test_vec_env_same_options_for_every_platoon(episode):
    """``set_options(dict)`` (one dict for every slot) replays the episode in every platoon."""
    ep = episode
    n = ep["n_vehicles"]
    env = make_vec_env(n_platoons=3, seed=1, preset="chu2020", scenario=ep["scenario"], n_vehicles=n,
                       reward_shaping=False)
    env.set_options(reset_options(ep))
    env.reset()
    for t, command in enumerate(ep["commands"]):
        env.step(np.tile(np.asarray(command), 3)[:, None])
        for p in range(3):
            np.testing.assert_allclose(env.last_info["headway"][p], ep["headways"][t], rtol=0, atol=ATOL)
            np.testing.assert_allclose(env.last_info["velocity"][p], ep["velocities"][t], rtol=0, atol=ATOL)
