"""Dask worker preload of the embedded cluster: the worker opens no HTTP port.

distributed starts an HTTP server (prometheus metrics, health, info) in every worker, even
without a dashboard. Imported as a preload (``preload=["cstr_cosim.dask_no_http"]``), which
happens while the worker is constructed and before it starts its servers, this module
replaces that server with nothing, in the worker's own process only.
"""
from distributed.node import ServerNode

from .cluster import no_http_server

ServerNode.start_http_server = no_http_server


def dask_setup(worker):
    """Called by distributed once the worker exists: check that the patch held."""
    if getattr(worker, "http_server", None) is not None:       # pragma: no cover - guard
        raise RuntimeError("cstr_cosim.dask_no_http: the worker opened an HTTP server")
