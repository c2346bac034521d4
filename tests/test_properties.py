"""Property tests (hypothesis) of the platoon dynamics over random states and commands (docs/spec.md §2-5).

States enter through ``reset(options=...)``, commands (also far outside the bounds) through
``step``; every property is checked on what the env reports, step by step.
"""

from __future__ import annotations

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from sb3_cacc.envs import parallel_env
from sb3_cacc.envs.config import PRESETS
from sb3_cacc.envs.core import ovm_velocity

SETTINGS = settings(max_examples=60, deadline=None)
finite = dict(allow_nan=False, allow_infinity=False)


@st.composite
def platoon_case(draw, max_vehicles=6, max_steps=12):
    preset = draw(st.sampled_from(["liu2024", "chu2020"]))
    scenario = draw(st.sampled_from(["catchup", "slowdown"]))
    n = draw(st.integers(1, max_vehicles))
    h = draw(st.lists(st.floats(1.0, 60.0, **finite), min_size=n, max_size=n))
    v = draw(st.lists(st.floats(0.0, 30.0, **finite), min_size=n, max_size=n))
    steps = draw(st.integers(1, max_steps))
    leader = draw(st.lists(st.floats(0.0, 30.0, **finite), min_size=steps + 1, max_size=steps + 1))
    commands = draw(st.lists(st.lists(st.floats(-8.0, 8.0, **finite), min_size=n, max_size=n),
                             min_size=steps, max_size=steps))
    return preset, scenario, n, h, v, leader, commands


def run_case(case):
    """Reset to the drawn state, step the drawn commands; yield (before, after, step output) per step."""
    preset, scenario, n, h, v, leader, commands = case
    p = PRESETS[preset]
    full_leader = np.concatenate([leader, np.full(p.horizon + 1 - len(leader), leader[-1])])
    env = parallel_env(preset=preset, scenario=scenario, n_vehicles=n, delay=0.0)
    env.reset(seed=0, options={"headways": h, "velocities": v, "leader_velocities": full_leader})
    state = (np.asarray(h, dtype=float), np.asarray(v, dtype=float))
    out = []
    for t, c in enumerate(commands):
        obs, rew, term, trunc, infos = env.step({a: np.array([ci]) for a, ci in zip(env.possible_agents, c)})
        ag = env.possible_agents
        after = (np.array([infos[a]["headway"] for a in ag]), np.array([infos[a]["velocity"] for a in ag]))
        out.append(dict(t=t, before=state, after=after, u=np.array([infos[a]["acceleration"] for a in ag]),
                        command=np.asarray(c), rewards=np.array([rew[a] for a in ag]),
                        term=[term[a] for a in ag], trunc=[trunc[a] for a in ag],
                        collision=[infos[a]["collision"] for a in ag], v0=(full_leader[t], full_leader[t + 1])))
        state = after
        if not env.agents:
            break
    return p, out


@SETTINGS
@given(platoon_case())
def test_speed_within_limits(case):
    p, steps = run_case(case)
    for s in steps:
        v = s["after"][1]
        assert np.all(v >= 0.0) and np.all(v <= p.v_max)


@SETTINGS
@given(platoon_case())
def test_applied_acceleration_within_bounds(case):
    """Speeds start in [0, v_max], so the applied acceleration is the clipped command, further cut
    only where the speed limits bind; it never leaves [u_min, u_max]."""
    p, steps = run_case(case)
    eps = 1e-9
    for s in steps:
        u, c, v, v_next = s["u"], s["command"], s["before"][1], s["after"][1]
        assert np.all(u >= p.u_min - eps) and np.all(u <= p.u_max + eps)
        free = (v_next > 0.0) & (v_next < p.v_max)  # speed clip not active
        np.testing.assert_allclose(u[free], np.clip(c, p.u_min, p.u_max)[free], rtol=0, atol=1e-9)
        np.testing.assert_allclose(u, (v_next - v) / p.dt, rtol=0, atol=1e-12)


@SETTINGS
@given(platoon_case())
def test_collision_flag_and_gaps(case):
    """No collision ⇒ all gaps ≥ h_min; collision ⇒ terminated for all and -G/C for every agent."""
    p, steps = run_case(case)
    for s in steps:
        h = s["after"][0]
        if any(s["collision"]):
            assert all(s["collision"]) and all(s["term"]) and not any(s["trunc"])
            assert np.any(h < p.h_min)
            np.testing.assert_array_equal(s["rewards"], -p.collision_reward / p.reward_divisor)
        else:
            assert np.all(h >= p.h_min) and not any(s["term"])
    assert not any(any(s["collision"]) for s in steps[:-1])  # a collision ends the episode


@SETTINGS
@given(platoon_case())
def test_total_gap_conservation(case):
    """Σh changes by ½·dt·(v0[t] + v0[t+1] − v_N[t] − v_N[t+1]): the trapezoidal updates telescope."""
    p, steps = run_case(case)
    for s in steps:
        (h0, v), (h1, v1) = s["before"], s["after"]
        expected = 0.5 * p.dt * (s["v0"][0] + s["v0"][1] - v[-1] - v1[-1])
        np.testing.assert_allclose(h1.sum() - h0.sum(), expected, rtol=0, atol=1e-9)


@SETTINGS
@given(platoon_case(max_steps=3))
def test_reward_matches_formula_without_collision(case):
    preset, *_ = case
    p, steps = run_case(case)
    for s in steps:
        if any(s["collision"]):
            continue
        h, v = s["after"]
        expected = (p.w1 * (h - p.h_star) ** 2 + p.w2 * (v - p.v_star) ** 2 + p.w3 * s["u"] ** 2) / p.reward_divisor
        if p.reward_shaping:  # chu2020's default: training-only shaping on
            expected = expected - p.shaping_weight * np.minimum(h - p.shaping_headway, 0.0) ** 2
        np.testing.assert_allclose(s["rewards"], expected, rtol=1e-12, atol=1e-9)


@SETTINGS
@given(st.sampled_from(["liu2024", "chu2020"]), st.floats(-50.0, 100.0, **finite), st.floats(-50.0, 100.0, **finite))
def test_ovm_velocity_monotone(preset, h1, h2):
    p = PRESETS[preset]
    lo, hi = min(h1, h2), max(h1, h2)
    v_lo, v_hi = ovm_velocity(np.array(lo), p), ovm_velocity(np.array(hi), p)
    assert v_lo <= v_hi
    assert 0.0 <= v_lo <= p.v_max and 0.0 <= v_hi <= p.v_max


@SETTINGS
@given(st.lists(st.floats(-20.0, 80.0, **finite), min_size=2, max_size=50))
def test_ovm_velocity_monotone_on_sorted_grid(hs):
    p = PRESETS["liu2024"]
    v = ovm_velocity(np.sort(np.asarray(hs)), p)
    assert np.all(np.diff(v) >= 0.0)


def test_ovm_velocity_landmarks():
    p = PRESETS["liu2024"]
    np.testing.assert_allclose(ovm_velocity(np.array([0.0, 5.0, 20.0, 35.0, 50.0]), p), [0, 0, 15, 30, 30],
                               atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 6))
def test_random_scenario_resets_never_nan(seed, n):
    env = parallel_env(preset="liu2024", scenario="slowdown" if seed % 2 else "catchup", n_vehicles=n, delay=0.0)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(5):
        obs, rew, *_ = env.step({a: rng.uniform(-5, 5, 1) for a in env.agents})
        assume(env.agents)
        assert all(np.all(np.isfinite(o)) for o in obs.values())
        assert all(np.isfinite(r) for r in rew.values())
