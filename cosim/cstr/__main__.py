"""``python -m cstr_cosim``: the same as the ``cstr-cosim`` command."""
import sys

from .cli import main

sys.exit(main())
