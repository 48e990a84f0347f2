"""The status of a row of a study's table (a ``str``: the table's text is its value)."""

from enum import StrEnum


class RowStatus(StrEnum):
    """How a study's run ended: ``OK`` (ran to its stop time, metrics computed), ``FAILED``
    (the run itself failed: an FMU refused a value, the plant blew up), ``INFRA`` (something
    around it did: a worker died, an FMU was not available)."""

    OK = "ok"
    FAILED = "failed"
    INFRA = "infrastructure"
