"""Train the universal DAMARL model of issue 14 (``models/damarl-universal.zip``).

The recipe is ``scripts/recipes/damarl_universal.yaml`` (randomised platoon sizes 3..16, both
scenarios, per-vehicle delays; ``max_delay`` 1.5 s); this script is ``sb3_cacc train`` with it::

    python scripts/train_universal.py --out runs/universal-s0 --seed 0
    python scripts/train_universal.py --out /tmp/u --timesteps 2000 --set learner.learning_starts=500  # smoke run

The shipped ``models/damarl-universal.zip`` is two stages (docs/experiments.md U1, U2): the
recipe to 800k platoon steps (seed 0, ``--set checkpoint_freq=50000``), then ``--finetune`` of that
checkpoint: 200k platoon steps (seed 1) with ``randomize.heterogeneous: 0.5``, so that half the
episodes give every vehicle of the platoon the same delay (long delays at large N included)::

    python scripts/train_universal.py --out runs/universal-s0 --seed 0 --set checkpoint_freq=50000
    python scripts/train_universal.py --finetune runs/universal-s0/checkpoints/model_800000_steps.zip \
        --out runs/universal-ft-s1 --seed 1

Any other ``sb3_cacc train`` flag passes through (``--resume DIR``, ``--threads N``, ``--set KEY=VALUE``).
"""

from __future__ import annotations

import sys
from pathlib import Path

from sb3_cacc.cli import main

RECIPE = Path(__file__).resolve().parent / "recipes" / "damarl_universal.yaml"


FINETUNE = ["env.randomize.heterogeneous=0.5", "timesteps=200000", "learner.learning_starts=10000",
            "checkpoint_freq=50000", "eval_freq=50000"]
"""The second stage's settings (``--finetune MODEL``), before the user's own ``--set``."""


def command(argv: list[str]) -> list[str]:
    """The ``sb3_cacc`` arguments: ``train --config RECIPE`` plus the user's flags; ``--finetune
    MODEL`` adds the second stage's settings and ``init_model=MODEL``."""
    if "--resume" in argv:  # a resumed run keeps its own config
        return ["train", *argv]
    argv = list(argv)
    if "--finetune" in argv:
        i = argv.index("--finetune")
        if i + 1 >= len(argv):
            raise SystemExit("train_universal.py: --finetune needs the model zip of the first stage")
        model = argv[i + 1]
        del argv[i : i + 2]
        return ["train", "--config", str(RECIPE), "--set", f"init_model={model}", *FINETUNE, *argv]
    return ["train", "--config", str(RECIPE), *argv]


if __name__ == "__main__":
    sys.exit(main(command(sys.argv[1:])))
