"""Shared fixtures and helpers of the test suite.

The reference is a copy of Chu et al.'s recorded episodes (docs/spec.md §11) kept in ``tests/data`` so a
fresh clone tests on its own. It must exist: a missing reference is a failure, not a skip. It is
read on first use (by :func:`pytest_generate_tests` when a collected test asks for ``episode``,
or by the ``reference`` fixture), not when this file is imported: a missing or broken file
fails the reference tests, not the whole session.
"""

from __future__ import annotations

import functools
import gzip
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"
REFERENCE_FILE = DATA / "chu2020_trajectories.jsonl.gz"

# Tiny MATD3 / MADDPG models on a small platoon VecEnv (test_matd3, test_save_load).
TINY_MLP = dict(net_arch=[16])
TINY_ATTENTION = dict(net_arch=dict(pi=[], qf=[16]),
                      features_extractor_kwargs=dict(encoder_arch=[8], attention_dim=8, n_heads=2, decoder_arch=[8]))
TINY_ENV = dict(n_platoons=2, n_vehicles=3, horizon=30, ovm_filter=True)
PAPER_RULE = dict(learning_rate=5e-4, critic_learning_rate=2.5e-4, gradient_steps=-1, critic_action="proposal",
                  n_steps=1, reward_scale=1.0, actor_reg=0.0)
"""MATD3's keywords of the paper's update rule (``sb3_cacc/configs/damarl_paper.yaml``; the class
defaults before issue 28, which the mechanics tests were written against). The class defaults are
the damarl config's from-scratch recipe (``tests/test_defaults.py``)."""

# `--set` overrides of a tiny tuning trial (test_tuning, test_tuning_postgres).
TUNE_TINY_SET = {"env.horizon": "50", "learner.learning_starts": "100", "learner.net_arch": "[16]", "n_platoons": "4",
                 "learner.batch_size": "32", "learner.buffer_size": "2000"}


def default_signals() -> None:
    """``preexec_fn`` of a CLI subprocess that a test signals: SIGINT back to its default, so the
    child gets Python's KeyboardInterrupt even when pytest itself runs as a background job of a
    non-interactive shell (which starts it with SIGINT ignored, and children inherit that)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def script_env() -> dict[str, str]:
    """The environment of a CLI subprocess: one OpenMP thread, unbuffered output."""
    return dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")


@functools.cache
def load_reference() -> list[dict[str, Any]]:
    """The recorded episodes of Chu et al.'s environment (docs/spec.md §11), one dict per episode (read once)."""
    assert REFERENCE_FILE.is_file(), (f"reference data missing: {REFERENCE_FILE} "
                                      "(it ships with the repository in tests/data/)")
    with gzip.open(REFERENCE_FILE, "rt") as f:
        return [json.loads(line) for line in f if line.strip()]


def episode_id(ep: dict[str, Any]) -> str:
    coll = "" if ep["collision_step"] is None else f"-collision{ep['collision_step']}"
    return f"{ep['scenario']}-N{ep['n_vehicles']}-seed{ep['init_seed']}{coll}"


def reset_options(ep: dict[str, Any]) -> dict[str, list[float]]:
    """The ``reset(options=...)`` that replays an episode's initial state (docs/spec.md §4)."""
    return {"headways": ep["initial_headways"], "velocities": ep["initial_velocities"],
            "leader_velocities": ep["leader_velocities"]}


@pytest.fixture(scope="session", autouse=True)
def one_torch_thread():
    """Torch on one thread for the whole session (a 2-core machine: intra-op threads only contend,
    and training runs beside each other)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session", autouse=True)
def sb3_log_folder(tmp_path_factory: pytest.TempPathFactory):
    """One folder for SB3's default loggers (``SB3_LOGDIR``, also for the CLI's subprocesses): each
    ``learn`` of a model without a logger of its own otherwise makes a new empty
    ``/tmp/SB3-<date>`` folder, thousands in one run of the suite."""
    old = os.environ.get("SB3_LOGDIR")
    os.environ["SB3_LOGDIR"] = str(tmp_path_factory.mktemp("sb3-log"))
    yield
    if old is None:
        os.environ.pop("SB3_LOGDIR", None)
    else:
        os.environ["SB3_LOGDIR"] = old


@pytest.fixture(scope="module")
def postgres():
    """A throw-away PostgreSQL server for one test module (``pg_server.py``): skipped without the
    binaries, a failure when ``CI=true``."""
    from pg_server import PostgresUnavailable, start_server

    try:
        server = start_server()
    except PostgresUnavailable as e:
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(f"CI=true but PostgreSQL is not available: {e}")
        pytest.skip(str(e))
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="session")
def reference() -> list[dict[str, Any]]:
    """All recorded episodes."""
    return load_reference()


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    """A test that takes ``episode`` runs once per recorded episode, with the episode's id.

    The ids need the data at collection time; if it cannot be read, the test is collected once
    (id ``reference-unreadable``) and fails in the fixture with the reason.
    """
    if "episode" in metafunc.fixturenames:
        try:
            ids = [episode_id(e) for e in load_reference()]
        except (AssertionError, OSError, ValueError):
            ids = ["reference-unreadable"]
        metafunc.parametrize("episode", range(len(ids)), ids=ids, indirect=True)


@pytest.fixture
def episode(request) -> dict[str, Any]:
    """Each reference episode in turn."""
    return load_reference()[request.param]


def rollout(env, actions_fn, n_steps: int, seed: int | None = None, options=None) -> list[Any]:
    """Run a PettingZoo parallel env for up to ``n_steps`` and return everything it returned.

    ``actions_fn(t, obs)`` gives the action dict. Episode ends reset the env without a seed (the
    generator continues), so this also covers several episodes.
    """
    obs, infos = env.reset(seed=seed, options=options)
    trace: list[Any] = [("reset", obs, infos)]
    for t in range(n_steps):
        out = env.step(actions_fn(t, obs))
        trace.append(("step",) + out)
        obs = out[0]
        if not env.agents:
            obs, infos = env.reset()
            trace.append(("reset", obs, infos))
    return trace


def assert_traces_equal(a: list[Any], b: list[Any]) -> None:
    """Bit-for-bit equality of two :func:`rollout` traces (dicts of arrays and floats)."""
    assert len(a) == len(b)
    for t, (x, y) in enumerate(zip(a, b)):
        _assert_same(x, y, f"entry {t}")


def _assert_same(x: Any, y: Any, where: str) -> None:
    if isinstance(x, dict):
        assert isinstance(y, dict) and x.keys() == y.keys(), where
        for k in x:
            _assert_same(x[k], y[k], f"{where}[{k!r}]")
    elif isinstance(x, (tuple, list)):
        assert isinstance(y, (tuple, list)) and len(x) == len(y), where
        for i, (xi, yi) in enumerate(zip(x, y)):
            _assert_same(xi, yi, f"{where}[{i}]")
    elif isinstance(x, np.ndarray):
        assert isinstance(y, np.ndarray) and x.dtype == y.dtype, where
        np.testing.assert_array_equal(x, y, err_msg=where)
    else:
        assert x == y, f"{where}: {x!r} != {y!r}"


def constant_actions(env, value: float | np.ndarray):
    value = np.asarray(value, dtype=np.float32).reshape(-1)
    return lambda t, obs: {a: value.copy() for a in env.possible_agents}


def random_actions(env, seed: int):
    """Actions sampled from each agent's (seeded) action space, a bit beyond its bounds too."""
    rng = np.random.default_rng(seed)

    def fn(t, obs):
        out = {}
        for a in env.agents:
            space = env.action_space(a)
            span = space.high - space.low
            out[a] = rng.uniform(space.low - 0.2 * span, space.high + 0.2 * span).astype(np.float32)
        return out

    return fn
