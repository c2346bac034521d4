"""The PettingZoo parallel env (docs/spec.md §1-6): API checkers, seeding, pickling, scenarios, tokens."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from conftest import assert_traces_equal, constant_actions, random_actions, rollout
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec

from sb3_cacc.envs import CACCParallelEnv, TokenBox, cacc_platoon_v0, parallel_env, resolve_config, token_layout
from sb3_cacc.envs.config import PRESETS

SETTINGS = [
    dict(preset="chu2020", scenario="catchup", n_vehicles=8),
    dict(preset="chu2020", scenario="slowdown", n_vehicles=3),
    dict(preset="liu2024", scenario="catchup", n_vehicles=5, delay=0.0),
    dict(preset="liu2024", scenario="slowdown", n_vehicles=1, delay=0.0),
    dict(preset="liu2024", scenario="catchup", n_vehicles=4, delay=0.0, comm_range=2),
    dict(preset="liu2024", scenario="catchup", n_vehicles=2, delay=0.0, comm_range=0),
]
IDS = ["-".join(f"{v}" for v in s.values()) for s in SETTINGS]


@pytest.mark.parametrize("kwargs", SETTINGS, ids=IDS)
def test_parallel_api(kwargs):
    parallel_api_test(parallel_env(**kwargs), num_cycles=50)


@pytest.mark.parametrize("kwargs", SETTINGS, ids=IDS)
def test_aec_api(kwargs):
    api_test(parallel_to_aec(parallel_env(**kwargs)), num_cycles=30)


def test_versioned_module():
    api_test(cacc_platoon_v0.env(preset="chu2020", n_vehicles=3), num_cycles=20)
    parallel_api_test(cacc_platoon_v0.parallel_env(preset="chu2020", n_vehicles=3), num_cycles=20)


def test_raw_env_is_the_unwrapped_class():
    """PettingZoo's convention: ``raw_env`` is the unwrapped ParallelEnv class, ``env()`` and
    ``parallel_env()`` the wrapped envs; ``raw_env`` takes ``parallel_env``'s keywords (as before
    issue 28, when it was ``parallel_env``) and warns about the wrappers it leaves out."""
    import warnings

    from sb3_cacc.wrappers import ActionDelay, OVMFilter

    raw_env = cacc_platoon_v0.raw_env
    assert raw_env is CACCParallelEnv
    plain = dict(preset="chu2020", n_vehicles=3)  # no delay, no filter: no wrapper either way
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        raw = raw_env(**plain)
    parallel_api_test(raw, num_cycles=20)
    parallel = cacc_platoon_v0.parallel_env(**plain)
    assert type(parallel) is CACCParallelEnv
    assert_traces_equal(rollout(raw, random_actions(raw, 1), 40, seed=3),
                        rollout(parallel, random_actions(parallel, 1), 40, seed=3))

    asked = dict(n_vehicles=3, delay=0.3, ovm_filter=True)
    wrapped = cacc_platoon_v0.parallel_env(**asked)
    assert type(wrapped) is OVMFilter and type(wrapped.env) is ActionDelay
    assert isinstance(wrapped.unwrapped, raw_env) and isinstance(cacc_platoon_v0.env(**asked).unwrapped, raw_env)
    with pytest.warns(UserWarning, match=r"without wrappers: the stages action_delay, ovm_filter .* are left out"):
        raw = raw_env(**asked)
    assert raw.config == wrapped.unwrapped.config and raw.action_space("cav_0").shape == (1,)
    assert raw_env(resolve_config(**asked)).config == raw.config  # from a config: no warning
    with pytest.raises(TypeError, match="a config or keywords, not both"):
        raw_env(resolve_config(**asked), n_vehicles=3)


@pytest.mark.parametrize("kwargs", SETTINGS[:4], ids=IDS[:4])
def test_multi_step_seed(kwargs):
    """Equal seeds: identical trajectories over several episodes; different seeds: different ones."""
    def trace(seed):
        env = parallel_env(**kwargs, horizon=40)
        return rollout(env, random_actions(env, 7), 100, seed=seed)

    a, b = trace(3), trace(3)
    assert_traces_equal(a, b)
    c = trace(4)
    with pytest.raises(AssertionError):
        assert_traces_equal(a, c)


def test_reseeding_the_same_env_replays():
    env = parallel_env(preset="liu2024", scenario="slowdown", n_vehicles=4, delay=0.0)
    a = rollout(env, random_actions(env, 1), 30, seed=11)
    rollout(env, random_actions(env, 2), 17, seed=99)  # something else in between
    b = rollout(env, random_actions(env, 1), 30, seed=11)
    assert_traces_equal(a, b)


def test_unseeded_resets_differ():
    env = parallel_env(preset="chu2020", scenario="catchup", n_vehicles=3)
    first = [env.reset()[0]["cav_0"][3] for _ in range(5)]
    assert len(set(first)) == 5


@pytest.mark.parametrize("kwargs", SETTINGS[:3], ids=IDS[:3])
def test_pickle_round_trip(kwargs):
    env = parallel_env(**kwargs)
    env.reset(seed=5)
    act = random_actions(env, 0)
    for t in range(7):
        env.step(act(t, None))
    clone = pickle.loads(pickle.dumps(env))
    a = rollout_from_here(env, random_actions(env, 3), 60)
    b = rollout_from_here(clone, random_actions(clone, 3), 60)
    assert_traces_equal(a, b)


def rollout_from_here(env, fn, n):
    out = []
    for t in range(n):
        step = env.step(fn(t, None))
        out.append(step)
        if not env.agents:
            out.append(env.reset())
    return out


def test_agents_spaces_and_state():
    env = parallel_env(preset="chu2020", n_vehicles=4)
    assert env.possible_agents == ["cav_0", "cav_1", "cav_2", "cav_3"]
    obs, infos = env.reset(seed=0)
    assert env.agents == env.possible_agents and set(infos) == set(env.agents)
    space = env.observation_space("cav_0")
    assert isinstance(space, TokenBox) and space is env.observation_space("cav_3")
    assert env.action_space("cav_0") is env.action_space("cav_1")
    n_tokens, token_dim, presence = token_layout(space)
    assert (n_tokens, token_dim, presence) == (3, 6, 5)
    assert space.columns == ("v_state", "vdiff", "vhdiff", "h_state", "u_state", "present")
    assert space.layout()["columns"] == list(space.columns)
    p = PRESETS["chu2020"]
    np.testing.assert_array_equal(env.action_space("cav_0").low, [p.u_min])
    np.testing.assert_array_equal(env.action_space("cav_0").high, [p.u_max])
    for a in env.agents:
        assert obs[a].shape == space.shape and obs[a].dtype == np.float32 and space.contains(obs[a])
    state = env.state()
    assert env.state_space.contains(state) and state.shape == (4 * 5,)
    np.testing.assert_array_equal(state.reshape(4, 5), np.array([obs[a][:5] for a in env.agents]))


def test_render_ansi():
    env = parallel_env(preset="chu2020", n_vehicles=2, render_mode="ansi")
    env.reset(seed=0)
    text = env.render()
    assert text.startswith("t=  0") and "gaps" in text
    assert parallel_env(preset="chu2020", n_vehicles=2).render() is None


# -- scenarios (docs/spec.md §4) -------------------------------------------------------------------

def base_state(env):
    b = env.unwrapped.pipeline.base
    return b.h[0].copy(), b.v[0].copy(), b.leader[0].copy()


@pytest.mark.parametrize("preset", ["liu2024", "chu2020"])
def test_catchup_initial_state(preset):
    p = PRESETS[preset]
    env = parallel_env(preset=preset, scenario="catchup", n_vehicles=5, delay=0.0)
    firsts = []
    for seed in range(30):
        env.reset(seed=seed)
        h, v, leader = base_state(env)
        low, high = p.catchup_gap_factor
        assert low * p.h_star <= h[0] <= high * p.h_star
        np.testing.assert_array_equal(h[1:], p.h_star)
        np.testing.assert_array_equal(v, p.v_star)
        np.testing.assert_array_equal(leader, p.v_star)
        firsts.append(h[0])
    assert len(set(firsts)) == 30


@pytest.mark.parametrize("preset", ["liu2024", "chu2020"])
def test_slowdown_initial_state_and_leader(preset):
    p = PRESETS[preset]
    env = parallel_env(preset=preset, scenario="slowdown", n_vehicles=3, delay=0.0)
    above = False
    for seed in range(40):
        env.reset(seed=seed)
        h, v, leader = base_state(env)
        np.testing.assert_array_equal(h, p.h_star)
        assert np.all(v == v[0]) and 1.5 * p.v_star <= v[0] <= 2.5 * p.v_star
        above |= v[0] > p.v_max  # kept as drawn; the first step clips them
        assert leader.shape == (p.horizon + 1,)
        np.testing.assert_array_equal(leader[:300], np.linspace(v[0], p.v_star, 300))
        np.testing.assert_array_equal(leader[300:], p.v_star)
    assert above
    env.reset(seed=0, options={"velocities": [35.0, 34.0, 33.0], "leader_velocities": [35.0] * 601})
    _, _, _, _, infos = env.step({a: np.array([0.0]) for a in env.agents})
    assert [infos[a]["velocity"] for a in env.possible_agents] == [p.v_max] * 3


def test_partial_reset_options():
    """Any subset of the options; the rest comes from the scenario."""
    p = PRESETS["chu2020"]
    env = parallel_env(preset="chu2020", scenario="catchup", n_vehicles=3)
    env.reset(seed=1, options={"headways": [30.0, 25.0, 21.0]})
    h, v, leader = base_state(env)
    np.testing.assert_array_equal(h, [30.0, 25.0, 21.0])
    np.testing.assert_array_equal(v, p.v_star)
    env.reset(seed=1, options={"velocities": [10.0, 11.0, 12.0]})
    h, v, _ = base_state(env)
    assert p.catchup_gap_factor[0] * p.h_star <= h[0] <= p.catchup_gap_factor[1] * p.h_star
    np.testing.assert_array_equal(v, [10.0, 11.0, 12.0])
    env.reset(seed=1, options=None)
    env.reset(seed=1, options={})


# -- episode end (docs/spec.md §5) -----------------------------------------------------------------

def test_truncation_at_horizon():
    env = parallel_env(preset="chu2020", n_vehicles=3, horizon=25)
    env.reset(seed=0, options={"headways": [20.0] * 3, "velocities": [15.0] * 3})
    for t in range(25):
        _, _, term, trunc, _ = env.step({a: np.array([0.0]) for a in env.agents})
        assert not any(term.values())
        assert all(trunc.values()) == (t == 24)
    assert env.agents == []
    with pytest.raises(ValueError, match="reset"):
        env.step({a: np.array([0.0]) for a in env.possible_agents})


def test_collision_terminates_with_penalty_for_everyone():
    p = PRESETS["liu2024"]
    env = parallel_env(preset="liu2024", n_vehicles=3, delay=0.0)
    env.reset(options={"headways": [20.0, 1.2, 20.0], "velocities": [15.0, 20.0, 15.0]})
    _, rewards, term, trunc, infos = env.step({a: np.array([0.0]) for a in env.agents})
    assert all(term.values()) and not any(trunc.values())
    assert all(infos[a]["collision"] for a in infos)
    assert set(rewards.values()) == {p.collision_penalty} == {-1000.0 / 15.0}
    assert env.agents == []


# -- observation tokens (docs/spec.md §6) ---------------------------------------------------------

def my_features(h, v, u, v_lead, p):
    vo = np.where(h <= p.h_s, 0.0, np.where(h >= p.h_g, p.v_max,
                  p.v_max / 2 * (1 - np.cos(np.pi * (h - p.h_s) / (p.h_g - p.h_s)))))
    return np.stack([(v - p.v_star) / p.v_star, np.clip((v_lead - v) / 5, -2, 2), np.clip((vo - v) / 5, -2, 2),
                     (h + (v_lead - v) * p.dt - p.h_star) / p.h_star, u / p.u_max], axis=-1)


@pytest.mark.parametrize("comm_range", [0, 1, 2, 3])
@pytest.mark.parametrize("n", [1, 2, 5])
def test_token_layout_against_independent_features(n, comm_range):
    """Own token, then predecessors nearest first, then followers; absent ones are zero tokens, flag 0."""
    p = PRESETS["liu2024"]
    env = parallel_env(preset="liu2024", n_vehicles=n, delay=0.0, comm_range=comm_range)
    n_tok = 1 + 2 * comm_range
    rng = np.random.default_rng(n * 10 + comm_range)
    env.reset(seed=0, options={"headways": rng.uniform(3, 40, n), "velocities": rng.uniform(0, 30, n)})
    leader = env.unwrapped.pipeline.base.leader[0]
    for t in range(4):
        obs, _, _, _, infos = env.step({a: rng.uniform(-3, 3, 1) for a in env.agents})
        h = np.array([infos[a]["headway"] for a in env.possible_agents])
        v = np.array([infos[a]["velocity"] for a in env.possible_agents])
        u = np.array([infos[a]["acceleration"] for a in env.possible_agents])
        feats = my_features(h, v, u, np.concatenate([[leader[t + 1]], v[:-1]]), p)
        offsets = [0] + [-k for k in range(1, comm_range + 1)] + list(range(1, comm_range + 1))
        for i, a in enumerate(env.possible_agents):
            tokens = obs[a].reshape(n_tok, 6)
            for j, k in enumerate(offsets):
                if 0 <= i + k < n:
                    np.testing.assert_allclose(tokens[j, :5], feats[i + k].astype(np.float32), rtol=1e-6, atol=1e-6)
                    assert tokens[j, 5] == 1.0
                else:
                    np.testing.assert_array_equal(tokens[j], 0.0)
        if not env.agents:
            break


def test_reset_observation_has_zero_acceleration():
    env = parallel_env(preset="chu2020", n_vehicles=3)
    env.reset(seed=0)
    env.step({a: np.array([1.0]) for a in env.agents})
    obs, _ = env.reset(seed=0)
    assert all(obs[a][4] == 0.0 for a in obs)


def test_base_env_ignores_delays_and_filter():
    """``CACCParallelEnv`` is the undelayed env whatever the config says; the factory adds wrappers."""
    cfg = resolve_config("catchup", 3, "liu2024", delay=0.5, ovm_filter=True)
    env = CACCParallelEnv(cfg)
    assert env.action_space("cav_0").shape == (1,) and env.observation_space("cav_0").token_dim == 6
    wrapped = parallel_env(preset="liu2024", n_vehicles=3, delay=0.5, ovm_filter=True)
    assert wrapped.action_space("cav_0").shape == (3,)
    assert wrapped.observation_space("cav_0").token_dim == 6 + 5


def test_dict_actions_accept_scalars_and_float32():
    env = parallel_env(preset="chu2020", n_vehicles=2)
    env.reset(seed=0)
    a = env.step({"cav_0": 0.5, "cav_1": np.float32(0.5)})
    env.reset(seed=0)
    b = env.step({"cav_0": np.array([0.5]), "cav_1": [0.5]})
    assert a[1] == b[1]


def test_constant_action_helper_covers_all_agents():
    env = parallel_env(preset="chu2020", n_vehicles=2)
    trace = rollout(env, constant_actions(env, 0.1), 5, seed=0)
    assert len(trace) == 6


@pytest.mark.parametrize("kwargs", [dict(preset="chu2020", delay=0.0), dict(preset="liu2024", ovm_filter=True)])
def test_reset_infos_carry_the_initial_state(kwargs):
    """reset() infos: each agent's initial headway, velocity and acceleration (0), to draw from t = 0."""
    env = parallel_env(scenario="slowdown", n_vehicles=3, **kwargs)
    _, infos = env.reset(seed=4, options={"headways": [21.0, 22.0, 23.0]})
    base = env.unwrapped.pipeline.base
    assert [infos[a]["headway"] for a in env.agents] == [21.0, 22.0, 23.0]
    assert [infos[a]["velocity"] for a in env.agents] == base.v[0].tolist()
    assert all(infos[a]["acceleration"] == 0.0 for a in env.agents)


INFO_SETTINGS = [dict(delay=0.0), dict(delay=0.5, ovm_filter=True), dict(delay=0.5, gain_action=True),
                 dict(delay=0.3, ovm_filter=True, max_delay=1.0, sensor_delay=0.2)]


@pytest.mark.parametrize("kwargs", INFO_SETTINGS, ids=["plain", "filter", "gains", "max_delay"])
def test_reset_infos_have_every_step_key_all_numeric(kwargs):
    """Clients that build their info specs from reset() (TorchRL's PettingZooWrapper) need every key
    step() reports, with a value of the same numeric kind (issue 29)."""
    env = parallel_env(n_vehicles=3, **kwargs)
    _, reset_infos = env.reset(seed=0)
    _, _, _, _, step_infos = env.step({a: env.action_space(a).sample() for a in env.agents})
    for a in env.possible_agents:
        assert set(reset_infos[a]) == set(step_infos[a])
        for key, value in step_infos[a].items():
            assert isinstance(value, (bool, int, float)), (key, value)
            assert type(reset_infos[a][key]) is type(value), key
    assert reset_infos["cav_0"]["collision"] is False and reset_infos["cav_0"]["command"] == 0.0


@pytest.mark.parametrize("kwargs", INFO_SETTINGS[:2], ids=["plain", "filter"])
def test_space_dicts(kwargs):
    """PettingZoo's ``observation_spaces`` / ``action_spaces`` dicts, on the base env and its wrappers."""
    env = parallel_env(n_vehicles=3, **kwargs)
    for e in (env, env.unwrapped):
        assert list(e.observation_spaces) == list(e.action_spaces) == env.possible_agents
        for a in env.possible_agents:
            assert e.observation_spaces[a] is e.observation_space(a)
            assert e.action_spaces[a] is e.action_space(a)
    assert env.action_spaces["cav_0"].shape == ((3,) if kwargs.get("ovm_filter") else (1,))
