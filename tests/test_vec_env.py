"""The batched SB3 VecEnv (slots platoon-major): equivalence with the PettingZoo env and its wrappers,
seeding, auto-reset, episode infos and the rest of the VecEnv interface."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize

from sb3_cacc.envs import CACCVecEnv, TokenBox, make_vec_env, parallel_env

CONFIGS = {
    "chu2020-plain": dict(preset="chu2020", scenario="catchup", n_vehicles=4),
    "liu2024-delay": dict(preset="liu2024", scenario="catchup", n_vehicles=3),
    "delay-unaware": dict(preset="liu2024", scenario="slowdown", n_vehicles=3, delay_aware=False),
    "hetero-delay-filter": dict(preset="liu2024", scenario="catchup", n_vehicles=4, delay=[0, 0.1, 0.3, 0.5],
                                ovm_filter=True),
    "delay-filter-sensor-comm": dict(preset="liu2024", scenario="slowdown", n_vehicles=4, delay=0.3,
                                     ovm_filter=True, sensor_delay=[0.1, 0.0, 0.2, 0.0],
                                     comm_delay=[0.0, 0.2, 0.1, 0.3]),
    "chu2020-filter-sensor-comm-range2": dict(preset="chu2020", scenario="catchup", n_vehicles=5, delay=0.2,
                                              ovm_filter=True, sensor_delay=0.1, comm_delay=0.2, comm_range=2,
                                              alpha_range=(0.1, 0.9), beta_range=(0.0, 0.5)),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_vec_env_matches_parallel_env_across_episode_ends(name):
    """Platoon p of a VecEnv seeded s replays ``parallel_env(...).reset(seed=s + p)``, auto-resets included."""
    kwargs = dict(CONFIGS[name], horizon=20)
    n_platoons, seed, n = 3, 100, kwargs["n_vehicles"]
    vec = make_vec_env(n_platoons=n_platoons, seed=seed, **kwargs)
    envs = [parallel_env(**kwargs) for _ in range(n_platoons)]
    assert vec.observation_space == envs[0].observation_space("cav_0")
    assert vec.action_space == envs[0].action_space("cav_0")
    obs = vec.reset()
    pz_obs = [e.reset(seed=seed + p)[0] for p, e in enumerate(envs)]
    rng = np.random.default_rng(0)
    low, high = vec.action_space.low, vec.action_space.high
    ends = 0
    for _ in range(55):  # episode ends at steps 20 and 40 (or earlier at a collision)
        for p in range(n_platoons):
            np.testing.assert_array_equal(obs[p * n : (p + 1) * n], np.array([pz_obs[p][a] for a in envs[p].agents]))
        span = high - low
        actions = rng.uniform(low - 0.3 * span, high + 0.3 * span, (vec.num_envs, len(low))).astype(np.float32)
        obs, rewards, dones, infos = vec.step(actions)
        for p, env in enumerate(envs):
            sl = slice(p * n, (p + 1) * n)
            o, r, term, trunc, inf = env.step({a: actions[p * n + i] for i, a in enumerate(env.agents)})
            agents = env.possible_agents
            r = np.array([r[a] for a in agents])
            np.testing.assert_array_equal(vec.last_info["reward"][p], r)
            np.testing.assert_array_equal(rewards[sl], r.astype(np.float32))
            for key in ("headway", "velocity", "acceleration", "command"):
                np.testing.assert_array_equal(vec.last_info[key][p], [inf[a][key] for a in agents])
            if "filter_ovm" in vec.last_info:
                assert [int(b) for b in vec.last_info["filter_ovm"][p]] == [inf[a]["filter_branch"] for a in agents]
            done = term["cav_0"] or trunc["cav_0"]
            assert list(dones[sl]) == [done] * n
            if done:
                ends += 1
                final = np.array([infos[s]["terminal_observation"] for s in range(sl.start, sl.stop)])
                np.testing.assert_array_equal(final, np.array([o[a] for a in agents]))
                assert {infos[s]["TimeLimit.truncated"] for s in range(sl.start, sl.stop)} == {trunc["cav_0"]}
                pz_obs[p] = env.reset()[0]
            else:
                assert all(info == {} for info in infos[sl])
                pz_obs[p] = o
    assert ends >= 2 * n_platoons


def test_episode_info_and_independent_resets():
    """A collision ends only its own platoon; returns/lengths are per slot, as VecMonitor reports them."""
    vec = make_vec_env(n_platoons=2, seed=0, preset="liu2024", scenario="catchup", n_vehicles=2, delay=0.0,
                       horizon=30)
    vec.set_options([{"headways": [20.0, 1.2], "velocities": [15.0, 20.0]}] * 2 + [None, None])
    vec.reset()
    obs, rewards, dones, infos = vec.step(np.zeros((4, 1)))
    first = vec.last_info["reward"].reshape(-1).copy()
    assert list(dones) == [True, True, False, False]
    for s in (0, 1):
        assert infos[s]["TimeLimit.truncated"] is False
        assert infos[s]["episode"]["l"] == 1
        assert infos[s]["episode"]["r"] == pytest.approx(-1000 / 15)
    returns = np.zeros(4)
    for _ in range(29):
        obs, rewards, dones, infos = vec.step(np.zeros((4, 1)))
        returns += vec.last_info["reward"].reshape(-1)
        assert not dones[:2].any()  # platoon 0 restarted from its own scenario draw
    assert list(dones) == [False, False, True, True]
    for s in (2, 3):
        assert infos[s]["TimeLimit.truncated"] is True and infos[s]["episode"]["l"] == 30
        assert infos[s]["episode"]["r"] == pytest.approx(returns[s] + first[s])


def test_seeding():
    def first_obs(seed):
        vec = make_vec_env(n_platoons=4, seed=None, preset="chu2020", n_vehicles=2)
        slot_seeds = vec.seed(seed)
        assert slot_seeds == [seed + p for p in range(4) for _ in range(2)]
        return vec.reset()

    np.testing.assert_array_equal(first_obs(7), first_obs(7))
    assert not np.array_equal(first_obs(7), first_obs(8))
    # platoon p with seed s is platoon 0 with seed s + p
    np.testing.assert_array_equal(first_obs(7)[2:4], first_obs(8)[0:2])
    vec = make_vec_env(n_platoons=2, seed=3, preset="chu2020", n_vehicles=2)
    a = vec.reset()
    b = vec.reset()  # no new seed: the generators go on
    assert not np.array_equal(a, b)


def test_same_seed_same_trajectories_through_make_vec_env():
    def run(seed):
        vec = make_vec_env(n_platoons=3, seed=seed, preset="liu2024", scenario="slowdown", n_vehicles=3,
                           ovm_filter=True, horizon=15)
        rng = np.random.default_rng(1)
        out = [vec.reset()]
        for _ in range(40):
            out.extend(vec.step(rng.uniform(-1, 3, (9, 3)))[:3])
        return out

    for x, y in zip(run(5), run(5)):
        np.testing.assert_array_equal(x, y)


def test_interface():
    vec = make_vec_env(n_platoons=3, seed=0, preset="liu2024", n_vehicles=4)
    assert isinstance(vec, (CACCVecEnv, VecEnv)) and vec.num_envs == 12 and vec.n_agents == 4
    assert isinstance(vec.observation_space, TokenBox)
    obs = vec.reset()
    assert obs.shape == (12,) + vec.observation_space.shape and obs.dtype == np.float32
    obs, rewards, dones, infos = vec.step(np.zeros((12, 1), dtype=np.float32))
    assert rewards.shape == (12,) and dones.shape == (12,) and len(infos) == 12
    assert len({id(i) for i in infos}) == 12  # distinct dicts
    assert vec.get_attr("n_platoons") == [3] * 12
    assert vec.get_attr("n_platoons", indices=[0, 5]) == [3, 3]
    assert vec.env_is_wrapped(VecMonitor) == [False] * 12
    assert vec.env_method("seed", 1) == [vec.seed(1)] * 12
    assert vec.get_images() == [None] * 12
    vec.close()


def test_indices_select_slots_as_sb3_says():
    """SB3's ``indices``: None = every slot, an int or ints select (negative from the end); one value
    per selected slot. Slots are one env: a write or a method call reaches all of them, so it runs
    once and a selection that leaves a slot out is refused instead of acting on every slot."""
    vec = make_vec_env(n_platoons=2, seed=0, preset="chu2020", n_vehicles=2)
    assert vec.get_attr("n_agents", indices=3) == [2]
    assert vec.get_attr("n_agents", indices=np.int64(-1)) == [2]
    assert vec.get_attr("n_agents", indices=range(1, 4)) == [2, 2, 2]
    assert vec.get_attr("n_agents", indices=[]) == []
    for bad, error in ((4, IndexError), ([0, -5], IndexError), ([0.5], TypeError), (True, TypeError)):
        with pytest.raises(error):
            vec.get_attr("n_agents", indices=bad)
    with pytest.raises(AttributeError):  # SB3's has_attr relies on it
        vec.get_attr("no_such_attribute")
    assert not vec.has_attr("no_such_attribute") and vec.has_attr("config")

    vec.set_attr("tag", "x")
    vec.set_attr("tag", "y", indices=[3, 2, 1, 0])
    assert vec.get_attr("tag", indices=[0, 3]) == ["y", "y"]
    with pytest.raises(ValueError, match=r"set_attr\('tag'\) with indices=\[0\]: the 4 slots .* are one env"):
        vec.set_attr("tag", "z", indices=[0])
    assert vec.tag == "y"

    calls = []
    vec.count = lambda *a, **k: calls.append((a, k)) or len(calls)
    assert vec.env_method("count", 1, key=2) == [1] * 4  # once for the VecEnv, its result per slot
    assert calls == [((1,), {"key": 2})]
    assert vec.env_method("count", indices=[0, 1, 2, 3, 0]) == [2] * 5
    with pytest.raises(ValueError, match=r"env_method\('reset'\) with indices=1"):
        vec.env_method("reset", indices=1)  # would reset both platoons, not slot 1 alone
    assert len(calls) == 2


def test_env_is_wrapped_answers_monitor_and_evaluate_policy_reads_the_episode_infos():
    """The slots report ``infos["episode"]`` at every episode end as SB3's Monitor does, so
    ``env_is_wrapped(Monitor)`` is true (what DummyVecEnv says of a Monitor-wrapped env, per slot)
    and ``evaluate_policy`` takes those returns without its "not wrapped with a Monitor" warning."""
    import warnings

    import gymnasium as gym
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    from sb3_cacc.wrappers import SharedPolicyVecEnv, make_supersuit_vec_env

    vec = make_vec_env(n_platoons=2, seed=0, preset="chu2020", n_vehicles=2, horizon=10)
    assert vec.env_is_wrapped(Monitor) == [True] * 4
    assert vec.env_is_wrapped(Monitor, indices=[1, 2]) == [True, True]
    assert vec.env_is_wrapped(gym.Wrapper) == [True] * 4  # as DummyVecEnv answers for Monitor(env)
    assert vec.env_is_wrapped(gym.wrappers.TimeLimit) == [False] * 4
    assert vec.env_is_wrapped(VecMonitor) == [False] * 4
    assert SharedPolicyVecEnv(vec).env_is_wrapped(Monitor) == [True] * 4
    assert make_supersuit_vec_env(n_platoons=1, seed=0, preset="chu2020", n_vehicles=2).env_is_wrapped(Monitor) \
        == [True] * 2

    class Zero:  # SB3's predict, the zero command
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros((len(obs), 1), np.float32), None

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rewards, lengths = evaluate_policy(Zero(), vec, n_eval_episodes=4, return_episode_rewards=True)
    again = make_vec_env(n_platoons=2, seed=0, preset="chu2020", n_vehicles=2, horizon=10)
    again.reset()
    returns, steps, running = np.zeros(4), np.zeros(4, dtype=int), np.ones(4, dtype=bool)
    while running.any():  # each slot's first episode, float64 rewards
        _, _, dones, _ = again.step(np.zeros((4, 1)))
        returns += np.where(running, again.last_info["reward"].reshape(-1), 0.0)
        steps += running
        running &= ~dones
    assert sorted(lengths) == sorted(steps)
    np.testing.assert_allclose(sorted(rewards), sorted(returns), rtol=1e-12)


def test_sb3_wrappers_run():
    with pytest.warns(UserWarning, match="already wrapped with a `Monitor`"):  # true: ours are overwritten
        monitored = VecMonitor(make_vec_env(n_platoons=2, seed=0, preset="liu2024", n_vehicles=2, horizon=10))
    vec = VecNormalize(monitored)
    vec.reset()
    seen = 0
    for _ in range(25):
        _, _, dones, infos = vec.step(np.zeros((4, 1)))
        seen += sum("episode" in i for i in infos)
    assert seen >= 8


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_bad_n_platoons(bad):
    with pytest.raises(ValueError, match="n_platoons"):
        make_vec_env(n_platoons=bad, preset="liu2024")


def test_reset_infos_carry_the_initial_state_also_after_an_auto_reset():
    """SB3's reset_infos: every slot's initial headway/velocity/acceleration, as parallel_env's reset infos."""
    kwargs = dict(preset="liu2024", scenario="slowdown", n_vehicles=3, horizon=8, delay=0.2)
    vec = make_vec_env(n_platoons=2, seed=7, **kwargs)
    vec.reset()
    for p in range(2):
        _, pz_infos = parallel_env(**kwargs).reset(seed=7 + p)
        assert vec.reset_infos[p * 3 : p * 3 + 3] == [pz_infos[f"cav_{i}"] for i in range(3)]
    first = list(vec.reset_infos)
    for _ in range(8):  # the horizon: both platoons reset and draw their next episode
        vec.step(np.zeros((6, 1)))
    assert vec.reset_infos != first
    np.testing.assert_array_equal([i["velocity"] for i in vec.reset_infos], vec.pipeline.base.v.reshape(-1))
    assert all(i["acceleration"] == 0.0 for i in vec.reset_infos)


@pytest.mark.parametrize("kwargs", [dict(n_vehicles=1), dict(n_vehicles=5, comm_range=2, delay=0.2),
                                    dict(n_vehicles=4, delay=0.3, sensor_delay=0.1, comm_delay=0.2)])
def test_token_gather_matches_assemble_tokens(kwargs):
    """The VecEnv's one-gather tokens are core.assemble_tokens' numbers, for all platoons or a subset."""
    from sb3_cacc.envs import core

    vec = make_vec_env(n_platoons=3, seed=1, preset="liu2024", **kwargs)
    vec.reset()
    for _ in range(4):
        vec.step(np.full((vec.num_envs, 1), 0.7, np.float32))
    pipe = vec.pipeline
    own, pub = pipe.top.own_rows(), pipe.top.published_rows()
    expected = core.assemble_tokens(own, pub, pipe.comm_range, np.float32).reshape(3, pipe.n_vehicles, -1)
    np.testing.assert_array_equal(pipe.observations(), expected)
    np.testing.assert_array_equal(pipe.observations(np.array([False, True, True])), expected[1:])


def test_gain_action_command_is_the_ovm_command_of_the_current_state_across_resets():
    """With the OVM gain action the base keeps v°(h) of the current state (float64) for the
    command and the features: every step's command must be the OVM command computed afresh from
    the state before it, also right after some platoons reset (the auto-reset's partial reset)."""
    from sb3_cacc.envs import core

    env = make_vec_env(n_platoons=6, seed=4, n_vehicles=4, preset="chu2020", scenario="catchup", gain_action=True)
    base, p = env.pipeline.base, env.pipeline.base.preset
    rng = np.random.default_rng(0)
    env.reset()
    resets = 0
    for t in range(400):
        if t % 25 == 24:  # the stable OVM command does not crash: reset some platoons as an episode end would
            mask = rng.random(6) < 0.5
            env.pipeline.reset(mask)
            resets += int(mask.sum())
        h, v, v_lead = base.h.copy(), base.v.copy(), base.predecessor_speeds().copy()
        gains = rng.uniform(-0.2, 1.2, (env.num_envs, 2)).astype(np.float32)  # outside the range too: clipped
        env.step(gains)
        a = np.clip(gains.reshape(6, 4, 2).astype(np.float64), 0.0, 1.0)
        expected = np.clip(a[..., 0] * (core.ovm_velocity(h, p) - v) + a[..., 1] * (v_lead - v), p.u_min, p.u_max)
        np.testing.assert_array_equal(env.last_info["command"], expected)
        np.testing.assert_array_equal(base.ovm_velocity(), core.ovm_velocity(base.h, p))
    assert 0 < resets < 6 * 16
