"""Start a command line with Ctrl-C covered from its first import: ``run("pkg.cli")`` notes
a Ctrl-C while ``pkg.cli`` is imported and says it in one line (exit status 130); from the
module's ``main()`` on, its own handling takes over. For ``python -m`` entry points."""
import importlib
import signal
import sys


def run(module):
    pressed = []
    early = signal.getsignal(signal.SIGINT) is signal.default_int_handler
    if early:
        signal.signal(signal.SIGINT, lambda signum, frame: pressed.append(signum))
    cli = importlib.import_module(module)
    if early:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if pressed:
        print(f"{cli.NAME}: interrupted", file=sys.stderr)
        sys.exit(130)
    sys.exit(cli.main())
