"""Shared fixtures: the recorded reference episodes (``tests/data/``, in the repository).

The reference is a copy of Chu et al.'s recorded episodes (SPEC §11) kept in ``tests/data`` so a
fresh clone tests on its own. It must exist: a missing reference is a failure, not a skip.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

DATA = Path(__file__).resolve().parent / "data"
REFERENCE_FILE = DATA / "chu2020_trajectories.jsonl.gz"


def load_reference() -> list[dict[str, Any]]:
    """The recorded episodes of Chu et al.'s environment (SPEC §11), one dict per episode."""
    assert REFERENCE_FILE.is_file(), f"reference data missing: {REFERENCE_FILE} (it ships with the repository in tests/data/)"
    with gzip.open(REFERENCE_FILE, "rt") as f:
        return [json.loads(line) for line in f if line.strip()]


REFERENCE = load_reference()


def episode_id(ep: dict[str, Any]) -> str:
    coll = "" if ep["collision_step"] is None else f"-collision{ep['collision_step']}"
    return f"{ep['scenario']}-N{ep['n_vehicles']}-seed{ep['init_seed']}{coll}"


def reset_options(ep: dict[str, Any]) -> dict[str, list[float]]:
    """The ``reset(options=...)`` that replays an episode's initial state (SPEC §4)."""
    return {"headways": ep["initial_headways"], "velocities": ep["initial_velocities"],
            "leader_velocities": ep["leader_velocities"]}


@pytest.fixture(scope="module")
def one_torch_thread():
    """Torch on one thread for a module's tests (training runs beside each other on 2 cores)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def reference() -> list[dict[str, Any]]:
    return REFERENCE


@pytest.fixture(params=REFERENCE, ids=[episode_id(e) for e in REFERENCE])
def episode(request) -> dict[str, Any]:
    """Each reference episode in turn."""
    return request.param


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
