"""``python -m cosim``: the generic master's command line (see cosim.cli)."""
from .startup import run

run("cosim.cli")
