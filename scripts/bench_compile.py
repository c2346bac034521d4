"""Same-process A/B of ``MATD3(compile_updates=True)`` against the eager update.

Two identical MATD3 models (same seed, buffers filled alike) learn in alternation, one with the
update's TD targets, critic loss and actor loss through ``torch.compile`` and one eager; the
median per-round ratio of their platoon steps/s is printed (a shared machine slows both alike).
The first round of the compiled model compiles (~30-60 s on one core; inductor caches it on
disk, so a second run starts faster) and is not timed::

    python scripts/bench_compile.py                  # batch 32 platoon rows, 1 gradient step per platoon step
    python scripts/bench_compile.py --config damarl  # the default damarl config
"""

from __future__ import annotations

import time

import torch as th

from bench_train import ab_model, ab_parser, ab_summary, alternate, timed_learn  # scripts/ is on sys.path


def main() -> None:
    args = ab_parser(__doc__).parse_args()
    th.set_num_threads(1)
    start = time.perf_counter()
    (eager, steps), (compiled, _) = ab_model(args.config), ab_model(args.config, compile_updates=True)
    print(f"built (the compiled model's first update compiled) in {time.perf_counter() - start:.0f} s", flush=True)
    rates = alternate({"eager": lambda: timed_learn(eager, steps),
                       "compile_updates": lambda: timed_learn(compiled, steps)}, args.rounds)
    print(ab_summary(rates))


if __name__ == "__main__":
    main()
