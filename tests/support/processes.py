"""The processes a test watches (Linux /proc): those with a marker in their command line, the
children of a process, whether one is alive, and waiting until the marked ones are gone."""

import time
from pathlib import Path


def children(pid):
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def alive(pid):
    """Whether process ``pid`` exists and is no zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except (OSError, IndexError):
        return False


def processes_with(marker):
    """Live (not zombie) processes whose command line contains ``marker``."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes()
            state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            continue
        if marker.encode() in cmd and state not in ("Z", "X"):
            found.append(int(d.name))
    return found


def named(name):
    """Live processes whose name (/proc/PID/comm) is ``name`` (a forked worker's: cosim-worker)."""
    found = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and (d / "comm").read_text().strip() == name and alive(int(d.name)):
                found.append(int(d.name))
        except OSError:
            continue
    return found


def wait_for(found, limit=60.0):
    """``found()`` as soon as it is truthy, polled for at most ``limit`` seconds (then its last value)."""
    end = time.monotonic() + limit
    value = found()
    while not value and time.monotonic() < end:
        time.sleep(0.05)
        value = found()
    return value


def wait_gone(marker, limit=60.0):
    """The processes with ``marker`` still alive after ``limit`` seconds (none, normally
    within a fraction of a second)."""
    end = time.monotonic() + limit
    while processes_with(marker) and time.monotonic() < end:
        time.sleep(0.1)
    return processes_with(marker)
