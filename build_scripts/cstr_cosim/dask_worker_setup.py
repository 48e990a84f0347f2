"""Dask worker preload of the embedded cluster: the worker opens no HTTP port and logs only
what is CRITICAL.

distributed starts an HTTP server (prometheus metrics, health, info) in every worker, even
without a dashboard. Imported as a preload (``preload=["cstr_cosim.dask_worker_setup"]``),
which happens while the worker is constructed and before it starts its servers, this module
replaces that server with nothing, in the worker's own process only.

A worker's ERROR lines are its side of what the sweep reports itself (a task's exception or a
lost worker becomes a row) or of the sweep's own shutdown (after Ctrl-C the scheduler closes
first and a worker's heartbeat logs a traceback). ``silence_logs`` of the cluster only lowers
the handlers while the worker runs and restores them when it closes; the logger's own level
set here holds until the process ends.
"""

import logging

from distributed.node import ServerNode

from .cluster import SILENCE_LOGS, no_http_server

ServerNode.start_http_server = no_http_server  # type: ignore[method-assign]  # a patch, on purpose
logging.getLogger("distributed").setLevel(SILENCE_LOGS)


def dask_setup(worker):
    """Called by distributed once the worker exists: check that the patch held."""
    if getattr(worker, "http_server", None) is not None:  # pragma: no cover - guard
        raise RuntimeError("cstr_cosim.dask_worker_setup: the worker opened an HTTP server")
