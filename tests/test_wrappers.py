"""The MADA-MDP wrappers (docs/spec.md §7-8) and the generic Gymnasium action delay.

- delay 0 is bit for bit the undelayed env;
- per-vehicle action delays: the command chosen at t is applied at t + k_i, the token shows the
  k_i pending commands (oldest first, / u_max, zero padded to max k);
- sensor / V2V delays: own features from t - d_i, what vehicle j broadcasts arrives c_j late;
- the OVM filter against an independent re-implementation of docs/spec.md §8 (own OVM and reward here);
- PettingZoo API, multi-step seed and pickle tests on every wrapper combination;
- ``GymActionDelay`` through Gymnasium's and SB3's env checkers.
"""

from __future__ import annotations

import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
from conftest import assert_traces_equal, random_actions, rollout
from gymnasium.utils.env_checker import check_env as gym_check_env
from hypothesis import given, settings
from hypothesis import strategies as st
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from sb3_cacc.envs import (
    FILTER_BRANCH_NAMES,
    FILTER_BRANCH_OVM,
    FILTER_BRANCH_POLICY,
    CACCParallelEnv,
    make_vec_env,
    parallel_env,
    resolve_config,
)
from sb3_cacc.envs.config import PRESETS
from sb3_cacc.wrappers import ActionDelay, GymActionDelay, ObservationDelay, OVMFilter

finite = dict(allow_nan=False, allow_infinity=False)


def base_env(preset="liu2024", scenario="catchup", n=4, **kwargs):
    return CACCParallelEnv(resolve_config(scenario, n, preset, **kwargs))


def infos_array(infos, agents, key):
    return np.array([infos[a][key] for a in agents])


# -- delay 0 -----------------------------------------------------------------------------

@pytest.mark.slow  # 650 steps through six delay-0 views
@pytest.mark.parametrize("scenario", ["catchup", "slowdown"])
def test_delay_zero_is_bit_for_bit_undelayed(scenario):
    ref_env = base_env(scenario=scenario)
    variants = [
        parallel_env(preset="liu2024", scenario=scenario, n_vehicles=4, delay=0.0),
        parallel_env(preset="liu2024", scenario=scenario, n_vehicles=4, delay=[0, 0, 0, 0], sensor_delay=0,
                     comm_delay=0.05),  # 0.05 s < dt: zero steps
        ActionDelay(base_env(scenario=scenario), delay=0.0),
        ActionDelay(base_env(scenario=scenario), delay=0.0, delay_aware=False),
        ObservationDelay(base_env(scenario=scenario), sensor_delay=0.0, comm_delay=0.0),
        ObservationDelay(ActionDelay(base_env(scenario=scenario), delay=0.0), 0.0, 0.0),
    ]
    ref = rollout(ref_env, random_actions(ref_env, 4), 650, seed=9)  # across the horizon and a reset
    for env in variants:
        assert env.observation_space("cav_0") == ref_env.observation_space("cav_0")
        assert env.action_space("cav_0") == ref_env.action_space("cav_0")
        assert_traces_equal(rollout(env, random_actions(env, 4), 650, seed=9), ref)


# -- action delay ----------------------------------------------------------------------

def test_delay_steps_are_floor_of_seconds():
    env = parallel_env(preset="liu2024", n_vehicles=4, delay=[0, 0.1, 0.3, 0.5])
    assert env.unwrapped.config.delays.delay_steps == (0,) * 4  # the base env is undelayed
    assert env.config.delays.delay_steps == (0, 1, 3, 5)
    assert parallel_env(preset="liu2024", n_vehicles=2).config.delays.delay_steps == (5, 5)  # paper default 0.5 s
    assert parallel_env(preset="chu2020", n_vehicles=2).config.delays.delay_steps == (0, 0)
    assert parallel_env(preset="liu2024", n_vehicles=2, delay=0.29).config.delays.delay_steps == (2, 2)


@pytest.mark.parametrize("delays", [[0, 0.1, 0.3, 0.5], 0.5, [0.2, 0.0, 0.7, 0.1]])
@pytest.mark.parametrize("aware", [True, False])
def test_command_applied_k_steps_later_and_pending_in_token(delays, aware):
    p = PRESETS["liu2024"]
    n = 4
    env = ActionDelay(base_env(n=n), delay=delays, delay_aware=aware)
    k = np.array(env.config.delays.delay_steps)
    k_max = int(k.max())
    space = env.observation_space("cav_0")
    assert space.token_dim == 6 + (k_max if aware else 0)
    assert space.columns[6:] == (tuple(f"pending_{j}" for j in range(k_max)) if aware else ())
    obs, _ = env.reset(seed=0, options={"headways": [20.0] * n, "velocities": [15.0] * n})
    rng = np.random.default_rng(1)
    T = 40
    cmds = rng.uniform(0.9 * p.u_min, 0.9 * p.u_max, (T, n))
    history = np.zeros((T, n))
    agents = env.possible_agents
    for t in range(T):
        if aware:
            check_pending(obs, agents, cmds[:t], k, k_max, p.u_max, space)
        obs, _, term, _, infos = env.step({a: cmds[t, i : i + 1] for i, a in enumerate(agents)})
        assert not any(term.values())
        v = infos_array(infos, agents, "velocity")
        assert np.all((v > 1.0) & (v < p.v_max - 1.0))  # speed limits never bind here
        np.testing.assert_array_equal(infos_array(infos, agents, "command"), cmds[t])
        history[t] = infos_array(infos, agents, "acceleration")
    for i in range(n):
        np.testing.assert_array_equal(history[: k[i], i], 0.0)  # the queue starts with zero commands
        np.testing.assert_allclose(history[k[i] :, i], cmds[: T - k[i], i], rtol=0, atol=1e-9)


def check_pending(obs, agents, past, k, k_max, u_max, space):
    """Own token and neighbour tokens show each vehicle's k_i pending commands, oldest first."""
    n = len(agents)
    pending = np.zeros((n, k_max))
    for i in range(n):
        if k[i]:
            padded = np.concatenate([np.zeros((k[i], n)), past])  # zeros fill the queue at reset
            pending[i, : k[i]] = padded[-k[i] :, i] / u_max
    for i, a in enumerate(agents):
        tokens = obs[a].reshape(space.n_tokens, space.token_dim)
        np.testing.assert_allclose(tokens[0, 6:], pending[i], rtol=1e-6, atol=1e-7)
        for j, nb in ((1, i - 1), (2, i + 1)):  # predecessor, follower
            if 0 <= nb < n:
                np.testing.assert_allclose(tokens[j, 6:], pending[nb], rtol=1e-6, atol=1e-7)
            else:
                np.testing.assert_array_equal(tokens[j], 0.0)


def test_delay_unaware_has_same_dynamics_as_aware():
    aware = parallel_env(preset="liu2024", n_vehicles=3, delay=0.3)
    unaware = parallel_env(preset="liu2024", n_vehicles=3, delay=0.3, delay_aware=False)
    a = rollout(aware, random_actions(aware, 2), 60, seed=4)
    b = rollout(unaware, random_actions(unaware, 2), 60, seed=4)
    for x, y in zip(a, b):
        if x[0] == "step":
            assert x[2] == y[2] and x[5] == y[5]  # rewards, infos
            for ag in x[1]:
                np.testing.assert_array_equal(x[1][ag].reshape(3, -1)[:, :6], y[1][ag].reshape(3, 6))


# -- observation delays ----------------------------------------------------------------

def test_sensor_and_comm_delay_against_undelayed_history():
    sensor, comm = [0.1, 0.0, 0.3, 0.2], [0.0, 0.2, 0.1, 0.4]
    d, c = [1, 0, 3, 2], [0, 2, 1, 4]
    n = 4
    plain = ActionDelay(base_env(n=n), delay=0.2)
    delayed = ObservationDelay(ActionDelay(base_env(n=n), delay=0.2), sensor_delay=sensor, comm_delay=comm)
    assert delayed.config.delays.sensor_delay_steps == tuple(d) and delayed.config.delays.comm_delay_steps == tuple(c)
    width = plain.observation_space("cav_0").token_dim
    opts = {"headways": [25.0, 18.0, 22.0, 20.0], "velocities": [15.0, 16.0, 14.0, 15.5]}
    hist = [plain.reset(seed=0, options=opts)[0]]
    obs, _ = delayed.reset(seed=0, options=opts)
    rng = np.random.default_rng(0)
    agents = plain.possible_agents
    for _ in range(30):
        own = {a: hist[-1][a].reshape(3, width)[0] for a in agents}  # true own token now
        for i, a in enumerate(agents):
            tokens = obs[a].reshape(3, width)
            stale = hist[max(len(hist) - 1 - d[i], 0)][a].reshape(3, width)[0]
            np.testing.assert_array_equal(tokens[0, :5], stale[:5])  # own features from t - d_i
            np.testing.assert_array_equal(tokens[0, 5:], own[a][5:])  # flag and own pending are current
            for j, nb in ((1, i - 1), (2, i + 1)):
                if 0 <= nb < n:  # neighbour nb's broadcast arrives c_nb late (per sending vehicle)
                    sent = hist[max(len(hist) - 1 - c[nb], 0)][agents[nb]].reshape(3, width)[0]
                    np.testing.assert_array_equal(tokens[j], sent)
                else:
                    np.testing.assert_array_equal(tokens[j], 0.0)
        act = {a: rng.uniform(-1.5, 1.5, 1) for a in agents}
        o1, r1, *_ = plain.step(act)
        obs, r2, *_ = delayed.step(act)
        assert r1 == r2  # observation delays change only what the agents see
        hist.append(o1)


# -- OVM filter ------------------------------------------------------------------------

def my_ovm_velocity(h, p):
    if h <= p.h_s:
        return 0.0
    if h >= p.h_g:
        return p.v_max
    return p.v_max / 2 * (1 - math.cos(math.pi * (h - p.h_s) / (p.h_g - p.h_s)))


def my_step(h, v, vl, vl_next, c, p):
    v_next = min(max(v + min(max(c, p.u_min), p.u_max) * p.dt, 0.0), p.v_max)
    u = (v_next - v) / p.dt
    return h + 0.5 * p.dt * (vl + vl_next - v - v_next), v_next, u


def my_reward(h, v, u, p):
    return (p.w1 * (h - p.h_star) ** 2 + p.w2 * (v - p.v_star) ** 2 + p.w3 * u**2) / p.reward_divisor


def my_filter(h, v, vl, action, alpha_range, beta_range, p):
    """docs/spec.md §8 from scratch: (u*, branch, R(u') - R(û))."""
    alpha = min(max(action[0], alpha_range[0]), alpha_range[1])
    beta = min(max(action[1], beta_range[0]), beta_range[1])
    u_hat = min(max(action[2], p.u_min), p.u_max)
    u_ovm = alpha * (my_ovm_velocity(h, p) - v) + beta * (vl - v)
    r_ovm = my_reward(*my_step(h, v, vl, vl, u_ovm, p), p)
    r_hat = my_reward(*my_step(h, v, vl, vl, u_hat, p), p)
    # u* enters the queue clipped to [u_min, u_max] (docs/spec.md §8; R(u') is the same either way).
    u_ovm_clipped = min(max(u_ovm, p.u_min), p.u_max)
    return (u_ovm_clipped, "ovm", r_ovm - r_hat) if r_ovm >= r_hat else (u_hat, "policy", r_ovm - r_hat)


@st.composite
def filter_case(draw):
    preset = draw(st.sampled_from(["liu2024", "chu2020"]))
    n = draw(st.integers(1, 5))
    delay = draw(st.sampled_from([0.0, 0.1, 0.3]))
    alpha_range = draw(st.sampled_from([(0.0, 1.0), (0.2, 0.6), (0.5, 0.5)]))
    beta_range = draw(st.sampled_from([(0.0, 1.0), (0.0, 0.3)]))
    h = draw(st.lists(st.floats(2.0, 50.0, **finite), min_size=n, max_size=n))
    v = draw(st.lists(st.floats(0.0, 30.0, **finite), min_size=n, max_size=n))
    v0 = draw(st.floats(0.0, 30.0, **finite))
    steps = draw(st.integers(1, 4))
    act = st.tuples(st.floats(-0.5, 1.5, **finite), st.floats(-0.5, 1.5, **finite), st.floats(-4.0, 4.0, **finite))
    actions = draw(st.lists(st.lists(act, min_size=n, max_size=n), min_size=steps, max_size=steps))
    return preset, n, delay, alpha_range, beta_range, h, v, v0, actions


@settings(max_examples=80, deadline=None)
@given(filter_case())
def test_ovm_filter_matches_independent_rule(case):
    preset, n, delay, alpha_range, beta_range, h, v, v0, actions = case
    p = PRESETS[preset]
    env = parallel_env(preset=preset, n_vehicles=n, delay=delay, ovm_filter=True, alpha_range=alpha_range,
                       beta_range=beta_range)
    space = env.action_space("cav_0")
    np.testing.assert_array_equal(space.low, np.float32([alpha_range[0], beta_range[0], p.u_min]))
    np.testing.assert_array_equal(space.high, np.float32([alpha_range[1], beta_range[1], p.u_max]))
    k = int(math.floor(delay / p.dt + 1e-9))
    env.reset(options={"headways": h, "velocities": v, "leader_velocities": [v0] * (p.horizon + 1)})
    h, v = list(h), list(v)
    queue = [[0.0] * k for _ in range(n)]
    agents = env.possible_agents
    for step_actions in actions:
        expected = []
        for i in range(n):
            vl = v0 if i == 0 else v[i - 1]
            expected.append(my_filter(h[i], v[i], vl, step_actions[i], alpha_range, beta_range, p))
        _, _, term, _, infos = env.step({a: np.array(step_actions[i]) for i, a in enumerate(agents)})
        executed = []
        for i, a in enumerate(agents):
            u_star, branch, margin = expected[i]
            if abs(margin) > 1e-9 * max(1.0, abs(p.w1) * 1e3):  # away from a tie, the branch is determined
                assert FILTER_BRANCH_NAMES[infos[a]["filter_branch"]] == branch
                assert infos[a]["command"] == pytest.approx(u_star, abs=1e-9)
            else:
                assert infos[a]["filter_branch"] in (FILTER_BRANCH_OVM, FILTER_BRANCH_POLICY)
            queue[i].append(infos[a]["command"])  # what entered the queue ...
            executed.append(queue[i].pop(0))  # ... and what leaves it now
        v_next = []
        for i, a in enumerate(agents):
            vl, vl_next = (v0, v0) if i == 0 else (v[i - 1], None)
            _, vn, u = my_step(h[i], v[i], vl, vl, executed[i], p)
            assert infos[a]["acceleration"] == pytest.approx(u, abs=1e-9)  # the one applied this step
            assert infos[a]["velocity"] == pytest.approx(vn, abs=1e-12)
            v_next.append(vn)
        h = list(infos_array(infos, agents, "headway"))
        v = v_next
        if any(term.values()):
            break


def test_filter_branch_reported_and_extremes():
    """α = β = 0 gives u' = 0: the filter keeps 0 unless û is strictly better for the agent's own reward."""
    env = parallel_env(preset="liu2024", n_vehicles=2, delay=0.0, ovm_filter=True)
    env.reset(options={"headways": [20.0, 20.0], "velocities": [15.0, 15.0]})
    _, _, _, _, infos = env.step({a: np.array([0.0, 0.0, 2.0]) for a in env.agents})
    assert all(infos[a]["filter_branch"] == FILTER_BRANCH_OVM and infos[a]["command"] == 0.0 for a in infos)
    env.reset(options={"headways": [20.0, 20.0], "velocities": [10.0, 10.0]})  # too slow: accelerate
    _, _, _, _, infos = env.step({a: np.array([0.0, 0.0, 2.0]) for a in env.agents})
    assert all(infos[a]["filter_branch"] == FILTER_BRANCH_POLICY and infos[a]["command"] == 2.0 for a in infos)


# -- every wrapper combination through the PettingZoo checkers --------------------------

def combos():
    yield "ActionDelay", lambda: ActionDelay(base_env(n=3), delay=0.3)
    yield "ActionDelay-unaware", lambda: ActionDelay(base_env(n=3), delay=[0.1, 0.0, 0.5], delay_aware=False)
    yield "ObservationDelay", lambda: ObservationDelay(base_env(n=3), sensor_delay=0.2, comm_delay=[0.1, 0.3, 0.0])
    yield "OVMFilter", lambda: OVMFilter(base_env(n=3))
    yield "OVMFilter-ActionDelay", lambda: OVMFilter(ActionDelay(base_env(n=3), delay=0.5))
    yield "OVMFilter-ActionDelay-unaware", lambda: OVMFilter(ActionDelay(base_env(n=3), delay=0.5, delay_aware=False),
                                                             alpha_range=(0.1, 0.8), beta_range=(0.2, 0.4))
    yield "full-stack", lambda: OVMFilter(ObservationDelay(ActionDelay(base_env("chu2020", "slowdown", n=4), 0.3),
                                                           sensor_delay=0.1, comm_delay=0.2))
    yield "ActionDelay-over-ObservationDelay", lambda: ActionDelay(ObservationDelay(base_env(n=3), 0.1, 0.1), 0.2)
    yield "factory-default", lambda: parallel_env(n_vehicles=3)
    yield "factory-everything", lambda: parallel_env(n_vehicles=3, scenario="slowdown", delay=[0.5, 0.2, 0.0],
                                                     sensor_delay=0.1, comm_delay=0.3, ovm_filter=True,
                                                     delay_aware=False, comm_range=2)


COMBOS = dict(combos())


@pytest.mark.parametrize("name", list(COMBOS))
def test_wrapper_api(name):
    parallel_api_test(COMBOS[name](), num_cycles=40)
    api_test(parallel_to_aec(COMBOS[name]()), num_cycles=20)


@pytest.mark.parametrize("name", list(COMBOS))
def test_wrapper_multi_step_seed_and_pickle(name):
    def trace(env, seed):
        return rollout(env, random_actions(env, 3), 80, seed=seed)

    a, b = trace(COMBOS[name](), 21), trace(COMBOS[name](), 21)
    assert_traces_equal(a, b)
    with pytest.raises(AssertionError):
        assert_traces_equal(a, trace(COMBOS[name](), 22))
    env = COMBOS[name]()
    rollout(env, random_actions(env, 5), 13, seed=1)
    clone = pickle.loads(pickle.dumps(env))
    fn1, fn2 = random_actions(env, 6), random_actions(clone, 6)
    for t in range(40):
        x, y = env.step(fn1(t, None)), clone.step(fn2(t, None))
        assert_traces_equal([x], [y])
        if not env.agents:
            assert_traces_equal([env.reset()], [clone.reset()])


def test_wrappers_keep_unwrapped_agents_and_config():
    env = OVMFilter(ObservationDelay(ActionDelay(base_env(n=3), delay=0.3), sensor_delay=0.1))
    assert env.possible_agents == ["cav_0", "cav_1", "cav_2"]
    delays = env.config.delays
    assert env.config.ovm_filter and delays.delay_steps == (3, 3, 3) and delays.sensor_delay_steps == (1, 1, 1)
    env.reset(seed=0)
    assert env.agents == env.unwrapped.agents == env.possible_agents
    assert env.state().shape == env.state_space.shape


def test_explicit_wrappers_match_vec_env():
    """Hand-wrapped PettingZoo env ≙ VecEnv platoon p (seed s + p), across an auto-reset at horizon 20."""
    kw = dict(preset="liu2024", scenario="slowdown", n_vehicles=3, horizon=20)
    vec = make_vec_env(n_platoons=2, seed=40, delay=0.3, sensor_delay=[0.1, 0.0, 0.2], comm_delay=0.1,
                       ovm_filter=True, **kw)
    envs = [OVMFilter(ObservationDelay(ActionDelay(CACCParallelEnv(resolve_config(**kw)), delay=0.3),
                                       sensor_delay=[0.1, 0.0, 0.2], comm_delay=0.1)) for _ in range(2)]
    obs = vec.reset()
    pz = [e.reset(seed=40 + p)[0] for p, e in enumerate(envs)]
    rng = np.random.default_rng(3)
    for _ in range(45):
        for p in range(2):
            np.testing.assert_array_equal(obs[3 * p : 3 * p + 3], np.array([pz[p][a] for a in envs[p].agents]))
        actions = rng.uniform([-0.2, -0.2, -3], [1.2, 1.2, 3], (6, 3)).astype(np.float32)
        obs, rewards, dones, infos = vec.step(actions)
        for p, e in enumerate(envs):
            o, r, term, trunc, _ = e.step({a: actions[3 * p + i] for i, a in enumerate(e.agents)})
            np.testing.assert_array_equal(vec.last_info["reward"][p], [r[a] for a in e.possible_agents])
            if term["cav_0"] or trunc["cav_0"]:
                assert dones[3 * p]
                pz[p] = e.reset()[0]
            else:
                pz[p] = o


# -- foreign PettingZoo wrappers ------------------------------------------------------------

def _clip_reward(env):
    from pettingzoo.utils.wrappers import ClipRewardParallelV1

    return ClipRewardParallelV1(env, min_reward=-1.0, max_reward=1.0)  # a BaseParallelWrapper: forwards attributes


def _clip_actions(env):
    import supersuit as ss

    return ss.clip_actions_v0(env)  # SuperSuit's parallel wrapper (an AEC round trip)


FOREIGN = {"pettingzoo-ClipRewardParallelV1": _clip_reward, "supersuit-clip_actions_v0": _clip_actions}


@pytest.mark.parametrize("foreign", list(FOREIGN))
def test_foreign_wrapper_between_ours_is_refused_not_bypassed(foreign):
    """Our wrappers step the sb3_cacc stack below them, never ``env.step``: a foreign wrapper in
    between would be skipped (its ``__getattr__`` hands out the stack), so that is an error."""
    wrap = FOREIGN[foreign]
    stacks = [lambda: ActionDelay(wrap(base_env(n=3)), delay=0.3),
              lambda: OVMFilter(wrap(ActionDelay(base_env(n=3), delay=0.3))),
              lambda: ObservationDelay(wrap(OVMFilter(base_env(n=3))), sensor_delay=0.1)]
    for stack in stacks:
        with pytest.raises(ValueError, match=r"must wrap an sb3_cacc platoon env or wrapper directly, got \w+, "
                                             r"which is not sb3_cacc's: .* would be bypassed. Put other wrappers "
                                             r"outside"):
            stack()


def test_foreign_wrapper_outside_ours_is_honoured():
    """The right stack: the foreign wrappers outside; they see (and change) what ours return."""
    def ours():
        return OVMFilter(ActionDelay(base_env(n=3), delay=0.3))

    for wrap in FOREIGN.values():
        parallel_api_test(wrap(ours()), num_cycles=30)
    clipped, plain = _clip_reward(ours()), ours()
    a = rollout(clipped, random_actions(clipped, 4), 30, seed=5)
    b = rollout(plain, random_actions(plain, 4), 30, seed=5)
    rewards = [(x[2], y[2]) for x, y in zip(a, b) if x[0] == "step"]
    assert any(min(r.values()) < -1 for _, r in rewards)  # the clip has work to do
    for got, raw in rewards:
        assert got == {k: float(np.clip(v, -1.0, 1.0)) for k, v in raw.items()}
    env = _clip_actions(ours())  # out-of-bounds actions are clipped before ours see them
    env.reset(seed=0)
    high = env.action_space("cav_0").high
    _, _, _, _, infos = env.step(dict.fromkeys(env.agents, high + 5.0))
    again = ours()
    again.reset(seed=0)
    _, _, _, _, expected = again.step(dict.fromkeys(again.agents, high))
    assert infos == expected


def test_our_wrapper_with_step_overridden_is_refused():
    class Logged(ActionDelay):
        def step(self, actions):  # an outer sb3_cacc wrapper would never call it
            return super().step(actions)

    with pytest.raises(ValueError, match="OVMFilter cannot wrap Logged: it overrides step"):
        OVMFilter(Logged(base_env(n=3), delay=0.3))
    parallel_api_test(Logged(base_env(n=3), delay=0.3), num_cycles=10)  # as the outermost wrapper it runs


# -- generic Gymnasium action delay ---------------------------------------------------

@pytest.mark.parametrize("aware", [True, False])
@pytest.mark.parametrize("k", [0, 1, 3])
def test_gym_action_delay_passes_env_checkers(k, aware):
    gym_check_env(GymActionDelay(gym.make("Pendulum-v1"), steps=k, delay_aware=aware), skip_render_check=True)
    sb3_check_env(GymActionDelay(gym.make("Pendulum-v1"), steps=k, delay_aware=aware), warn=True)


@pytest.mark.parametrize("k", [0, 1, 4])
def test_gym_action_delay_executes_k_steps_later(k):
    env = GymActionDelay(gym.make("Pendulum-v1"), steps=k)
    obs, _ = env.reset(seed=0)
    env.action_space.seed(0)
    chosen = []
    for t in range(20):
        if k:
            want = np.array(chosen[-k:] if len(chosen) >= k else [[0.0]] * (k - len(chosen)) + chosen[:],
                            dtype=np.float32).reshape(k, 1)
            np.testing.assert_array_equal(obs["pending"], want)
        a = env.action_space.sample()
        chosen.append(a.tolist())
        obs, _, _, _, info = env.step(a)
        expected = chosen[t - k] if t >= k else [0.0]
        np.testing.assert_array_equal(info["executed_action"], np.float32(expected))
    assert obs["observation"].shape == (3,)


def test_gym_action_delay_matches_manual_delay():
    """Same trajectory as the bare env fed the actions k steps late."""
    k = 2
    delayed, bare = GymActionDelay(gym.make("Pendulum-v1"), steps=k, delay_aware=False), gym.make("Pendulum-v1")
    o1, _ = delayed.reset(seed=3)
    o2, _ = bare.reset(seed=3)
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-2, 2, 1).astype(np.float32) for _ in range(15)]
    for t, a in enumerate(acts):
        o1, r1, *_ = delayed.step(a)
        o2, r2, *_ = bare.step(acts[t - k] if t >= k else np.zeros(1, np.float32))
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2
