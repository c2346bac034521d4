"""Same-process A/B of ``sb3_cacc.common.optim.adam_step`` against ``optimizer.step()``.

Two identical MATD3 models (same seed, buffers filled alike) learn in alternation, one with the
learner's ``adam_step`` and one with plain ``optimizer.step()``; the median per-round ratio of
their platoon steps/s is printed (a shared machine slows both alike)::

    python scripts/bench_adam_step.py                  # batch 32 platoon rows, 1 gradient step per platoon step
    python scripts/bench_adam_step.py --config damarl  # the default damarl config
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch as th

import sb3_cacc.matd3.algo as algo
from bench_train import make_matd3, make_recipe  # the models bench_train.py times (scripts/ is on sys.path)
from sb3_cacc.common.optim import adam_step


def build(config: str | None, warmup: int = 512):
    """A model with a filled buffer, and the platoon steps of one timed round."""
    if config is None:
        return make_matd3(warmup, n_platoons=16, n_vehicles=8, batch_size=32), 640
    return make_recipe(warmup, n_vehicles=8, steps=1600)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default=None, choices=["damarl"],
                        help="time the default damarl config (default: batch 32, one step per platoon step)")
    parser.add_argument("--rounds", type=int, default=12)
    args = parser.parse_args()
    th.set_num_threads(1)
    (plain, steps), (fast, _) = build(args.config), build(args.config)
    rates: dict[str, list[float]] = {"optimizer.step()": [], "adam_step": []}
    for _ in range(args.rounds):
        for name, model, step in (("optimizer.step()", plain, lambda opt: opt.step()), ("adam_step", fast, adam_step)):
            algo.adam_step = step  # the learner's module-level name
            start = time.perf_counter()
            model.learn(steps, reset_num_timesteps=False)
            rates[name].append(steps / (time.perf_counter() - start))
    algo.adam_step = adam_step
    ratio = statistics.median(b / a for a, b in zip(rates["optimizer.step()"], rates["adam_step"]))
    print(", ".join(f"{k} {statistics.median(v):.1f} platoon steps/s" for k, v in rates.items())
          + f"; median per-round ratio {ratio:.3f}")


if __name__ == "__main__":
    main()
