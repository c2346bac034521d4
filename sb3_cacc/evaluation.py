"""Evaluation with the paper's metrics (docs/spec.md §10), for controllers and trained models alike.

Episode ``e`` of an evaluation with ``seed=s`` is always the episode that
``parallel_env(...).reset(seed=s + e)`` draws, however many platoons run side by side, so two
policies evaluated with the same seed see the same 50 initial conditions.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .envs import make_vec_env
from .envs.config import metric_env_kwargs

METRIC_KEYS = ("episodes", "collisions", "avg_headway", "avg_velocity", "mean_reward")
LATE_SECONDS = 10.0
"""The window at the end of an episode over which ``gap_error_last10`` is measured (s)."""


def _bind(policy: Any, env: Any) -> None:
    bind = getattr(policy, "bind", None)
    if callable(bind):
        bind(env)


def _run_batch(policy, env, deterministic: bool, record: bool = False,
               progress: Callable[[float], None] | None = None) -> dict[str, Any]:
    """Run each platoon of ``env`` for exactly one episode; per-platoon sums over executed steps.

    ``progress(episodes)`` gets the episodes done since its last call: a running platoon counts
    ``1 / T`` per step, a platoon that collided the rest of its episode at once.
    """
    p, n, horizon = env.n_platoons, env.n_agents, env.config.preset.horizon
    collision_value = n * env.config.preset.collision_penalty
    active = np.ones(p, dtype=bool)
    steps = np.zeros(p, dtype=np.int64)
    reward_sum, h_sum, v_sum, u2_sum = np.zeros(p), np.zeros(p), np.zeros(p), np.zeros(p)
    min_gap = np.full(p, np.inf)
    collision_step = np.full(p, -1, dtype=np.int64)
    last_unsettled = np.full(p, -1, dtype=np.int64)
    dev_first, dev_last = np.zeros(p), np.zeros(p)
    late_start = horizon - int(round(LATE_SECONDS / env.config.preset.dt))
    gap_late = np.zeros(p)
    trace: dict[str, list[np.ndarray]] = {"headway": [], "velocity": [], "acceleration": [], "command": [],
                                          "leader": []}
    star = env.config.preset
    obs = env.reset()
    # an SB3 recurrent policy (RecurrentPPO's LSTM) carries its memory through SB3's predict
    recurrent = hasattr(getattr(policy, "policy", None), "lstm_actor")
    state, starts = None, np.ones(len(obs), dtype=bool)
    for t in range(horizon):
        if record:
            trace["leader"].append(env.pipeline.base.leader_speed().copy())
        if recurrent:
            actions, state = policy.predict(obs, state=state, episode_start=starts, deterministic=deterministic)
            starts = np.zeros(len(obs), dtype=bool)
        else:
            actions, _ = policy.predict(obs, deterministic=deterministic)
        obs, _, dones, _ = env.step(actions)
        info = env.last_info
        rewards = info["reward"]
        h, v, u = info["headway"], info["velocity"], info["acceleration"]
        if record:
            for key in ("headway", "velocity", "acceleration", "command"):
                trace[key].append(np.array(info[key], dtype=np.float64))
        a = active
        reward_sum[a] += rewards.reshape(p, n).sum(axis=1)[a]
        h_sum[a] += h.sum(axis=1)[a]
        v_sum[a] += v.sum(axis=1)[a]
        u2_sum[a] += (u**2).sum(axis=1)[a]
        min_gap[a] = np.minimum(min_gap[a], h.min(axis=1)[a])
        steps[a] += 1
        dev_first[a] += ((v[:, 0] - star.v_star) ** 2)[a]
        dev_last[a] += ((v[:, -1] - star.v_star) ** 2)[a]
        if t >= late_start:
            gap_late[a] += np.abs(h - star.h_star).mean(axis=1)[a]
        unsettled = (np.abs(h - star.h_star) > 1.0).any(axis=1) | (np.abs(v - star.v_star) > 0.5).any(axis=1)
        last_unsettled[a & unsettled] = t
        collided = a & info["collision"]
        collision_step[collided] = t
        still = active & ~dones.reshape(p, n)[:, 0]
        if progress is not None:  # this step of every running platoon, the rest of each finished one
            progress((a.sum() + ((horizon - t - 1) * (a & ~still)).sum()) / horizon)
        active = still
        if not active.any():
            break
    # docs/spec.md §10: every step after a collision counts -N G / C, as if the platoon were frozen.
    frozen = horizon - steps
    out = {
        "steps": steps, "reward_sum": reward_sum + frozen * collision_value, "h_sum": h_sum, "v_sum": v_sum,
        "u2_sum": u2_sum, "min_gap": min_gap, "collision_step": collision_step,
        "last_unsettled": last_unsettled, "dev_first": dev_first, "dev_last": dev_last,
        "gap_late": gap_late / max(horizon - late_start, 1),
    }
    if record:
        out["trace"] = {k: np.stack(val, axis=1) for k, val in trace.items()}  # (P, T, N) / (P, T)
    return out


def evaluate(policy: Any, n_episodes: int = 50, seed: int = 0, deterministic: bool = True,
             n_platoons: int = 50, progress: Callable[[float], None] | None = None,
             check: Callable[[Any], None] | None = None, **env_kwargs: Any) -> dict[str, Any]:
    """Evaluate ``policy`` (anything with SB3's ``predict``) on ``n_episodes`` episodes.

    ``env_kwargs`` go to :func:`sb3_cacc.envs.make_vec_env` (scenario, n_vehicles, preset, delay,
    ovm_filter, ...); the training-only reward terms (shaping, ``collision_cost_to_go``) are
    always off. Up to ``n_platoons``
    episodes run side by side.

    Returns the paper's metrics — ``episodes``, ``collisions`` (episodes with a collision),
    ``avg_headway`` and ``avg_velocity`` (m, m/s; over all vehicles and executed steps),
    ``mean_reward`` (R̄ of docs/spec.md §10) — and ``reward_std``, ``collision_rate``, ``min_headway``,
    ``rms_acceleration``, ``settling_time`` (s until every gap stays within 1 m of h* and every
    speed within 0.5 m/s of v*, over the collision-free episodes that settle; ``None`` if none),
    ``settled_episodes``, ``speed_amplification`` (RMS speed error of the last vehicle over that
    of the first; below 1 means disturbances shrink down the platoon), ``episode_rewards``,
    ``collision_steps`` and ``seed``; ``reward_ci95`` (half-width of the normal 95 % interval of
    R̄ over the episodes: ``1.96 std / sqrt(episodes)``) and ``gap_error_last10`` (mean ``|h - h*|``
    over the vehicles and the last 10 s of the collision-free episodes, m: the standing gap error
    a controller leaves; ``None`` if every episode collided).

    ``progress``, if given, is called with the episodes completed since its last call (fractions
    of an episode as its steps run; e.g. a tqdm bar's ``update``); the calls add up to ``n_episodes``.
    ``check``, if given, is called with the first VecEnv before any step (e.g.
    :func:`sb3_cacc.loading.check_compatible`), so a mismatch fails before the work starts.
    """
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, (int, np.integer)) or n_episodes < 1:
        raise ValueError(f"n_episodes must be an integer >= 1, got {n_episodes!r}")
    env_kwargs = metric_env_kwargs(env_kwargs)
    if env_kwargs.get("randomize"):
        raise ValueError("evaluate runs one fixed setting: drop randomize and evaluate each platoon size, "
                         "scenario and delay of interest (e.g. a grid)")
    batches = []
    done = 0
    while done < n_episodes:
        size = min(n_platoons, n_episodes - done)
        env = make_vec_env(n_platoons=size, seed=seed + done, **env_kwargs)
        if check is not None and done == 0:
            check(env)
        _bind(policy, env)
        batches.append(_run_batch(policy, env, deterministic, progress=progress))
        done += size
    r = {k: np.concatenate([b[k] for b in batches]) for k in batches[0]}
    preset = env.config.preset
    n_vehicles = env.n_agents
    vehicle_steps = r["steps"].sum() * n_vehicles
    episode_rewards = r["reward_sum"] / preset.horizon
    collided = r["collision_step"] >= 0
    settle = ~collided & (r["last_unsettled"] < preset.horizon - 1)
    settle_times = (r["last_unsettled"][settle] + 1) * preset.dt
    ratio = np.sqrt(r["dev_last"] / np.maximum(r["dev_first"], 1e-12))
    return {
        "episodes": int(n_episodes),
        "collisions": int(collided.sum()),
        "avg_headway": float(r["h_sum"].sum() / vehicle_steps),
        "avg_velocity": float(r["v_sum"].sum() / vehicle_steps),
        "mean_reward": float(episode_rewards.mean()),
        "reward_std": float(episode_rewards.std()),
        "collision_rate": float(collided.mean()),
        "min_headway": float(r["min_gap"].min()),
        "rms_acceleration": float(np.sqrt(r["u2_sum"].sum() / vehicle_steps)),
        "settling_time": float(settle_times.mean()) if settle.any() else None,
        "settled_episodes": int(settle.sum()),
        "speed_amplification": float(np.median(ratio[~collided])) if (~collided).any() else None,
        "reward_ci95": float(1.96 * episode_rewards.std(ddof=1) / np.sqrt(n_episodes)) if n_episodes > 1 else None,
        "gap_error_last10": float(r["gap_late"][~collided].mean()) if (~collided).any() else None,
        "episode_rewards": episode_rewards.tolist(),
        "collision_steps": [int(s) if s >= 0 else None for s in r["collision_step"]],
        "seed": int(seed),
    }


def record_episode(policy: Any, seed: int = 0, deterministic: bool = True,
                   check: Callable[[Any], None] | None = None, **env_kwargs: Any) -> dict[str, Any]:
    """One episode's trajectories for plots (the paper's Fig. 4).

    Returns ``time`` (s, ``(T',)``), ``headway``, ``velocity``, ``acceleration``, ``command``
    (``(T', N)``), ``leader`` (``(T',)``) and ``collision_step`` (or ``None``); ``T'`` is the
    number of executed steps.
    """
    env = make_vec_env(n_platoons=1, seed=seed, **metric_env_kwargs(env_kwargs))
    if check is not None:
        check(env)
    _bind(policy, env)
    out = _run_batch(policy, env, deterministic, record=True)
    steps = int(out["steps"][0])
    trace = {k: v[0, :steps] for k, v in out["trace"].items()}
    dt = env.config.preset.dt
    step = int(out["collision_step"][0])
    return dict(trace, time=(np.arange(steps) + 1) * dt, collision_step=step if step >= 0 else None)
