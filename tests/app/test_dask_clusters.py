"""Sweeps on real Dask clusters. Remote workers need nothing but the installed
package (FMU bytes and cases travel with the work), the embedded cluster is TLS-only with
temporary credentials and serves no HTTP, and a sweep loses nothing when workers die (issue 10)."""

import json
import os
import shutil
import socket
import logging
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from cstr_cosim.cluster import open_client, user_security
from cstr_cosim.fmu_build.build import FmuSpec, build_spec
from cstr_cosim.runner import ensure_built
from cstr_cosim.studies import load_study
from cstr_cosim.study_executors import run_dask, run_serial
from cstr_cosim.study_outputs import PARTIAL, table_csv
from cstr_cosim.study_tasks import STATUS_INFRA

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
DASK = Path(sys.executable).with_name("dask")

CASE = """description = "small closed loop for cluster tests"
[experiment]
stop_time = 2.0
step_size = 0.01
[plant]
Da1 = 1.0
Da2 = 1.0
[controller]
k1 = -2.0
k2 = -3.0
[reference]
w2d = 0.5
"""

STUDY = """description = "four runs"
base = "base.toml"
[axes]
"controller.k0" = [0.0, -1.0]
"plant.Da1" = [0.9, 1.1]
[[figures]]
kind = "histogram"
x = "offset_w2"
group = "controller.k0"
file = "offset.png"
"""


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    """An artifacts folder with every FMU built (as `cstr-cosim build` leaves it)."""
    folder = tmp_path_factory.mktemp("artifacts")
    ensure_built(folder, log=lambda *_: None)
    return folder


def _client_folder(root, study=STUDY, case=CASE):
    client = root / "client"
    client.mkdir()
    (client / "base.toml").write_text(case)
    (client / "small.toml").write_text(study)
    return client


def _tls_files(folder):
    """One self-signed certificate and key for the scheduler, the workers and the client."""
    from distributed.security import Security

    sec = Security.temporary()
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "cert.pem").write_text(sec.tls_scheduler_cert)
    (folder / "key.pem").write_text(sec.tls_scheduler_key)
    return folder / "cert.pem", folder / "key.pem"


def _tls_args(cert, key):
    return ["--tls-ca-file", str(cert), "--tls-cert", str(cert), "--tls-key", str(key)]


@pytest.fixture
def remote_cluster(tmp_path):
    """A real `dask scheduler` and two `dask worker` processes on 127.0.0.1 (TLS), each in its
    own empty working folder with its own TMPDIR."""
    cert, key = _tls_files(tmp_path / "tls")
    procs = []

    def start(name, args):
        home = tmp_path / name
        (home / "tmp").mkdir(parents=True)
        env = dict(os.environ, TMPDIR=str(home / "tmp"))
        env.pop("PYTHONPATH", None)
        log = open(home / "log.txt", "w")
        procs.append(subprocess.Popen([str(DASK), *args], cwd=home, env=env, stdout=log, stderr=subprocess.STDOUT))
        return home

    sched_file = tmp_path / "tls" / "scheduler.json"
    start(
        "scheduler",
        [
            "scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--protocol",
            "tls",
            "--no-dashboard",
            "--scheduler-file",
            str(sched_file),
            *_tls_args(cert, key),
        ],
    )
    deadline = time.monotonic() + 60
    while not sched_file.is_file() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert sched_file.is_file(), (tmp_path / "scheduler" / "log.txt").read_text()
    address = json.loads(sched_file.read_text())["address"]
    homes = [
        start(
            f"worker{i}",
            [
                "worker",
                address,
                "--host",
                "127.0.0.1",
                "--nworkers",
                "1",
                "--nthreads",
                "1",
                "--no-dashboard",
                "--local-directory",
                str(tmp_path / f"worker{i}" / "local"),
                *_tls_args(cert, key),
            ],
        )
        for i in (1, 2)
    ]
    security = user_security(cert, cert, key)
    try:
        yield address, security, homes
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


@pytest.mark.slow
def test_remote_workers_read_no_client_file(artifacts, tmp_path, remote_cluster):
    address, security, homes = remote_cluster
    with open_client(scheduler=address, security=security, connect_timeout=10) as client:
        client.wait_for_workers(2, timeout=60)
    # the client's inputs: the built FMUs and the study with its base case, in one folder
    client_dir = _client_folder(tmp_path)
    fmu_dir = client_dir / "fmus"
    shutil.copytree(artifacts / "fmus", fmu_dir)
    study = load_study(client_dir / "small.toml")
    expected = table_csv(study, run_serial(study, fmu_dir))
    moved = tmp_path / "client-moved-away"

    def hide_client_files():  # once the graph is submitted, the client's files go
        client_dir.rename(moved)

    rows = run_dask(study, fmu_dir, scheduler=address, security=security, on_submitted=hide_client_files)
    assert not client_dir.exists() and moved.is_dir()
    assert [r["status"] for r in rows] == ["ok"] * 4, [r["error"] for r in rows]
    assert table_csv(study, rows) == expected
    # the FMU bytes reached the workers and were cached under their digest, in the workers'
    # own local directories
    cached = [p for home in homes for p in (home / "local").rglob("*.fmu")]
    assert cached and all("cstr-cosim-fmus" in p.parts for p in cached)
    assert {p.name for p in cached} <= {"Reactor.fmu", "Controller.fmu"}


@pytest.mark.slow
def test_cli_sweep_on_a_remote_tls_cluster(artifacts, tmp_path, remote_cluster):
    address, _, _ = remote_cluster
    client_dir = _client_folder(tmp_path)
    tls = tmp_path / "tls"
    out = tmp_path / "out"
    shutil.copytree(artifacts, out)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "cstr_cosim",
            "--artifacts",
            str(out),
            "sweep",
            str(client_dir / "small.toml"),
            "--scheduler",
            address,
            *_tls_args(tls / "cert.pem", tls / "key.pem"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    table = (out / "studies" / "small" / "results.csv").read_text().splitlines()
    assert len(table) == 5 and all(",ok," in line for line in table[1:])
    assert not (out / "studies" / "small" / PARTIAL).exists()
    # without credentials: refused in one line before any connection; with credentials of
    # another cluster: the scheduler refuses the connection, in one line
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "cstr_cosim",
            "--artifacts",
            str(out),
            "sweep",
            str(client_dir / "small.toml"),
            "--scheduler",
            address,
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "credentials" in proc.stderr, proc.stderr
    other_cert, other_key = _tls_files(tmp_path / "other")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "cstr_cosim",
            "--artifacts",
            str(out),
            "sweep",
            str(client_dir / "small.toml"),
            "--scheduler",
            address,
            "--connect-timeout",
            "3",
            *_tls_args(other_cert, other_key),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert proc.returncode == 1
    assert proc.stderr.count("\n") == 1 and "cannot reach" in proc.stderr, proc.stderr


def _listening_ports(proc):
    ports = set()
    for p in [proc] + proc.children(recursive=True):
        try:
            ports |= {c.laddr.port for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN}
        except psutil.NoSuchProcess:
            pass
    return ports


def _speaks_http(port):
    with socket.create_connection(("127.0.0.1", port), timeout=3) as s:
        s.settimeout(3)
        s.sendall(b"GET /health HTTP/1.0\r\nHost: localhost\r\n\r\n")
        try:
            return s.recv(16).startswith(b"HTTP/")
        except (socket.timeout, ConnectionError):
            return False


_INTRUDER = """
import sys
from distributed import Client
from distributed.security import Security
address, mode = sys.argv[1], sys.argv[2]
try:
    if mode == "plain":
        client = Client(address, timeout=5)
    elif mode == "tcp":
        client = Client(address.replace("tls://", "tcp://"), timeout=5)
    else:                               # a TLS client with credentials of its own
        client = Client(address, security=Security.temporary(), timeout=5)
    print(client.submit(sum, [1, 2]).result(timeout=5))
except Exception as exc:
    print("refused:", type(exc).__name__)
    sys.exit(3)
"""


@pytest.mark.slow
def test_embedded_cluster_is_tls_only_and_serves_no_http():
    me = psutil.Process()
    before = _listening_ports(me)
    with open_client(workers=2) as client:
        address = client.scheduler.address
        assert address.startswith("tls://127.0.0.1:")
        info = client.scheduler_info()
        comm = {address} | set(info["workers"]) | {w["nanny"] for w in info["workers"].values()}
        comm_ports = {int(a.rsplit(":", 1)[1]) for a in comm}
        opened = _listening_ports(me) - before
        assert opened == comm_ports  # the comm ports, nothing else
        assert not any(_speaks_http(p) for p in opened)
        assert client.submit(sum, [1, 2]).result() == 3
        for mode in ("plain", "tcp", "own-certificate"):
            proc = subprocess.run(
                [sys.executable, "-c", _INTRUDER, address, mode], capture_output=True, text=True, timeout=60
            )
            assert proc.returncode == 3, (mode, proc.stdout, proc.stderr)
        clients = client.run_on_scheduler(lambda dask_scheduler: list(dask_scheduler.clients))
        assert [c for c in clients if c != "fire-and-forget"] == [client.id]
        # a worker logs CRITICAL lines only, also while it closes (its heartbeat to the closed
        # scheduler logged an ERROR with a traceback after Ctrl-C of a sweep in one CI run):
        # the logger's own level, which distributed's silence_logs does not keep past close
        levels = client.run(lambda: logging.getLogger("distributed.worker").getEffectiveLevel())
        assert set(levels.values()) == {logging.CRITICAL}, levels


CRASH_CASE = CASE + '[fmus]\nreactor = "Crash.fmu"\n'
CRASH_STUDY = """description = "the run at Da1 = 1.5 kills its worker"
base = "base.toml"
[axes]
"plant.Da1" = [1.0, 1.5]
"""


@pytest.mark.slow
def test_a_worker_that_keeps_dying_is_a_failed_row_and_exit_1(artifacts, tmp_path):
    client_dir = _client_folder(tmp_path, CRASH_STUDY, CRASH_CASE)
    build_spec(
        FmuSpec(
            "Crash",
            "cosim_fixture_crash_slave.py",
            "cosim_fixture_crash_lib",
            source_dir=FIXTURES,
            equations="<p>test fixture</p>",
        ),
        client_dir,
    )
    out = tmp_path / "out"
    shutil.copytree(artifacts, out)
    env = dict(os.environ, DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="1")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "cstr_cosim",
            "--artifacts",
            str(out),
            "sweep",
            str(client_dir / "small.toml"),
            "--workers",
            "2",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        env=env,
    )
    assert proc.returncode == 1, proc.stdout + proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert "1 of 2 runs failed for infrastructure reasons" in last and "died" in last, proc.stderr
    table = (out / "studies" / "small" / "results.csv").read_text().splitlines()
    assert table[1].split(",")[2] == "ok"
    assert table[2].split(",")[2] == STATUS_INFRA and "KilledWorker" in table[2]
    assert not (out / "studies" / "small" / PARTIAL).exists()


def test_rows_are_kept_as_they_finish(artifacts, tmp_path):
    """An interrupted sweep keeps its finished rows in the partial table."""
    from cstr_cosim.study_outputs import PartialTable

    client_dir = _client_folder(tmp_path)
    study = load_study(client_dir / "small.toml")
    out = tmp_path / "out"
    seen = []

    def stop_after_two(row):
        partial(row)
        seen.append(row)
        if len(seen) == 2:
            raise KeyboardInterrupt

    with PartialTable(study, out) as partial, pytest.raises(KeyboardInterrupt):
        run_serial(study, artifacts / "fmus", on_row=stop_after_two)
    lines = (out / PARTIAL).read_text().splitlines()
    assert len(lines) == 3 and lines[0].startswith("run,") and not (out / "results.csv").exists()


@pytest.mark.slow
@pytest.mark.parametrize(
    "args,code,text",
    [
        (["--workers", "-1"], 2, "below 0"),
        (["--scheduler", "nonsense://x"], 2, "unknown protocol"),
        (["--scheduler", "tls://127.0.0.1"], 2, "--scheduler"),
        (["--scheduler", "tcp://127.0.0.1:1", "--connect-timeout", "3"], 1, "cannot reach"),
        (["--tls-cert", "nope.pem"], 2, "--tls"),
    ],
)
def test_sweep_option_errors_are_one_line_and_fast(artifacts, tmp_path, args, code, text):
    client_dir = _client_folder(tmp_path)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "cstr_cosim",
            "--artifacts",
            str(artifacts),
            "sweep",
            str(client_dir / "small.toml"),
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )  # a bound, not a measurement
    assert proc.returncode == code, proc.stderr
    assert text in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 or proc.returncode == 2


@pytest.mark.parametrize(
    "edit,key",
    [
        (lambda s: s.replace('x = "offset_w2"', 'x = "offset_w3"'), "figures[0].x"),
        (lambda s: s.replace('file = "offset.png"', 'file = "../offset.png"'), "figures[0].file"),
        (lambda s: s.replace('file = "offset.png"', 'file = "offset.png"\ncolour = "red"'), "figures[0].colour"),
        (lambda s: "seed = -3\n" + s, "seed"),
        (lambda s: 'seed = "one"\n' + s, "seed"),
        (lambda s: s.replace("[0.0, -1.0]", '["a", -1.0]'), "controller.k0"),
        (
            lambda s: s.replace('"controller.k0" = [0.0, -1.0]', '"controller.k0" = {linspace = [0, -1, 1000000]}'),
            "axes.controller.k0.linspace",
        ),
        (lambda s: s.replace('"controller.k0" = [0.0, -1.0]', '"sensor.seed" = [4294967297]'), "sensor.seed"),
        (lambda s: s.replace('"controller.k0" = [0.0, -1.0]', '"sensor.noise_std" = [nan]'), "sensor.noise_std"),
    ],
)
def test_every_study_setting_is_checked_before_any_run(tmp_path, edit, key):
    from cstr_cosim.cases import CaseError

    client_dir = _client_folder(tmp_path, edit(STUDY))
    with pytest.raises(CaseError) as info:
        load_study(client_dir / "small.toml")
    assert key in str(info.value), str(info.value)
