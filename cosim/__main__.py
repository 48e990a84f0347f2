"""``python -m cosim``: the generic master's command line (see cosim.cli)."""
import sys

from .cli import main

sys.exit(main())
