"""``python -m cstr_cosim``: the same as the ``cstr-cosim`` command."""
from cosim.startup import run

run("cstr_cosim.cli")
