"""``python -m cosim``: the generic master's command line (see cosim.cli)."""

import _signal  # the interpreter's own, already loaded: a signal is noted before any import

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

from .console import start  # noqa: E402

start("cosim.cli", _handler, _pressed)
