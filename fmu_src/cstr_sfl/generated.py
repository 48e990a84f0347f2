"""Code generated at run time (the plant's equations, the integrators), compiled so that
tracebacks, pdb and inspect show its lines."""

import hashlib
import linecache


def compile_source(src, what):
    """``src`` compiled under a file name ``<what #hash>`` whose lines are registered in
    linecache (the same source, the same name: nothing accumulates)."""
    name = f"<{what} #{hashlib.sha256(src.encode()).hexdigest()[:12]}>"
    linecache.cache[name] = (len(src), None, src.splitlines(True), name)
    return compile(src, name, "exec")
