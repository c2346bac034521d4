"""Throughput of the platoon environments against the per-vehicle loop yardstick.

Prints a markdown table of platoon-steps per second (one platoon-step = every vehicle of one
platoon advancing by ``dt``) for the PettingZoo env and the batched VecEnv, each next to
``loop_env.platoon_steps_per_second()`` of ``scripts/loop_env.py`` (a copy of the workplace yardstick
``shared/bench/loop_env.py``) measured in the same run, as a ratio. Required (issue 12): PettingZoo
env >= 1x, VecEnv at 256 platoons >= 150x; (issue 2) VecEnv at 256 platoons with delay 0.5 s and
the OVM filter >= 30x. The PettingZoo env
in the DAMARL setting (liu2024, delay 0.5 s, OVM filter) is printed for information.

    python scripts/bench_env.py [--steps 2000] [--repeats 3]

Fixed seeds; the best of ``--repeats`` timings is reported for every row. The yardstick is
timed at the start and again at the end and its best is used, so a busy machine during one
yardstick timing cannot inflate the ratios.

``--clock cpu`` (the default) times with this process's CPU time (``time.process_time``), the
yardstick included: on a machine shared with other jobs (this project's 2 cores run training
beside the benchmarks), wall time counts the moments the scheduler gives the core to someone
else, and those fall on the rows unevenly. ``--clock wall`` uses ``time.perf_counter``.
"""

from __future__ import annotations

import argparse
import sys
import time
import types
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # loop_env.py, the yardstick, sits beside this script

import loop_env  # noqa: E402

from sb3_cacc.envs import make_vec_env, parallel_env  # noqa: E402

N_VEHICLES = 8
clock = time.process_time
"""The timer of every row (``--clock``)."""


def use_clock(name: str) -> None:
    """Time every row, the yardstick included, with ``name``: ``cpu`` or ``wall``."""
    global clock
    clock = time.process_time if name == "cpu" else time.perf_counter
    # loop_env.py is a verbatim copy of the workplace yardstick: give it the same clock without editing it.
    loop_env.time = types.SimpleNamespace(perf_counter=clock)


def yardstick(repeats: int) -> float:
    return max(loop_env.platoon_steps_per_second(n=N_VEHICLES) for _ in range(repeats))


def pz_steps_per_second(steps: int, repeats: int, **kwargs) -> float:
    """One platoon, dict actions, a constant action (the yardstick's work: one env step per call)."""
    env = parallel_env(scenario="catchup", n_vehicles=N_VEHICLES, **(kwargs or dict(preset="chu2020", delay=0.0)))
    high = np.asarray(env.action_space("cav_0").high)
    actions = {a: np.asarray(0.2 * high, dtype=np.float32) for a in env.possible_agents}
    best = 0.0
    for r in range(repeats):
        env.reset(seed=r)
        elapsed = 0.0
        for _ in range(steps):
            t0 = clock()
            _, _, term, trunc, _ = env.step(actions)
            elapsed += clock() - t0
            if term["cav_0"] or trunc["cav_0"]:
                env.reset()
        best = max(best, steps / elapsed)
    return best


def vec_steps_per_second(n_platoons: int, steps: int, repeats: int, action_scale: float = 0.2, **kwargs) -> float:
    """``n_platoons`` platoons in one VecEnv; each call advances every platoon by one step.

    The action is ``action_scale * high`` for every agent: 0.2 (0.5 m/s² for ``chu2020``) makes
    catchup platoons collide within ~130 steps, so ~1.9 of 256 platoons reset per step.
    """
    env = make_vec_env(n_platoons=n_platoons, seed=0, n_vehicles=N_VEHICLES, **kwargs)
    action = np.broadcast_to(np.asarray(env.action_space.high) * action_scale,
                             (env.num_envs,) + env.action_space.shape)
    action = np.ascontiguousarray(action, dtype=np.float32)
    env.reset()
    for _ in range(10):  # warm-up
        env.step(action)
    best = 0.0
    for _ in range(repeats):
        t0 = clock()
        for _ in range(steps):
            env.step(action)
        best = max(best, steps * n_platoons / (clock() - t0))
    return best


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="env steps per timing")
    parser.add_argument("--repeats", type=int, default=3, help="timings per row (best is kept)")
    parser.add_argument("--clock", choices=("cpu", "wall"), default="cpu",
                        help="cpu: this process's CPU time (robust on a shared machine, default); wall: perf_counter")
    args = parser.parse_args(argv)
    use_clock(args.clock)
    first = yardstick(args.repeats)
    plain = dict(preset="chu2020", scenario="catchup", delay=0.0)
    rows: list[tuple[str, float, float | None]] = [
        ("loop_env yardstick (1 platoon, N=8)", first, None),
        ("parallel_env (1 platoon, dict actions)", pz_steps_per_second(args.steps, args.repeats), 1.0),
        ("parallel_env, delay=0.5, ovm_filter (DAMARL setting)",
         pz_steps_per_second(args.steps, args.repeats, preset="liu2024", delay=0.5, ovm_filter=True), None),
    ]
    # Every VecEnv timing spans at least one horizon (600 steps), so episode ends and auto-resets
    # are in it at their real rate.
    for p in (1, 16, 64, 256):
        steps = max(args.steps // max(p // 16, 1), 600)
        rows.append((f"make_vec_env n_platoons={p}", vec_steps_per_second(p, steps, args.repeats, **plain),
                     150.0 if p == 256 else None))
    steps = max(args.steps // 16, 600)
    rows.append(("make_vec_env n_platoons=256, command 0 (no collisions: resets at the horizon only)",
                 vec_steps_per_second(256, steps, args.repeats, action_scale=0.0, **plain), None))
    rows.append(("make_vec_env n_platoons=256, delay=0.5, ovm_filter",
                 vec_steps_per_second(256, steps, args.repeats, preset="liu2024", scenario="catchup", delay=0.5,
                                      ovm_filter=True), 30.0))
    base = max(first, yardstick(args.repeats))
    rows[0] = (rows[0][0], base, None)
    print(f"N = {N_VEHICLES} vehicles per platoon; numpy {np.__version__}; best of {args.repeats}; "
          f"{args.clock} clock\n")
    print("| setting | platoon-steps/s | × yardstick | required |")
    print("|---|---:|---:|---:|")
    failed = []
    for name, rate, need in rows:
        ratio = rate / base
        mark = "" if need is None else (f"≥ {need:g}× ✓" if ratio >= need else f"≥ {need:g}× ✗")
        if need is not None and ratio < need:
            failed.append(name)
        print(f"| {name} | {rate:,.0f} | {ratio:.1f}× | {mark} |")
    if failed:
        print(f"\nbelow requirement: {', '.join(failed)}")
        sys.exit(1)


if __name__ == "__main__":
    main()
