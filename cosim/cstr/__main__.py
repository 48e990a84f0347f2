"""``python -m cstr_cosim``: the same as the ``cstr-cosim`` command."""
from cosim.console import start  # notes a Ctrl-C from its first line on (see cosim.console)

start("cstr_cosim.cli")
