"""Same-process A/B of ``sb3_cacc.common.acceleration.adam_step`` against ``optimizer.step()``.

Two identical MATD3 models (same seed, buffers filled alike) learn in alternation, one with the
learner's ``adam_step`` and one with plain ``optimizer.step()``; the median per-round ratio of
their platoon steps/s is printed (a shared machine slows both alike)::

    python scripts/bench_adam_step.py                  # batch 32 platoon rows, 1 gradient step per platoon step
    python scripts/bench_adam_step.py --config damarl  # the default damarl config
"""

from __future__ import annotations

import torch as th

from bench_train import ab_model, ab_parser, ab_summary, alternate, timed_learn  # scripts/ is on sys.path
from sb3_cacc.common import acceleration
from sb3_cacc.common.acceleration import adam_step


def main() -> None:
    args = ab_parser(__doc__).parse_args()
    th.set_num_threads(1)
    (plain, steps), (fast, _) = ab_model(args.config), ab_model(args.config)

    def learn_with(model, step):
        def learn() -> float:
            acceleration.adam_step = step  # the name the accelerated update calls
            return timed_learn(model, steps)
        return learn

    try:
        rates = alternate({"optimizer.step()": learn_with(plain, lambda opt: opt.step()),
                           "adam_step": learn_with(fast, adam_step)}, args.rounds)
    finally:
        acceleration.adam_step = adam_step
    print(ab_summary(rates))


if __name__ == "__main__":
    main()
