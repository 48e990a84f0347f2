"""Dask clusters for the studies: an embedded, authenticated one, or an existing one.

The embedded cluster (:func:`open_client` without ``scheduler``) is a ``LocalCluster`` of
worker processes on 127.0.0.1 that speaks only TLS with temporary, in-memory credentials
(``distributed.Security.temporary()``): every connection needs the cluster's certificate, so
another local user cannot submit work. It serves no HTTP at all: distributed starts an HTTP
server (metrics, health, info routes) in the scheduler and in every worker even with
``dashboard_address=None``; here the scheduler is built with that server switched off, and
every worker imports :mod:`cstr_cosim.dask_worker_setup` as a preload, which does the same there
(and keeps the worker's log to CRITICAL lines, see there).

An existing cluster (``scheduler="tls://host:port"``) is reached with the security the user
gives (``--tls-ca-file/--tls-cert/--tls-key``) or, without them, with Dask's own
configuration (``distributed.comm.tls.*`` in the Dask config files or ``DASK_*`` variables).
"""

import contextlib
import logging
import os
import types
from pathlib import Path

from cosim.files import remove_temporary_folder, temporary_folder

DEFAULT_CONNECT_TIMEOUT = 5.0  # seconds; an unreachable scheduler is reported within it
PRELOAD = "cstr_cosim.dask_worker_setup"
# what the embedded cluster's own processes may log: CRITICAL lines only (why: dask_worker_setup)
SILENCE_LOGS = logging.CRITICAL


class SchedulerAddressError(ValueError):
    """A ``--scheduler`` address or security option that cannot work (a usage error)."""


class ClusterUnavailable(ConnectionError):
    """The scheduler could not be reached, or the cluster could not be started."""


def check_address(address):
    """Refuse a malformed scheduler address before any connection attempt."""
    from distributed.comm.addressing import parse_address
    from distributed.comm.registry import backends

    try:
        scheme, loc = parse_address(str(address), strict=True)
    except (ValueError, TypeError) as exc:
        raise SchedulerAddressError(
            f"--scheduler {address!r}: {exc} (valid: e.g. tls://HOST:PORT or tcp://HOST:PORT)"
        ) from None
    if scheme not in backends:
        raise SchedulerAddressError(
            f"--scheduler {address!r}: unknown protocol {scheme!r} (valid: {', '.join(sorted(backends))})"
        )
    if not loc or loc.startswith(":") or loc.endswith(":"):
        raise SchedulerAddressError(f"--scheduler {address!r}: no host and port (valid: {scheme}://HOST:PORT)")
    return scheme


def user_security(tls_ca_file=None, tls_cert=None, tls_key=None):
    """A ``distributed.Security`` from the user's certificate files, or None (then Dask's
    configuration applies). Names the option whose file is missing."""
    given = {"--tls-ca-file": tls_ca_file, "--tls-cert": tls_cert, "--tls-key": tls_key}
    if not any(given.values()):
        return None
    for option, value in given.items():
        if value is None and option != "--tls-key":
            raise SchedulerAddressError(f"{option} is required with the other --tls-* options")
        if value is not None and not Path(value).is_file():
            raise SchedulerAddressError(f"{option} {str(value)!r}: no such file")
    from distributed.security import Security

    return Security(
        tls_ca_file=str(tls_ca_file),
        tls_client_cert=str(tls_cert),
        tls_client_key=None if tls_key is None else str(tls_key),
        require_encryption=True,
    )


@contextlib.contextmanager
def scheduler_without_http():
    """While this is active, distributed servers built in this process open no HTTP port."""
    from distributed.node import ServerNode

    original = ServerNode.start_http_server
    ServerNode.start_http_server = no_http_server
    try:
        yield
    finally:
        ServerNode.start_http_server = original


def no_http_server(self, routes, dashboard_address, default_port=0, ssl_options=None):
    """Replacement of ``ServerNode.start_http_server`` that listens on nothing (what the
    server's shutdown reads of its HTTP side is kept: no applications)."""
    self.http_application = types.SimpleNamespace(applications=[])
    self.http_server = None


def _listening_http(node):
    return getattr(node, "http_server", None) is not None


@contextlib.contextmanager
def open_client(*, workers=None, scheduler=None, security=None, connect_timeout=DEFAULT_CONNECT_TIMEOUT):
    """A ``distributed.Client`` on the embedded secure cluster (``workers`` processes, default
    one per core) or on the existing cluster at ``scheduler``; closes what it opened."""
    from distributed import Client

    if scheduler:
        scheme = check_address(scheduler)
        if scheme == "tls":
            from distributed.security import Security

            sec = security if security is not None else Security()
            if sec.get_connection_args("client").get("ssl_context") is None:
                raise SchedulerAddressError(
                    f"--scheduler {scheduler}: a TLS scheduler needs credentials (valid: "
                    "--tls-ca-file and --tls-cert [--tls-key], or distributed.comm.tls.ca-file and "
                    "distributed.comm.tls.client.cert in the Dask configuration)"
                )
        try:
            client = Client(scheduler, security=security, timeout=connect_timeout)
        except (OSError, TimeoutError) as exc:
            raise ClusterUnavailable(
                f"cannot reach the Dask scheduler {scheduler} within {connect_timeout:g} s: {exc}"
            ) from None
        try:
            yield client
        finally:
            client.close()
        return
    with embedded_cluster(workers) as cluster:
        client = Client(cluster, security=cluster.security, timeout=max(connect_timeout, 30.0))
        try:
            yield client
        finally:
            client.close()


@contextlib.contextmanager
def embedded_cluster(workers=None):
    """A ``LocalCluster`` of ``workers`` processes (default one per core) on 127.0.0.1: TLS
    with temporary credentials, no dashboard, no HTTP port."""
    from distributed import LocalCluster
    from distributed.security import Security

    n = workers or os.cpu_count() or 1
    security = Security.temporary()
    # the workers' folders (and the FMU cache in them) in a private folder of this sweep,
    # not in a shared /tmp/dask-scratch-space another user could have made
    scratch = temporary_folder("cstr_cosim_dask_")
    # the scheduler and the nannies live in this process: their log as the workers' (CRITICAL
    # lines only) until the cluster is closed, its shutdown included
    log = logging.getLogger("distributed")
    level = log.level
    log.setLevel(SILENCE_LOGS)
    # dask's own scratch space (dask-scratch-space) in that folder too, not left in TMPDIR
    import dask

    config = dask.config.set({"temporary-directory": scratch})
    try:
        try:
            with scheduler_without_http():
                cluster = LocalCluster(
                    n_workers=n,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    protocol="tls://",
                    security=security,
                    dashboard_address=None,
                    worker_dashboard_address=None,
                    preload=[PRELOAD],
                    silence_logs=SILENCE_LOGS,
                    local_directory=scratch,
                )
        except Exception as exc:  # no cluster: nothing ran yet
            raise ClusterUnavailable(f"cannot start the local Dask cluster: {exc}") from None
        cluster.security = security
        try:
            if _listening_http(cluster.scheduler):
                raise ClusterUnavailable("the local Dask scheduler opened an HTTP port; refusing to run")
            yield cluster
        finally:
            cluster.close()
    finally:
        config.__exit__(None, None, None)
        log.setLevel(level)
        remove_temporary_folder(scratch)
