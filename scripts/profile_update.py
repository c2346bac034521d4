"""Where a MATD3 gradient step's time goes: the matmuls against everything else.

Builds the model of the A/B scripts (batch 32 platoon rows, one gradient step per platoon step,
as ``bench_train.py``'s equal-batch row; or the default damarl config), times three rounds of
``learn`` (the first compiles), then runs ``--steps`` platoon steps under ``torch.profiler`` and prints the
matmuls (``addmm`` / ``mm`` / ``bmm``, forward and backward) by input shape, with their share of
the step and their arithmetic rate. The matmul time per step is a floor no overhead cut removes::

    python scripts/profile_update.py                             # equal batch, compiled update
    python scripts/profile_update.py --eager
    python scripts/profile_update.py --config damarl --steps 160
"""

from __future__ import annotations

import argparse
import time

import torch as th
from torch.profiler import ProfilerActivity, profile

from bench_train import ab_model, timed_learn  # scripts/ is on sys.path

MATMULS = ("aten::addmm", "aten::mm", "aten::bmm")


def matmul_flops(name: str, shapes: list[list[int]]) -> int:
    """Multiply-adds × 2 of one call, from the profiler's input shapes (0 when they do not parse)."""
    try:
        if name == "aten::addmm":
            (m, k), (_, n) = shapes[1], shapes[2]
            return 2 * m * k * n
        if name == "aten::mm":
            (m, k), (_, n) = shapes[0], shapes[1]
            return 2 * m * k * n
        (b, m, k), (_, _, n) = shapes[0], shapes[1]
        return 2 * b * m * k * n
    except (ValueError, IndexError, TypeError):
        return 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default=None, choices=["damarl"],
                        help="profile the default damarl config (default: batch 32, one step per platoon step)")
    parser.add_argument("--eager", action="store_true", help="the eager update (default: compile_updates=True)")
    parser.add_argument("--steps", type=int, default=320, help="profiled platoon steps (default 320)")
    parser.add_argument("--rows", type=int, default=25, help="matmul shapes listed (default 25)")
    args = parser.parse_args()
    th.set_num_threads(1)
    model, round_steps = ab_model(args.config, compile_updates=not args.eager)
    rates = [timed_learn(model, round_steps) for _ in range(3)]  # compiles (first call), then warm
    print(f"unprofiled: {', '.join(f'{r:.1f}' for r in rates)} platoon steps/s "
          f"({1e3 / rates[-1]:.2f} ms per platoon step in the last round)")
    before = model.num_timesteps
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        start = time.perf_counter()
        model.learn(args.steps, reset_num_timesteps=False)
        seconds = time.perf_counter() - start
    steps = model.num_timesteps - before  # platoon steps; learn() stops at a whole VecEnv step
    rows = [(e.self_cpu_time_total, e.key, e.count, e.input_shapes)
            for e in prof.key_averages(group_by_input_shape=True) if e.key in MATMULS]
    rows.sort(key=lambda r: r[0], reverse=True)
    total_us = sum(r[0] for r in rows)
    flops = sum(matmul_flops(k, s) * c for _, k, c, s in rows)
    print(f"profiled: {steps} platoon steps in {seconds:.2f} s ({1e3 * seconds / steps:.2f} ms each, profiler "
          f"overhead included); matmuls {total_us / 1e3 / steps:.2f} ms per platoon step "
          f"({100 * total_us / 1e6 / seconds:.0f} %), {sum(r[2] for r in rows) / steps:.1f} calls, "
          f"{flops / steps / 1e6:.1f} MFLOP, {flops / total_us / 1e3:.1f} GFLOPS")
    print("| op | calls per step | µs per call | GFLOPS | input shapes |\n|---|---:|---:|---:|---|")
    for us, name, count, shapes in rows[:args.rows]:
        rate = matmul_flops(name, shapes) * count / us / 1e3 if us else 0.0
        print(f"| {name[6:]} | {count / steps:.2f} | {us / count:.1f} | {rate:.1f} | {shapes} |")


if __name__ == "__main__":
    main()
