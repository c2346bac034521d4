"""Bad input gets a ValueError that names the parameter (and the allowed values), and NaN never
enters the state."""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo import ParallelEnv

from sb3_cacc.envs import CACCParallelEnv, make_vec_env, parallel_env, resolve_config
from sb3_cacc.wrappers import ActionDelay, GymActionDelay, ObservationDelay, OVMFilter


def base(n=3, preset="liu2024"):
    return CACCParallelEnv(resolve_config("catchup", n, preset))


# -- factory keywords ------------------------------------------------------------------

@pytest.mark.parametrize("factory", [parallel_env, lambda **kw: make_vec_env(n_platoons=2, **kw)],
                         ids=["parallel_env", "make_vec_env"])
@pytest.mark.parametrize("kwargs, match", [
    (dict(scenario="stopandgo"), r"scenario='stopandgo'.*'catchup', 'slowdown'"),
    (dict(preset="chu2019"), r"preset='chu2019'.*'liu2024', 'chu2020'"),
    (dict(n_vehicles=0), r"n_vehicles.*>= 1"),
    (dict(n_vehicles=-3), r"n_vehicles.*>= 1"),
    (dict(n_vehicles=2.5), r"n_vehicles.*integer"),
    (dict(n_vehicles=True), r"n_vehicles"),
    (dict(comm_range=-1), r"comm_range.*>= 0"),
    (dict(delay=-0.1), r"delay=.*>= 0"),
    (dict(delay=float("nan")), r"delay=.*finite"),
    (dict(delay=60.0), r"delay=.*longer than the episode"),
    (dict(delay=[0.1, 0.2]), r"delay must be a number or a list of 3 numbers"),
    (dict(delay=[[0.1, 0.2, 0.3]]), r"delay must be"),
    (dict(sensor_delay=-1.0), r"sensor_delay=.*>= 0"),
    (dict(sensor_delay=[0.1] * 4), r"sensor_delay must be a number or a list of 3"),
    (dict(comm_delay=100.0), r"comm_delay=.*longer than the episode"),
    (dict(horizon=20, delay=2.5), r"delay=2.5 is longer than the episode \(2 s\)"),
    (dict(comm_delay=[0.0, -0.1, 0.0]), r"comm_delay=.*>= 0"),
    (dict(alpha_range=(1.0, 0.0)), r"alpha_range=\(1.0, 0.0\).*low <= high"),
    (dict(beta_range=(0.5, 0.1)), r"beta_range=.*low <= high"),
    (dict(alpha_range=(0.0,)), r"alpha_range must be a pair"),
    (dict(catchup_gap_factor=(4.0, 3.0)), r"catchup_gap_factor"),
    (dict(u_min=3.0), r"u_min=3.0 must not exceed u_max"),
    (dict(h_s=40.0), r"h_s < h_g"),
    (dict(horizon_steps=10), r"unknown environment parameter.*horizon_steps.*allowed:.*horizon"),
])
def test_bad_keywords(factory, kwargs, match):
    kwargs = dict(dict(n_vehicles=3), **kwargs)
    with pytest.raises(ValueError, match=match):
        factory(**kwargs)


def test_bad_render_mode_and_n_platoons():
    with pytest.raises(ValueError, match=r"render_mode='human'.*'ansi'"):
        parallel_env(render_mode="human")
    with pytest.raises(ValueError, match="n_platoons"):
        make_vec_env(n_platoons=0)


# -- reset options ---------------------------------------------------------------------

@pytest.mark.parametrize("options, match", [
    ({"headways": [20.0, 20.0]}, r"options\['headways'\] must have 3 values"),
    ({"velocities": [15.0] * 4}, r"options\['velocities'\] must have 3 values"),
    ({"leader_velocities": [15.0] * 600}, r"options\['leader_velocities'\] must have 601 values"),
    ({"headways": [[20.0] * 3]}, r"options\['headways'\] must have 3 values"),
    ({"headways": [20.0, float("nan"), 20.0]}, r"options\['headways'\] contains NaN"),
    ({"velocities": [15.0, float("inf"), 15.0]}, r"options\['velocities'\] contains NaN or inf"),
])
def test_bad_reset_options(options, match):
    env = parallel_env(preset="chu2020", n_vehicles=3)
    env.reset(seed=0)
    before = env.unwrapped.pipeline.base.h.copy()
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options=options)
    assert np.all(np.isfinite(env.unwrapped.pipeline.base.h))
    np.testing.assert_array_equal(env.unwrapped.pipeline.base.h, before)
    vec = make_vec_env(n_platoons=2, preset="chu2020", n_vehicles=3)
    vec.set_options(options)
    with pytest.raises(ValueError, match=match):
        vec.reset()


def test_unknown_reset_option_warns():
    env = parallel_env(preset="chu2020", n_vehicles=2)
    with pytest.warns(UserWarning, match="headway.*known"):
        env.reset(options={"headway": [1.0, 2.0]})


# -- actions -----------------------------------------------------------------------------

def state_of(env):
    b = env.unwrapped.pipeline.base
    return b.h.copy(), b.v.copy(), b.u.copy(), b.t.copy()


@pytest.mark.parametrize("make", [
    lambda: parallel_env(preset="chu2020", n_vehicles=3),
    lambda: parallel_env(preset="liu2024", n_vehicles=3),  # delayed
    lambda: parallel_env(preset="liu2024", n_vehicles=3, ovm_filter=True, sensor_delay=0.1),
], ids=["plain", "delay", "filter"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_nan_commands_rejected_and_state_untouched(make, bad):
    env = make()
    env.reset(seed=0)
    dim = env.action_space("cav_0").shape[0]
    good = {a: np.full(dim, 0.5, dtype=np.float32) for a in env.agents}
    env.step(good)
    before = state_of(env)
    queue_before = [s.queue.copy() for s in env.pipeline.top.stages() if hasattr(s, "queue")]
    obs_before = env.pipeline.observations().copy()
    actions = dict(good, cav_1=np.full(dim, bad, dtype=np.float32))
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(actions)
    for x, y in zip(before, state_of(env)):
        np.testing.assert_array_equal(x, y)
    for q0, s in zip(queue_before, [s for s in env.pipeline.top.stages() if hasattr(s, "queue")]):
        np.testing.assert_array_equal(q0, s.queue)
    np.testing.assert_array_equal(obs_before, env.pipeline.observations())
    obs, rewards, *_ = env.step(good)  # still usable, and finite
    assert all(np.all(np.isfinite(o)) for o in obs.values()) and all(np.isfinite(list(rewards.values())))


@pytest.mark.parametrize("bad_action, match", [
    (np.zeros(3), r"each action must have shape \(1,\)"),
    (np.zeros(0), r"each action must have shape \(1,\)"),
    ("fast", r"each action must have shape"),
])
def test_wrong_action_shape_parallel(bad_action, match):
    env = parallel_env(preset="chu2020", n_vehicles=3)
    env.reset(seed=0)
    before = state_of(env)
    actions = {a: np.zeros(1) for a in env.agents}
    actions["cav_2"] = bad_action
    with pytest.raises(ValueError, match=match):
        env.step(actions)
    for x, y in zip(before, state_of(env)):
        np.testing.assert_array_equal(x, y)


def test_wrong_action_shape_filter_env():
    env = parallel_env(preset="liu2024", n_vehicles=2, ovm_filter=True)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"each action must have shape \(3,\)"):
        env.step({a: np.zeros(1) for a in env.agents})


def test_missing_agent_and_finished_episode():
    env = parallel_env(preset="chu2020", n_vehicles=3)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"missing for agents \['cav_2'\]"):
        env.step({"cav_0": np.zeros(1), "cav_1": np.zeros(1)})
    env = parallel_env(preset="chu2020", n_vehicles=1, horizon=1)
    env.reset(seed=0)
    env.step({"cav_0": np.zeros(1)})
    with pytest.raises(ValueError, match="reset"):
        env.step({"cav_0": np.zeros(1)})


def test_vec_env_bad_actions():
    vec = make_vec_env(n_platoons=2, preset="liu2024", n_vehicles=3, ovm_filter=True)
    vec.reset()
    before = vec.pipeline.base.h.copy()
    with pytest.raises(ValueError, match=r"actions have shape \(6, 2\), expected \(6, 3\)"):
        vec.step(np.zeros((6, 2)))
    bad = np.zeros((6, 3))
    bad[4, 2] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        vec.step(bad)
    np.testing.assert_array_equal(vec.pipeline.base.h, before)
    vec.step(np.zeros((6, 3)))
    assert np.all(np.isfinite(vec.pipeline.base.h))


# -- wrappers ----------------------------------------------------------------------------

class TrivialParallelEnv(ParallelEnv):
    """A minimal non-CACC PettingZoo env."""

    metadata = {"name": "trivial_v0"}

    def __init__(self):
        self.possible_agents = ["a", "b"]
        self.agents = []

    @functools.cache  # noqa: B019 -- PettingZoo's idiom: the same space object on every call
    def observation_space(self, agent):
        return spaces.Box(-1, 1, (2,), np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent):
        return spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        return {a: np.zeros(2, np.float32) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        z = {a: np.zeros(2, np.float32) for a in self.agents}
        return z, dict.fromkeys(self.agents, 0.0), dict.fromkeys(self.agents, False), \
            dict.fromkeys(self.agents, False), {a: {} for a in self.agents}


@pytest.mark.parametrize("wrapper", [OVMFilter, ActionDelay, ObservationDelay])
def test_wrappers_reject_non_cacc_envs(wrapper):
    with pytest.raises(ValueError, match=f"{wrapper.__name__} wraps sb3_cacc platoon envs"):
        wrapper(TrivialParallelEnv())


@pytest.mark.parametrize("make, match", [
    (lambda: ActionDelay(base(), delay=-0.5), r"delay=-0.5 must be finite and >= 0"),
    (lambda: ActionDelay(base(), delay=[0.1, 0.2]), r"delay must be a number or a list of 3 numbers"),
    (lambda: ActionDelay(base(), delay=61.0), r"longer than the episode"),
    (lambda: ActionDelay(base(), steps=[1, 2]), r"delay steps must be 3 integers >= 0"),
    (lambda: ActionDelay(base(), steps=[1, -2, 0]), r"delay steps must be 3 integers >= 0"),
    (lambda: ObservationDelay(base(), sensor_delay=-0.1), r"sensor_delay=.*>= 0"),
    (lambda: ObservationDelay(base(), comm_delay=[0.1] * 5), r"comm_delay must be a number or a list of 3"),
    (lambda: ObservationDelay(base(), comm_delay=1e3), r"comm_delay=.*longer than the episode"),
    (lambda: OVMFilter(base(), alpha_range=(0.9, 0.1)), r"alpha_range=\(0.9, 0.1\).*low <= high"),
    (lambda: OVMFilter(base(), beta_range=(1.0, -1.0)), r"beta_range=.*low <= high"),
    (lambda: OVMFilter(base(), alpha_range=(0.0, float("nan"))), r"alpha_range=.*finite"),
    (lambda: ActionDelay(OVMFilter(base()), delay=0.2), r"OVMFilter\(ActionDelay\(env\)\)"),
    (lambda: OVMFilter(OVMFilter(base())), r"OVM filter needs an environment whose action is one"),
])
def test_bad_wrapper_arguments(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_gym_action_delay_bad_input():
    with pytest.raises(ValueError, match=r"steps must be an integer >= 0, got -1"):
        GymActionDelay(gym.make("Pendulum-v1"), steps=-1)
    with pytest.raises(ValueError, match=r"steps must be an integer >= 0, got 0.5"):
        GymActionDelay(gym.make("Pendulum-v1"), steps=0.5)
    with pytest.raises(ValueError, match=r"needs a Box action space"):
        GymActionDelay(gym.make("CartPole-v1"), steps=1)
