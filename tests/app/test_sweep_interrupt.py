"""Ctrl-C stops a sweep at any moment - also while the embedded cluster
starts, where it used to be ignored (the sweep ran on and exited 0) - with exit 130, the
finished rows kept, and no process of the sweep left. The moments are found from what the
command prints, never from the clock (issue 21, item 4)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from support.cli_output import without_progress
from support.processes import alive, children

ROOT = Path(__file__).resolve().parents[2]


def descendants(pid):
    out, todo = set(), [pid]
    while todo:
        for c in children(todo.pop()):
            if c not in out:
                out.add(c)
                todo.append(c)
    return out


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    art = tmp_path_factory.mktemp("sweep_interrupt") / "artifacts"
    subprocess.run(
        [sys.executable, "-m", "cstr_cosim", "--artifacts", str(art), "build"],
        check=True,
        capture_output=True,
        timeout=600,
        cwd=ROOT,
    )
    return art


@pytest.mark.slow
@pytest.mark.parametrize("moment", ["sweep setpoint:", "setpoint: 4/40 runs"])
def test_ctrl_c_stops_a_sweep_on_the_cluster_at_any_moment(built, moment, tmp_path):
    """(--no-resume: each moment from the start, whatever an earlier one left; TMPDIR of its
    own: the cluster's and the workers' temporary folders are gone with the sweep.)"""
    tmp = tmp_path / "TMPDIR"
    tmp.mkdir()
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cstr_cosim",
            "--artifacts",
            str(built),
            "-v",
            "sweep",
            "setpoint",
            "--workers",
            "2",
            "--no-resume",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=built.parent,
        env=dict(os.environ, PYTHONUNBUFFERED="1", TMPDIR=str(tmp)),
    )
    seen, family = [], set()
    try:
        for line in p.stdout:
            seen.append(line.rstrip("\n"))
            family |= descendants(p.pid)
            if line.startswith(moment):
                break
        else:
            pytest.fail(f"no line {moment!r}: {seen}")
        family |= descendants(p.pid)
        p.send_signal(signal.SIGINT)
        rest = p.stdout.read()
        p.wait(120)  # a bound against a hang, not a measurement
    finally:
        if p.poll() is None:
            p.kill()
        p.stdout.close()
    out = "\n".join(seen) + "\n" + rest
    assert p.returncode == 130, (p.returncode, out)
    assert "Traceback" not in out, out
    errors = [line for line in without_progress(rest) if line.startswith("cstr-cosim:")]
    assert errors and "interrupted" in errors[-1], out
    partial = built / "studies" / "setpoint" / "results.partial.csv"
    if moment.startswith("setpoint: 4/40"):
        assert partial.is_file() and len(partial.read_text().splitlines()) >= 1 + 4, out
        assert "finished runs kept in" in out
    end = time.monotonic() + 60
    while any(alive(pid) for pid in family) and time.monotonic() < end:
        time.sleep(0.1)
    assert [pid for pid in family if alive(pid)] == [], "processes of the sweep outlived it"
    assert list(tmp.iterdir()) == []  # (dask's scratch space was left here)


@pytest.mark.slow
def test_small_studies_run_serially_saying_so_and_large_ones_on_the_cluster(built):
    from cstr_cosim.studies import load_study
    from cstr_cosim.study_executors import cluster_pays_off

    assert cluster_pays_off(load_study("mismatch"), 2)[0]  # 400 runs x 3000 steps
    for name in ("step_size", "setpoint", "saturation_noise"):
        assert not cluster_pays_off(load_study(name), 2)[0], name
    assert not cluster_pays_off(load_study("mismatch"), 1)[0]  # one core: never
    proc = subprocess.run(
        [sys.executable, "-m", "cstr_cosim", "--artifacts", str(built), "sweep", "step_size"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=built.parent,
    )
    assert proc.returncode == 0, proc.stderr
    first = proc.stdout.splitlines()[0]
    runs = len(load_study("step_size").runs)
    assert first.startswith(f"sweep step_size: {runs} runs serially here: about ") and "--workers N" in first, first
