"""The optimal-control references (LQR, MPC) and the delay-compensating law's prediction."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_cacc.controllers import PredictiveController
from sb3_cacc.envs import make_vec_env
from sb3_cacc.envs.config import PRESETS
from sb3_cacc.evaluation import evaluate
from sb3_cacc.optimal_control import LQRController, MPCController, discounted_lqr, platoon_model

P = PRESETS["liu2024"]


def test_discounted_lqr_matches_the_scalar_riccati_equation_by_hand():
    # x' = a x + b u, cost q x² + r u², discount g: p = q + g a² p - (g a b p)² / (r + g b² p), a quadratic in p.
    a, b, q, r, g = 1.0, 0.5, 2.0, 1.0, 0.9
    # g b² p² + (r - g a² r - q g b²) p - q r = 0, the positive root
    A2, B2, C2 = g * b * b, r - g * a * a * r - q * g * b * b, -q * r
    p = (-B2 + np.sqrt(B2 * B2 - 4 * A2 * C2)) / (2 * A2)
    K, Pm = discounted_lqr(np.array([[a]]), np.array([[b]]), np.array([[q]]), np.array([[r]]), gamma=g)
    assert Pm[0, 0] == pytest.approx(p, rel=1e-8)
    assert K[0, 0] == pytest.approx(g * a * b * p / (r + g * b * b * p), rel=1e-8)


def test_one_vehicle_model_and_lqr_gain_by_hand():
    """N = 1, no delay: x = [h - h*, v - v*, v0 - v*], c the command; the model is the hand-written
    one, and the LQR gain solves the discounted Riccati equation with the cross term (checked
    against scipy's DARE on the √γ-scaled system)."""
    from scipy.linalg import solve_discrete_are

    dt = P.dt
    m = platoon_model(1, 0, P)
    np.testing.assert_allclose(m.A, [[1, -dt, dt], [0, 1, 0], [0, 0, 1]])
    np.testing.assert_allclose(m.B[:, 0], [-dt * dt / 2, dt, 0])
    np.testing.assert_allclose(m.D[:, 0], [dt / 2, 0, 1])
    Q, R, S = m.stage_cost()
    g = 0.99
    K, Pm = discounted_lqr(m.A, m.B, Q, R, S, g)
    ref = solve_discrete_are(np.sqrt(g) * m.A, np.sqrt(g) * m.B, Q, R, s=S)
    np.testing.assert_allclose(Pm, ref, rtol=1e-6, atol=1e-6)
    K_ref = np.linalg.solve(R + g * m.B.T @ ref @ m.B, (S + g * m.A.T @ ref @ m.B).T)
    np.testing.assert_allclose(K, K_ref, rtol=1e-6, atol=1e-8)
    assert K[0, 0] < 0 and K[0, 1] > 0  # a gap above h* speeds up (c = -K x), a speed above v* slows down


@pytest.mark.parametrize("scenario", ["catchup", "slowdown"])
def test_linear_model_predicts_the_env_exactly_without_clipping(scenario):
    n, k = 3, 2
    for seed in range(100):  # slowdown: a draw whose speeds start below v_max (the first step clips them)
        env = make_vec_env(n_platoons=2, seed=seed, scenario=scenario, n_vehicles=n, delay=k * P.dt, delay_aware=True)
        env.reset()
        if env.pipeline.base.v.max() < P.v_max - 3:
            break
    model = platoon_model(n, k, P)
    ctrl = LQRController().bind(env)
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = ctrl.state()
        c = rng.uniform(-0.5, 0.5, size=(2, n))
        base = env.pipeline.base
        d = (base.leader_speed(1) - base.leader_speed())[:, None]
        predicted = x @ model.A.T + c @ model.B.T + d @ model.D.T
        executed = x @ model.E.T + c @ model.F.T
        env.step(c.reshape(-1, 1).astype(np.float32))
        np.testing.assert_allclose(ctrl.state(), predicted, atol=1e-5)  # float32 commands
        np.testing.assert_allclose(env.last_info["acceleration"], executed, atol=1e-6)


def test_mpc_equals_lqr_when_no_constraint_is_active():
    env = make_vec_env(n_platoons=3, seed=0, scenario="catchup", n_vehicles=3, delay=0.3, delay_aware=True)
    env.reset()
    base = env.pipeline.base
    rng = np.random.default_rng(1)
    base.h = P.h_star + rng.normal(0, 0.5, base.h.shape)  # near equilibrium: the LQR command stays small
    base.v = P.v_star + rng.normal(0, 0.2, base.v.shape)
    lqr = LQRController().bind(env)
    mpc = MPCController(blocks=None, horizon=15, eps=1e-9).bind(env)
    u_lqr = lqr.commands(lqr.state())
    assert np.abs(u_lqr).max() < P.u_max
    np.testing.assert_allclose(mpc.commands(mpc.state()), u_lqr, atol=1e-5)
    assert mpc.failures == 0


def test_mpc_keeps_its_commands_in_the_bounds_and_catches_up_safely():
    r = evaluate(MPCController(), n_episodes=2, seed=0, n_platoons=2, scenario="catchup", n_vehicles=3,
                 delay_aware=True)
    assert r["collisions"] == 0
    assert r["mean_reward"] > -20  # the catch-up of a 40-60 m gap; the untuned linear law collides here
    ctrl = MPCController()
    env = make_vec_env(n_platoons=1, seed=0, scenario="catchup", n_vehicles=3, delay_aware=True)
    env.reset()
    ctrl.bind(env)
    raw = ctrl.commands(ctrl.state())
    assert raw.max() <= P.u_max + 1e-3 and raw.min() >= P.u_min - 1e-3
    assert raw[0, 0] > 1.5  # the first vehicle, 40+ m behind, accelerates near the bound


def test_mpc_preview_knows_the_leaders_deceleration():
    env = make_vec_env(n_platoons=1, seed=0, scenario="slowdown", n_vehicles=2, delay_aware=True)
    env.reset()
    d = MPCController(preview=True).bind(env)._leader_changes()
    assert d.shape == (1, sum(MPCController().blocks)) and np.all(d < 0)
    assert np.all(MPCController().bind(env)._leader_changes() == 0)


def test_references_refuse_envs_they_cannot_read():
    with pytest.raises(ValueError, match="without the OVM filter"):
        LQRController().bind(make_vec_env(n_platoons=1, n_vehicles=2, ovm_filter=True))
    with pytest.raises(RuntimeError, match="bind"):
        LQRController().predict(np.zeros((2, 10)))
    with pytest.raises(ValueError, match="horizon"):
        MPCController(blocks=None)


def test_predictive_law_predicts_the_state_its_command_will_run_in():
    """The delay-compensating law rolls the queued commands forward: its predicted gap and speeds
    equal the env's state k steps later when the queued commands are what runs (catchup: the
    leader holds its speed, as the law assumes)."""
    n, k = 4, 5
    env = make_vec_env(n_platoons=2, seed=7, scenario="catchup", n_vehicles=n, delay=k * P.dt, delay_aware=True)
    obs = env.reset()
    rng = np.random.default_rng(2)
    for _ in range(k):  # fill the queues with arbitrary commands
        obs, *_ = env.step(rng.uniform(-1, 1, size=(2 * n, 1)).astype(np.float32))
    ctrl = PredictiveController().bind(env)
    predicted = ctrl.predicted_state(ctrl._decode(obs))
    for _ in range(k):  # the queued commands run; the new ones do not matter within k steps
        env.step(np.zeros((2 * n, 1), dtype=np.float32))
    base = env.pipeline.base
    np.testing.assert_allclose(predicted.h, base.h.reshape(-1), atol=1e-3)
    np.testing.assert_allclose(predicted.v, base.v.reshape(-1), atol=1e-4)
    np.testing.assert_allclose(predicted.v_lead, base.predecessor_speeds().reshape(-1), atol=1e-4)
