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

import argparse
import statistics
import time

import torch as th

from bench_train import make_matd3, make_recipe  # the models bench_train.py times (scripts/ is on sys.path)


def build(config: str | None, compile_updates: bool, warmup: int = 512):
    """A model with a filled buffer, and the platoon steps of one timed round."""
    if config is None:
        return make_matd3(warmup, n_platoons=16, n_vehicles=8, batch_size=32, compile_updates=compile_updates), 640
    return make_recipe(warmup, n_vehicles=8, steps=1600, overrides={"learner.compile_updates": compile_updates})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default=None, choices=["damarl"],
                        help="time the default damarl config (default: batch 32, one step per platoon step)")
    parser.add_argument("--rounds", type=int, default=12)
    args = parser.parse_args()
    th.set_num_threads(1)
    start = time.perf_counter()
    (eager, steps), (compiled, _) = build(args.config, False), build(args.config, True)
    print(f"built (the compiled model's first update compiled) in {time.perf_counter() - start:.0f} s", flush=True)
    rates: dict[str, list[float]] = {"eager": [], "compile_updates": []}
    for _ in range(args.rounds):
        for name, model in (("eager", eager), ("compile_updates", compiled)):
            start = time.perf_counter()
            model.learn(steps, reset_num_timesteps=False)
            rates[name].append(steps / (time.perf_counter() - start))
    ratio = statistics.median(b / a for a, b in zip(rates["eager"], rates["compile_updates"]))
    print(", ".join(f"{k} {statistics.median(v):.1f} platoon steps/s" for k, v in rates.items())
          + f"; median per-round ratio {ratio:.3f}")


if __name__ == "__main__":
    main()
