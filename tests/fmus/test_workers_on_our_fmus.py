"""Our FMUs (pythonfmu: their library holds the GIL) on several workers (issue 30 item 1): two
closed CSTR loops, each in a process of its own, give the serial run's rows bit for bit, FMI
2.0 and 3.0."""

from dataclasses import replace

import pytest

import cosim
from cosim import System
from cstr_cosim.fmu_build.closed_loop import wiring


def loops(fmus, n):
    one = wiring({"reactor": fmus["Reactor"], "controller": fmus["Controller"]}, "loop", 5.0, 0.01)
    comps, conns, params = [], [], {}
    for i in range(n):
        comps += [replace(c, name=f"{c.name}{i}") for c in one.components]
        conns += [
            replace(c, start=c.start.replace(".", f"{i}.", 1), end=c.end.replace(".", f"{i}.", 1))
            for c in one.connections
        ]
        params.update({f"reactor{i}.w1_0": 0.1 * (i + 1), f"controller{i}.w2d": 1.0 + 0.1 * i})
    return System(comps, conns, stop_time=5.0, step_size=0.01), params


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("method", ["gauss-seidel", "jacobi"])
def test_two_cstr_loops_on_two_workers_are_the_serial_run(fmus, fmus3, version, method):
    system, params = loops(fmus if version == 2 else fmus3, 2)
    serial = cosim.simulate(system, parameters=params, method=method)
    res = cosim.simulate(system, parameters=params, method=method, workers=2)
    assert res.stats["workers"] == 2 and res.status == "complete"
    assert res.values.dtype == serial.values.dtype and res.values.tobytes() == serial.values.tobytes()
    assert res["reactor1.w2"][-1] == pytest.approx(1.1, abs=0.05)  # the loop nears its set point


def test_the_variable_step_mode_on_two_workers_rejects_and_accepts_as_serially(fmus):
    system, params = loops(fmus, 2)
    kw = dict(parameters=params, variable_step=True, rtol=1e-3, atol=1e-3, stop_time=2.0)
    serial = cosim.simulate(system, **kw)
    res = cosim.simulate(system, workers=2, **kw)
    assert serial.stats["rejected"] > 0  # (the error control at work: the same rejections)
    assert (res.stats["steps"], res.stats["rejected"]) == (serial.stats["steps"], serial.stats["rejected"])
    assert res.values.tobytes() == serial.values.tobytes()


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("method", ["gauss-seidel", "jacobi"])
def test_one_cstr_loop_split_over_two_workers_is_the_serial_run(fmus, fmus3, version, method):
    """The reactor in one process, the controller in another: the exchange through shared memory."""
    system, params = loops(fmus if version == 2 else fmus3, 1)
    serial = cosim.simulate(system, parameters=params, method=method)
    res = cosim.simulate(system, parameters=params, method=method, workers=2)
    assert res.stats["partitions"] == [["reactor0"], ["controller0"]]
    assert res.values.tobytes() == serial.values.tobytes()
