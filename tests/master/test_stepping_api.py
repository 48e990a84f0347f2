"""The stepping API (cosim.Simulation). A run stepped by hand equals
cosim.simulate bit for bit, a restored state continues bit for bit, get/set/states are refused
by name where they cannot work, and closing frees everything, also on an error (issue 19 item 4)."""

import zipfile

import numpy as np
import pytest

import cosim
from cosim.system import Component, Connection, System
from cstr_cosim.fmu_build.closed_loop import closed_loop_system

CASE2 = {"controller.k1": -7.0, "controller.k2": -8.0, "controller.w2d": 1.0}


def case2(fmus, **kw):
    return cosim.Simulation(closed_loop_system(fmus["Reactor"].parent), stop_time=1.0, parameters=CASE2, **kw)


def loop_system(fx, n=50, h=0.1):
    return System(
        [Component("integrator", fx["Integrator"], {"x0": 1.0}), Component("gain", fx["Gain"], {"k": -0.5})],
        [Connection("integrator.x", "gain.u"), Connection("gain.y", "integrator.u")],
        stop_time=n * h,
        step_size=h,
    )


def same(a, b):
    assert a.dtype == b.dtype and len(a) == len(b)
    for name in a.dtype.names:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.mark.slow
@pytest.mark.parametrize(
    "kw",
    [
        {"step_size": 1e-3},
        {"step_size": 1e-3, "output_interval": 0.01},
        {"step_size": 3e-3, "method": "jacobi", "record": ["reactor.u"]},
    ],
)
def test_stepping_by_hand_equals_simulate_bit_for_bit(fmus, kw):
    want = cosim.simulate(closed_loop_system(fmus["Reactor"].parent), stop_time=1.0, parameters=CASE2, **kw)
    with case2(fmus, **kw) as sim:
        sim.initialize()
        assert sim.time == 0.0 and len(sim.result()) == 1
        n = 0
        while sim.time < sim.stop_time:
            sim.step()
            n += 1
        got = sim.result()
    assert n == want.stats["steps"] and got.stats["steps"] == n
    assert got.status == want.status == "complete"
    same(got.values, want.values)
    assert got.settings == want.settings


def test_advance_to_on_the_grid_equals_steps(fmus):
    want = cosim.simulate(closed_loop_system(fmus["Reactor"].parent), stop_time=1.0, parameters=CASE2, step_size=1e-3)
    with case2(fmus, step_size=1e-3) as sim:
        sim.initialize()
        assert sim.advance_to(0.25) == 0.25 and sim.stats["steps"] == 250
        sim.step()
        assert sim.time == 251 * 1e-3
        sim.advance_to(0.7)
        assert sim.time == 700 * 1e-3
        with pytest.raises(cosim.SystemDescriptionError, match="advance_to.*not on the grid"):
            sim.advance_to(0.7005)
        with pytest.raises(cosim.SystemDescriptionError, match="advance_to"):
            sim.advance_to(0.5)  # backwards
        sim.advance_to(1.0)
        with pytest.raises(cosim.SystemDescriptionError, match="stop time"):
            sim.step()
        same(sim.result().values, want.values)


def test_a_restored_state_continues_bit_for_bit(fmus):
    with case2(fmus, step_size=1e-3, record=["reactor.u"]) as sim:
        sim.initialize()
        sim.advance_to(0.4)
        saved = sim.save_state()
        assert isinstance(saved, cosim.SimulationState) and saved.time == 0.4
        sim.advance_to(1.0)
        first = sim.result()
        for _ in range(2):  # a state can be restored again
            sim.restore_state(saved)
            assert sim.time == 0.4 and len(sim.result()) == 401
            for _ in range(100):
                sim.step()
            sim.advance_to(1.0)
            same(sim.result().values, first.values)
        # an input changed after the restore: the run differs from there on
        sim.restore_state(saved)
        sim.set("controller.w2d", 0.5)
        sim.advance_to(1.0)
        other = sim.result()["reactor.w2"]
    np.testing.assert_array_equal(other[:401], first["reactor.w2"][:401])
    assert not np.array_equal(other[402:], first["reactor.w2"][402:])


def driven(fx):
    return System(
        [Component("integrator", fx["Integrator"], {"x0": 0.0}), Component("gain", fx["Gain"], {"k": 2.0, "u": 1.0})],
        [Connection("gain.y", "integrator.u")],
        stop_time=5.0,
        step_size=0.1,
    )


def test_a_restored_state_continues_bit_for_bit_with_fixture_fmus(fixture_fmus):
    want = cosim.simulate(driven(fixture_fmus), record=["integrator.x"])
    with cosim.Simulation(driven(fixture_fmus), record=["integrator.x"]) as sim:
        sim.initialize()
        sim.advance_to(2.0)
        saved = sim.save_state()
        sim.set("gain.u", 3.0)  # diverges...
        sim.advance_to(5.0)
        assert sim.result()["integrator.x"][-1] != want["integrator.x"][-1]
        sim.restore_state(saved)  # ...and is taken back
        sim.advance_to(5.0)
        same(sim.result().values, want.values)


@pytest.mark.slow
def test_variable_step_by_hand_equals_simulate(fixture_fmus):
    kw = dict(variable_step=True, rtol=1e-3, atol=1e-6)
    want = cosim.simulate(loop_system(fixture_fmus), **kw)
    with cosim.Simulation(loop_system(fixture_fmus), **kw) as sim:
        sim.initialize()
        while sim.time < sim.stop_time:
            sim.step()
        got = sim.result()
    assert got.stats["steps"] == want.stats["steps"] > 5
    same(got.values, want.values)


def test_get_and_set(fixture_fmus):
    system = System(
        [
            Component("integrator", fixture_fmus["Integrator"], {"x0": 0.0}),
            Component("gain", fixture_fmus["Gain"], {"k": 2.0}),
        ],
        [Connection("gain.y", "integrator.u")],
        stop_time=1.0,
        step_size=0.1,
    )
    with cosim.Simulation(system, record=["gain.u"]) as sim:
        with pytest.raises(cosim.SystemDescriptionError, match="initialize"):
            sim.get("gain.y")
        sim.initialize()
        assert sim.get("integrator.x") == 0.0
        sim.set("gain.u", 1.5)  # an unconnected input, from t = 0 on
        assert sim.get("gain.y") == 3.0
        assert sim.result()["gain.y"][0] == 3.0  # Gauss-Seidel: the row at t is made again
        sim.step()
        assert sim.get("integrator.x") == pytest.approx(0.3)
        for path, words in (
            ("integrator.u", "connected input"),
            ("gain.y", "neither an input"),
            ("gain.nope", "not a variable"),
            ("nope", "component.variable"),
        ):
            with pytest.raises(cosim.SystemDescriptionError, match=words) as info:
                sim.set(path, 1.0)
            assert path in str(info.value)


def _without_states(src, dest):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'canGetAndSetFMUstate="true"', b'canGetAndSetFMUstate="false"')
            zout.writestr(item, data)
    return dest


def test_save_state_is_refused_by_name_when_an_fmu_cannot(fixture_fmus, tmp_path):
    fmu = _without_states(fixture_fmus["Gain"], tmp_path / "Gain.fmu")
    system = System([Component("stateless", fmu, {"k": 2.0})], stop_time=1.0, step_size=0.1)
    with cosim.Simulation(system) as sim:
        sim.initialize()
        with pytest.raises(cosim.SystemDescriptionError, match="'stateless'.*FMU state"):
            sim.save_state()
        sim.advance_to(1.0)  # still usable
        assert sim.result().success


def test_closing_frees_every_instance_also_on_error(fixture_fmus):
    with pytest.raises(ZeroDivisionError):
        with cosim.Simulation(loop_system(fixture_fmus)) as sim:
            sim.initialize()
            sim.step()
            instances = list(sim.instances.values())
            1 / 0
    assert instances and all(inst.fmu.component is None and inst.unzip_dir is None for inst in instances)
    with pytest.raises(cosim.SystemDescriptionError, match="closed"):
        sim.step()
    sim.close()  # twice is fine


def test_a_failing_step_leaves_the_rows_before_it(fixture_fmus):
    system = System([Component("faulty", fixture_fmus["Faulty"], {"fail_at": 0.35})], stop_time=1.0, step_size=0.1)
    with cosim.Simulation(system) as sim:
        sim.initialize()
        with pytest.raises(cosim.CosimError):
            sim.advance_to(1.0)
        res = sim.result()
        assert res.status == "incomplete" and res["time"][-1] < 0.4
        with pytest.raises(cosim.SystemDescriptionError, match="failed"):
            sim.step()


def test_a_restored_state_continues_bit_for_bit_in_variable_step_mode(fixture_fmus):
    kw = dict(variable_step=True, rtol=1e-3, atol=1e-6, output_interval=0.5)
    with cosim.Simulation(driven(fixture_fmus), record=["integrator.x"], **kw) as sim:
        sim.initialize()
        sim.advance_to(1.3)
        saved = sim.save_state()
        sim.advance_to(5.0)
        first = sim.result()
        sim.restore_state(saved)
        assert sim.time == 1.3 and sim.result()["time"][-1] == 1.0  # 1.3 is no output point
        sim.advance_to(5.0)
        same(sim.result().values, first.values)
    np.testing.assert_array_equal(first["time"], 0.5 * np.arange(11))


# -- issue 27 item 9: the stepping API refuses nonsense, by name, before any FMU sees it ------


def test_set_refuses_a_value_that_does_not_fit_naming_the_variable_and_the_value(fmus):
    from cosim.errors import InvalidValueError

    with case2(fmus, step_size=0.01) as sim:
        sim.initialize()
        for value, words in (
            ("abc", "'abc' does not fit the Real variable w2d.*a number"),
            (float("nan"), "nan of the Real variable w2d is not a number"),
            (None, "None does not fit the Real variable w2d"),
        ):
            with pytest.raises(InvalidValueError, match=words) as info:
                sim.set("controller.w2d", value)
            err = info.value
            assert err.variable == "controller.w2d" and (err.value is value)
            assert "set 'controller.w2d'" in str(err) and "\n" not in str(err)
            assert "status" not in str(err)  # not an FMU call failing
        sim.advance_to(1.0)  # nothing reached an FMU: the run goes on
        assert sim.result().status == "complete"


def test_set_checks_integer_and_boolean_values_of_the_types_fixture(fixture_fmus):
    from cosim.errors import InvalidValueError

    system = System([Component("types", fixture_fmus["Types"])], stop_time=1.0, step_size=0.5)
    with cosim.Simulation(system) as sim:
        sim.initialize()
        md = sim.resolved.components["types"].model_description
        settable = {
            v.type: v.name for v in md.modelVariables if v.causality == "input" and v.type in ("Integer", "Boolean")
        }
        for typ, bad in (("Integer", 2.5), ("Integer", 2**40), ("Boolean", "maybe")):
            if typ in settable:
                with pytest.raises(InvalidValueError, match=f"{typ} variable {settable[typ]}"):
                    sim.set(f"types.{settable[typ]}", bad)


@pytest.mark.slow
@pytest.mark.parametrize(
    "t, words",
    [
        (True, "True"),
        (False, "False"),
        ("0.5", "'0.5'"),
        (float("nan"), "nan"),
        (float("inf"), "inf"),
        (0.1, "0.1 is not a time from the current 0.2"),
        (1.5, "1.5 is not a time.*stop time 1.0"),
        (None, "None"),
    ],
)
def test_advance_to_refuses_bools_non_numbers_nonfinite_and_times_out_of_reach(fixture_fmus, t, words):
    from cosim.errors import InvalidValueError

    with cosim.Simulation(driven(fixture_fmus), stop_time=1.0) as sim:
        sim.initialize()
        sim.advance_to(0.2)
        with pytest.raises(InvalidValueError, match=words) as info:
            sim.advance_to(t)
        assert info.value.variable == "t" and info.value.value is t
        assert sim.time == 0.2 and len(sim.result()) == 3  # nothing stepped
    with cosim.Simulation(driven(fixture_fmus), stop_time=1.0) as sim:
        sim.initialize()
        assert sim.advance_to(np.float64(0.5)) == 0.5 and sim.advance_to(1) == 1.0


@pytest.mark.parametrize("kw", [{"step_size": 0.01}, {"step_size": 0.01, "output_interval": 0.02}])
def test_restoring_an_earlier_then_a_later_state_keeps_each_timeline(fmus, kw):
    want = cosim.simulate(closed_loop_system(fmus["Reactor"].parent), stop_time=1.0, parameters=CASE2, **kw)
    with case2(fmus, **kw) as sim:
        sim.initialize()
        sim.advance_to(0.5)
        s1 = sim.save_state()
        sim.advance_to(0.7)
        s2 = sim.save_state()
        sim.advance_to(1.0)
        sim.restore_state(s1)
        sim.restore_state(s2)
        sim.advance_to(1.0)
        same(sim.result().values, want.values)
        sim.restore_state(s1)  # s1 again, stepped past s2's time, then s2 again
        sim.advance_to(0.8)
        sim.restore_state(s2)
        rows = sim.result()["time"]
        assert sim.time == s2.time == rows[-1] and np.array_equal(rows, want["time"][: len(rows)])
        sim.advance_to(1.0)
        same(sim.result().values, want.values)
    assert len(want) == (101 if "output_interval" not in kw else 51)


@pytest.mark.slow
def test_restoring_states_keeps_each_timeline_in_variable_step_mode(fixture_fmus):
    kw = dict(variable_step=True, rtol=1e-3, atol=1e-6)
    with cosim.Simulation(loop_system(fixture_fmus), **kw) as sim:
        sim.initialize()
        sim.advance_to(1.5)
        s1 = sim.save_state()
        sim.advance_to(3.0)
        s2 = sim.save_state()
        sim.advance_to(5.0)
        sim.restore_state(s1)
        sim.restore_state(s2)
        sim.advance_to(5.0)
        got = sim.result()
    same(got.values, _run_through(fixture_fmus, kw, (1.5, 3.0, 5.0)))


def _run_through(fx, kw, points):
    """The rows of an uninterrupted run that lands on the same points (advance_to ends steps there)."""
    with cosim.Simulation(loop_system(fx), **kw) as sim:
        sim.initialize()
        for t in points:
            sim.advance_to(t)
        return sim.result().values


def test_a_simulation_refuses_use_from_a_second_thread(fixture_fmus):
    import threading
    from cosim.errors import ThreadError

    with cosim.Simulation(driven(fixture_fmus)) as sim:
        sim.initialize()
        sim.step()
        caught = {}

        def other():
            for name, call in (
                ("step", sim.step),
                ("advance_to", lambda: sim.advance_to(5.0)),
                ("set", lambda: sim.set("gain.u", 2.0)),
                ("get", lambda: sim.get("gain.y")),
                ("save_state", sim.save_state),
                ("result", sim.result),
                ("close", sim.close),
            ):
                try:
                    call()
                except ThreadError as exc:
                    caught[name] = exc

        worker = threading.Thread(target=other, name="intruder")
        worker.start()
        worker.join()
        assert sorted(caught) == sorted(["step", "advance_to", "set", "get", "save_state", "result", "close"])
        text = str(caught["step"])
        assert "'intruder'" in text and "'MainThread'" in text and "one thread per Simulation" in text
        assert caught["step"].owner == "MainThread" and caught["step"].caller == "intruder"
        assert sim.time == 0.1 and sim.stats["steps"] == 1  # nothing stepped from the other thread
        sim.advance_to(5.0)
        assert sim.result().status == "complete" and len(sim.result()) == 51


def test_a_simulation_whose_thread_ended_can_be_closed_from_another(fixture_fmus):
    import threading

    made = {}

    def owner():
        made["sim"] = cosim.Simulation(driven(fixture_fmus))
        made["sim"].initialize()
        made["sim"].advance_to(1.0)

    worker = threading.Thread(target=owner)
    worker.start()
    worker.join()
    made["sim"].close()
    assert made["sim"]._state == "closed"
