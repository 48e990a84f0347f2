"""The ``cstr-cosim`` console script's entry point (``cstr_cosim.command:main``). Its import
installs, before any other import of ours, a handler of SIGINT, SIGTERM and SIGHUP that only
notes the signal (with the interpreter's own ``_signal``, as ``python -m cstr_cosim`` does in
``__main__``), so that a signal that comes while the command's modules are imported - before
:func:`cstr_cosim.cli.main` could handle it - ends the command with one line and exit status
128 + the signal, not by the signal (the script pip writes imports this module, then calls
``main()``). Only a signal before the interpreter runs this module's first line ends it by
the signal, as it does any Python program."""

import _signal

_pressed = []
_handler = None
for _name, _default in (
    ("SIGINT", _signal.default_int_handler),
    ("SIGTERM", _signal.SIG_DFL),
    ("SIGHUP", _signal.SIG_DFL),
):
    _signum = getattr(_signal, _name, None)
    if _signum is not None and _signal.getsignal(_signum) is _default:  # (not ignored)
        _handler = _handler or (lambda signum, frame: _pressed.append(signum))  # noqa: E731
        _signal.signal(_signum, _handler)


def main():
    """Run ``cstr-cosim`` (:func:`cstr_cosim.cli.main` through :func:`cosim.console.start`,
    which adopts the signals noted so far); exits with its status."""
    from cosim.console import start

    start("cstr_cosim.cli", _handler, _pressed)
