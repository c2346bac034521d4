"""``python -m sb3_cacc.tuning [tune flags]``: the ``tune`` subcommand without the rest of the CLI."""

import sys

from .command import main

sys.exit(main())
