"""Isolated components (issue 30 item 3): ``Component(isolation="process")`` or
``RunSettings(isolation="process")`` runs an FMU in a worker process of its own. An FMU that
segfaults, aborts, exits or hangs - in fmi2Instantiate, in fmi2DoStep, in fmi2FreeInstance -
gives a CosimError naming the component, the call, the time and the signal (or exit status);
the rows so far are kept, the master lives on and frees the rest, and no worker is left.

Oracles: the in-process run of the same FMUs (the rows bit for bit); the Crash fixture (plain C,
tests/fixtures/c_crash) does what its instance name says."""

import os
import time
from pathlib import Path

import pytest

import cosim
from support.processes import alive, children, processes_with, wait_for
from cosim import Component, Connection, System

REF2 = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi2"
REF3 = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi3"


def workers(parent=None):
    """The isolated FMUs' worker processes alive now whose parent is ``parent`` (default: this
    process; another run on the machine has its own)."""
    mine = set(children(os.getpid() if parent is None else parent))
    return [pid for pid in processes_with("cosim.isolation_worker") if pid in mine]


@pytest.mark.parametrize("version", [2, 3])
def test_isolated_reference_fmus_give_the_in_process_rows(version):
    ref = REF2 if version == 2 else REF3
    comps = [Component("v", ref / "VanDerPol.fmu"), Component("f", ref / "Feedthrough.fmu")]
    conns = [Connection("v.x0", "f.Float64_continuous_input")]
    plain = cosim.simulate(System(comps, conns, stop_time=2.0, step_size=0.01))
    one = [Component("v", ref / "VanDerPol.fmu", isolation="process"), comps[1]]
    alone = cosim.simulate(System(one, conns, stop_time=2.0, step_size=0.01))
    every = cosim.simulate(System(comps, conns, stop_time=2.0, step_size=0.01), isolation="process")
    assert plain.status == alone.status == every.status == "complete"
    assert plain.values.tobytes() == alone.values.tobytes() == every.values.tobytes()
    assert workers() == []


def test_states_and_the_variable_step_mode_cross_the_process_boundary():
    comps = [Component("v", REF2 / "VanDerPol.fmu", isolation="process")]
    system = System(comps, [], stop_time=2.0, step_size=0.01)
    with cosim.Simulation(system, record=["v.x0"]) as sim:
        sim.initialize()
        sim.advance_to(1.0)
        saved = sim.save_state()
        sim.advance_to(2.0)
        first = sim.result().values.copy()
        sim.restore_state(saved)
        sim.advance_to(2.0)
        assert sim.result().values.tobytes() == first.tobytes()
    plain = cosim.simulate(
        System([Component("v", REF2 / "VanDerPol.fmu")], [], stop_time=2.0, step_size=0.01),
        variable_step=True,
        record=["v.x0"],
    )
    iso = cosim.simulate(system, variable_step=True, record=["v.x0"])
    assert plain.values.tobytes() == iso.values.tobytes()


@pytest.mark.parametrize(
    "name,words",
    [
        ("step_segfault", "signal SIGSEGV"),
        ("step_abort", "signal SIGABRT"),
        ("step_exit", "exit status 3"),
    ],
)
def test_a_crash_in_a_step_is_the_components_error_and_the_rows_are_kept(crash_fmu, name, words):
    comps = [Component(name, crash_fmu, isolation="process"), Component("ok", REF2 / "Feedthrough.fmu")]
    system = System(comps, [Connection(f"{name}.y", "ok.Float64_continuous_input")], stop_time=1.0, step_size=0.1)
    with pytest.raises(cosim.CosimError) as exc:
        cosim.simulate(system)
    e = exc.value
    assert (e.component, e.function, e.time) == (name, "fmi2DoStep", 0.5) and words in str(e)
    assert e.result is not None and e.result.status == "incomplete"
    assert list(e.result["time"]) == [0.0, 0.1, 0.2, 0.30000000000000004, 0.4, 0.5]
    assert workers() == []


@pytest.mark.slow
def test_a_hanging_step_is_killed_after_the_call_timeout(crash_fmu):
    system = System([Component("step_hang", crash_fmu, isolation="process")], [], stop_time=1.0, step_size=0.1)
    started = time.monotonic()
    with pytest.raises(
        cosim.CosimError, match=r"no answer within 1\.0 s \(isolation='process'\): its process was killed"
    ):
        cosim.simulate(system, call_timeout=1.0)
    assert time.monotonic() - started < 60  # a bound against a hang, not a measurement
    assert workers() == []


@pytest.mark.parametrize("how", ["segfault", "abort", "exit"])
def test_a_crash_in_instantiation_or_freeing_names_the_call(crash_fmu, how):
    system = System([Component(f"instantiate_{how}", crash_fmu, isolation="process")], [], stop_time=1.0, step_size=0.1)
    with pytest.raises(cosim.CosimError, match=f"instantiate_{how}: fmi2Instantiate failed with status 4"):
        cosim.simulate(system)
    # freeing: the run is complete, the rows are there; the worker's end is reported, not raised
    freeing = System([Component(f"free_{how}", crash_fmu, isolation="process")], [], stop_time=1.0, step_size=0.1)
    res = cosim.simulate(freeing, record=[f"free_{how}.counter"])
    assert res.status == "complete" and res[f"free_{how}.counter"][-1] == 10
    assert workers() == []


def test_isolation_is_refused_where_it_is_not_built(fixture_fmus):
    with pytest.raises(cosim.SystemDescriptionError, match="isolation"):
        Component("g", fixture_fmus["Gain"], isolation="thread")
    with pytest.raises(cosim.SystemDescriptionError, match="isolation"):
        cosim.simulate(REF2 / "Dahlquist.fmu", isolation="docker")
    me = System(
        [Component("v", REF2 / "VanDerPol.fmu", implementation="ModelExchange", isolation="process")],
        [],
        stop_time=1.0,
        step_size=0.1,
    )
    with pytest.raises(cosim.SystemDescriptionError, match="isolation='process' is for co-simulation components"):
        cosim.simulate(me)


def test_no_worker_outlives_a_master_killed_with_sigkill(crash_fmu, tmp_path):
    """kill -9 of the master: the workers die with it (PR_SET_PDEATHSIG), none is left."""
    import signal
    import subprocess
    import sys

    script = tmp_path / "master.py"
    script.write_text(
        "import cosim, sys\n"
        f"c = cosim.Component('step_hang', {str(crash_fmu)!r}, isolation='process')\n"
        "print('started', flush=True)\n"
        "cosim.simulate(cosim.System([c], [], stop_time=1.0, step_size=0.1))\n"
    )
    p = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "started"
        mine = wait_for(lambda: workers(p.pid))
        assert mine, "the worker did not start"
        p.send_signal(signal.SIGKILL)
        p.wait(30)
    finally:
        if p.poll() is None:
            p.kill()
        p.stdout.close()
    end = time.monotonic() + 30
    while any(alive(w) for w in mine) and time.monotonic() < end:
        time.sleep(0.05)
    assert [w for w in mine if alive(w)] == []


def test_the_ssd_annotation_round_trips_and_is_applied(crash_fmu, tmp_path):
    comps = [Component("step_exit", crash_fmu, isolation="process")]
    ssp = cosim.save_ssp(System(comps, [], stop_time=1.0, step_size=0.1), tmp_path / "iso.ssp", version="2.0")
    import zipfile

    ssd = zipfile.ZipFile(ssp).read("SystemStructure.ssd").decode()
    assert 'type="org.cstr-cosim.isolation"' in ssd and '<cc:Isolation kind="process"/>' in ssd
    loaded = cosim.load_system(ssp)
    assert loaded.components[0].isolation == "process" and loaded.warnings == []
    with pytest.raises(cosim.CosimError, match="exit status 3"):  # applied: the crash is contained
        cosim.simulate(loaded)
    loaded.close()
    bad = ssd.replace('kind="process"', 'kind="container"')
    (tmp_path / "SystemStructure.ssd").write_text(bad)
    import shutil

    shutil.copy(crash_fmu, tmp_path / "Crash.fmu")
    (tmp_path / "SystemStructure.ssd").write_text(bad.replace("resources/Crash.fmu", "Crash.fmu"))
    with pytest.raises(cosim.SystemDescriptionError, match="isolation 'container' is not supported"):
        cosim.load_system(tmp_path / "SystemStructure.ssd")


@pytest.mark.parametrize("signum", ["SIGINT", "SIGTERM"])
def test_a_signal_during_a_hanging_isolated_call_ends_the_run_at_once(crash_fmu, tmp_path, signum):
    """The command line: Ctrl-C (or SIGTERM) while an isolated FMU hangs in a step kills its
    worker and ends the command with the rows so far (exit 130 / 143), not after the timeout."""
    import signal
    import subprocess
    import sys

    ssp = cosim.save_ssp(
        System([Component("step_hang", crash_fmu, isolation="process")], [], stop_time=1.0, step_size=0.1),
        tmp_path / "hang.ssp",
    )
    out = tmp_path / "rows.csv"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cosim",
            "simulate",
            str(ssp),
            "--output-file",
            str(out),
            "--record",
            "step_hang.counter",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        mine = wait_for(lambda: workers(p.pid))
        assert mine, "the worker did not start"
        time.sleep(1.0)  # (in its hanging step by now: the steps before t = 0.5 take microseconds)
        started = time.monotonic()
        p.send_signal(getattr(signal, signum))
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert time.monotonic() - started < 30  # a bound against the 600 s timeout, not a measurement
    assert p.returncode == {"SIGINT": 130, "SIGTERM": 143}[signum], err
    assert "interrupted" in err or "terminated" in err, err
    rows = (tmp_path / "rows.incomplete.csv").read_text().splitlines()
    assert len(rows) >= 2  # the header and the rows before the hang
    assert [w for w in mine if alive(w)] == []


def test_input_tables_reach_isolated_fmus():
    """An input table sets an isolated FMU's inputs through the stand-in as an in-process one's."""
    import numpy as np

    fmu = REF2 / "Feedthrough.fmu"
    grid = np.linspace(0.0, 1.0, 11)
    signals = np.zeros(11, dtype=[("time", float), ("f.Float64_continuous_input", float)])
    signals["time"], signals["f.Float64_continuous_input"] = grid, 3.0 * grid
    runs = []
    for isolation in (None, "process"):
        system = System([Component("f", fmu, isolation=isolation)], [], stop_time=1.0, step_size=0.1)
        runs.append(cosim.simulate(system, input=signals, record=["f.Float64_continuous_output"]))
    assert runs[0].status == runs[1].status == "complete"
    assert runs[0].values.tobytes() == runs[1].values.tobytes()
    assert runs[1]["f.Float64_continuous_output"][-1] == 3.0


def test_a_call_timeout_without_isolation_is_refused_by_name():
    system = System([Component("v", REF2 / "VanDerPol.fmu")], [], stop_time=1.0, step_size=0.1)
    with pytest.raises(cosim.SystemDescriptionError, match="call_timeout: 5.0: no component runs isolated"):
        cosim.simulate(system, call_timeout=5.0)
    assert cosim.simulate(system, call_timeout=5.0, isolation="process").status == "complete"
