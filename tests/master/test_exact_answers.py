"""The generic master on tiny fixture FMUs with exact discrete-time answers, and on
the closed loop against the references of the model (issue 4)."""

import shutil
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

import cosim
from cosim import schedule
from cosim.fmi import Instance
from cosim.system import Component, Connection, System, check
from cstr_cosim.fmu_build.closed_loop import build_closed_loop_ssp, closed_loop_system
from cstr_sfl import ConstantReference, ControllerParameters, PlantParameters
from cstr_sfl import references as R

K, H, N = -0.5, 0.1, 50


def loop_system(fx, k=K, c=0.0):
    return System(
        [Component("integrator", fx["Integrator"], {"x0": 1.0}), Component("gain", fx["Gain"], {"k": k, "c": c})],
        [Connection("integrator.x", "gain.u"), Connection("gain.y", "integrator.u")],
        name="loop",
        stop_time=N * H,
        step_size=H,
    )


def test_gauss_seidel_has_no_delay_on_feedthrough(fixture_fmus):
    res = cosim.simulate(loop_system(fixture_fmus))
    assert res.success and res.status == "complete" and len(res) == N + 1
    x = [1.0]
    for n in range(N):
        x.append(x[-1] + H * (K * x[-1]))
    np.testing.assert_allclose(res["integrator.x"], x, rtol=1e-15)
    np.testing.assert_array_equal(res["gain.y"], K * res["integrator.x"])  # same instant


def test_jacobi_has_exactly_one_step_of_delay(fixture_fmus):
    res = cosim.simulate(loop_system(fixture_fmus), method="jacobi")
    x, y = [1.0], [K * 1.0]  # y(t0) from the initial exchange
    for n in range(N):
        x.append(x[-1] + H * y[-1])
        y.append(K * x[-2])  # the gain still holds the input of t_{n}
    np.testing.assert_allclose(res["integrator.x"], x, rtol=1e-15)
    np.testing.assert_allclose(res["gain.y"], y, rtol=1e-15)
    np.testing.assert_array_equal(res["gain.y"][1:], K * res["integrator.x"][:-1])


@pytest.mark.parametrize("method", cosim.master.METHODS)
def test_initialization_propagates_outputs(fixture_fmus, method):
    res = cosim.simulate(loop_system(fixture_fmus, c=0.25), method=method, parameters={"integrator.x0": 2.0})
    assert res["time"][0] == 0.0
    assert res["integrator.x"][0] == 2.0
    assert res["gain.y"][0] == K * 2.0 + 0.25  # u(t0) from x(t0), not the start value 0


@pytest.mark.slow
def test_time_grid_has_no_drift_over_a_million_steps(fixture_fmus):
    h, n = 1e-4, 1_000_000
    system = System(
        [Component("integrator", fixture_fmus["Integrator"], {"x0": 0.0, "u": 1.0})], [], stop_time=n * h, step_size=h
    )
    res = cosim.simulate(system, output_interval=1000 * h, record=["integrator.x"])
    t = res["time"]
    assert len(t) == n // 1000 + 1
    np.testing.assert_array_equal(t, 0.0 + np.arange(len(t)) * 1000 * h)
    assert t[-1] == n * h == 100.0
    assert res.stats["steps"] == n
    acc = 0.0
    for _ in range(n):
        acc += h
    assert acc != 100.0  # what accumulating t += h would have given
    grid = cosim.time_grid(0.0, 100.0, h)
    assert len(grid) == n + 1 and grid[-1] == 100.0 and grid[123457] == 123457 * h


def test_time_grid_last_step_ends_at_stop_time():
    grid = cosim.time_grid(0.0, 1.05, 0.1)
    assert grid[-1] == 1.05 and len(grid) == 12 and grid[-2] == 10 * 0.1


def two_gains(fx, k1, k2):
    return System(
        [Component("g1", fx["Gain"], {"k": k1, "c": 1.0}), Component("g2", fx["Gain"], {"k": k2, "c": 0.0})],
        [Connection("g1.y", "g2.u"), Connection("g2.y", "g1.u")],
        stop_time=0.3,
        step_size=0.1,
    )


def test_algebraic_loop_is_detected_and_solved(fixture_fmus):
    system = two_gains(fixture_fmus, 0.5, 0.5)
    assert schedule.algebraic_loops(check(system)) == [["g1.y", "g2.y"]]
    res = cosim.simulate(system)
    np.testing.assert_allclose(res["g1.y"], 4.0 / 3.0, rtol=1e-11)
    np.testing.assert_allclose(res["g2.y"], 2.0 / 3.0, rtol=1e-11)


def test_divergent_algebraic_loop_gives_clear_error(fixture_fmus):
    with pytest.raises(cosim.AlgebraicLoopError) as info:
        cosim.simulate(two_gains(fixture_fmus, 2.0, 2.0))
    msg = str(info.value)
    assert "algebraic loop" in msg and "g1.y" in msg and "g2.y" in msg and "did not converge" in msg
    assert isinstance(info.value, RuntimeError)


PAPER = {"case1": ((-2.0, -3.0), 0.0), "case2": ((-7.0, -8.0), 1.0)}


def _case(fmus, name, h):
    (k1, k2), w2d = PAPER[name]
    system = closed_loop_system(fmus["Reactor"].parent)
    return cosim.simulate(
        system,
        stop_time=10.0,
        step_size=h,
        parameters={"controller.k1": k1, "controller.k2": k2, "controller.w2d": w2d},
    )


@pytest.mark.slow
@pytest.mark.parametrize("h", [1e-3, 1e-2])
@pytest.mark.parametrize("name", PAPER)
def test_closed_loop_matches_sampled_data_reference(fmus, name, h):
    (k1, k2), w2d = PAPER[name]
    res = _case(fmus, name, h)
    plant = PlantParameters(1.0, 1.0)
    ref = R.sampled(plant, ControllerParameters(plant, k1, k2), (0.1, 0.1), 0.0, 10.0, h, ConstantReference(w2d))
    np.testing.assert_array_equal(res["time"], ref.t)
    for col, want in (("reactor.w1", ref.w1), ("reactor.w2", ref.w2), ("controller.u", ref.u)):
        assert np.max(np.abs(res[col] - want)) < 1e-9, col


@pytest.mark.slow
@pytest.mark.parametrize("name", PAPER)
def test_closed_loop_converges_to_closed_form_at_first_order(fmus, name):
    (k1, k2), w2d = PAPER[name]
    plant = PlantParameters(1.0, 1.0)
    ctrl = ControllerParameters(plant, k1, k2)
    hs = [0.04, 0.02, 0.01, 0.005]
    errs = []
    for h in hs:
        res = _case(fmus, name, h)
        cf = R.closed_form(plant, ctrl, (0.1, 0.1), res["time"], ConstantReference(w2d))
        errs.append(
            max(np.max(np.abs(res[c] - getattr(cf, v))) for c, v in (("reactor.w1", "w1"), ("reactor.w2", "w2")))
        )
    order = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert abs(order - 1.0) <= 0.1, (errs, order)
    bound = errs[0] / hs[0] * 1.05
    assert all(e <= bound * h for e, h in zip(errs, hs)), (errs, bound)  # linear in h


@pytest.mark.slow
def test_variable_step_meets_tolerance_with_fewer_steps(fmus, capsys):
    system = closed_loop_system(fmus["Reactor"].parent)
    params = {"controller.k1": -7.0, "controller.k2": -8.0, "controller.w2d": 1.0}
    plant = PlantParameters(1.0, 1.0)
    ctrl = ControllerParameters(plant, -7.0, -8.0)
    tol = 0.1
    var = cosim.simulate(
        system, stop_time=10.0, step_size=1e-3, parameters=params, variable_step=True, rtol=tol, atol=tol, max_step=1.0
    )
    cf = R.closed_form(plant, ctrl, (0.1, 0.1), var["time"], ConstantReference(1.0))
    err_var = max(np.max(np.abs(var["reactor.w1"] - cf.w1)), np.max(np.abs(var["reactor.w2"] - cf.w2)))
    assert err_var <= tol
    # the fixed step that reaches the same accuracy: error is first order, ~ c*h
    fixed_steps = None
    for n in (1000, 2000, 4000, 8000, 16000, 32000, 64000):
        fixed = cosim.simulate(system, stop_time=10.0, step_size=10.0 / n, parameters=params)
        cf = R.closed_form(plant, ctrl, (0.1, 0.1), fixed["time"], ConstantReference(1.0))
        err = max(np.max(np.abs(fixed["reactor.w1"] - cf.w1)), np.max(np.abs(fixed["reactor.w2"] - cf.w2)))
        if err <= err_var:
            fixed_steps = n
            break
    assert fixed_steps is not None
    with capsys.disabled():
        print(
            f"\nvariable step: {var.stats['steps']} accepted + {var.stats['rejected']} rejected "
            f"steps ({var.stats['do_step_calls']} doStep calls), max error {err_var:.2e}; "
            f"fixed step: {fixed_steps} steps for error {err:.2e}"
        )
    assert var.stats["steps"] + var.stats["rejected"] < fixed_steps


def test_failing_fmu_raises_cosim_error_with_partial_result(fixture_fmus, tmp_path, monkeypatch):
    """The project's FMUs (pythonfmu behind the guard) never report fmi2Terminated: their
    fmi2Discard is a CosimError with the rows computed before it."""
    tmp_root = tmp_path / "tmp"
    tmp_root.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_root))
    closed = []
    real_close = Instance.close
    monkeypatch.setattr(Instance, "close", lambda self: (closed.append(self.name), real_close(self))[1])
    system = System(
        [
            Component("faulty", fixture_fmus["Faulty"], {"fail_at": 0.5}),
            Component("gain", fixture_fmus["Gain"], {"k": 2.0}),
        ],
        [Connection("faulty.y", "gain.u")],
        stop_time=1.0,
        step_size=0.1,
    )
    out = tmp_path / "run.csv"
    with pytest.raises(cosim.CosimError) as info:
        cosim.simulate(system, output_file=out, record=["gain.y"])
    e = info.value
    assert isinstance(e, RuntimeError)
    assert (e.component, e.function, e.status) == ("faulty", "fmi2DoStep", 2)
    assert e.time == pytest.approx(0.5)
    assert any("fixture failure" in line for line in e.log)
    assert e.result.status == "incomplete"
    np.testing.assert_allclose(e.result["time"], np.arange(6) * 0.1, atol=1e-15)
    np.testing.assert_allclose(e.result["gain.y"], 2.0 * e.result["faulty.y"])
    assert not out.exists()
    partial = read_csv(tmp_path / "run.incomplete.csv")
    np.testing.assert_array_equal(partial["faulty.y"], e.result["faulty.y"])
    assert sorted(closed) == ["faulty", "gain"]
    assert list(tmp_root.iterdir()) == []  # every unzip folder removed


def test_c_fmu_terminating_at_its_end_time(stair_fmu):
    res = cosim.simulate(
        System([Component("stair", stair_fmu, {"t_end": 0.5})], stop_time=2.0, step_size=0.1),
        record=["stair.counter", "stair.y"],
    )
    assert res.status == "terminated" and "stair" in res.message
    assert res.stats["last_successful_time"] == pytest.approx(0.5)
    assert res["time"][-1] == pytest.approx(0.5)
    assert list(res["stair.counter"]) == list(range(6))
    assert res.values.dtype["stair.counter"] == np.int32


def test_discard_without_termination_is_a_cosim_error_with_partial_result(stair_fmu, tmp_path):
    out = tmp_path / "run.csv"
    system = System([Component("stair", stair_fmu, {"t_end": 5.0, "discard_after": 0.3})], stop_time=1.0, step_size=0.1)
    with pytest.raises(cosim.CosimError) as info:
        cosim.simulate(system, output_file=out, record=["stair.y"])
    e = info.value
    assert isinstance(e, RuntimeError)
    assert (e.component, e.function, e.status) == ("stair", "fmi2DoStep", 2)
    assert e.time == pytest.approx(0.3)
    assert e.result.status == "incomplete" and e.result["time"][-1] == pytest.approx(0.3)
    assert not out.exists() and (tmp_path / "run.incomplete.csv").exists()


def test_non_finite_exchanged_value_is_a_cosim_error(fixture_fmus):
    system = System(
        [
            Component("integrator", fixture_fmus["Integrator"], {"x0": 1.0}),
            Component("gain", fixture_fmus["Gain"], {"k": 1e308}),
        ],
        [Connection("integrator.x", "gain.u"), Connection("gain.y", "integrator.u")],
        stop_time=1.0,
        step_size=0.1,
    )
    with pytest.raises(cosim.CosimError, match=r"gain.y = inf is not finite") as info:
        cosim.simulate(system, method="jacobi")
    assert 0.0 < info.value.time <= 0.2 and info.value.result.status == "incomplete"
    res = cosim.simulate(system, method="jacobi", check_finite=False)  # the check can be turned off
    assert res.status in ("complete", "terminated")


def test_a_run_too_large_for_memory_is_refused_with_the_numbers(fixture_fmus):
    system = System([Component("gain", fixture_fmus["Gain"])], stop_time=1e12, step_size=1e-6)
    with pytest.raises(cosim.SystemDescriptionError, match=r"1000000000000000000 steps .* MiB, over the budget"):
        cosim.simulate(system, record=["gain.y"])


BAD = {
    "missing FMU": (
        lambda fx: System([Component("a", Path("/nonexistent/A.fmu"))], [], stop_time=1, step_size=0.1),
        ["component 'a'", "does not exist"],
    ),
    "unknown component": (
        lambda fx: System([Component("g", fx["Gain"])], [Connection("nope.y", "g.u")], stop_time=1, step_size=0.1),
        ["connection nope.y -> g.u", "unknown component 'nope'"],
    ),
    "unknown variable": (
        lambda fx: System(
            [Component("g", fx["Gain"]), Component("i", fx["Integrator"])],
            [Connection("i.xx", "g.u")],
            stop_time=1,
            step_size=0.1,
        ),
        ["connection i.xx -> g.u", "no variable 'xx'"],
    ),
    "output to output": (
        lambda fx: System(
            [Component("g", fx["Gain"]), Component("i", fx["Integrator"])],
            [Connection("i.x", "g.y")],
            stop_time=1,
            step_size=0.1,
        ),
        ["connection i.x -> g.y", "g.y is an output, not an input"],
    ),
    "input as start": (
        lambda fx: System(
            [Component("g", fx["Gain"]), Component("i", fx["Integrator"])],
            [Connection("g.u", "i.u")],
            stop_time=1,
            step_size=0.1,
        ),
        ["connection g.u -> i.u", "not an output"],
    ),
    "type mismatch": (
        lambda fx: System(
            [Component("g", fx["Gain"], connectors={"u": ("input", "Integer")}), Component("i", fx["Integrator"])],
            [Connection("i.x", "g.u")],
            stop_time=1,
            step_size=0.1,
        ),
        ["connector g.u", "type mismatch", "Integer", "Real"],
    ),
    "two sources": (
        lambda fx: System(
            [Component("g", fx["Gain"]), Component("i", fx["Integrator"]), Component("j", fx["Integrator"])],
            [Connection("i.x", "g.u"), Connection("j.x", "g.u")],
            stop_time=1,
            step_size=0.1,
        ),
        ["connection j.x -> g.u", "already has a source, i.x"],
    ),
    "zero step": (
        lambda fx: System([Component("g", fx["Gain"])], [], stop_time=1, step_size=0.0),
        ["experiment", "step size 0.0", "> 0"],
    ),
    "negative step": (
        lambda fx: System([Component("g", fx["Gain"])], [], stop_time=1, step_size=-1.0),
        ["step size -1.0"],
    ),
    "stop before start": (
        lambda fx: System([Component("g", fx["Gain"])], [], start_time=2.0, stop_time=1.0, step_size=0.1),
        ["stop time 1.0", "after the start time 2.0"],
    ),
    "unknown parameter": (
        lambda fx: System([Component("g", fx["Gain"], {"gain": 2.0})], [], stop_time=1, step_size=0.1),
        ["parameter g.gain", "no variable 'gain'"],
    ),
    "output as parameter": (
        lambda fx: System([Component("g", fx["Gain"], {"y": 2.0})], [], stop_time=1, step_size=0.1),
        ["g.y", "cannot be set"],
    ),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_system_is_rejected_before_instantiation(fixture_fmus, monkeypatch, case):
    made = []
    real_init = Instance.__init__
    monkeypatch.setattr(Instance, "__init__", lambda self, *a, **k: (made.append(1), real_init(self, *a, **k))[1])
    build, words = BAD[case]
    with pytest.raises(cosim.SystemDescriptionError) as info:
        cosim.simulate(build(fixture_fmus))
    for w in words:
        assert w in str(info.value), (w, str(info.value))
    assert isinstance(info.value, ValueError)
    assert made == []


def test_bad_arguments_are_rejected(fixture_fmus):
    system = loop_system(fixture_fmus)
    with pytest.raises(cosim.SystemDescriptionError, match="parameter 'nope.k'"):
        cosim.simulate(system, parameters={"nope.k": 1.0})
    with pytest.raises(cosim.SystemDescriptionError, match="'newton'"):
        cosim.simulate(system, method="newton")
    with pytest.raises(cosim.SystemDescriptionError, match="not a multiple"):
        cosim.simulate(system, output_interval=0.15)
    with pytest.raises(cosim.SystemDescriptionError, match="does not exist"):
        cosim.simulate("/nonexistent/system.ssp")


def test_csv_round_trips_exactly_through_fmpy(fixture_fmus, tmp_path):
    res = cosim.simulate(loop_system(fixture_fmus), output_file=tmp_path / "loop.csv")
    back = read_csv(tmp_path / "loop.csv")
    assert back.dtype.names == res.values.dtype.names
    for name in back.dtype.names:
        np.testing.assert_array_equal(back[name], res[name])


@pytest.mark.slow
def test_closed_loop_ssp_validates_and_runs_here_and_in_fmpy(fmus, tmp_path):
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssd

    path = build_closed_loop_ssp(fmus["Reactor"].parent, tmp_path / "CSTRClosedLoop.ssp", reference=True)
    ssd = read_ssd(str(path), validate=True)  # fmpy's reader validates the schema
    with zipfile.ZipFile(path) as z:
        xml = z.read("SystemStructure.ssd").decode()
    assert xml.count("<ssd:Connector ") == xml.count("<ssc:Real/>")  # every connector typed
    assert {c.name for c in ssd.system.elements} == {"reactor", "controller", "reference"}
    ours = cosim.simulate(
        path, stop_time=1.0, step_size=0.01, parameters={"reference.kind": 2, "reference.w2d_end": 0.5}
    )
    theirs = simulate_ssp(str(path), stop_time=1.0, step_size=0.01)
    assert ours.success and len(theirs) > 90
    assert np.all(np.isfinite(theirs["reactor.w2"]))
    again = build_closed_loop_ssp(fmus["Reactor"].parent, tmp_path / "again.ssp", reference=True)
    assert again.read_bytes() == path.read_bytes()  # reproducible archive


SSD = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
  xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="loop">
  <ssd:System name="loop">
    <ssd:Elements>
      <ssd:Component name="integrator" source="Integrator.fmu">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="x" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding source="integrator.ssv"/></ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="gain" source="Gain.fmu">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="y" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="g"><ssv:Parameters>
            <ssv:Parameter name="k"><ssv:Real value="-0.5"/></ssv:Parameter>
          </ssv:Parameters></ssv:ParameterSet>
        </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="integrator" startConnector="x" endElement="gain" endConnector="u"/>
      <ssd:Connection startElement="gain" startConnector="y" endElement="integrator" endConnector="u"/>
    </ssd:Connections>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0.0" stopTime="5.0"/>
</ssd:SystemStructureDescription>
"""
SSV = """<?xml version="1.0" encoding="UTF-8"?>
<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
  version="1.0" name="integrator"><ssv:Parameters>
  <ssv:Parameter name="x0"><ssv:Real value="3.0"/></ssv:Parameter>
</ssv:Parameters></ssv:ParameterSet>
"""


def test_ssd_folder_with_inline_and_ssv_parameter_bindings(fixture_fmus, tmp_path):
    for name in ("Integrator", "Gain"):
        shutil.copy(fixture_fmus[name], tmp_path / f"{name}.fmu")
    (tmp_path / "loop.ssd").write_text(SSD)
    (tmp_path / "integrator.ssv").write_text(SSV)
    res = cosim.simulate(tmp_path / "loop.ssd", step_size=0.1)
    assert res["time"][-1] == 5.0  # stop time from the DefaultExperiment
    assert res["integrator.x"][0] == 3.0  # from the .ssv file
    assert res["gain.y"][0] == -1.5  # k from the inline ParameterSet
    (tmp_path / "bad.ssd").write_text(
        SSD.replace(
            'endConnector="u"/>\n      <ssd:Connection startElement="gain"',
            'endConnector="w"/>\n      <ssd:Connection startElement="gain"',
        )
    )
    with pytest.raises(cosim.SystemDescriptionError, match="gain.w is not a declared connector"):
        cosim.simulate(tmp_path / "bad.ssd", step_size=0.1)
    (tmp_path / "invalid.ssd").write_text(SSD.replace("<ssd:Elements>", "<ssd:Bogus/><ssd:Elements>"))
    with pytest.raises(cosim.SystemDescriptionError, match="SSP 1.0 schema"):
        cosim.simulate(tmp_path / "invalid.ssd", step_size=0.1)


def test_requested_variables_are_recorded(fmus):
    system = closed_loop_system(fmus["Reactor"].parent)
    res = cosim.simulate(system, stop_time=0.1, step_size=0.01, record=["controller.e2", "controller.z", "reactor.Da1"])
    assert res.columns == [
        "time",
        "reactor.w1",
        "reactor.w2",
        "controller.u",
        "controller.e2",
        "controller.z",
        "reactor.Da1",
    ]
    np.testing.assert_allclose(res["controller.e2"], res["reactor.w2"], rtol=1e-15)


@pytest.mark.slow
def test_variable_step_error_covers_recorded_outputs(fixture_fmus):
    """src.x = t drives dst (x' = src.x, held): only dst.x, which nothing connects, shows the
    co-simulation error. Recorded, it now controls the step."""
    system = System(
        [
            Component("src", fixture_fmus["Integrator"], {"x0": 0.0, "u": 1.0}),
            Component("dst", fixture_fmus["Integrator"], {"x0": 0.0}),
        ],
        [Connection("src.x", "dst.u")],
        stop_time=2.0,
        step_size=0.01,
    )
    plain = cosim.simulate(system, variable_step=True, rtol=1e-3, atol=1e-6)
    watched = cosim.simulate(system, variable_step=True, rtol=1e-3, atol=1e-6, record=["dst.x"])
    assert watched.stats["steps"] > 4 * plain.stats["steps"]
    t = watched["time"]
    assert np.max(np.abs(watched["dst.x"] - t**2 / 2)) < 5e-3  # exact: t^2/2


def test_variable_step_shrinks_on_discard_then_fails(stair_fmu):
    system = System(
        [Component("stair", stair_fmu, {"t_end": 5.0, "discard_after": 0.35})], stop_time=1.0, step_size=0.1
    )
    with pytest.raises(cosim.CosimError) as info:
        cosim.simulate(system, variable_step=True, min_step=1e-3, record=["stair.y"])
    assert info.value.function == "fmi2DoStep" and 0.34 <= info.value.time <= 0.35 + 1e-9


def test_instances_of_one_fmu_share_one_extraction(fixture_fmus, monkeypatch):
    import cosim.fmi as fmi

    calls = []
    real = fmi.extract_fmu
    monkeypatch.setattr(fmi, "extract_fmu", lambda path, *a: (calls.append(path), real(path, *a))[1])
    comps = [Component(f"g{i}", fixture_fmus["Gain"], {"k": float(i)}) for i in range(8)]
    res = cosim.simulate(
        System(comps, stop_time=0.1, step_size=0.1),
        record=[f"g{i}.y" for i in range(8)],
        parameters={f"g{i}.u": 1.0 for i in range(8)},
    )
    assert len(calls) == 1
    assert [res[f"g{i}.y"][0] for i in range(8)] == [float(i) for i in range(8)]


@pytest.mark.slow
def test_a_thousand_runs_leave_no_trace(fixture_fmus, tmp_path, monkeypatch):
    import gc
    import os
    import resource
    import sys

    system = System([Component("g", fixture_fmus["Gain"], {"k": 2.0})], stop_time=0.1, step_size=0.1)
    tmp = tmp_path / "tmp"  # a private temp folder: no neighbour's files
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    before_tmp = set(os.listdir(tmp))
    path0 = list(sys.path)
    rss = []
    for i in range(1000):
        cosim.simulate(system, record=["g.y"])
        if i in (99, 999):
            gc.collect()
            with open("/proc/self/statm") as f:  # resident now (not the peak, which an
                pages = int(f.read().split()[1])  # earlier test in the same process may set)
            rss.append(pages * resource.getpagesize() // 1024)  # KiB
    assert sys.path == path0
    assert {p for p in set(os.listdir(tmp)) - before_tmp if p.startswith("cosim_")} == set()
    assert rss[1] - rss[0] < 20 * 1024, rss  # < 20 MiB over 900 more runs


def test_real_inputs_from_scattered_sources_go_through_a_staged_set():
    """c's two Real inputs come from a and b, and a's second output (to d) lies between them
    in the row: the exchange stages them (a CopySet op) and each input gets its own source's
    value, at t0 and after every step."""
    from pathlib import Path
    from cosim import exchange

    feed = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi2" / "Feedthrough.fmu"
    system = System(
        [Component(n, feed) for n in "abcd"],
        [
            Connection("a.Float64_continuous_output", "c.Float64_continuous_input"),
            Connection("a.Float64_discrete_output", "d.Float64_continuous_input"),
            Connection("b.Float64_continuous_output", "c.Float64_discrete_input"),
        ],
    )
    runs = []
    original = exchange.CopySet.run

    def counted(self, row, t):
        runs.append(t)
        return original(self, row, t)

    exchange.CopySet.run = counted
    try:
        res = cosim.simulate(
            system,
            stop_time=0.3,
            step_size=0.1,
            parameters={
                "a.Float64_continuous_input": 1.5,
                "a.Float64_discrete_input": 2.5,
                "b.Float64_continuous_input": 3.5,
            },
            record=["c.Float64_continuous_output", "c.Float64_discrete_output", "d.Float64_continuous_output"],
        )
    finally:
        exchange.CopySet.run = original
    assert runs  # the staged path ran
    assert list(res["c.Float64_continuous_output"]) == [1.5] * 4
    assert list(res["c.Float64_discrete_output"]) == [3.5] * 4
    assert list(res["d.Float64_continuous_output"]) == [2.5] * 4
