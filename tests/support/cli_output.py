"""What the commands print, read the way a test must read it on a loaded machine: progress
lines (``label: t = 1/10 (10 %)``, ``label: 40/400 runs (10 %)``) appear once a run has gone
on for a few seconds, so whether there are any depends on the machine's speed."""

import re

PROGRESS = re.compile(r"^\S+: (t = \S+/\S+|\d+/\d+ runs) \(\d+ %\)$")


def without_progress(stderr):
    """The lines of ``stderr`` that are not progress lines."""
    return [line for line in stderr.strip().splitlines() if not PROGRESS.match(line)]
