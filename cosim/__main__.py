"""``python -m cosim``: the generic master's command line (see cosim.cli)."""
from .console import start  # notes a Ctrl-C from its first line on (see cosim.console)

start("cosim.cli")
