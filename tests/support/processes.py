"""The processes a test watches: the children of a process (Linux /proc)."""
from pathlib import Path


def children(pid):
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []
