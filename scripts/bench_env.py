"""Throughput of the platoon environments against the per-vehicle loop yardstick.

Prints a markdown table of platoon-steps per second (one platoon-step = every vehicle of one
platoon advancing by ``dt``) for the PettingZoo env and the batched VecEnv, each next to
``loop_env.platoon_steps_per_second()`` of ``scripts/loop_env.py`` (a copy of the workplace yardstick
``shared/bench/loop_env.py``) measured in the same run, as a ratio. Required (issue 12): PettingZoo
env >= 1x, VecEnv at 256 platoons >= 150x; (issue 2) VecEnv at 256 platoons with delay 0.5 s and
the OVM filter >= 30x. The PettingZoo env
in the DAMARL setting (liu2024, delay 0.5 s, OVM filter) is printed for information.

The 150x row does the yardstick's work: its control, the OVM command with gains α = β = 0.5 for
every vehicle (``gain_action=True``, action 0.5, 0.5), which keeps catchup platoons apart for
the whole 600-step horizon, as in the yardstick's episodes. (The yardstick times only its
``step`` calls; the VecEnv's timings also hold its auto-resets at the horizon, 256 / 600 a step.)
The rows with the constant command 0.2 * u_max (0.5 m/s² for ``chu2020``, which makes catchup
platoons collide within ~130 steps: ~1.9 of 256 reset a step, 4.5x as many episode ends as the
yardstick's control) time the reset path at that rate, for information.

    python scripts/bench_env.py [--steps 2000] [--repeats 5]

Fixed seeds. Every row is timed ``--repeats`` times, each timing right after a timing of the
yardstick, and the median of those paired ratios is reported: the machine's speed drifts over
seconds, and two timings side by side see the same machine (a best-of-each ratio, this script's
method until 2026-12-17, read 121x-209x for the same code within ten minutes).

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
from collections.abc import Callable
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


def yardstick_once() -> float:
    """One timing of the yardstick (5 episodes, ~3,000 platoon steps)."""
    return loop_env.platoon_steps_per_second(n=N_VEHICLES)


def pz_timer(steps: int, **kwargs) -> Callable[[int], float]:
    """One platoon, dict actions, a constant action (the yardstick's work: one env step per call)."""
    env = parallel_env(scenario="catchup", n_vehicles=N_VEHICLES, **(kwargs or dict(preset="chu2020", delay=0.0)))
    high = np.asarray(env.action_space("cav_0").high)
    actions = {a: np.asarray(0.2 * high, dtype=np.float32) for a in env.possible_agents}

    def once(r: int) -> float:
        env.reset(seed=r)
        elapsed = 0.0
        for _ in range(steps):
            t0 = clock()
            _, _, term, trunc, _ = env.step(actions)
            elapsed += clock() - t0
            if term["cav_0"] or trunc["cav_0"]:
                env.reset()
        return steps / elapsed

    return once


def vec_timer(n_platoons: int, steps: int, action_scale: float = 0.2, action: float | None = None,
              **kwargs) -> Callable[[int], float]:
    """``n_platoons`` platoons in one VecEnv; each call advances every platoon by one step.

    The action is ``action`` in every component (e.g. the gains 0.5, 0.5 with ``gain_action``),
    else ``action_scale * high`` for every agent: 0.2 (0.5 m/s² for ``chu2020``) makes catchup
    platoons collide within ~130 steps, so ~1.9 of 256 platoons reset per step.
    """
    env = make_vec_env(n_platoons=n_platoons, seed=0, n_vehicles=N_VEHICLES, **kwargs)
    value = np.asarray(env.action_space.high) * action_scale if action is None else action
    actions = np.ascontiguousarray(np.broadcast_to(value, (env.num_envs,) + env.action_space.shape), dtype=np.float32)
    env.reset()
    for _ in range(10):  # warm-up
        env.step(actions)

    def once(r: int) -> float:
        t0 = clock()
        for _ in range(steps):
            env.step(actions)
        return steps * n_platoons / (clock() - t0)

    return once


def paired(once: Callable[[int], float], repeats: int, yard: list[float]) -> tuple[float, float]:
    """``repeats`` timings of a row, each right after a yardstick timing (appended to ``yard``).

    Returns the median of the per-pair ratios and the row's rate in that pair. The machine's speed
    drifts over seconds (the yardstick alone read 3,900-6,500 steps/s within minutes on
    2026-12-17): a ratio of two timings made side by side sees the same machine, a best-of-each
    ratio does not.
    """
    pairs = []
    for r in range(repeats):
        y = yardstick_once()
        yard.append(y)
        rate = once(r)
        pairs.append((rate / y, rate))
    pairs.sort()
    return pairs[len(pairs) // 2]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="env steps per timing")
    parser.add_argument("--repeats", type=int, default=5, help="paired timings per row (the median ratio is kept)")
    parser.add_argument("--clock", choices=("cpu", "wall"), default="cpu",
                        help="cpu: this process's CPU time (robust on a shared machine, default); wall: perf_counter")
    args = parser.parse_args(argv)
    use_clock(args.clock)
    plain = dict(preset="chu2020", scenario="catchup", delay=0.0)
    # Every VecEnv timing spans at least one horizon (600 steps), so episode ends and auto-resets
    # are in it at their real rate.
    big = max(args.steps // 16, 600)
    specs: list[tuple[str, Callable[[], Callable[[int], float]], float | None]] = [
        ("parallel_env (1 platoon, dict actions)", lambda: pz_timer(args.steps), 1.0),
        ("parallel_env, delay=0.5, ovm_filter (DAMARL setting)",
         lambda: pz_timer(args.steps, preset="liu2024", delay=0.5, ovm_filter=True), None),
    ]
    for p in (1, 16, 64, 256):
        steps = max(args.steps // max(p // 16, 1), 600)
        specs.append((f"make_vec_env n_platoons={p}, command 0.2 u_max",
                      lambda p=p, steps=steps: vec_timer(p, steps, **plain), None))
    specs.append(("make_vec_env n_platoons=256, command 0 (no collisions: resets at the horizon only)",
                  lambda: vec_timer(256, big, action_scale=0.0, **plain), None))
    specs.append(("make_vec_env n_platoons=256, the yardstick's control (OVM gains α = β = 0.5)",
                  lambda: vec_timer(256, big, action=0.5, gain_action=True, **plain), 150.0))
    specs.append(("make_vec_env n_platoons=256, delay=0.5, ovm_filter",
                  lambda: vec_timer(256, big, preset="liu2024", scenario="catchup", delay=0.5, ovm_filter=True), 30.0))
    yard: list[float] = []
    measured = [(name, *paired(make(), args.repeats, yard), need) for name, make, need in specs]
    yard.sort()
    print(f"N = {N_VEHICLES} vehicles per platoon; numpy {np.__version__}; {args.clock} clock; each row timed "
          f"{args.repeats} times, each timing right after one of the yardstick; median of the paired ratios\n")
    print("| setting | platoon-steps/s | × yardstick | required |")
    print("|---|---:|---:|---:|")
    print(f"| loop_env yardstick (1 platoon, N=8), median of {len(yard)} | {yard[len(yard) // 2]:,.0f} | 1.0× |  |")
    failed = []
    for name, ratio, rate, need in measured:
        mark = "" if need is None else (f"≥ {need:g}× ✓" if ratio >= need else f"≥ {need:g}× ✗")
        if need is not None and ratio < need:
            failed.append(name)
        print(f"| {name} | {rate:,.0f} | {ratio:.1f}× | {mark} |")
    if failed:
        print(f"\nbelow requirement: {', '.join(failed)}")
        sys.exit(1)


if __name__ == "__main__":
    main()
