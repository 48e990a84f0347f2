"""Runs on several workers (issue 30 item 1): ``workers=N`` steps a system's connected groups at
the same time, the first partition in this process, the others in worker processes.

Oracle: the serial run (``workers=1``) of the same system, bit for bit - rows, column names and
order, dtypes - for either method, an algebraic loop, recorded variables, output intervals,
input tables, start values, saved states, termination and failures. What cannot be split is
said (fewer workers used, and why) or refused by name (the variable-step mode)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim import Component, Connection, System
from support.processes import alive, children, named, processes_with, wait_for

REF2 = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi2"
REF3 = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi3"


def partition_workers(parent=None):
    """The partition workers alive now whose parent is ``parent`` (default: this process): forked
    (named cosim-worker) or spawned (``python -m cosim.partition_worker``)."""
    mine = set(children(os.getpid() if parent is None else parent))
    return [pid for pid in named("cosim-worker") + processes_with("cosim.partition_worker") if pid in mine]


def groups(n, ref=REF2, stop_time=2.0, step_size=0.01):
    """n loops of a VanDerPol feeding a Feedthrough (n connected groups)."""
    comps, conns = [], []
    for i in range(n):
        comps += [Component(f"v{i}", ref / "VanDerPol.fmu"), Component(f"f{i}", ref / "Feedthrough.fmu")]
        conns.append(Connection(f"v{i}.x0", f"f{i}.Float64_continuous_input"))
    return System(comps, conns, stop_time=stop_time, step_size=step_size)


def same(a, b):
    assert a.values.dtype == b.values.dtype
    assert a.values.tobytes() == b.values.tobytes()


@pytest.mark.parametrize("method", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("ref", [REF2, REF3], ids=["fmi2", "fmi3"])
def test_the_rows_are_the_serial_runs_for_any_number_of_workers(method, ref):
    system = groups(4, ref)
    # (the Reference FMUs 3.0 may return early: then every component runs in one process)
    kw = dict(method=method, record=["v1.x1", "v3.mu"], output_interval=0.05, early_return=False)
    serial = cosim.simulate(system, **kw)
    for n in (2, 3, 4):  # whole connected groups in each process
        res = cosim.simulate(system, workers=n, **kw)
        same(res, serial)
        assert res.status == "complete" and res.stats["workers"] == n
        assert sorted(c for p in res.stats["partitions"] for c in p) == sorted(c.name for c in system.components)
        assert all(len(p) % 2 == 0 for p in res.stats["partitions"])  # (a loop is v_i and f_i)
        assert res.stats["do_step_calls"] == serial.stats["do_step_calls"]
    res = cosim.simulate(system, workers=8, **kw)  # more workers than groups: the groups split
    same(res, serial)
    assert res.stats["partitions"] == [[c.name] for c in system.components]
    assert res.stats["do_step_calls"] == serial.stats["do_step_calls"]
    assert partition_workers() == []


@pytest.mark.parametrize("method", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("ref", [REF2, REF3], ids=["fmi2", "fmi3"])
def test_one_connected_group_split_over_workers_gives_the_serial_rows(method, ref):
    """A VanDerPol feeding a Feedthrough, and one more: each component in a process of its own,
    the exchanged values through shared memory (cosim.lockstep)."""
    system = groups(2, ref)
    system.connections.append(Connection("f0.Float64_continuous_output", "f1.Float64_discrete_input"))  # one group
    kw = dict(method=method, record=["v1.x1", "f1.Float64_discrete_output"], output_interval=0.05, early_return=False)
    serial = cosim.simulate(system, **kw)
    for n in (2, 3, 4):
        res = cosim.simulate(system, workers=n, **kw)
        same(res, serial)
        assert res.stats["workers"] == n and res.message.endswith(f"on {n} workers")
    assert partition_workers() == []


def test_an_algebraic_loop_and_start_values_in_partitions(fixture_fmus):
    gain = fixture_fmus["Gain"]
    comps, conns, params = [], [], {}
    for i in range(3):  # a loop of two gains per group: y_a = 0.5 y_b + c, y_b = 0.25 y_a
        comps += [Component(f"a{i}", gain), Component(f"b{i}", gain)]
        conns += [Connection(f"a{i}.y", f"b{i}.u"), Connection(f"b{i}.y", f"a{i}.u")]
        params.update({f"a{i}.k": 0.5, f"a{i}.c": 1.0 + i, f"b{i}.k": 0.25})
    system = System(comps, conns, stop_time=1.0, step_size=0.1)
    serial = cosim.simulate(system, parameters=params)
    res = cosim.simulate(system, parameters=params, workers=2)
    same(res, serial)
    assert res["a2.y"][-1] == pytest.approx(3.0 / (1 - 0.125), rel=1e-10)  # the fixed point
    assert res.stats["loop_solves"] == serial.stats["loop_solves"] > 0
    # split (more workers than groups): a loop's components stay in one process, its values
    # reach the others through the board; a gain after it in another process
    comps.append(Component("g", gain))
    conns.append(Connection("a0.y", "g.u"))
    system = System(comps, conns, stop_time=1.0, step_size=0.1)
    for method in ("gauss-seidel", "jacobi"):
        serial = cosim.simulate(system, parameters=params, method=method)
        res = cosim.simulate(system, parameters=params, method=method, workers=6)
        same(res, serial)
        assert res.stats["workers"] == 4 and "6 workers asked, 4 used: the system splits into 4 parts" in res.message
        assert res.stats.get("loop_solves") == serial.stats.get("loop_solves")  # (Jacobi: none)


@pytest.mark.parametrize("n", [2, 4])
def test_input_tables_reach_every_partition(n):
    system = groups(2)
    t = np.linspace(0.0, 2.0, 11)
    signals = np.zeros(len(t), dtype=[("time", float), ("f0.Int32_input", np.int32), ("f1.Int32_input", np.int32)])
    signals["time"], signals["f0.Int32_input"], signals["f1.Int32_input"] = t, np.arange(11), -np.arange(11)
    record = ["f0.Int32_output", "f1.Int32_output"]
    serial = cosim.simulate(system, input=signals, record=record)
    res = cosim.simulate(system, input=signals, record=record, workers=n)
    same(res, serial)
    assert res["f1.Int32_output"][-1] == -10


@pytest.mark.parametrize("n", [2, 4])
def test_the_stepping_api_with_workers_set_get_and_saved_states(n):
    system = groups(2, REF3)

    def run(workers):
        with cosim.Simulation(system, workers=workers, early_return=False) as sim:
            sim.initialize()
            sim.advance_to(0.5)
            sim.step()
            sim.set("f1.Float64_tunable_parameter", 3.0)
            assert sim.get("f1.Float64_tunable_parameter") == 3.0
            saved = sim.save_state()
            sim.advance_to(1.5)
            first = sim.result().values.copy()
            sim.restore_state(saved)
            assert sim.time == pytest.approx(0.51)
            sim.advance_to(1.5)
            again = sim.result()
            assert again.values.tobytes() == first.tobytes()
            return again

    same(run(n), run(1))


@pytest.mark.parametrize("method", ["gauss-seidel", "jacobi"])
def test_the_variable_step_mode_on_workers_takes_the_serial_steps(method):
    system = groups(3, stop_time=10.0)
    kw = dict(variable_step=True, rtol=1e-4, atol=1e-6, output_interval=0.5, method=method, record=["v2.x1"])
    serial = cosim.simulate(system, **kw)
    res = cosim.simulate(system, workers=2, **kw)
    same(res, serial)
    assert res.stats["steps"] == serial.stats["steps"] and res.stats["workers"] == 2

    def stepped(workers):
        with cosim.Simulation(system, workers=workers, variable_step=True, rtol=1e-4, atol=1e-6) as sim:
            sim.initialize()
            sim.advance_to(3.0)
            saved = sim.save_state()
            sim.advance_to(6.0)
            sim.restore_state(saved)
            assert sim.time == 3.0
            sim.step()
            sim.advance_to(10.0)
            return sim.result()

    same(stepped(2), stepped(1))


def test_a_termination_in_one_partition_ends_the_run_as_serially(stair_fmu):
    comps = [Component("stair", stair_fmu, {"t_end": 0.5}), Component("v", REF2 / "VanDerPol.fmu")]
    system = System(comps, [], stop_time=2.0, step_size=0.1)
    serial = cosim.simulate(system, record=["stair.counter", "v.x0"])
    res = cosim.simulate(system, record=["stair.counter", "v.x0"], workers=2)
    assert res.status == serial.status == "terminated"
    same(res, serial)
    assert res["time"][-1] == pytest.approx(0.5)


def test_a_failure_in_a_worker_is_the_runs_failure_with_the_serial_rows(stair_fmu):
    comps = [Component("v", REF2 / "VanDerPol.fmu"), Component("stair", stair_fmu, {"discard_after": 0.3})]
    system = System(comps, [], stop_time=1.0, step_size=0.1)
    errors = []
    for workers in (1, 2):
        with pytest.raises(cosim.CosimError) as exc:
            cosim.simulate(system, record=["stair.y"], workers=workers)
        errors.append(exc.value)
    serial, parallel = errors
    assert (parallel.component, parallel.function, parallel.time) == (serial.component, serial.function, serial.time)
    assert str(parallel) == str(serial)
    same(parallel.result, serial.result)
    assert parallel.result.status == "incomplete"
    assert partition_workers() == []


def test_a_worker_that_dies_is_named_and_the_master_goes_on(crash_fmu):
    comps = [Component("v", REF2 / "VanDerPol.fmu"), Component("step_segfault", crash_fmu)]
    system = System(comps, [], stop_time=1.0, step_size=0.1)
    with pytest.raises(cosim.ProcessEnded) as exc:
        cosim.simulate(system, workers=2)
    e = exc.value
    assert e.component == "partition (step_segfault)" and "signal SIGSEGV" in str(e)
    assert e.result.status == "incomplete"
    assert partition_workers() == []
    assert cosim.simulate(groups(1)).status == "complete"  # this process lives on


def test_what_cannot_be_split_is_said_or_refused(early_step_fmu):
    one = cosim.simulate(groups(1), workers=2, variable_step=True)
    assert one.status == "complete" and (
        "2 workers asked, 1 used: the system has 1 connected group and a group is split over workers only "
        "in fixed-step runs" in one.message
    )
    early = System(
        [Component("e", early_step_fmu), Component("v", REF3 / "VanDerPol.fmu")], [], stop_time=1.0, step_size=0.1
    )
    res = cosim.simulate(early, workers=2)
    assert "an FMU that may return early brings every component to its time" in res.message
    assert "on 2 workers" in cosim.simulate(early, workers=2, early_return=False).message
    for bad in (0, 1.5, "2", True):
        with pytest.raises(cosim.SystemDescriptionError, match="workers"):
            cosim.simulate(groups(2), workers=bad)


def test_the_command_line_runs_on_workers(tmp_path):
    ssd = tmp_path / "groups.ssp"
    cosim.save_ssp(groups(3), ssd)
    outs = []
    for n in (1, 2):
        out = tmp_path / f"w{n}.csv"
        done = subprocess.run(
            [sys.executable, "-m", "cosim", "simulate", str(ssd), "--workers", str(n), "--output-file", str(out)],
            capture_output=True,
            text=True,
        )
        assert done.returncode == 0, done.stderr
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]
    bad = subprocess.run([sys.executable, "-m", "cosim", "simulate", str(ssd), "--workers", "0"], capture_output=True)
    assert bad.returncode == 2 and b"workers" in bad.stderr and b"Traceback" not in bad.stderr


SLOW_RUN = """
import cosim, sys
sys.path.insert(0, {tests!r})
from master.test_workers import groups
cosim.simulate(groups(2, stop_time=1e6, step_size=0.01), workers=2)
"""


def test_no_worker_outlives_a_killed_master():
    code = SLOW_RUN.format(tests=str(Path(__file__).resolve().parents[1]))
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        found = wait_for(lambda: partition_workers(proc.pid))
        assert found, "the run started no worker"
        time.sleep(0.5)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        deadline = time.monotonic() + 10
        while any(alive(p) for p in found) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(alive(p) for p in found)
    finally:
        proc.kill()


@pytest.mark.parametrize("signum,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
@pytest.mark.parametrize("loops", [2, 1], ids=["groups", "split"])
def test_ctrl_c_and_sigterm_stop_every_partition_with_the_rows_so_far(tmp_path, signum, code, loops):
    ssd = tmp_path / "long.ssp"
    cosim.save_ssp(groups(loops, stop_time=1e5, step_size=0.001), ssd)
    out = tmp_path / "out.csv"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cosim", "simulate", str(ssd), "--workers", "2", "--output-file", str(out)],
        stderr=subprocess.PIPE,
        text=True,
    )
    found = wait_for(lambda: partition_workers(proc.pid))
    time.sleep(1.0)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == code, err
    rows = (tmp_path / "out.incomplete.csv").read_text().splitlines()
    assert len(rows) > 10 and rows[0].startswith('"time"')
    assert not any(alive(p) for p in found)


def test_model_exchange_components_run_together_in_one_partition():
    comps = [
        Component("m1", REF2 / "VanDerPol.fmu", implementation="ModelExchange"),
        Component("m2", REF2 / "Dahlquist.fmu", implementation="ModelExchange"),  # (no connection: tied)
        Component("v", REF2 / "VanDerPol.fmu"),
        Component("f", REF2 / "Feedthrough.fmu"),
    ]
    system = System(comps, [Connection("v.x0", "f.Float64_continuous_input")], stop_time=2.0, step_size=0.01)
    serial = cosim.simulate(system, record=["m1.x0", "m2.x"])
    res = cosim.simulate(system, record=["m1.x0", "m2.x"], workers=3)
    same(res, serial)
    assert sorted(map(sorted, res.stats["partitions"])) == [["f", "v"], ["m1", "m2"]]
    assert "3 workers asked, 2 used" in res.message


def test_isolated_components_on_workers(crash_fmu):
    comps = [
        Component("v", REF2 / "VanDerPol.fmu", isolation="process"),
        Component("step_segfault", crash_fmu, isolation="process"),
    ]
    system = System(comps, [], stop_time=1.0, step_size=0.1)
    with pytest.raises(cosim.ProcessEnded) as exc:
        cosim.simulate(system, workers=2)
    e = exc.value  # the isolated FMU's own error, from inside a partition worker
    assert (e.component, e.function, e.time) == ("step_segfault", "fmi2DoStep", 0.5)
    assert e.result.status == "incomplete" and e.result["time"][-1] == pytest.approx(0.5)
    assert partition_workers() == []


def one_group_with(extra, ref=REF2):
    """v -> f, and ``extra`` (a component) feeding f's Int32 input: one connected group."""
    comps = [Component("v", ref / "VanDerPol.fmu"), Component("f", ref / "Feedthrough.fmu"), extra]
    conns = [Connection("v.x0", "f.Float64_continuous_input"), Connection(f"{extra.name}.counter", "f.Int32_input")]
    return System(comps, conns, stop_time=1.0, step_size=0.1)


def test_a_failure_in_a_split_group_is_the_serial_runs_failure(stair_fmu):
    system = one_group_with(Component("stair", stair_fmu, {"discard_after": 0.3}))
    errors = []
    for workers in (1, 3):
        with pytest.raises(cosim.CosimError) as exc:
            cosim.simulate(system, record=["stair.y"], workers=workers)
        errors.append(exc.value)
    serial, split = errors
    assert type(split) is type(serial) and str(split) == str(serial)
    assert (split.component, split.function, split.time) == ("stair", "fmi2DoStep", pytest.approx(0.3))
    same(split.result, serial.result)
    assert partition_workers() == []


@pytest.mark.parametrize("ref", [REF2, REF3], ids=["fmi2", "fmi3"])
@pytest.mark.parametrize("every", [None, 1.0])
def test_a_termination_in_a_split_group_gives_the_serial_rows_and_last_row(ref, every):
    """The Reference Stair ends the run at the end of its step (t = 9): the serial run records
    the row at that time; split over processes, its process makes that exchange as the last,
    and every process records it (repeated: the processes' order of arrival varies)."""
    system = one_group_with(Component("stair", ref / "Stair.fmu"))
    system.stop_time, system.step_size = 12.0, 0.5
    kw = dict(record=["f.Int32_output"], output_interval=every, early_return=False)
    serial = cosim.simulate(system, **kw)
    assert serial.status == "terminated" and serial["time"][-1] == 9.0
    for _ in range(10):
        split = cosim.simulate(system, workers=3, **kw)
        assert split.status == "terminated" and split.message == serial.message
        same(split, serial)


def test_a_crash_in_a_split_group_is_named_and_nothing_is_left(crash_fmu):
    system = one_group_with(Component("step_segfault", crash_fmu))
    with pytest.raises(cosim.ProcessEnded) as exc:
        cosim.simulate(system, workers=3)
    assert exc.value.component == "partition (step_segfault)" and "SIGSEGV" in str(exc.value)
    assert partition_workers() == []


def test_workers_are_spawned_from_a_process_with_threads_and_give_the_same_rows():
    """With another thread running, forking is not safe: the workers are started as
    ``python -m cosim.partition_worker`` (the board's descriptor passed to them)."""
    import threading

    one, two = groups(1), groups(2)
    serial = [cosim.simulate(one), cosim.simulate(two)]
    out, seen = {}, []

    def run():
        out["split"] = cosim.simulate(one, workers=2)
        out["groups"] = cosim.simulate(two, workers=2)

    def look():
        while "groups" not in out:
            seen.extend(processes_with("cosim.partition_worker"))
            time.sleep(0.01)

    runner, looker = threading.Thread(target=run), threading.Thread(target=look)
    looker.start()
    runner.start()
    runner.join()
    looker.join()
    same(out["split"], serial[0])
    same(out["groups"], serial[1])
    assert out["split"].stats["workers"] == out["groups"].stats["workers"] == 2
    assert seen, "no spawned worker was seen"


@pytest.mark.parametrize("loops,n", [(4, 2), (1, 2)], ids=["groups", "split"])
def test_partitions_in_threads_give_the_serial_rows(loops, n):
    """worker_kind="thread": the other partitions in threads of this process (native FMUs'
    ctypes calls release the GIL)."""
    system = groups(loops)
    serial = cosim.simulate(system, record=["v0.x1"])
    res = cosim.simulate(system, record=["v0.x1"], workers=n, worker_kind="thread")
    same(res, serial)
    assert res.stats["workers"] == n and partition_workers() == []
    with pytest.raises(cosim.SystemDescriptionError, match="worker_kind: 'thread' with workers=1 would not be applied"):
        cosim.simulate(system, worker_kind="thread")
    with pytest.raises(cosim.SystemDescriptionError, match="worker_kind"):
        cosim.simulate(system, workers=2, worker_kind="fiber")


def test_ctrl_c_stops_partitions_in_threads(tmp_path):
    ssd = tmp_path / "long.ssp"
    cosim.save_ssp(groups(2, stop_time=1e5, step_size=0.001), ssd)
    out = tmp_path / "out.csv"
    cmd = [sys.executable, "-m", "cosim", "simulate", str(ssd), "--workers", "2", "--worker-kind", "thread"]
    proc = subprocess.Popen(cmd + ["--output-file", str(out)], stderr=subprocess.PIPE, text=True)
    time.sleep(4.0)  # (started and stepping: its initialization takes well under a second)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    rows = (tmp_path / "out.incomplete.csv").read_text().splitlines()
    assert rows[0] == '"time","v0.x0","v1.x0"' and len(rows) > 10
