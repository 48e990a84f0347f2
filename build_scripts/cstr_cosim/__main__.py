"""``python -m cstr_cosim``: the same as the ``cstr-cosim`` command (its entry point, whose
import notes a signal before any other import of ours)."""

from .command import main

main()
