"""Start a command line with Ctrl-C covered from its first import, for ``python -m`` entry
points. Their ``__main__`` installs a handler that only notes a Ctrl-C (with the interpreter's
own ``_signal``: nothing is imported before it), then calls ``run("pkg.cli", handler,
pressed)``: the handler stays until the module's ``main()`` takes over in
:func:`cosim.cli.defer_interrupts` (which adopts what it noted), so a Ctrl-C at any moment
ends in one line and exit status 130."""
import importlib
import sys

EARLY = None           # (handler, list of noted signals) until defer_interrupts takes over


def run(module, handler, pressed):
    """Import ``module`` and exit with its ``main()``. ``handler``: the early SIGINT handler
    (None when Ctrl-C is ignored and none was installed), ``pressed``: the list it appends to."""
    global EARLY
    if handler is not None:
        EARLY = (handler, pressed)
    cli = importlib.import_module(module)
    sys.exit(cli.main())
