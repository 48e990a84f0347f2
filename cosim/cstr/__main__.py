"""``python -m cstr_cosim``: the same as the ``cstr-cosim`` command."""
import _signal  # the interpreter's own, already loaded: Ctrl-C is noted before any import

_pressed = []
_handler = None
if _signal.getsignal(_signal.SIGINT) is _signal.default_int_handler:    # (not ignored)
    _handler = lambda signum, frame: _pressed.append(signum)  # noqa: E731
    _signal.signal(_signal.SIGINT, _handler)

from cosim.console import start  # noqa: E402

start("cstr_cosim.cli", _handler, _pressed)
