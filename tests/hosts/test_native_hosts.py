"""Our SSP in native (C++) hosts that load the FMUs' libraries into a process without Python.

ecos 0.7.2 (the `ecos` program of ecospy) runs paper case 2 from our `.ssp` under `env -i`:
the only variables it gets are LD_LIBRARY_PATH for its own libtbb and TMPDIR (it leaves its
unzipped SSP in the temporary folder). These tests need the FMUs' guard to load libpython
itself; until then run them with CSTR_TEST_PRELOAD=1 (adds LD_PRELOAD and PYTHONHOME).

ecos's algorithm, measured: Jacobi. Every step it steps all instances, then transfers all
outputs (`fixed_step_algorithm.cpp`, `simulation.cpp`); its w1, w2 equal our
method="jacobi" trace to the 6 decimals it writes and differ from Gauss-Seidel by 2.3e-3.
It logs the controller's u after setting w(t_n) (direct feedthrough) but hands that u to the
reactor only at the next exchange, so its `controller::u` at t_n is the u our Jacobi master
exchanges at t_(n+1); its `reactor::u` (what the reactor gets) equals ours at every t_n.
"""

import csv
import re
import stat
import subprocess

import numpy as np
import pytest

import cosim
from support.host_cases import case2_ssp, host_env, our_trace
from support.host_venvs import host_venv

HALF_DIGIT = 0.5e-6 + 1e-12  # ecos writes values with 6 decimals (%f)


def ecos_program():
    """ecospy's `ecos` binary (made executable: the wheel ships it without the x bit) and the
    folder of its libtbb."""
    venv = host_venv("ecos")
    binaries = next(venv.glob("lib/python3*/site-packages/ecospy/binaries"))
    for name in ("ecos", "proxyfmu"):
        p = binaries / name
        p.chmod(p.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return binaries / "ecos", venv / "lib"


def read_ecos_csv(path):
    """{column: float array} of ecos's CSV (header `iterations, time, comp::var[REAL], ...`)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f, skipinitialspace=True))
    names = [re.sub(r"\[\w+\]$", "", n).replace("::", ".") for n in rows[0]]
    data = np.array([[float(x) for x in r] for r in rows[1:]])
    return {n: data[:, i] for i, n in enumerate(names)}


@pytest.fixture(scope="module")
def ecos_run(fmus, tmp_path_factory):
    """ecos on case 2 (debug log level): its exit status, log, CSV columns, and our SSP."""
    ecos, libdir = ecos_program()
    work = tmp_path_factory.mktemp("ecos")
    ssp = case2_ssp(fmus["Reactor"].parent, work / "case2.ssp")
    (work / "tmp").mkdir()
    done = subprocess.run(
        [
            str(ecos),
            "simulate",
            "--path",
            str(ssp),
            "--stopTime",
            "10",
            "--stepSize",
            "0.001",
            "--parameterSet",
            "case2",
            "--logLevel",
            "debug",
        ],
        cwd=work,
        env=host_env(LD_LIBRARY_PATH=libdir, TMPDIR=work / "tmp"),
        capture_output=True,
        text=True,
        timeout=600,
    )
    out = work / "case2.csv"
    return {
        "rc": done.returncode,
        "log": done.stdout + done.stderr,
        "ssp": ssp,
        "csv": read_ecos_csv(out) if out.is_file() else None,
        "path": out,
    }


def test_ecos_runs_clean(ecos_run):
    """Exit 0, both instances got the parameter set, and no error or warning in its debug log
    (our FMUs' own log messages appear there too, e.g. `fmi2Error fmi2Instantiate: ...`)."""
    log = ecos_run["log"]
    assert ecos_run["rc"] == 0, log[-3000:]
    assert "Parameterset 'case2' applied to 2 instances" in log, log[-3000:]
    bad = [
        ln for ln in log.splitlines() if re.search(r"error|warn|fatal|discard|undefined symbol|cannot|fail", ln, re.I)
    ]
    assert not bad, "\n".join(bad)
    assert ecos_run["csv"] is not None, log[-3000:]


def test_ecos_trace_is_not_zeros(ecos_run):
    """A host whose FMUs did not load writes a CSV of zeros with exit status 0: that fails."""
    e = ecos_run["csv"]
    assert e is not None
    assert len(e["time"]) == 10001 and e["time"][-1] == pytest.approx(10.0, abs=1e-9)
    assert np.all(e["controller.k1"] == -7.0) and np.all(e["controller.w2d"] == 1.0)
    assert e["reactor.w1"][-1] == pytest.approx(2.0, abs=1e-3)
    assert e["reactor.w2"][-1] == pytest.approx(1.0, abs=1e-3)
    assert np.abs(e["controller.u"]).max() > 1.0


def test_ecos_writes_no_309_digit_number_for_every_variable(ecos_run):
    """Issue 27 item 14: ecos writes every variable with %f on every row; the Controller's
    "no limit" was u_max = DBL_MAX, 309 digits per row (8.9 MB for case 2). Now limit_u = 0
    says it and the bounds are ordinary numbers."""
    path = ecos_run["path"]
    assert path.is_file(), ecos_run["log"][-3000:]
    with open(path, newline="") as f:
        rows = list(csv.reader(f, skipinitialspace=True))
    header, body = rows[0], rows[1:]
    assert any("u_max" in n for n in header) and any("limit_u" in n for n in header), header
    longest = max(len(x) for r in body for x in r)
    assert longest <= 20, longest
    assert path.stat().st_size < 4_000_000, path.stat().st_size  # 8.9 MB before, 2.8 MB now


def test_ecos_equals_our_jacobi_trace(ecos_run):
    """Equal to our method="jacobi" run of the same SSP to the digits ecos writes."""
    e = ecos_run["csv"]
    assert e is not None
    ours = our_trace(ecos_run["ssp"], "jacobi", ("reactor.w1", "reactor.w2", "controller.u", "reactor.u"))
    assert len(e["time"]) == len(ours.values)
    assert np.abs(e["time"] - ours["time"]).max() <= 1e-9
    for name in ("reactor.w1", "reactor.w2", "reactor.u"):
        assert np.abs(e[name] - ours[name]).max() <= HALF_DIGIT, name
    # logged one exchange before the reactor gets it (see the module docstring)
    assert np.abs(e["controller.u"][:-1] - ours["controller.u"][1:]).max() <= HALF_DIGIT


def test_ecos_is_not_gauss_seidel(ecos_run):
    """The algorithm measured: our Gauss-Seidel trace is far from ecos's (2.3e-3 in w1)."""
    e = ecos_run["csv"]
    assert e is not None
    gs = our_trace(ecos_run["ssp"], "gauss-seidel")
    assert np.abs(e["reactor.w1"] - gs["reactor.w1"]).max() > 1e-3


def ecos_simulate(ssp, work, stop_time):
    """ecos on `ssp` (case 2's parameter set) from `work`: its exit status and log."""
    ecos, libdir = ecos_program()
    (work / "tmp").mkdir(exist_ok=True)
    done = subprocess.run(
        [
            str(ecos),
            "simulate",
            "--path",
            str(ssp),
            "--stopTime",
            str(stop_time),
            "--stepSize",
            "0.001",
            "--parameterSet",
            "case2",
        ],
        cwd=work,
        env=host_env(LD_LIBRARY_PATH=libdir, TMPDIR=work / "tmp"),
        capture_output=True,
        text=True,
        timeout=600,
    )
    return done.returncode, done.stdout + done.stderr


@pytest.mark.slow
def test_ecos_runs_our_fmi3_fmus_from_ssp_1_0_only(fmus3, tmp_path):
    """What docs/hosts.md says of ecos and FMI 3.0: it runs our FMI 3.0 FMUs from an SSP 1.0 file
    (as our Jacobi master does, to the digits it writes) and refuses an SSP 2.0 file by its
    version."""
    for version in ("1.0", "2.0"):
        (tmp_path / version).mkdir()
    one = case2_ssp(fmus3["Reactor"].parent, tmp_path / "1.0" / "case2.ssp", version="1.0")
    rc, log = ecos_simulate(one, tmp_path / "1.0", 1.0)
    assert rc == 0, log[-3000:]
    e = read_ecos_csv(tmp_path / "1.0" / "case2.csv")
    ours = cosim.simulate(one, method="jacobi", stop_time=1.0, record=["reactor.w1", "reactor.w2"])
    n = len(e["time"])  # ecos adds up its time: it may end a row early
    assert n >= 1000 and np.abs(e["time"] - ours["time"][:n]).max() <= 1e-9
    for name in ("reactor.w1", "reactor.w2"):
        assert np.abs(e[name] - ours[name][:n]).max() <= HALF_DIGIT, name
    two = case2_ssp(fmus3["Reactor"].parent, tmp_path / "2.0" / "case2.ssp", version="2.0")
    rc, log = ecos_simulate(two, tmp_path / "2.0", 1.0)
    assert rc != 0 and "Unsupported SSP version: '2.0'" in log, log[-3000:]
