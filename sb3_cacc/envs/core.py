"""Pure array functions of the platoon: the one implementation of the physics (habit 8).

Every function works on arrays batched over ``(platoons, vehicles)`` (any leading shape
broadcasts) in float64, and knows nothing of gymnasium, PettingZoo, SB3 or torch. The
PettingZoo env, the batched VecEnv, the wrappers, the OVM filter and the classical
controllers all call these.
"""

from __future__ import annotations

import dataclasses
import types
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..common.acceleration import clip as _clip  # np.clip, through its ufunc (np.clip's wrapper costs more here)
from .config import Preset

_NUMBERS: dict[int, tuple[Preset, Any]] = {}


def _numbers(p: Preset) -> Any:
    """``p``'s numbers, and constants of the formulas below, as 0-d float64 arrays (cached).

    NumPy 2 resolves a Python float operand's "weak" type in every ufunc call (NEP 50), ~0.3 us a
    call on the VecEnv's arrays; a 0-d float64 array is the same number without that cost, so with
    float64 arrays the results are the same, bit for bit. (An entry keeps its preset alive, so its
    id cannot be reused while cached.)
    """
    entry = _NUMBERS.get(id(p))
    if entry is None or entry[0] is not p:
        if len(_NUMBERS) >= 64:  # presets made on the fly (tuning): keep the cache small
            _NUMBERS.clear()
        values = {f.name: getattr(p, f.name) for f in dataclasses.fields(p)}
        numbers = {k: v for k, v in values.items() if isinstance(v, float)}
        numbers.update(half_dt=0.5 * p.dt, half_v_max=0.5 * p.v_max, ovm_span=p.h_g - p.h_s,
                       neg_shaping_weight=-p.shaping_weight, pi=np.pi, zero=0.0, one=1.0)
        entry = _NUMBERS[id(p)] = (p, types.SimpleNamespace(**{k: np.array(v) for k, v in numbers.items()}))
    return entry[1]


N_FEATURES = 5
"""v_state, vdiff, vhdiff, h_state, u_state (docs/spec.md §6)."""
FEATURE_NAMES = ("v_state", "vdiff", "vhdiff", "h_state", "u_state")
PRESENCE_INDEX = N_FEATURES
"""Column of the presence flag in every token, right after the five features."""


def ovm_velocity(h: np.ndarray, p: Preset, cos_dtype=None) -> np.ndarray:
    """Optimal velocity ``v°(h)`` (docs/spec.md §3): 0 below h_s, cosine ramp, v_max above h_g.

    ``cos_dtype=np.float32`` (the observation features) takes the cosine in single precision:
    numpy's float32 ``cos`` is vectorized, its float64 one is libm's scalar loop (~4x the time on
    this project's machines). The result stays float64, within ~5e-6 m/s of the float64 one.
    """
    c = _numbers(p)
    # Clamping h to [h_s, h_g] gives exactly 0 and v_max outside (cos 0 = 1, cos π = -1), fewer ops than np.where.
    x = _clip(h, c.h_s, c.h_g)
    # 0.5 v_max (1 - cos(π (h - h_s) / (h_g - h_s))), in place where it can (a product is the same either way round)
    x -= c.h_s
    x *= c.pi
    x /= c.ovm_span
    x = c.one - (np.cos(x) if cos_dtype is None else np.cos(x, dtype=cos_dtype))
    x *= c.half_v_max
    return x


def column_bounds(low: Sequence[float] | np.ndarray,
                  high: Sequence[float] | np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(low[k], high[k])`` as 0-d float64 arrays, one pair per action column (for :func:`clip_columns`)."""
    return [(np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64)) for lo, hi in zip(low, high)]


def clip_columns(actions: np.ndarray, bounds: list[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
    """The columns of ``actions`` ``(..., K)``, column ``k`` clipped to ``bounds[k]``, float64 ``(...)`` each.

    The same numbers as ``np.clip(actions, low, high)[..., k]``, ~5x faster on a VecEnv's actions:
    a clip broadcast against ``(K,)`` bounds runs its inner loop once per row of ``K`` numbers
    (2,048 loops of 3 at 256 platoons of 8), a clip per column with 0-d bounds runs one loop.
    """
    a = np.asarray(actions, dtype=np.float64)  # one contiguous cast (SB3 hands float32 actions)
    return [_clip(a[..., k], lo, hi) for k, (lo, hi) in enumerate(bounds)]


def clip_command(u: np.ndarray, p: Preset) -> np.ndarray:
    """``u`` clipped to ``[u_min, u_max]`` (one ufunc call with 0-d bounds)."""
    c = _numbers(p)
    return _clip(u, c.u_min, c.u_max)


def ovm_acceleration(h, v, v_lead, alpha, beta, p: Preset, v_opt=None) -> np.ndarray:
    """OVM command ``u'(α, β) = α (v°(h) - v) + β (v_lead - v)`` (docs/spec.md §3, paper eq. 12).

    ``v_opt``: ``ovm_velocity(h, p)``, if the caller has it.
    """
    return alpha * ((ovm_velocity(h, p) if v_opt is None else v_opt) - v) + beta * (v_lead - v)


def speed_update(v, command, p: Preset):
    """``v[t+1] = clip(v + clip(c, u_min, u_max) dt, 0, v_max)`` and the applied ``u = Δv / dt`` (docs/spec.md §2)."""
    # The clip ufunc rather than np.clip: the same numbers with far less call overhead on small arrays.
    c = _numbers(p)
    v_next = _clip(v + clip_command(command, p) * c.dt, c.zero, c.v_max)
    return v_next, (v_next - v) / c.dt


def gap_update(h, v, v_next, v_lead, v_lead_next, p: Preset):
    """``h[t+1] = h + dt/2 (vl[t] + vl[t+1] - v[t] - v[t+1])`` (docs/spec.md §2, trapezoidal rule)."""
    return h + _numbers(p).half_dt * (v_lead + v_lead_next - v - v_next)


def step_dynamics(h, v, v_lead, v_lead_next, command, p: Preset):
    """One step of a vehicle whose predecessor's speeds are given: ``(h_next, v_next, u_applied)``."""
    v_next, u = speed_update(v, command, p)
    return gap_update(h, v, v_next, v_lead, v_lead_next, p), v_next, u


def platoon_step(h, v, v0, v0_next, command, p: Preset, v_pred=None):
    """One synchronous step of whole platoons ``(..., N)`` behind leaders at ``v0 → v0_next``.

    Every vehicle updates from the same state (docs/spec.md §2). Commands outside ``[u_min, u_max]``
    are clipped and speeds to ``[0, v_max]``, so the applied acceleration can differ from the
    command. ``v_pred``: the predecessors' speeds now, ``predecessor_speeds(v, v0)``, if the
    caller has them (the last step's ``v_pred_next``). Returns ``(h_next, v_next, u_applied, v_pred_next)``.
    """
    v_next, u = speed_update(v, command, p)
    v_pred_next = predecessor_speeds(v_next, v0_next)
    h_next = gap_update(h, v, v_next, predecessor_speeds(v, v0) if v_pred is None else v_pred, v_pred_next, p)
    return h_next, v_next, u, v_pred_next


def tracking_reward(h, v, u, p: Preset) -> np.ndarray:
    """Per-agent reward ``(w1 (h - h*)² + w2 (v - v*)² + w3 u²) / C`` (docs/spec.md §5, paper eq. 8)."""
    c = _numbers(p)
    # Term by term, in place where it can (a product is the same either way round), summed left to right.
    r = h - c.h_star
    r **= 2
    r *= c.w1
    term = v - c.v_star
    term **= 2
    term *= c.w2
    r += term
    term = u**2
    term *= c.w3
    r += term
    return r if p.reward_divisor == 1.0 else r / c.reward_divisor  # x / 1 is x: one call fewer (chu2020)


def safety_shaping(h, p: Preset) -> np.ndarray:
    """Training-only shaping ``-weight * min(h - h_shaping, 0)²`` (docs/spec.md §4, Chu et al.)."""
    c = _numbers(p)
    x = np.minimum(h - c.shaping_headway, c.zero)
    x **= 2
    x *= c.neg_shaping_weight
    return x


def collision_rewards(t, p: Preset) -> np.ndarray:
    """Per-agent reward of a collision at step ``t`` (the step count after it), docs/spec.md §5.

    ``-G / C``; with ``collision_cost_to_go`` (training only) the discounted sum of ``-G / C`` over
    the ``T - t + 1`` steps from the collision to the horizon, as if the platoon stayed frozen.
    """
    if not p.collision_cost_to_go:
        return np.full(np.shape(t), p.collision_penalty)
    g = p.cost_to_go_discount
    remaining = p.horizon - np.asarray(t) + 1
    return p.collision_penalty * (remaining if g == 1.0 else (1.0 - g**remaining) / (1.0 - g))


def platoon_rewards(h, v, u, p: Preset, shaping: bool, t=None, present=None):
    """Rewards after a step and the collision flag per platoon (docs/spec.md §5).

    ``h, v, u`` have shape ``(..., N)``, ``t`` the platoons' step counts after this step (only
    needed with ``collision_cost_to_go``). A collision (any gap below ``h_min``) gives every
    agent of that platoon :func:`collision_rewards` and no shaping. ``present`` ``(..., N)``
    (platoons smaller than their slots, issue 14): absent vehicles get reward 0 and cannot collide.
    """
    h_min = _numbers(p).h_min
    collision = any_last_axis(h < h_min if present is None else (h < h_min) & present)
    r = tracking_reward(h, v, u, p)
    if shaping:
        r += safety_shaping(h, p)  # r is a new array (or a scalar)
    if np.count_nonzero(collision):  # (faster than .any()) r is a new array: overwrite the collided rows in place
        if p.collision_cost_to_go:  # a value per platoon, by its step count
            steps = p.horizon if t is None else np.broadcast_to(t, collision.shape)[collision]
            r[collision] = np.asarray(collision_rewards(steps, p))[..., None]
        else:  # collision_rewards is one constant: no step counts to gather
            r[collision] = p.collision_penalty
    if present is not None:
        r = np.where(present, r, 0.0)
    return r, collision


def any_last_axis(flags: np.ndarray) -> np.ndarray:
    """``flags.any(axis=-1)``, faster for the small last axes of platoons (a view as wider integers)."""
    n = flags.shape[-1]
    if n in (1, 2, 4, 8) and flags.dtype == np.bool_ and flags.flags.c_contiguous and flags.ndim >= 1:
        return flags.view(f"u{n}")[..., 0] != 0  # n bools = one n-byte integer, non-zero iff any is set
    return flags.any(axis=-1)  # type: ignore[return-value]  # numpy types any(axis=...) as bool | array


def predecessor_speeds(v, v_lead):
    """Speed of each vehicle's predecessor: the leader for vehicle 1, else vehicle i-1 (float64)."""
    v = np.asarray(v)
    out = np.empty(v.shape)
    # One copy shifted by one in memory order (half the cost of np.concatenate's copy per platoon), then
    # every platoon's first vehicle gets its leader, over what the shift brought from the platoon before.
    out.reshape(-1)[1:] = v.reshape(-1)[:-1]
    out[..., 0] = v_lead
    return out


def vehicle_features(h, v, u, v_pred, p: Preset, v_opt=None) -> np.ndarray:
    """The five features of every vehicle, shape ``(..., N, 5)`` (docs/spec.md §6).

    The result is a view of a feature-major ``(5, ..., N)`` array: each feature is written
    contiguously (a strided write costs twice as much), and copies of it that iterate in memory
    order (``TokenAssembler``) keep that fast order. ``v_opt``: ``ovm_velocity(h, p)`` if the
    caller has it (else it is computed with a float32 cosine, see :func:`ovm_velocity`).
    """
    out = np.empty((N_FEATURES,) + np.shape(v))
    c = _numbers(p)
    dv = np.subtract(v_pred, v, out=out[1])  # vdiff unscaled for now: h_state needs it
    np.divide(v - c.v_star, c.v_star, out=out[0])
    np.divide(h + dv * c.dt - c.h_star, c.h_star, out=out[3])
    np.subtract(ovm_velocity(h, p, np.float32) if v_opt is None else v_opt, v, out=out[2])
    vdiffs = out[1:3]  # vdiff and vhdiff are scaled and clipped alike: one call each for both
    _clip(np.divide(vdiffs, 5.0, out=vdiffs), -2.0, 2.0, out=vdiffs)
    np.divide(u, c.u_max, out=out[4])
    return out.transpose(tuple(range(1, out.ndim)) + (0,))


def neighbour_offsets(comm_range: int) -> np.ndarray:
    """Token order: own (0), predecessors nearest first (-1, -2, ...), then followers (+1, +2, ...)."""
    return np.array([0] + [-k for k in range(1, comm_range + 1)] + list(range(1, comm_range + 1)), dtype=np.intp)


def assemble_tokens(own_rows: np.ndarray, published_rows: np.ndarray, comm_range: int, dtype=None) -> np.ndarray:
    """Build every agent's token set, shape ``(..., N, 1 + 2 * comm_range, W + 1)``.

    ``own_rows[..., i, :]`` is what vehicle i knows of itself, ``published_rows[..., j, :]`` what
    vehicle j's neighbours receive from it; both start with the five features. Each token is
    ``[5 features, presence flag, extra columns]``; neighbours beyond either end of the platoon
    are zero tokens with flag 0. ``dtype`` (default: that of the rows) is the output's.
    """
    n, width = own_rows.shape[-2], own_rows.shape[-1]
    offsets = neighbour_offsets(comm_range).tolist()
    out = np.zeros(own_rows.shape[:-1] + (len(offsets), width + 1), dtype=dtype or own_rows.dtype)
    # One slice copy per token position (not per vehicle): token j of vehicle i is vehicle i + offset_j.
    for j, k in enumerate(offsets):
        if abs(k) >= n:  # beyond both ends for every vehicle: stays a zero token
            continue
        dst = slice(max(-k, 0), n - max(k, 0))  # the vehicles i with 0 <= i + k < n ...
        src = slice(max(k, 0), n + min(k, 0))  # ... and their neighbours i + k
        rows = own_rows if k == 0 else published_rows
        out[..., dst, j, :N_FEATURES] = rows[..., src, :N_FEATURES]
        out[..., dst, j, N_FEATURES] = 1.0
        out[..., dst, j, N_FEATURES + 1 :] = rows[..., src, N_FEATURES:]
    return out


def push_pop_queue(queue: np.ndarray, steps: np.ndarray, command: np.ndarray):
    """Advance per-vehicle FIFO action queues by one step (docs/spec.md §7).

    ``queue`` has shape ``(..., N, K, A)`` with ``K = max(steps)``; vehicle i uses the first
    ``steps[i]`` slots (oldest first), the rest stay zero. The new ``command`` ``(..., N, A)``
    enters at the back, the oldest is executed. With ``steps[i] == 0`` the command runs at once.
    ``steps`` is ``(N,)`` (the same for every platoon) or ``(..., N)`` (one row per platoon, K at
    least its maximum). Returns ``(executed, new_queue)``.
    """
    pad = np.zeros(queue.shape[:-2] + (1, queue.shape[-1]), dtype=queue.dtype)
    buf = np.concatenate([queue, pad], axis=-2)
    steps = np.asarray(steps)
    if steps.ndim <= 1:
        n = queue.shape[-3]
        buf[..., np.arange(n), steps, :] = command
    else:  # per-platoon delays: slot steps[p, i] of vehicle i of platoon p
        index = np.broadcast_to(steps, buf.shape[:-2])[..., None, None]
        np.put_along_axis(buf, index, np.asarray(command)[..., None, :], axis=-2)
    return buf[..., 0, :], buf[..., 1:, :]


def pending_mask(steps: np.ndarray, k_max: int) -> np.ndarray:
    """``(..., N, K)`` validity of the queue slots: slot ``j`` of vehicle ``i`` holds a pending
    command iff ``j < steps[..., i]`` (docs/spec.md §7; the padded layout of issue 14)."""
    return np.arange(k_max) < np.asarray(steps)[..., None]


def predict_execution_state(h, v, v_lead, queue, steps, p: Preset, predecessors: bool = True):
    """Each vehicle's ``(h, v, v_lead)`` when its next command will run, ``steps[i]`` steps from
    now (issue 14's delay-aware OVM filter): docs/spec.md §2 rolled ahead through the vehicle's queued
    commands (oldest first) and, with ``predecessors``, the predecessor's speed through *its*
    queue (the commands it broadcasts in its delay-aware token), held after its own ``k_{i-1}``
    steps; the leader's speed (vehicle 0's predecessor) is held, its commands being unknown.
    Without ``predecessors`` every predecessor's speed is held.

    ``queue`` ``(..., N, K)``, ``steps`` ``(N,)`` or ``(..., N)``; a loop over the ``K`` queue
    slots, not over vehicles. With ``steps == 0`` the state is returned unchanged.
    """
    steps = np.broadcast_to(np.asarray(steps), np.shape(v))
    if predecessors:  # vehicle i's predecessor is i - 1 (its queue and steps shifted down the platoon)
        lead_queue = np.concatenate([np.zeros_like(queue[..., :1, :]), queue[..., :-1, :]], axis=-2)
        lead_steps = np.concatenate([np.zeros_like(steps[..., :1]), steps[..., :-1]], axis=-1)
    else:
        lead_queue, lead_steps = queue, np.zeros_like(steps)
    return predict_ahead(h, v, v_lead, queue, steps, lead_queue, lead_steps, p)


def predict_ahead(h, v, v_lead, queue, steps, lead_queue, lead_steps, p: Preset):
    """``(h, v, v_lead)`` rolled ahead ``steps`` steps (docs/spec.md §2) through the vehicle's queued commands
    ``queue`` ``(..., K)`` (oldest first) and the predecessor's speed through ``lead_queue`` for its
    first ``lead_steps`` steps, held after them (``lead_steps = 0``: the leader, held throughout).
    The one prediction of the delay-aware filter, the predictive gain action and
    :class:`~sb3_cacc.controllers.PredictiveController`."""
    h, v = np.asarray(h, dtype=np.float64), np.asarray(v, dtype=np.float64)
    v_lead = np.asarray(v_lead, dtype=np.float64)
    steps, lead_steps = np.broadcast_to(np.asarray(steps), v.shape), np.broadcast_to(np.asarray(lead_steps), v.shape)
    for j in range(queue.shape[-1]):
        active = j < steps
        if not np.any(active):
            break
        v_lead_next = np.where(j < lead_steps, speed_update(v_lead, lead_queue[..., j], p)[0], v_lead)
        v_next = speed_update(v, queue[..., j], p)[0]
        h_next = gap_update(h, v, v_next, v_lead, v_lead_next, p)
        h, v, v_lead = np.where(active, h_next, h), np.where(active, v_next, v), np.where(active, v_lead_next, v_lead)
    return h, v, v_lead


def cacc_law(h, v, v_lead, u_lead, k_p, k_d, k_a, k_v, p: Preset) -> np.ndarray:
    """The linear CACC law with constant spacing ``h*`` and a speed term:
    ``k_p (h - h*) + k_d (v_lead - v) + k_a u_lead + k_v (v* - v)`` (gap and speed-error feedback,
    the predecessor's acceleration as feedforward; :class:`~sb3_cacc.controllers.PredictiveController`
    applies it on the predicted state, and so does the predictive gain action)."""
    return k_p * (h - p.h_star) + k_d * (v_lead - v) + k_a * u_lead + k_v * (p.v_star - v)


def newest_queued(queue, steps) -> np.ndarray:
    """``(..., N)``: each vehicle's newest queued command (slot ``steps[i] - 1``), 0 without a queue."""
    steps = np.broadcast_to(np.asarray(steps), queue.shape[:-1])
    index = np.maximum(steps - 1, 0)[..., None]
    return np.where(steps > 0, np.take_along_axis(queue, index, axis=-1)[..., 0], 0.0)


def predecessor_values(x) -> np.ndarray:
    """``(..., N)``: each vehicle's predecessor's value of ``x`` (0 for vehicle 0, whose predecessor is the leader)."""
    x = np.asarray(x, dtype=np.float64)
    return np.concatenate([np.zeros_like(x[..., :1]), x[..., :-1]], axis=-1)


def one_step_reward(h, v, v_lead, command, p: Preset) -> np.ndarray:
    """Own reward of executing ``command`` now, the predecessor's speed held constant (docs/spec.md §8)."""
    h_next, v_next, u = step_dynamics(h, v, v_lead, v_lead, command, p)
    return tracking_reward(h_next, v_next, u, p)


def ovm_filter(h, v, v_lead, alpha, beta, u_hat, p: Preset):
    """The OVM action filter (docs/spec.md §8, paper eq. 14).

    Returns ``(u_star, use_ovm)``: ``u* = u'(α, β)`` where ``R(u') >= R(û)``, else ``û``.
    """
    u_ovm = ovm_acceleration(h, v, v_lead, alpha, beta, p)
    use_ovm = one_step_reward(h, v, v_lead, u_ovm, p) >= one_step_reward(h, v, v_lead, u_hat, p)
    return np.where(use_ovm, u_ovm, u_hat), use_ovm


def leader_profile(scenario: str, v_init: float, p: Preset) -> np.ndarray:
    """Leader speed ``v0[0..T]`` (docs/spec.md §4): constant v* (catchup) or a linear slow-down to v*."""
    return leader_profiles(scenario, np.array([v_init], dtype=np.float64), p)[0]


def leader_profiles(scenario: str, v_init: np.ndarray, p: Preset) -> np.ndarray:
    """:func:`leader_profile` for ``K`` initial speeds at once, shape ``(K, T+1)``."""
    v0 = np.full((len(v_init), p.horizon + 1), p.v_star)
    if scenario == "slowdown":
        n = min(p.slowdown_steps, p.horizon + 1)
        if np.any(v_init == p.v_star):  # linspace takes another branch for a zero step: one row at a time
            for k, v in enumerate(v_init):
                v0[k, :n] = np.linspace(v, p.v_star, p.slowdown_steps)[:n]
        else:  # linspace over an array of starts: the same numbers as one call per start
            v0[:, :n] = np.linspace(v_init, p.v_star, p.slowdown_steps)[:n].T
    return v0


def sample_initial_state(scenario: str, n: int, rng: np.random.Generator, p: Preset):
    """Draw ``(headways (N,), velocities (N,), leader (T+1,))`` for a scenario (docs/spec.md §4)."""
    h, v, leader = sample_initial_states(scenario, n, [rng], p)
    return h[0], v[0], leader[0]


def sample_initial_states(scenario: str, n: int, rngs, p: Preset):
    """:func:`sample_initial_state` for ``K`` platoons, one draw from each generator of ``rngs``.

    Returns ``(headways (K, N), velocities (K, N), leaders (K, T+1))``.
    """
    low, high = p.catchup_gap_factor if scenario == "catchup" else p.slowdown_speed_factor
    # rng.uniform(low, high) is low + (high - low) * rng.random(), bit for bit; random() is ~3x cheaper.
    draws = np.array([rng.random() for rng in rngs], dtype=np.float64)
    draws = low + (high - low) * draws
    h = np.full((len(draws), n), p.h_star)
    if scenario == "catchup":
        h[:, 0] = draws * p.h_star
        v_init = np.full(len(draws), p.v_star)
        return h, np.full((len(draws), n), p.v_star), leader_profiles(scenario, v_init, p)
    v_init = draws * p.v_star
    return h, np.repeat(v_init[:, None], n, axis=1), leader_profiles(scenario, v_init, p)
