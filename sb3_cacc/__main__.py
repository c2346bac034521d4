"""``python -m sb3_cacc`` is the ``sb3_cacc`` command."""

import sys

from .cli import main

sys.exit(main())
