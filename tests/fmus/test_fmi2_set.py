"""The FMUs are complete, standard, self-contained, reproducible and robust (issue 3)."""

import ast
import hashlib
import math
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from cstr_cosim.fmu_build.build import FMUS, build_all
from cstr_sfl import PlantParameters, exact_control, linear_control, linear_gains, make_reference
from support.fmi_helpers import open_slave

ROOT = Path(__file__).resolve().parents[2]
NAMES = list(FMUS)


@pytest.mark.parametrize("name", NAMES)
def test_fmpy_validator_finds_no_problem(fmus, name):
    assert validate_fmu(str(fmus[name])) == []


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_fmu_manipulation_toolbox_checker_passes(fmus, name):
    proc = subprocess.run(
        [sys.executable, "-m", "fmu_manipulation_toolbox", "-input", str(fmus[name]), "-check"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "compliant with FMI-2.0" in out and "No semantic error" in out, out
    assert "ERROR" not in out, out


@pytest.mark.parametrize("name", NAMES)
def test_model_description_is_complete(fmus, name):
    md = read_model_description(str(fmus[name]))
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert md.generationDateAndTime is None
    assert {u.name for u in md.unitDefinitions} == {"1"}
    assert md.defaultExperiment is not None and md.logCategories
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit == "1", v.name
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert [u.variable for u in md.outputs] == outputs
    assert {u.variable.name for u in md.initialUnknowns} == {v.name for v in outputs}
    with zipfile.ZipFile(fmus[name]) as z:
        doc = z.read("documentation/index.html").decode()
    assert "Equations" in doc and "<pre>" in doc
    for v in md.modelVariables:
        assert f"<td>{v.name}</td>" in doc


def test_default_experiments_match_paper_case_1(fmus):
    for name in ("Reactor", "Controller"):
        de = read_model_description(str(fmus[name])).defaultExperiment
        assert (float(de.startTime), float(de.stopTime), float(de.stepSize)) == (0.0, 10.0, 0.001)
    md = read_model_description(str(fmus["Controller"]))
    start = {v.name: v.start for v in md.modelVariables}
    assert (float(start["k1"]), float(start["k2"]), float(start["Da1"]), float(start["Da2"])) == (-2.0, -3.0, 1.0, 1.0)
    md = read_model_description(str(fmus["Reactor"]))
    start = {v.name: v.start for v in md.modelVariables}
    assert (float(start["w1_0"]), float(start["w2_0"])) == (0.1, 0.1)


def _declared(md):
    return {u.variable.name: {d.name for d in u.dependencies} for u in md.outputs}


PROBE_POINT = {"w1": 0.3, "w2": 0.7, "w2d": 0.3, "w2d_der": 0.2, "w2d_der2": -0.1, "u": 0.4}


@pytest.mark.parametrize("name", NAMES)
def test_output_dependencies_are_true(fmus, name):
    """Perturbing an input changes exactly the outputs that declare a dependency on it."""
    md = read_model_description(str(fmus[name]))
    declared = _declared(md)
    if name == "Reactor":
        assert declared == {"w1": set(), "w2": set()}
    if name in ("Controller", "LinearController"):
        assert (
            declared["u"] == {"w1", "w2", "w2d", "w2d_der", "w2d_der2"}
            if name == "Controller"
            else declared["u"] <= {"w1", "w2", "w2d", "w2d_der", "w2d_der2"}
        )
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    outputs = list(declared)
    with open_slave(fmus[name]) as s:
        s.init(**{n: PROBE_POINT[n] for n in inputs})
        base = dict(zip(outputs, s.get(*outputs)))
        for inp in inputs:
            s.set(**{inp: PROBE_POINT[inp] + 0.1})
            changed = {o for o, val in zip(outputs, s.get(*outputs)) if val != base[o]}
            s.set(**{inp: PROBE_POINT[inp]})
            wanted = {o for o in outputs if inp in declared[o]}
            assert changed == wanted, (inp, changed, wanted)


def test_linear_controller_declares_what_it_reads(fmus):
    declared = _declared(read_model_description(str(fmus["LinearController"])))
    assert declared["u"] == {"w1", "w2", "w2d"}


def _run_steps(s, outputs, n, h, t0):
    rows = []
    for k in range(n):
        s.fmu.doStep(t0 + k * h, h)
        rows.append(s.get(*outputs))
    return rows


@pytest.mark.parametrize(
    "name,setup,inputs,outputs",
    [
        ("Reactor", {"Da1": 2.0, "Da2": 0.5}, {"u": 0.7}, ("w1", "w2")),
        ("Controller", {"k0": -6.0, "k1": -11.0, "k2": -6.0}, {"w1": 0.3, "w2": 0.6, "w2d": 1.0}, ("u", "e2")),
        ("LinearController", {"k0": -6.0, "k1": -11.0, "k2": -6.0}, {"w1": 0.3, "w2": 0.6, "w2d": 1.0}, ("u", "e2")),
        ("Reference", {"kind": 2, "t_start": 0.1, "duration": 0.3}, {}, ("w2d", "w2d_der", "w2d_der2")),
        ("Sensor", {"noise_std": 0.1, "seed": 3}, {"w1": 0.3, "w2": 0.6}, ("w1_meas", "w2_meas")),
    ],
)
def test_fmu_state_get_set_and_serialize_are_bit_identical(fmus, name, setup, inputs, outputs):
    h = 0.01
    with open_slave(fmus[name]) as s:
        s.init(**setup, **inputs)
        _run_steps(s, outputs, 5, h, 0.0)  # the integral state is non-zero now
        state = s.fmu.getFMUstate()
        blob = s.fmu.serializeFMUstate(state)
        first = _run_steps(s, outputs, 20, h, 5 * h)
        s.fmu.setFMUstate(state)
        again = _run_steps(s, outputs, 20, h, 5 * h)
        assert again == first
        restored = s.fmu.deSerializeFMUstate(blob)
        s.fmu.setFMUstate(restored)
        third = _run_steps(s, outputs, 20, h, 5 * h)
        assert third == first
        s.fmu.freeFMUstate(state)
        s.fmu.freeFMUstate(restored)
    if name in ("Controller", "LinearController"):
        assert first[-1][0] != first[0][0]  # z moved u: the integral state was saved


def _top_level_imports(source):
    names = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_fmus_are_self_contained_with_unique_module_names(fmus):
    owned = {}
    core = {p.name: p.read_bytes() for p in (ROOT / "fmu_src" / "cstr_sfl").glob("*.py")}
    pythonfmu_copies = set()
    for name, path in fmus.items():
        with zipfile.ZipFile(path) as z:
            files = {
                n[len("resources/") :]: z.read(n)
                for n in z.namelist()
                if n.startswith("resources/") and n.endswith(".py")
            }
        top = {f.split("/")[0].removesuffix(".py") for f in files}
        bundled = top | {"pythonfmu"}
        for f, src in files.items():
            foreign = _top_level_imports(src.decode()) - bundled - set(sys.stdlib_module_names)
            assert not foreign, (name, f, foreign)
            if "/cstr_sfl/" in f:
                assert src == core[f.rsplit("/", 1)[1]], (name, f)  # the one fmu_src module
        pythonfmu_copies.add(
            hashlib.sha256(b"".join(files[f] for f in sorted(files) if f.startswith("pythonfmu/"))).hexdigest()
        )
        for mod in top - {"pythonfmu"}:
            assert mod not in owned, f"{mod} bundled by both {owned[mod]} and {name}"
            owned[mod] = name
    assert len(pythonfmu_copies) == 1  # the only shared name is pythonfmu, identical everywhere


def test_two_fmus_in_one_process_use_their_own_code(fmus):
    with open_slave(fmus["Reactor"]) as r, open_slave(fmus["Controller"]) as c:
        r.init()
        c.init()
        for k in range(10):
            w = r.get("w1", "w2")
            c.set(w1=w[0], w2=w[1])
            u = c.get("u")[0]
            assert u == exact_control(w[0], w[1], 0.0, 0.0, 0.0, c.get("z")[0], 1.0, 1.0, 0.0, -2.0, -3.0)
            r.set(u=u)
            r.fmu.doStep(k * 0.01, 0.01)
            c.fmu.doStep(k * 0.01, 0.01)
        for lib, d in (("cstr_reactor_lib", r.dir), ("cstr_controller_lib", c.dir)):
            assert lib in sys.modules
    assert "cstr_sfl" not in {m.split(".")[0] for m in sys.modules if m.startswith("cstr_") and "lib" in m}


def test_instances_of_one_fmu_are_independent(fmus):
    with open_slave(fmus["Reactor"], "a") as a, open_slave(fmus["Reactor"], "b") as b:
        a.init(u=1.0)
        b.init(u=-1.0, Da1=2.0)
        for k in range(10):
            a.fmu.doStep(k * 0.1, 0.1)
            b.fmu.doStep(k * 0.1, 0.1)
        wa, wb = a.get("w1")[0], b.get("w1")[0]
    with open_slave(fmus["Reactor"], "alone") as c:
        c.init(u=1.0)
        for k in range(10):
            c.fmu.doStep(k * 0.1, 0.1)
        assert c.get("w1")[0] == wa
    assert wa == pytest.approx(0.1 + 1.0)  # a = 0: w1 = w1_0 + u*t
    assert wb == pytest.approx(math.exp(-1.0) * 0.1 - (math.exp(-1.0) - 1.0) * -1.0, rel=1e-9)


def test_build_is_reproducible(fmus, tmp_path):
    again = build_all(tmp_path)
    for name in NAMES:
        assert again[name].read_bytes() == fmus[name].read_bytes(), name


def test_reactor_open_loop_in_simulate_fmu_matches_solve_ivp(fmus):
    Da1, Da2, u = 2.0, 0.5, 0.5
    inp = np.array([(0.0, u), (10.0, u)], dtype=[("time", float), ("u", float)])
    res = simulate_fmu(
        str(fmus["Reactor"]),
        start_time=0.0,
        stop_time=5.0,
        step_size=0.05,
        output_interval=0.05,
        input=inp,
        start_values={"Da1": Da1, "Da2": Da2, "w1_0": 0.1, "w2_0": 0.2},
    )
    a = 1.0 - Da1
    ref = solve_ivp(
        lambda t, y: [a * y[0] + u, Da1 * y[0] - y[1] - Da2 * y[1] ** 2],
        (0, 5.0),
        [0.1, 0.2],
        t_eval=res["time"],
        method="DOP853",
        rtol=1e-12,
        atol=1e-14,
    )
    assert np.max(np.abs(res["w1"] - ref.y[0])) < 1e-8
    assert np.max(np.abs(res["w2"] - ref.y[1])) < 1e-8
    w1_exact = np.exp(a * res["time"]) * 0.1 + u * (np.exp(a * res["time"]) - 1.0) / a
    assert np.max(np.abs(res["w1"] - w1_exact)) < 1e-9


@pytest.mark.slow
def test_reactor_any_step_size_and_mass_balance_form(fmus):
    for h in (1e-4, 0.37, 2.5):
        res = simulate_fmu(
            str(fmus["Reactor"]),
            start_time=0.0,
            stop_time=5.0,
            step_size=h,
            output_interval=h,
            start_values={"model_form": 1, "Da1": 0.5},
            input=np.array([(0.0, 1.0), (10.0, 1.0)], dtype=[("time", float), ("u", float)]),
        )
        a = -(1.0 + 0.5)
        t = res["time"]
        np.testing.assert_allclose(res["w1"], np.exp(a * t) * 0.1 + (np.exp(a * t) - 1.0) / a, rtol=0, atol=1e-9)


def test_controllers_and_reference_alone_in_simulate_fmu(fmus):
    t = np.linspace(0.0, 1.0, 11)
    table = np.array(
        [(tt, 0.2 + tt, 0.3 - tt, 0.9) for tt in t],
        dtype=[("time", float), ("w1", float), ("w2", float), ("w2d", float)],
    )
    params = {"Da1": 1.5, "Da2": 0.4, "k1": -7.0, "k2": -8.0}
    res = simulate_fmu(
        str(fmus["Controller"]),
        start_time=0.0,
        stop_time=1.0,
        step_size=0.1,
        output_interval=0.1,
        input=table,
        start_values=params,
        output=["u"],
    )
    a = 1.0 - 1.5
    want = [exact_control(0.2 + tt, 0.3 - tt, 0.9, 0, 0, 0, 1.5, 0.4, a, -7.0, -8.0) for tt in res["time"]]
    # simulate_fmu records outputs right after doStep, before it sets the inputs of the new
    # time: a direct feedthrough appears one step late there (our master has no such delay).
    lagged = want[:1] + want[:-1]
    np.testing.assert_allclose(res["u"], lagged, rtol=1e-12, atol=1e-12)

    res = simulate_fmu(
        str(fmus["LinearController"]),
        start_time=0.0,
        stop_time=1.0,
        step_size=0.1,
        output_interval=0.1,
        input=table,
        start_values=params,
        output=["u"],
    )
    plant = PlantParameters(1.5, 0.4)
    w1d, u_ss = plant.setpoint(0.9)
    K = linear_gains(0.9, 1.5, 0.4, a, -7.0, -8.0)
    want = [linear_control(0.2 + tt, 0.3 - tt, 0.9, 0.0, K, w1d, u_ss) for tt in res["time"]]
    np.testing.assert_allclose(res["u"], want[:1] + want[:-1], rtol=1e-12, atol=1e-12)

    ref = make_reference("smooth", r0=0.5, r1=2.0, t0=0.5, T=2.0)
    res = simulate_fmu(
        str(fmus["Reference"]),
        start_time=0.0,
        stop_time=3.0,
        step_size=0.1,
        output_interval=0.1,
        start_values={"kind": 2, "w2d_start": 0.5, "w2d_end": 2.0, "t_start": 0.5, "duration": 2.0},
    )
    want = np.array([ref(tt) for tt in res["time"]])
    np.testing.assert_allclose(np.column_stack([res["w2d"], res["w2d_der"], res["w2d_der2"]]), want, rtol=0, atol=1e-12)


def _expect_discard(s, t, h, *words):
    """doStep is fmi2Discard with the words logged, the values as before; the FMU is then in
    stepFailed, where (FMI 2.0) the master restores a state: returns it."""
    before = s.get(*s.state_names)
    state = s.fmu.getFMUstate()
    n_log = len(s.log)
    with pytest.raises(FMICallException) as info:
        s.fmu.doStep(t, h)
    assert info.value.status == 2  # fmi2Discard, never fatal
    text = " ".join(m for _, _, m in s.log[n_log:])
    for w in words:
        assert w in text, (w, text)
    assert s.get(*s.state_names) == before  # state as before the failed call
    return state


@pytest.mark.parametrize(
    "values,words",
    [
        ({"u": math.nan}, ["u = nan"]),
        ({"u": math.inf}, ["u = inf"]),
        ({"u": 1e300}, ["blew up"]),
    ],
)
def test_reactor_bad_input_is_discarded_and_state_kept(fmus, values, words):
    with open_slave(fmus["Reactor"]) as s:
        s.state_names = ("w1", "w2")
        s.init()
        s.fmu.doStep(0.0, 0.1)
        s.set(**values)
        state = _expect_discard(s, 0.1, 0.1, *words)
        with pytest.raises(FMICallException):  # stepFailed: no inputs, no steps
            s.set(u=0.0)
        s.fmu.setFMUstate(state)  # back to step mode
        s.set(u=0.0)
        s.fmu.doStep(0.1, 0.1)  # the instance is usable again
        s.fmu.freeFMUstate(state)


def test_reactor_finite_time_blow_up_is_discarded(fmus):
    with open_slave(fmus["Reactor"]) as s:  # w2' ~ -w2^2 from w2 = -5 escapes in ~0.2
        s.state_names = ("w1", "w2")
        s.init(w2_0=-5.0)
        state = _expect_discard(s, 0.0, 1.0, "blew up")
        s.fmu.setFMUstate(state)
        s.fmu.doStep(0.0, 0.01)


def _expect_init_error(s, values, *words):
    with pytest.raises(FMICallException) as info:
        s.init(**values)
    assert info.value.status == 3  # fmi2Error, from fmi2ExitInitializationMode
    text = " ".join(m for _, _, m in s.log)
    for w in words:
        assert w in text, (w, text)
    n_log = len(s.log)
    with pytest.raises(FMICallException) as info:  # the instance is in the error state
        s.fmu.doStep(0.0, 0.1)
    assert info.value.status == 3 and "fmi2DoStep is not allowed in state error" in s.log[n_log][2]


@pytest.mark.parametrize(
    "values,words",
    [
        ({"Da1": 0.0}, ["Da1 = 0.0", "> 0"]),
        ({"Da1": -1.0}, ["Da1 = -1.0", "> 0"]),
        ({"Da2": -0.5}, ["Da2 = -0.5", ">= 0"]),
        ({"Da1": math.nan}, ["Da1 = nan", "finite"]),
        ({"w1_0": math.inf}, ["w1_0 = inf"]),
    ],
)
def test_reactor_bad_parameter_is_an_error_at_initialization(fmus, values, words):
    with open_slave(fmus["Reactor"]) as s:
        _expect_init_error(s, values, *words)


def test_reactor_integer_outside_its_range_is_refused_when_set(fmus):
    with open_slave(fmus["Reactor"]) as s:
        with pytest.raises(FMICallException) as info:
            s.init(model_form=7)
        assert info.value.status == 3
        assert any("model_form = 7 is outside [0, 1]" in m for _, _, m in s.log)


@pytest.mark.slow
@pytest.mark.parametrize(
    "values,words",
    [
        ({"k1": 1.0}, ["k1", "Hurwitz", "poles"]),
        ({"k0": -100.0, "k1": -1.0, "k2": -1.0}, ["k0", "Hurwitz", "poles"]),
        ({"Da1": 0.0}, ["Da1 = 0.0"]),
        ({"limit_u": 1, "u_min": 1.0, "u_max": 0.0}, ["u_min = 1.0", "u_max"]),
        ({"u_min": -1.0}, ["u_min = -1.0", "not applied", "limit_u = 0", "limit_u = 1"]),  # issue 27 item 14
        ({"u_max": 2.0}, ["u_max = 2.0", "not applied", "limit_u = 0"]),
    ],
)
@pytest.mark.parametrize("name", ["Controller", "LinearController"])
def test_controller_bad_configuration_is_an_error_at_initialization(fmus, name, values, words):
    with open_slave(fmus[name]) as s:
        _expect_init_error(s, dict(w2=0.5, **values), *words)


@pytest.mark.parametrize(
    "values,words",
    [
        ({"w1": math.nan}, ["w1 = nan"]),
        ({"w2d_der2": math.inf}, ["w2d_der2 = inf"]),
    ],
)
@pytest.mark.parametrize("name", ["Controller", "LinearController"])
def test_controller_bad_input_is_discarded(fmus, name, values, words):
    with open_slave(fmus[name]) as s:
        s.state_names = ("z",)
        s.init(w2=0.5)
        s.set(**values)
        _expect_discard(s, 0.0, 0.1, *words)


def test_controller_limits_and_integral_state(fmus):
    with open_slave(fmus["Controller"]) as s:
        s.init(w1=0.1, w2=0.1, w2d=1.0, limit_u=1, u_min=-0.5, u_max=0.5, k0=-6.0, k1=-11.0, k2=-6.0)
        assert s.get("u") == [0.5]
        s.fmu.doStep(0.0, 0.25)
        assert s.get("z")[0] == 0.25 * (0.1 - 1.0)


def test_reference_step_and_constant(fmus):
    with open_slave(fmus["Reference"]) as s:
        s.init(kind=1, w2d_start=0.2, w2d_end=1.0, t_start=0.5)
        seen = [s.get("w2d")[0]]
        for k in range(10):
            s.fmu.doStep(k * 0.1, 0.1)
            seen.append(s.get("w2d")[0])
        assert seen == [0.2] * 5 + [1.0] * 6


def _reactor_trace(fmus, tolerance, h=0.1, steps=20, **values):
    with open_slave(fmus["Reactor"]) as s:
        s.init(tolerance=tolerance, **dict(dict(u=1.0, Da1=2.0, Da2=3.0), **values))
        rows = []
        for k in range(steps):
            s.fmu.doStep(k * h, h)
            rows.append(s.get("w1", "w2"))
        return np.array(rows)


def _exact_reactor_w2(t_end):
    return solve_ivp(
        lambda t, y: [-y[0] + 1.0, 2.0 * y[0] - y[1] - 3.0 * y[1] ** 2],
        (0, t_end),
        [0.1, 0.1],
        method="DOP853",
        rtol=1e-13,
        atol=1e-15,
    ).y[1, -1]


def test_reactor_host_tolerance_never_loosens_rtol(fmus):
    """OMSimulator passes its own 1e-4 to fmi2SetupExperiment: the trace at h = 0.1 is the one
    of no tolerance at all (the rtol parameter, 1e-10, is the tighter and wins)."""
    free = _reactor_trace(fmus, None)
    assert np.array_equal(_reactor_trace(fmus, 1e-4), free)
    assert np.array_equal(_reactor_trace(fmus, 0.5), free)
    assert abs(free[-1, 1] - _exact_reactor_w2(2.0)) < 1e-9
    # what 1e-4 would have given had it been applied: visibly different at this step
    assert np.max(np.abs(_reactor_trace(fmus, None, rtol=1e-4) - free)) > 1e-7


def test_reactor_tighter_host_tolerance_is_applied(fmus):
    loose = _reactor_trace(fmus, None, rtol=1e-4)
    tight = _reactor_trace(fmus, 1e-10, rtol=1e-4)
    assert np.array_equal(tight, _reactor_trace(fmus, None, rtol=1e-10))
    exact = _exact_reactor_w2(2.0)
    assert abs(tight[-1, 1] - exact) < 1e-9 < abs(loose[-1, 1] - exact)


@pytest.mark.parametrize("tolerance", [0.0, -1e-6, math.nan])
def test_reactor_bad_host_tolerance_is_an_error_at_initialization(fmus, tolerance):
    with open_slave(fmus["Reactor"]) as s:
        with pytest.raises(FMICallException):  # the guard's check, else the Reactor's own
            s.init(tolerance=tolerance)
        text = " ".join(m for _, _, m in s.log)
        assert "fmi2SetupExperiment" in text and "tolerance" in text, text


def test_controller_limits_are_off_by_default_with_short_finite_bounds(fmus):
    """Issue 27 item 14: "no limit" is limit_u = 0, not the largest double as a bound, so that
    no host writes a 309-digit number (%f) for it on every row, and none reads +-inf
    (OMSimulator logs an error for each). limit_u = 1 clamps to [u_min, u_max]; +-inf there
    still means no limit on that side."""
    for name in ("Controller", "LinearController"):
        md = read_model_description(str(fmus[name]))
        start = {v.name: v.start for v in md.modelVariables}
        assert (start["limit_u"], float(start["u_min"]), float(start["u_max"])) == ("0", -1000.0, 1000.0)
        values = dict(w1=0.1, w2=-40.0, w2d=1.0, k1=-1e6, k2=-1e6)  # u ~ 4e7
        with open_slave(fmus[name]) as s:
            s.init(**values)
            u_default = s.get("u")[0]
        with open_slave(fmus[name]) as s:
            s.init(limit_u=1, u_min=-math.inf, u_max=math.inf, **values)
            assert s.get("u") == [u_default]
        with open_slave(fmus[name]) as s:
            s.init(limit_u=1, **values)  # the default bounds
            assert s.get("u") == [math.copysign(1000.0, u_default)]
        assert abs(u_default) > 1e6 and math.isfinite(u_default)


@pytest.mark.parametrize("fmi", [2, 3])
def test_no_start_value_of_any_fmu_is_a_huge_number(fmus, fmus3, fmi):
    """Every start value a host may write with %f stays short (the old u_max = DBL_MAX was 309
    digits before the point)."""
    for path in (fmus if fmi == 2 else fmus3).values():
        for v in read_model_description(str(path)).modelVariables:
            if v.start is not None and v.type in ("Real", "Float64", "Float32"):
                assert len(f"{float(v.start):f}") < 24, (path.name, v.name, v.start)


def test_sensor_noise_is_the_seeded_generator(fmus):
    from cstr_sfl.noise import MeasurementNoise

    gen = MeasurementNoise(0.05, 42)
    with open_slave(fmus["Sensor"]) as s:
        s.init(noise_std=0.05, seed=42, w1=1.0, w2=2.0)
        for k in range(20):
            n1, n2 = gen.sample()
            assert s.get("w1_meas", "w2_meas") == [1.0 + n1, 2.0 + n2]
            s.fmu.doStep(k * 0.1, 0.1)
    with open_slave(fmus["Sensor"]) as s:
        s.init(noise_std=0.0, w1=1.0, w2=2.0)
        assert s.get("w1_meas", "w2_meas") == [1.0, 2.0]


def test_building_after_an_fmu_ran_in_this_process_uses_the_installed_pythonfmu(fmus, tmp_path):
    """A pythonfmu FMU that ran here imported its bundled pythonfmu (no binaries) first on
    sys.path; a later build must still find the installed one (it did not: an FMU without
    binaries)."""
    import cosim
    from cosim import Component, System

    cosim.simulate(System([Component("r", fmus["Reactor"])], stop_time=0.01, step_size=0.01))
    path = build_all(tmp_path, ["Reference"])["Reference"]
    names = zipfile.ZipFile(path).namelist()
    assert "binaries/linux64/Reference.so" in names and "binaries/linux64/Reference.pythonfmu.so" in names
    assert path.read_bytes() == fmus["Reference"].read_bytes()  # and the same bytes
