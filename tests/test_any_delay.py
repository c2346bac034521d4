"""One policy for any platoon and any delay (issue 14): the padded delay layout (``max_delay``),
randomised episodes, masked agents in the critics, the delay-aware OVM filter and
``evaluate --delay`` on a ``max_delay`` model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch as th
import yaml

from conftest import PAPER_RULE
from sb3_cacc import MATD3
from sb3_cacc.cli import main
from sb3_cacc.common.torch_layers import AttentionExtractor, read_pending_layout
from sb3_cacc.envs import core, make_vec_env, parallel_env, resolve_config
from sb3_cacc.evaluation import evaluate
from sb3_cacc.loading import load_model
from sb3_cacc.matd3.executed import ExecutedCommand

pytestmark = pytest.mark.usefixtures("one_torch_thread")

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"
SHORT = dict(horizon=30)


def _rollout(env, steps: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    obs = [env.reset()]
    for _ in range(steps):
        scaled = rng.uniform(-1, 1, (env.num_envs,) + env.action_space.shape)
        low, high = env.action_space.low, env.action_space.high
        obs.append(env.step(low + 0.5 * (scaled + 1) * (high - low))[0])
    return obs


# -- the padded layout: one width for every delay up to max_delay -----------------------------

DELAYS = [dict(delay=0.0), dict(delay=0.3), dict(delay=1.0), dict(delay=[0.0, 0.4, 1.0, 0.7]),
          dict(delay=0.2, sensor_delay=[0.0, 0.5, 1.0, 0.1], comm_delay=[1.0, 0.0, 0.3, 0.2])]


@pytest.mark.parametrize("ovm_filter", [False, True])
def test_observation_width_is_the_same_for_every_delay_up_to_the_maximum(ovm_filter):
    spaces = []
    for delays in DELAYS:
        env = make_vec_env(2, seed=0, n_vehicles=4, max_delay=1.0, ovm_filter=ovm_filter, **delays, **SHORT)
        obs = _rollout(env, 12)
        assert all(o.shape == (8, env.observation_space.shape[0]) for o in obs)
        spaces.append(env.observation_space)
        pz = parallel_env(n_vehicles=4, max_delay=1.0, ovm_filter=ovm_filter, **delays, **SHORT)
        assert pz.observation_space("cav_0") == env.observation_space
        assert pz.observation_space("cav_0").columns == env.observation_space.columns
    assert all(s == spaces[0] and s.columns == spaces[0].columns for s in spaces)
    space = spaces[0]
    k = 10  # floor(1.0 / 0.1)
    assert space.token_dim == core.N_FEATURES + 1 + 2 * k + 1 and space.n_pending == k
    assert space.columns[space.pending_index] == "pending_0"
    assert space.columns[space.pending_mask_index] == "mask_pending_0" and space.columns[-1] == "age"


def test_padded_layout_reports_pending_commands_masks_and_ages():
    env = make_vec_env(1, seed=0, n_vehicles=3, max_delay=0.5, delay=[0.1, 0.3, 0.0],
                       sensor_delay=[0.2, 0.0, 0.0], comm_delay=[0.0, 0.4, 0.0], **SHORT)
    sp = env.observation_space
    env.reset()
    u = np.array([[1.0], [-1.0], [0.5]])
    obs = env.step(u)[0].reshape(3, sp.n_tokens, sp.token_dim)
    pend = slice(sp.pending_index, sp.pending_index + sp.n_pending)
    mask = slice(sp.pending_mask_index, sp.pending_mask_index + sp.n_pending)
    np.testing.assert_array_equal(obs[:, 0, mask], [[1, 0, 0, 0, 0], [1, 1, 1, 0, 0], [0, 0, 0, 0, 0]])
    # vehicle 0 (k = 1): its command is pending; vehicle 1 (k = 3): two zeros from reset, then -1
    np.testing.assert_allclose(obs[0, 0, pend], [1.0 / 2.0, 0, 0, 0, 0])
    np.testing.assert_allclose(obs[1, 0, pend], [0, 0, -1.0 / 2.0, 0, 0])
    age = sp.columns.index("age")
    np.testing.assert_allclose(obs[:, 0, age], [0.2, 0.0, 0.0], atol=1e-7)  # own tokens: sensor delay
    np.testing.assert_allclose(obs[0, 2, age], 0.4, atol=1e-7)  # vehicle 0's follower (1) publishes 0.4 s late


def test_padded_layout_keeps_the_dynamics():
    """``max_delay`` changes what agents see, not what happens: same rewards as the paper's layout."""
    for delays in (dict(delay=0.0), dict(delay=[0.2, 0.5, 0.3]), dict(delay=0.3, sensor_delay=0.2, comm_delay=0.1)):
        a = make_vec_env(3, seed=4, n_vehicles=3, ovm_filter=True, **delays, **SHORT)
        b = make_vec_env(3, seed=4, n_vehicles=3, ovm_filter=True, max_delay=0.8, **delays, **SHORT)
        a.reset(), b.reset()
        rng = np.random.default_rng(0)
        for _ in range(40):
            act = rng.uniform(a.action_space.low, a.action_space.high, (9, 3))
            ra, rb = a.step(act)[1], b.step(act)[1]
            np.testing.assert_array_equal(ra, rb)


def test_default_layout_is_unchanged():
    env = make_vec_env(1, n_vehicles=3, delay=[0.2, 0.5, 0.3])
    assert env.observation_space.columns[6:] == tuple(f"pending_{j}" for j in range(5))
    assert env.observation_space.n_pending == 0 and "n_pending" not in env.observation_space.layout()
    assert read_pending_layout(env.observation_space, env.observation_space.token_dim) is None


@pytest.mark.parametrize("kwargs, match", [
    (dict(delay=0.8, max_delay=0.5), r"0.8 s \(8 steps\) does not fit max_delay=0.5 s"),
    (dict(delay=0.2, comm_delay=0.6, max_delay=0.5), "does not fit max_delay"),
    (dict(randomize={"delay": [0, 1.0]}, max_delay=0.5), "does not fit max_delay"),
    (dict(max_delay=-1.0), "max_delay=-1.0 must be finite and >= 0"),
    (dict(randomize={"n_vehicles": [5, 3]}), r"needs 1 <= n_min <= n_max"),
    (dict(randomize={"sizes": [3, 5]}), "unknown randomize key"),
    (dict(randomize={"scenarios": ["cruise"]}), "is not known"),
    (dict(delay_aware_filter=True), "use it with ovm_filter=True"),
    (dict(randomize={"delay": [0, 0.5], "heterogeneous": 1.5}), "true, false or a fraction in"),
    (dict(randomize={"delay": [0, 0.5], "heterogeneous": "some"}), "true, false or a fraction in"),
])
def test_bad_settings_give_one_line_errors(kwargs, match):
    with pytest.raises(ValueError, match=match) as info:
        resolve_config(**kwargs)
    assert "\n" not in str(info.value)


# -- masked pending entries cannot change the policy ------------------------------------------

def test_masked_pending_entries_cannot_change_the_output():
    env = make_vec_env(4, seed=1, n_vehicles=4, max_delay=1.0, delay=[0.0, 0.3, 1.0, 0.6], ovm_filter=True, **SHORT)
    obs = np.concatenate(_rollout(env, 15))
    sp = env.observation_space
    extractor = AttentionExtractor(sp, encoder_arch=[16], attention_dim=8, n_heads=2, decoder_arch=[8])
    x = th.as_tensor(obs)
    tokens = x.reshape(-1, sp.n_tokens, sp.token_dim).clone()
    pend = tokens[..., sp.pending_index : sp.pending_index + sp.n_pending]
    invalid = tokens[..., sp.pending_mask_index : sp.pending_mask_index + sp.n_pending] < 0.5
    assert invalid.any() and (~invalid).any()
    junk = th.randn(pend.shape) * 100
    junk[0, 0, :] = float("nan")
    tokens[..., sp.pending_index : sp.pending_index + sp.n_pending] = th.where(invalid, junk, pend)
    with th.no_grad():
        before, after = extractor(x), extractor(tokens.reshape(x.shape))
    assert th.isfinite(before).all() and th.equal(before, after)
    # ... while a valid entry does change it
    valid = (~invalid).nonzero()[0]
    tokens[valid[0], valid[1], sp.pending_index + valid[2]] += 1.0
    with th.no_grad():
        assert not th.equal(before, extractor(tokens.reshape(x.shape)))


def test_extractor_takes_the_pending_layout_as_a_keyword_for_a_plain_box():
    from gymnasium import spaces

    sp = make_vec_env(1, n_vehicles=2, delay=0.0, max_delay=0.3).observation_space
    box = spaces.Box(-np.inf, np.inf, sp.shape, np.float32)
    ext = AttentionExtractor(box, n_tokens=3, pending_layout=(sp.pending_index, sp.pending_mask_index, sp.n_pending))
    assert ext.pending_layout == (6, 9, 3)
    with pytest.raises(ValueError, match="does not fit a token"):
        AttentionExtractor(box, n_tokens=3, pending_layout=(6, 7, 3))


# -- randomised episodes --------------------------------------------------------------------

RANDOM = dict(n_vehicles=[2, 5], scenarios=["catchup", "slowdown"], delay=[0.0, 0.6], sensor_delay=[0.0, 0.2],
              comm_delay=[0.0, 0.3])


def _draws(seed: int, episodes: int = 3):
    env = make_vec_env(6, seed=seed, randomize=RANDOM, ovm_filter=True, horizon=10)
    base, out = env.pipeline.base, []
    obs = env.reset()
    for _ in range(episodes):
        out.append((base.n_active.copy(), base.scenarios.copy(), {k: v.copy() for k, v in base.drawn_delays.items()},
                    base.h.copy(), obs.copy()))
        for _ in range(10):
            obs = env.step(np.zeros((env.num_envs, 3)))[0]
    return out


def test_randomised_draws_are_reproducible_from_the_seed():
    a, b, c = _draws(7), _draws(7), _draws(8)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x[0], y[0])
        np.testing.assert_array_equal(x[1], y[1])
        for k in x[2]:
            np.testing.assert_array_equal(x[2][k], y[2][k])
        np.testing.assert_array_equal(x[3], y[3])
        np.testing.assert_array_equal(x[4], y[4])
    assert any(not np.array_equal(x[0], z[0]) or not np.array_equal(x[2]["action"], z[2]["action"])
               for x, z in zip(a, c))
    sizes = np.concatenate([x[0] for x in a])
    assert sizes.min() >= 2 and sizes.max() <= 5 and len(set(sizes.tolist())) > 1
    assert {0, 1} <= set(np.concatenate([x[1] for x in a]).tolist())  # both scenarios
    delays = np.concatenate([x[2]["action"] for x in a])
    assert delays.min() >= 0 and delays.max() <= 6 and len(set(delays.ravel().tolist())) > 2  # heterogeneous


def _action_delay_draws(heterogeneous, seed: int = 0, episodes: int = 40) -> np.ndarray:
    """The drawn actuator delays (steps) of ``episodes`` episodes of 4 platoons of 6 vehicles."""
    env = make_vec_env(4, seed=seed, n_vehicles=6, horizon=12,
                       randomize=dict(delay=[0.0, 1.0], heterogeneous=heterogeneous))
    base, rows = env.pipeline.base, []
    env.reset()
    for _ in range(episodes // 4):
        rows.append(base.drawn_delays["action"].copy())
        for _ in range(12):
            env.step(np.zeros((env.num_envs, 1)))
    return np.concatenate(rows)


def test_heterogeneous_fraction_mixes_shared_and_per_vehicle_delays():
    uniform = (lambda d: (d == d[:, :1]).all(axis=1))
    assert not uniform(_action_delay_draws(True)).any()  # 6 draws in 0..10 steps: never all equal here
    assert uniform(_action_delay_draws(False)).all()
    mixed = _action_delay_draws(0.5)
    assert 0.2 < uniform(mixed).mean() < 0.8  # about half the episodes share one delay
    np.testing.assert_array_equal(mixed, _action_delay_draws(0.5))  # reproducible from the seed
    assert not np.array_equal(mixed, _action_delay_draws(0.5, seed=1))
    # 0 and 1 are False and True (the same draws, no extra one)
    np.testing.assert_array_equal(_action_delay_draws(1.0), _action_delay_draws(True))
    np.testing.assert_array_equal(_action_delay_draws(0), _action_delay_draws(False))


def test_absent_vehicles_are_masked():
    env = make_vec_env(8, seed=3, randomize=dict(n_vehicles=[2, 4]), delay=0.0, max_delay=0.2, horizon=40,
                       catchup_gap_factor=(0.0, 0.0))  # the first gap starts at 0: every platoon collides
    sp = env.observation_space
    obs = env.reset().reshape(8, 4, sp.n_tokens, sp.token_dim)
    base = env.pipeline.base
    present = base.present
    assert not present.all()
    assert np.all(obs[~present] == 0), "an absent agent observes nothing"
    last = base.n_active - 1  # the last present vehicle has no follower token
    assert np.all(obs[np.arange(8), last, 2] == 0)
    _, rewards, dones, _ = env.step(np.zeros((32, 1)))
    r = rewards.reshape(8, 4)
    assert np.all(r[~present] == 0) and np.all(r[present] < 0)
    assert "present" in env.last_info


def test_ghost_vehicles_cannot_collide():
    # the third slot accelerates into vehicle 2: a collision where it is a vehicle, none where it is absent
    env = make_vec_env(8, seed=0, randomize=dict(n_vehicles=[2, 3]), delay=0.0, horizon=60)
    env.reset()
    actions = np.tile([[0.0], [0.0], [2.0]], (8, 1))
    collided = {True: 0, False: 0}
    for _ in range(120):
        env.step(actions)
        third = env.last_info["present"][:, 2]
        for p in np.flatnonzero(env.last_info["collision"]):
            collided[bool(third[p])] += 1
    assert collided[True] > 0 and collided[False] == 0


def test_matd3_learns_on_randomised_platoons_with_masked_agents():
    env = make_vec_env(4, seed=0, randomize=dict(RANDOM, n_vehicles=[2, 4]), ovm_filter=True, horizon=20)
    model = MATD3("AttentionPolicy", env, learning_starts=40, batch_size=16, buffer_size=2000, gradient_steps=1,
                  n_steps=3, critic_action="executed", seed=0, device="cpu",
                  policy_kwargs=dict(net_arch=dict(pi=[], qf=[16]),
                                     features_extractor_kwargs=dict(encoder_arch=[8], attention_dim=8,
                                                                    decoder_arch=[8])))
    model.learn(120)
    obs = th.as_tensor(model.replay_buffer.observations[:50].reshape(50, 4, 4, -1)[:, 0])  # platoon 0
    mask = model.agent_mask(obs)
    assert mask is not None and (mask == 0).any()
    # the critic loss ignores what absent agents' Q values are
    q, target = th.randn(50, 4), th.randn(50, 4)
    moved = th.where(mask > 0, q, q + 100.0)
    assert th.equal(model._masked_mse(q, target, mask), model._masked_mse(moved, target, mask))
    full = th.as_tensor(make_vec_env(1, n_vehicles=4, max_delay=0.6).reset()).reshape(1, 4, -1)
    assert model.agent_mask(full) is None  # fixed sizes: the unmasked update
    # train()'s masks of a group of batches, one check for all: each is agent_mask of its batch
    group = th.cat([obs[:10], full.expand(10, -1, -1), obs[10:20]])
    for m, k in zip(model._step_masks(group, 3, 10), range(3)):
        expected = model.agent_mask(group[k * 10 : (k + 1) * 10])
        assert (m is None and expected is None) or th.equal(m, expected)
    assert model._step_masks(group, 3, 10)[1] is None


# -- the delay-aware OVM filter ---------------------------------------------------------------

def test_prediction_rolls_each_vehicle_and_its_predecessor_through_their_queues():
    p = resolve_config().preset
    rng = np.random.default_rng(0)
    h, v, vl = rng.uniform(5, 40, (3, 4)), rng.uniform(5, 25, (3, 4)), rng.uniform(5, 25, (3, 4))
    queue, steps = rng.uniform(-3, 3, (3, 4, 6)), rng.integers(0, 7, (3, 4))
    hp, vp, vlp = core.predict_execution_state(h, v, vl, queue, steps, p)
    held = core.predict_execution_state(h, v, vl, queue, steps, p, predecessors=False)
    for b in range(3):
        for i in range(4):
            hh, vv, ll = h[b, i], v[b, i], vl[b, i]
            hh0, vv0 = hh, vv
            for j in range(steps[b, i]):
                lead_cmd = queue[b, i - 1, j] if i > 0 and j < steps[b, i - 1] else None
                ll_next = ll if lead_cmd is None else core.speed_update(ll, lead_cmd, p)[0]
                hh, vv, _ = core.step_dynamics(hh, vv, ll, ll_next, queue[b, i, j], p)
                ll = ll_next
                hh0, vv0, _ = core.step_dynamics(hh0, vv0, vl[b, i], vl[b, i], queue[b, i, j], p)
            assert (hp[b, i], vp[b, i], vlp[b, i]) == pytest.approx((hh, vv, ll), abs=1e-12)
            assert (held[0][b, i], held[1][b, i], held[2][b, i]) == pytest.approx((hh0, vv0, vl[b, i]), abs=1e-12)


@pytest.mark.parametrize("max_delay", [None, 1.0])
def test_delay_aware_torch_filter_equals_the_env_filter(max_delay):
    config = resolve_config("slowdown", 4, ovm_filter=True, delay_aware_filter=True, delay=[0.0, 0.2, 0.5, 0.9],
                            max_delay=max_delay, alpha_range=(0.1, 0.9), beta_range=(0.0, 0.6))
    env = make_vec_env(5, seed=2, **{"scenario": "slowdown", "n_vehicles": 4, "ovm_filter": True,
                                     "delay_aware_filter": True, "delay": [0.0, 0.2, 0.5, 0.9],
                                     "max_delay": max_delay, "alpha_range": (0.1, 0.9), "beta_range": (0.0, 0.6)})
    f = ExecutedCommand(config)
    env.reset()
    rng = np.random.default_rng(0)
    branches = []
    for _ in range(60):
        scaled = rng.uniform(-1, 1, (20, 3))
        env.step(f.low + 0.5 * (scaled + 1) * (f.high - f.low))
        info = env.last_info
        u, ovm = f.branch(th.as_tensor(scaled).reshape(5, 4, 3), th.as_tensor(info["filter_state"]))
        np.testing.assert_array_equal(ovm.numpy(), info["filter_ovm"])
        np.testing.assert_allclose(u.numpy(), info["command"], rtol=0, atol=1e-12)
        branches.append(info["filter_ovm"])
    assert np.any(branches) and not np.all(branches)


def test_delay_aware_filter_uses_the_predicted_state():
    kw = dict(n_vehicles=3, ovm_filter=True, delay=[0.0, 0.3, 0.6], horizon=40)
    plain, aware = make_vec_env(2, seed=5, **kw), make_vec_env(2, seed=5, delay_aware_filter=True, **kw)
    plain.reset(), aware.reset()
    rng = np.random.default_rng(1)
    for t in range(20):
        a = rng.uniform(plain.action_space.low, plain.action_space.high, (6, 3))
        plain.step(a), aware.step(a)
        sp, sa = plain.last_info["filter_state"], aware.last_info["filter_state"]
        np.testing.assert_array_equal(sp[:, 0], sa[:, 0])  # k = 0: the current state
        if t > 1:
            assert not np.allclose(sp[:, 1:], sa[:, 1:])  # k = 3, 6: the state k steps ahead
    parallel = parallel_env(delay_aware_filter=True, **kw)
    assert parallel.unwrapped.pipeline is not None and parallel.config.delay_aware_filter


# -- models: fixed-setting models still load, max_delay models run at any delay ----------------

def test_a_model_trained_on_fixed_settings_still_loads_and_evaluates():
    path = MODELS_DIR / "damarl-catchup-n8.zip"
    if not path.is_file():
        pytest.skip("no shipped model")
    loaded = load_model(path)
    assert loaded.metadata["env_config"].get("max_delay") is None
    settings = loaded.default_settings()
    assert settings.max_delay is None and settings.randomize is None
    metrics = evaluate(loaded.policy, n_episodes=2, seed=0, n_platoons=2, **dict(settings.env_kwargs(), horizon=50))
    assert metrics["episodes"] == 2


@pytest.fixture(scope="module")
def any_delay_model(tmp_path_factory) -> Path:
    env = make_vec_env(2, seed=0, n_vehicles=3, ovm_filter=True, max_delay=0.6,
                       randomize=dict(delay=[0.0, 0.6], scenarios=["catchup", "slowdown"]), horizon=50)
    model = MATD3("AttentionPolicy", env, learning_starts=30, batch_size=16, buffer_size=1000,
                  **{**PAPER_RULE, "gradient_steps": 1}, seed=0, device="cpu",
                  policy_kwargs=dict(net_arch=dict(pi=[], qf=[16]), features_extractor_kwargs=dict(
                      encoder_arch=[8], attention_dim=8, decoder_arch=[8])))
    model.learn(60)
    path = tmp_path_factory.mktemp("any_delay") / "model.zip"
    model.save(path)
    return path


def test_max_delay_model_evaluates_at_any_delay_up_to_its_maximum(any_delay_model, capsys):
    loaded = load_model(any_delay_model)
    settings = loaded.default_settings()
    assert settings.max_delay == pytest.approx(0.6) and settings.randomize is None
    for delay in ("0", "0.3", "0.6", "0.1,0.6,0.2"):
        assert main(["evaluate", str(any_delay_model), "--delay", delay, "--episodes", "2", "--quiet",
                     "--set", "horizon=30"]) == 0, capsys.readouterr().err
    assert main(["evaluate", str(any_delay_model), "--n-vehicles", "5", "--delay", "0.4", "--episodes", "1",
                 "--set", "horizon=30", "sensor_delay=0.2", "comm_delay=0.3"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(any_delay_model), "--delay", "0.8", "--episodes", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "does not fit max_delay=0.6 s" in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_predictive_controller_reads_the_padded_layout():
    """The Smith predictor rolls each vehicle through its own k steps (the valid slots): the same
    commands with and without padding to max_delay."""
    from sb3_cacc.controllers import make_controller

    kw = dict(n_vehicles=4, delay=0.3, horizon=60, scenario="slowdown")
    results = []
    for extra in ({}, {"max_delay": 1.0}):
        env = make_vec_env(2, seed=3, **kw, **extra)
        ctrl = make_controller("predictive").bind(env)
        obs, commands = env.reset(), []
        for _ in range(40):
            action, _ = ctrl.predict(obs)
            obs = env.step(action)[0]
            commands.append(env.last_info["command"])
        results.append(np.array(commands))
    assert np.abs(results[0]).max() > 0.1
    np.testing.assert_allclose(results[0], results[1], rtol=0, atol=1e-12)


def test_universal_recipe_trains_with_a_tiny_budget():
    from sb3_cacc.run_config import load_train_config
    from sb3_cacc.model_io import resolve_n_steps
    from sb3_cacc.training import make_train_env, train

    recipe = Path(__file__).resolve().parents[1] / "scripts" / "recipes" / "damarl_universal.yaml"
    cfg = load_train_config("damarl", recipe, {
        "timesteps": 40, "n_platoons": 2, "learner.learning_starts": 20, "learner.buffer_size": 200,
        "learner.batch_size": 8, "learner.net_arch": {"pi": [], "qf": [8]}, "env.horizon": 20,
        "learner.policy_kwargs": {"features_extractor_kwargs": {"encoder_arch": [8], "attention_dim": 8,
                                                                "decoder_arch": [8]}}})
    env = make_train_env(cfg)
    assert env.n_agents == 16 and env.config.varying_size and env.config.max_delay_steps == 15
    assert resolve_n_steps("auto", env) == 11
    model = train(cfg)
    assert model.num_timesteps == 40 and model.n_agents == 16


def test_saved_max_delay_model_keeps_the_pending_layout(any_delay_model):
    loaded = load_model(any_delay_model)
    extractor = loaded.policy.policy.actor.net.features_extractor
    space = loaded.policy.observation_space
    assert extractor.pending_layout == (space.pending_index, space.pending_mask_index, 6)


def test_delay_grid_figure(tmp_path):
    from sb3_cacc.plotting import plot_delay_grid

    cells = [{"label": "universal", "scenario": s, "n_vehicles": n, "delay": d, "mean_reward": -10.0 * n - d,
              "collisions": int(d > 1.0), "episodes": 2} for s in ("catchup", "slowdown") for n in (4, 8)
             for d in (0.1, 0.5, 1.5)]
    path = plot_delay_grid(cells, tmp_path / "grid.png", title="t")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_varying_sizes_need_a_masking_learner():
    from sb3_cacc.run_config import load_train_config
    from sb3_cacc.training import make_train_env

    cfg = load_train_config("td3", None, {"env.randomize": {"n_vehicles": [2, 4]}, "n_platoons": 1})
    with pytest.raises(ValueError, match="needs a learner that masks absent agents: damarl or maddpg, not td3"):
        make_train_env(cfg)


def test_padded_parallel_env_passes_pettingzoo_api_test():
    from pettingzoo.test import parallel_api_test

    env = parallel_env(n_vehicles=3, max_delay=0.6, delay=[0.1, 0.6, 0.0], sensor_delay=0.2, comm_delay=[0, 0.3, 0.1],
                       ovm_filter=True, delay_aware_filter=True, horizon=40)
    parallel_api_test(env, num_cycles=60)
    with pytest.raises(ValueError, match="option of the batched env"):
        parallel_env(randomize={"delay": [0, 0.5]})


def test_randomize_keys_on_the_command_line():
    from sb3_cacc.run_config import load_train_config

    cfg = load_train_config("damarl", None, {"env.randomize.delay": "[0, 0.8]", "env.randomize.n_vehicles": "[3, 6]"})
    assert cfg.env.randomize == {"delay": [0, 0.8], "n_vehicles": [3, 6]}
    with pytest.raises(ValueError, match="unknown config key 'env.randomize.sizes'"):
        load_train_config("damarl", None, {"env.randomize.sizes": "[3, 6]"})


def test_train_universal_finetune_stage_config(capsys):
    """scripts/train_universal.py --finetune MODEL: the recipe, init_model and the second stage's settings."""
    import importlib.util

    from conftest import REPO

    from sb3_cacc.cli import main

    spec = importlib.util.spec_from_file_location("train_universal", REPO / "scripts" / "train_universal.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    args = module.command(["--finetune", "stage1.zip", "--seed", "1", "--show-config"])
    assert args[:3] == ["train", "--config", str(module.RECIPE)] and "init_model=stage1.zip" in args
    assert main(args) == 0
    shown = yaml.safe_load(capsys.readouterr().out)
    assert shown["init_model"] == "stage1.zip" and shown["seed"] == 1 and shown["timesteps"] == 200_000
    assert shown["env"]["randomize"]["heterogeneous"] == 0.5 and shown["env"]["randomize"]["n_vehicles"] == [3, 16]
    assert module.command(["--resume", "runs/x"]) == ["train", "--resume", "runs/x"]


def test_randomized_delay_without_max_delay_trains_and_evaluates(tmp_path):
    """Issue 29: drawn delays without ``max_delay`` pad the training observation to the longest draw;
    the periodic and final evaluations (randomize dropped) keep that width, and the run finishes."""
    from sb3_cacc.run_config import load_train_config
    from sb3_cacc.training import train

    cfg = load_train_config("damarl", None, {
        "timesteps": 40, "n_platoons": 2, "env.n_vehicles": 3, "env.horizon": 20, "learner.learning_starts": 20,
        "learner.buffer_size": 200, "learner.batch_size": 8, "learner.net_arch": {"pi": [], "qf": [8]},
        "env.randomize": {"n_vehicles": [2, 3], "delay": [0.0, 1.0]}, "eval_freq": 20, "eval_episodes": 2,
        "final_eval_episodes": 2, "checkpoint_freq": 0, "log_freq": 0,
        "learner.policy_kwargs": {"features_extractor_kwargs": {"encoder_arch": [8], "attention_dim": 8,
                                                                "decoder_arch": [8]}}})
    assert cfg.env.max_delay is None and cfg.env.scored().max_delay == pytest.approx(1.0)
    train(cfg, out_dir=tmp_path / "run")
    final = json.loads((tmp_path / "run" / "final_eval.json").read_text())
    assert final["episodes"] == 2 and final["settings"]["max_delay"] == pytest.approx(1.0)
    assert json.loads((tmp_path / "run" / "metadata.json").read_text())["status"] == "finished"
