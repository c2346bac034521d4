"""Train the universal DAMARL model of issue 14 (``models/damarl-universal.zip``).

The recipe is ``scripts/recipes/damarl_universal.yaml`` (randomised platoon sizes 3..16, both
scenarios, per-vehicle delays; ``max_delay`` 1.5 s); this script is ``sb3_cacc train`` with it::

    python scripts/train_universal.py --out runs/universal-s0 --seed 0
    python scripts/train_universal.py --out /tmp/u --timesteps 2000 --set learner.learning_starts=500  # smoke run

Any other ``sb3_cacc train`` flag passes through (``--resume DIR``, ``--threads N``, ``--set KEY=VALUE``).
"""

from __future__ import annotations

import sys
from pathlib import Path

from sb3_cacc.cli import main

RECIPE = Path(__file__).resolve().parent / "recipes" / "damarl_universal.yaml"


def command(argv: list[str]) -> list[str]:
    """The ``sb3_cacc`` arguments: ``train --config RECIPE`` plus the user's flags."""
    if "--resume" in argv:  # a resumed run keeps its own config
        return ["train", *argv]
    return ["train", "--config", str(RECIPE), *argv]


if __name__ == "__main__":
    sys.exit(main(command(sys.argv[1:])))
