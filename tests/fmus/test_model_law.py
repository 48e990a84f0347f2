"""The plant, the exact law and the three references (issue 2)."""

import math

import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings, strategies as st

from cstr_sfl import (
    ControllerParameters,
    GainError,
    ModelForm,
    ParameterError,
    PlantParameters,
    QuinticReference,
    SetpointError,
    StepReference,
    ConstantReference,
    exact_control,
    linear_gains,
    paper_control,
    plant_rhs,
    make_reference,
)
from cstr_sfl import references as R
from cstr_sfl.stability import closed_loop_poles

W0 = (0.1, 0.1)
T = np.linspace(0.0, 10.0, 2001)


def _symbolic_v2_dot():
    w1, w2, u, Da1, Da2, a, r, r1, r2 = sp.symbols("w1 w2 u Da1 Da2 a r r1 r2", real=True)
    from cstr_sfl.plant import EQUATIONS

    names = {"w1": w1, "w2": w2, "u": u, "Da1": Da1, "Da2": Da2, "a": a}
    w1dot, w2dot = (sp.sympify(e, locals=names) for e in EQUATIONS)  # the plant, once
    v2 = w2dot - r1  # v2 = w2' - r1
    # chain rule along the plant; r1 is the derivative of r and r2 that of r1
    v2dot = sp.diff(v2, w1) * w1dot + sp.diff(v2, w2) * w2dot + sp.diff(v2, r1) * r2
    return sp.lambdify((w1, w2, u, Da1, Da2, a, r, r1, r2), sp.expand(v2dot), "math")


V2DOT = _symbolic_v2_dot()
finite = dict(allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(
    w1=st.floats(-5, 5, **finite),
    w2=st.floats(-5, 5, **finite),
    Da1=st.floats(0.05, 10, **finite),
    Da2=st.floats(0, 10, **finite),
    form=st.sampled_from(list(ModelForm)),
    r=st.floats(-5, 5, **finite),
    r1=st.floats(-5, 5, **finite),
    r2=st.floats(-5, 5, **finite),
    k1=st.floats(-20, -0.1, **finite),
    k2=st.floats(-20, -0.1, **finite),
    k0=st.floats(-5, 0, **finite),
    z=st.floats(-5, 5, **finite),
)
def test_symbolic_v2_dot_is_linear(w1, w2, Da1, Da2, form, r, r1, r2, k1, k2, k0, z):
    plant = PlantParameters(Da1, Da2, form)
    a = plant.a
    u = exact_control(w1, w2, r, r1, r2, z, Da1, Da2, a, k1, k2, k0)
    v1 = w2 - r
    v2 = Da1 * w1 - w2 - Da2 * w2**2 - r1
    lhs = V2DOT(w1, w2, u, Da1, Da2, a, r, r1, r2)
    rhs = k1 * v1 + k2 * v2 + k0 * z
    scale = max(abs(k1 * v1), abs(k2 * v2), abs(k0 * z), abs(Da1 * u), 1.0)
    assert abs(lhs - rhs) <= 1e-12 * scale


def test_paper_law_equals_exact_law_only_in_paper_cases():
    rng = np.random.default_rng(1)
    for w2d, (k1, k2) in ((0.0, (-2.0, -3.0)), (1.0, (-7.0, -8.0))):
        w1d = 2.0 * w2d  # w_d = [0, 0] and [2, 1]
        for w1, w2 in rng.uniform(-2, 3, size=(50, 2)):
            exact = exact_control(w1, w2, w2d, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, k1, k2)
            paper = paper_control(w1, w2, w1d, w2d, 0.0, 0.0, 1.0, 1.0, k1, k2)
            assert paper == pytest.approx(exact, rel=1e-13, abs=1e-13)
    # elsewhere they differ
    plant = PlantParameters(2.0, 0.5)
    w1d, _ = plant.setpoint(1.0)
    assert (
        abs(
            exact_control(0.3, 0.4, 1.0, 0, 0, 0, 2.0, 0.5, plant.a, -2, -3)
            - paper_control(0.3, 0.4, w1d, 1.0, 0, 0, 2.0, 0.5, -2, -3)
        )
        > 0.1
    )


def test_paper_formula_leaves_offset_where_exact_law_does_not():
    plant = PlantParameters(2.0, 0.5)
    ctrl = ControllerParameters(plant, -2.0, -3.0)
    ref = ConstantReference(1.0)
    t = np.linspace(0, 30, 301)
    exact = R.continuous(plant, ctrl, W0, t, ref, law="exact")
    paper = R.continuous(plant, ctrl, W0, t, ref, law="paper")
    assert abs(exact.w2[-1] - 1.0) < 1e-9
    assert abs(paper.w2[-1] - 1.0) > 0.05  # a steady offset, not a slow transient
    assert abs(paper.w2[-1] - paper.w2[-50]) < 1e-6


CASES = {
    "case1": (PlantParameters(1, 1), (-2.0, -3.0), ConstantReference(0.0)),
    "case2": (PlantParameters(1, 1), (-7.0, -8.0), ConstantReference(1.0)),
    "general_tracking": (PlantParameters(2.0, 0.5), (-4.0, -5.0), QuinticReference(0.2, 1.5, 1.0, 3.0)),
    "mass_balance": (PlantParameters(0.7, 2.0, "mass_balance"), (-2.0, -3.0), ConstantReference(0.5)),
    "repeated_poles": (PlantParameters(1.5, 0.3), (-4.0, -4.0), ConstantReference(0.8)),
    "complex_poles": (PlantParameters(0.5, 1.5), (-5.0, -2.0), ConstantReference(0.8)),
    "step": (PlantParameters(1.3, 0.8), (-2.0, -3.0), StepReference(0.2, 1.0, 2.5)),
}


@pytest.mark.parametrize("name", CASES)
def test_closed_form_matches_solve_ivp(name):
    plant, (k1, k2), ref = CASES[name]
    ctrl = ControllerParameters(plant, k1, k2)
    cf = R.closed_form(plant, ctrl, W0, T, ref)
    ct = R.continuous(plant, ctrl, W0, T, ref)
    for key in ("w1", "w2", "u"):
        err = np.max(np.abs(getattr(cf, key) - getattr(ct, key)))
        assert err < 1e-8, (name, key, err)


def test_closed_form_handles_all_pole_kinds():
    assert len({p.real for p in closed_loop_poles(-2, -3)}) == 2
    assert len(set(closed_loop_poles(-4, -4))) == 1
    assert all(p.imag != 0 for p in closed_loop_poles(-5, -2))


def test_sampled_reference_is_first_order_in_h():
    plant, (k1, k2), ref = CASES["case2"]
    ctrl = ControllerParameters(plant, k1, k2)
    errs = []
    hs = [0.1, 0.05, 0.025]
    for h in hs:
        s = R.sampled(plant, ctrl, W0, 0.0, 5.0, h, ref)
        cf = R.closed_form(plant, ctrl, W0, s.t, ref)
        errs.append(np.max(np.abs(s.w2 - cf.w2)))
    order = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert abs(order - 1.0) < 0.1, (errs, order)
    assert s.t[-1] == 5.0


@pytest.mark.parametrize("dDa1,dDa2", [(1.2, 1.2), (0.8, 0.8), (1.2, 0.8), (0.8, 1.2)])
def test_integral_action_removes_mismatch_offset(dDa1, dDa2):
    model = PlantParameters(1.0, 1.0)
    plant = PlantParameters(1.0 * dDa1, 1.0 * dDa2)
    ref = ConstantReference(1.0)
    t = np.linspace(0, 40, 401)
    no_int = R.continuous(plant, ControllerParameters(model, -7.0, -8.0), W0, t, ref)
    # poles -1, -2, -3: s^3 + 6 s^2 + 11 s + 6
    with_int = R.continuous(plant, ControllerParameters(model, -11.0, -6.0, k0=-6.0), W0, t, ref)
    assert abs(no_int.w2[-1] - 1.0) > 0.02
    assert abs(with_int.w2[-1] - 1.0) < 1e-6


def test_linear_controller_places_the_same_poles():
    for plant, (k1, k2, k0), w2d in [
        (PlantParameters(1, 1), (-7, -8, 0), 1.0),
        (PlantParameters(2, 0.5, "mass_balance"), (-11, -6, -6), 0.7),
    ]:
        w1d, u_ss = plant.setpoint(w2d)
        K = linear_gains(w2d, plant.Da1, plant.Da2, plant.a, k1, k2, k0)
        A = np.array([[plant.a - K[0], -K[1], -K[2]], [plant.Da1, -1 - 2 * plant.Da2 * w2d, 0.0], [0.0, 1.0, 0.0]])
        n = 3 if k0 else 2
        eig = np.sort_complex(np.linalg.eigvals(A[:n, :n]))
        want = np.sort_complex(np.array(closed_loop_poles(k1, k2, k0)))
        np.testing.assert_allclose(eig, want, atol=1e-9)
        # and it holds the setpoint in the nonlinear loop
        ctrl = ControllerParameters(plant, k1, k2, k0)
        tr = R.continuous(
            plant, ctrl, (w1d + 0.01, w2d - 0.01), np.linspace(0, 30, 31), ConstantReference(w2d), law="linear"
        )
        assert abs(tr.w2[-1] - w2d) < 1e-8 and abs(tr.u[-1] - u_ss) < 1e-7


def test_quintic_reference_derivatives():
    ref = QuinticReference(0.5, 2.0, 1.0, 3.0)
    h = 1e-5
    for t in np.linspace(0.53, 4.47, 40):  # off the ends, where r''' jumps
        r, r1, r2 = ref(t)
        assert (ref(t + h)[0] - ref(t - h)[0]) / (2 * h) == pytest.approx(r1, abs=1e-7)
        assert (ref(t + h)[1] - ref(t - h)[1]) / (2 * h) == pytest.approx(r2, abs=1e-6)
    assert ref(1.0) == (0.5, 0.0, 0.0) and ref(4.0) == (2.0, 0.0, 0.0)


def test_setpoint_and_steady_state():
    for form in ModelForm:
        plant = PlantParameters(1.7, 0.4, form)
        w1d, u_ss = plant.setpoint(1.3)
        d1, d2 = plant_rhs(w1d, 1.3, u_ss, plant.Da1, plant.Da2, plant.a)
        assert abs(d1) < 1e-14 and abs(d2) < 1e-14
    assert PlantParameters(1, 1).setpoint(1.0, w1d=2.0) == (2.0, 0.0)
    # mass-balance form: u settles at (1 + Da1)*w1d, not 0
    mb = PlantParameters(1.0, 1.0, "mass_balance")
    assert mb.setpoint(1.0)[1] == pytest.approx(4.0)


def _raises(exc, call, *words):
    with pytest.raises(exc) as info:
        call()
    msg = str(info.value)
    for w in words:
        assert w in msg, (w, msg)
    assert isinstance(info.value, ValueError)


def test_invalid_parameters_are_named():
    _raises(ParameterError, lambda: PlantParameters(0.0, 1.0), "Da1", "0.0", "> 0")
    _raises(ParameterError, lambda: PlantParameters(-1.0, 1.0), "Da1", "-1.0", "> 0")
    _raises(ParameterError, lambda: PlantParameters(math.nan, 1.0), "Da1", "nan", "finite")
    _raises(ParameterError, lambda: PlantParameters(1.0, -0.1), "Da2", "-0.1", ">= 0")
    _raises(ParameterError, lambda: PlantParameters(1.0, math.inf), "Da2", "inf", "finite")
    _raises(
        ParameterError, lambda: PlantParameters(1.0, 1.0, "typo"), "model_form", "typo", "'paper'", "'mass_balance'"
    )
    _raises(GainError, lambda: ControllerParameters(PlantParameters(), 2.0, -3.0), "k1", "2.0", "Hurwitz", "poles")
    _raises(GainError, lambda: ControllerParameters(PlantParameters(), -2.0, 0.0), "k2", "poles")
    _raises(
        GainError,
        lambda: ControllerParameters(PlantParameters(), -1.0, -1.0, k0=-5.0),
        "k0",
        "-5.0",
        "Hurwitz",
        "poles",
    )
    _raises(ParameterError, lambda: ControllerParameters(PlantParameters(), -2, -3, u_min=1, u_max=0), "u_min", "u_max")
    _raises(ParameterError, lambda: ControllerParameters(PlantParameters(), -2, -3, u_max=math.nan), "u_max", "nan")
    _raises(ParameterError, lambda: ControllerParameters(PlantParameters(), math.nan, -3), "k1", "nan")
    _raises(SetpointError, lambda: PlantParameters(1, 1).setpoint(1.0, w1d=1.0), "w1d", "1.0", "2.0", "consistent")
    _raises(ParameterError, lambda: QuinticReference(0, 1, 0, 0.0), "T", "0.0", "> 0")
    _raises(ParameterError, lambda: make_reference("ramp"), "reference kind", "ramp", "'smooth'")
    _raises(
        ParameterError,
        lambda: R.continuous(PlantParameters(), ControllerParameters(), W0, T, law="pid"),
        "law",
        "pid",
        "'exact'",
    )


def test_rk45_integrates_to_tolerance_and_lands_on_the_end():
    from cstr_sfl.rk45 import IntegrationError, compile_integrator

    # a' = -a + b, b' = -2 b: b = b0 e^-2t, a = (a0 + b0) e^-t - b0 e^-2t
    integrate = compile_integrator(("-a + k * b", "-2.0 * b"), ("a", "b"), ("k",))

    def exact(t):
        return 2.0 * math.exp(-t) - math.exp(-2 * t), math.exp(-2 * t)

    y, h = (1.0, 1.0), None
    for n in range(1000):  # 1000 communication steps of 0.01
        y, h, _, _ = integrate(n * 0.01, y[0], y[1], (n + 1) * 0.01, 1e-10, 1e-12, h, 1.0)
    assert max(abs(p - q) for p, q in zip(y, exact(10.0))) < 1e-12
    y, _, acc, rej = integrate(0.0, 1.0, 1.0, 10.0, 1e-10, 1e-12, None, 1.0)  # one long step
    assert max(abs(p - q) for p, q in zip(y, exact(10.0))) < 1e-10 and acc > 20
    blowup = compile_integrator(("a * a", "0.0 * b"), ("a", "b"), ("k",))  # a = 1/(1 - t)
    with pytest.raises(IntegrationError, match="blew up"):
        blowup(0.0, 1.0, 0.0, 2.0, 1e-10, 1e-12, None, 0.0)


def test_reactor_integrator_is_compiled_from_the_plant_equations():
    from cstr_sfl.plant import EQUATIONS, reactor_integrator
    from scipy.integrate import solve_ivp

    u, Da1, Da2, a = 0.7, 2.0, 0.5, -1.0
    y, _, _, _ = reactor_integrator()(0.0, 0.1, 0.2, 3.0, 1e-11, 1e-13, None, u, Da1, Da2, a)
    ref = solve_ivp(
        lambda t, w: plant_rhs(w[0], w[1], u, Da1, Da2, a),
        (0, 3.0),
        [0.1, 0.2],
        method="DOP853",
        rtol=1e-13,
        atol=1e-15,
    ).y[:, -1]
    assert max(abs(y[0] - ref[0]), abs(y[1] - ref[1])) < 1e-9
    assert EQUATIONS == ("a * w1 + u", "Da1 * w1 - w2 - Da2 * w2 * w2")


def test_parameter_containers_carry_units_and_descriptions():
    from cstr_sfl.parameters import describe

    for container in (PlantParameters(), ControllerParameters()):
        for name, (value, unit, description) in describe(container).items():
            assert description, name
            assert unit in ("1", ""), name  # everything is normalized (or a choice/model)


@pytest.mark.slow
@pytest.mark.parametrize(
    "case_name,law", [("case2", "exact"), ("tracking", "exact"), ("general", "exact"), ("mass_balance", "exact")]
)
def test_fast_sampled_reference_equals_the_solve_ivp_one(case_name, law):
    """Issue 13: the sampled-data reference by Taylor series equals the solve_ivp one (rtol 1e-12
    per step) to 1e-10 over 2 s at h = 1 ms, and shares nothing with the FMU's integrator."""
    import inspect
    from cstr_cosim.cases import load_case
    from cstr_sfl import references as R

    case = load_case(case_name)
    pp, cp = case.plant_parameters(), case.controller_parameters()
    args = (pp, cp, case.plant["w0"], 0.0, 2.0, 1e-3, case.reference_trajectory())
    new, old = R.sampled(*args, law=law), R.sampled_solve_ivp(*args, law=law)
    for name in ("w1", "w2", "u", "z"):
        assert np.max(np.abs(getattr(new, name) - getattr(old, name))) <= 1e-10, name
    assert "rk45" not in inspect.getsource(R.taylor_step) and "reactor_integrator" not in inspect.getsource(R)


def test_dense_output_lands_on_the_last_time_and_follows_the_closed_form_between_steps():
    """DOP853's steps are ~100 times longer than the output interval here: every other value
    comes from its dense output (cos/sin to 2e-12 at rtol 1e-12), the last is landed on."""
    import math
    from cstr_sfl.dop853 import integrate_dense

    times = [k * 1e-3 for k in range(10001)]
    calls = []

    def f(t, y):
        calls.append(t)
        return (y[1], -y[0])

    out = integrate_dense(f, 0.0, (1.0, 0.0), times, 1e-12, 1e-14)
    assert len(out) == len(times) and out[0] == (1.0, 0.0)
    assert max(abs(o[0] - math.cos(t)) + abs(o[1] + math.sin(t)) for o, t in zip(out, times)) < 5e-12
    assert len(calls) < len(times) / 5  # not a step per output time
    assert calls[-1] == times[-1] or times[-1] in calls  # the last time is stepped onto
    assert integrate_dense(lambda t, y: (y[0],), 0.0, (1.0,), [0.0, 0.0], 1e-12, 1e-14) == [(1.0,), (1.0,)]


def _shipped_runs():
    from cstr_cosim.cases import list_cases, load_case

    return [(n, r) for n in list_cases() for r in load_case(n).runs()]


@pytest.mark.parametrize("case_name,run", _shipped_runs())
def test_continuous_reference_equals_scipys_dop853_on_every_shipped_run(case_name, run):
    """The plain-float continuous reference (DOP853, dense output, rtol 1e-13) against
    scipy's solve_ivp DOP853 at rtol 1e-13 on the case's own output times: measured <= 1.0e-11
    in w1/w2 and <= 3.9e-11 in u."""
    from cstr_cosim.cases import load_case
    from cstr_cosim.runner import output_times

    case = load_case(case_name)
    plant, controller = case.runs()[run]
    args = (
        case.plant_parameters(plant),
        case.controller_parameters(controller, plant),
        plant["w0"],
        output_times(case),
        case.reference_trajectory(),
    )
    ours, scipys = R.continuous(*args, law=controller["law"]), R.continuous_solve_ivp(*args, law=controller["law"])
    for name, tol in (("w1", 5e-11), ("w2", 5e-11), ("u", 2e-10)):
        assert np.max(np.abs(getattr(ours, name) - getattr(scipys, name))) <= tol, name
