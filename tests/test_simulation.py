"""Issue 19 item 4: the stepping API (cosim.Simulation). A run stepped by hand equals
cosim.simulate bit for bit, a restored state continues bit for bit, get/set/states are refused
by name where they cannot work, and closing frees everything, also on an error."""
import zipfile

import numpy as np
import pytest

import cosim
from cosim.system import Component, Connection, System
from cstr_cosim.fmu_build.closed_loop import closed_loop_system

CASE2 = {"controller.k1": -7.0, "controller.k2": -8.0, "controller.w2d": 1.0}


def case2(fmus, **kw):
    return cosim.Simulation(closed_loop_system(fmus["Reactor"].parent), stop_time=1.0,
                            parameters=CASE2, **kw)


def loop_system(fx, n=50, h=0.1):
    return System([Component("integrator", fx["Integrator"], {"x0": 1.0}),
                   Component("gain", fx["Gain"], {"k": -0.5})],
                  [Connection("integrator.x", "gain.u"), Connection("gain.y", "integrator.u")],
                  stop_time=n * h, step_size=h)


def same(a, b):
    assert a.dtype == b.dtype and len(a) == len(b)
    for name in a.dtype.names:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.mark.parametrize("kw", [{"step_size": 1e-3}, {"step_size": 1e-3, "output_interval": 0.01},
                                {"step_size": 3e-3, "method": "jacobi", "record": ["reactor.u"]}])
def test_stepping_by_hand_equals_simulate_bit_for_bit(fmus, kw):
    want = cosim.simulate(closed_loop_system(fmus["Reactor"].parent), stop_time=1.0,
                          parameters=CASE2, **kw)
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
    want = cosim.simulate(closed_loop_system(fmus["Reactor"].parent), stop_time=1.0,
                          parameters=CASE2, step_size=1e-3)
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
            sim.advance_to(0.5)                      # backwards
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
        for _ in range(2):                           # a state can be restored again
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
    return System([Component("integrator", fx["Integrator"], {"x0": 0.0}),
                   Component("gain", fx["Gain"], {"k": 2.0, "u": 1.0})],
                  [Connection("gain.y", "integrator.u")], stop_time=5.0, step_size=0.1)


def test_a_restored_state_continues_bit_for_bit_with_fixture_fmus(fixture_fmus):
    want = cosim.simulate(driven(fixture_fmus), record=["integrator.x"])
    with cosim.Simulation(driven(fixture_fmus), record=["integrator.x"]) as sim:
        sim.initialize()
        sim.advance_to(2.0)
        saved = sim.save_state()
        sim.set("gain.u", 3.0)                        # diverges...
        sim.advance_to(5.0)
        assert sim.result()["integrator.x"][-1] != want["integrator.x"][-1]
        sim.restore_state(saved)                      # ...and is taken back
        sim.advance_to(5.0)
        same(sim.result().values, want.values)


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
    system = System([Component("integrator", fixture_fmus["Integrator"], {"x0": 0.0}),
                     Component("gain", fixture_fmus["Gain"], {"k": 2.0})],
                    [Connection("gain.y", "integrator.u")], stop_time=1.0, step_size=0.1)
    with cosim.Simulation(system, record=["gain.u"]) as sim:
        with pytest.raises(cosim.SystemDescriptionError, match="initialize"):
            sim.get("gain.y")
        sim.initialize()
        assert sim.get("integrator.x") == 0.0
        sim.set("gain.u", 1.5)                       # an unconnected input, from t = 0 on
        assert sim.get("gain.y") == 3.0
        assert sim.result()["gain.y"][0] == 3.0      # Gauss-Seidel: the row at t is made again
        sim.step()
        assert sim.get("integrator.x") == pytest.approx(0.3)
        for path, words in (("integrator.u", "connected input"), ("gain.y", "neither an input"),
                            ("gain.nope", "not a variable"), ("nope", "component.variable")):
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
        sim.advance_to(1.0)                          # still usable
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
    sim.close()                                       # twice is fine


def test_a_failing_step_leaves_the_rows_before_it(fixture_fmus):
    system = System([Component("faulty", fixture_fmus["Faulty"], {"fail_at": 0.35})],
                    stop_time=1.0, step_size=0.1)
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
        assert sim.time == 1.3 and sim.result()["time"][-1] == 1.0     # 1.3 is no output point
        sim.advance_to(5.0)
        same(sim.result().values, first.values)
    np.testing.assert_array_equal(first["time"], 0.5 * np.arange(11))
