"""The FMI 3.0 Reactor and Controller as Model Exchange FMUs (issue 29 item 4): the
continuous-time closed loop the paper analyses, run by our master from
artifacts/ssp/CSTRClosedLoopME.ssp, and each FMU as ME in fmpy.

Oracles: the analytic closed loop of the exact law (cstr_sfl.references.closed_form) for paper
case 2; for the Reactor alone under a constant input, w1 = w1_0 + u t (a = 0 when Da1 = 1) and a
Radau run at 1e-12 of the same equations (cstr_sfl.plant.plant_rhs)."""

import zipfile

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import cosim
from cstr_cosim.fmu_build.closed_loop import build_closed_loop_me_ssp, closed_loop_system
from cstr_sfl.parameters import ControllerParameters, PlantParameters
from cstr_sfl.plant import plant_rhs
from cstr_sfl.references import closed_form
from cstr_sfl.trajectories import make_reference

CASE2 = {"controller.k1": -7.0, "controller.k2": -8.0, "controller.w2d": 1.0}


def case2_closed_form(t):
    plant = PlantParameters(1.0, 1.0, 0)
    return closed_form(plant, ControllerParameters(plant, -7.0, -8.0), (0.1, 0.1), t, make_reference(0, value=1.0))


def worst(result, exact):
    return max(float(np.max(np.abs(result.values[f"reactor.{n}"] - getattr(exact, n)))) for n in ("w1", "w2"))


@pytest.fixture(scope="module")
def me_ssp(fmus3, tmp_path_factory):
    return build_closed_loop_me_ssp(fmus3["Reactor"].parent, tmp_path_factory.mktemp("ssp") / "CSTRClosedLoopME.ssp")


def test_the_me_ssp_declares_both_components_model_exchange_in_ssp2(me_ssp):
    with zipfile.ZipFile(me_ssp) as z:
        ssd = z.read("SystemStructure.ssd").decode()
    assert 'version="2.0"' in ssd and 'name="CSTRClosedLoopME"' in ssd
    assert ssd.count('implementation="ModelExchange"') == 2
    # OMSimulator 3 runs a component on the solver it names: CVODE at our tolerance for these
    assert '<oms:SimulationInformation name="cosim_me" method="cvode" relativeTolerance="0.00000001"/>' in ssd
    assert ssd.count('<oms:SimulationInformation name="cosim_me"/>') == 2
    system = cosim.load_system(me_ssp)
    assert [c.implementation for c in system.components] == ["ModelExchange"] * 2 and system.warnings == []
    system.close()


def test_paper_case2_in_continuous_time_is_the_closed_form(me_ssp, fmus3):
    me = cosim.simulate(me_ssp, parameters=CASE2)
    assert me.status == "complete", me.message
    t = me.values["time"]
    assert t[-1] == 10.0 and len(t) == 10001  # the SSP's grid: paper case 1's h = 1e-3
    exact = case2_closed_form(t)
    assert worst(me, exact) < 1e-5
    # the co-simulation of the same FMUs at the same h: a step's delay of the controller's z
    # and of the held u, about 1e-3 away
    cs = cosim.simulate(closed_loop_system(fmus3["Reactor"].parent), parameters=CASE2)
    assert worst(cs, exact) > 1e-4
    # the master's rows of the System and of its SSP are the same run
    system = closed_loop_system(fmus3["Reactor"].parent, implementation="ModelExchange")
    again = cosim.simulate(system, parameters=CASE2)
    assert np.array_equal(again.values, me.values)


def test_a_co_simulation_fmu_in_the_loop_is_refused_as_model_exchange(fmus3):
    system = closed_loop_system(fmus3["Reactor"].parent, reference=True, implementation="ModelExchange")
    system.components[-1].implementation = "ModelExchange"  # the Reference has no continuous states
    with pytest.raises(cosim.SystemDescriptionError, match="Reference.fmu has no Model Exchange interface"):
        cosim.simulate(system)


def _reactor_radau(t, u=0.5, w0=(0.1, 0.1)):
    a = PlantParameters(1.0, 1.0, 0).a
    sol = solve_ivp(
        lambda _, w: plant_rhs(w[0], w[1], u, 1.0, 1.0, a),
        (0.0, t[-1]),
        w0,
        method="Radau",
        rtol=1e-12,
        atol=1e-14,
        t_eval=t,
    )
    return sol.y


@pytest.mark.parametrize("host", ["fmpy", "cosim"])
def test_the_reactor_as_model_exchange_in_fmpy_and_in_our_master(fmus3, host):
    import fmpy

    t = np.linspace(0.0, 5.0, 51)
    if host == "fmpy":
        rows = fmpy.simulate_fmu(
            str(fmus3["Reactor"]),
            fmi_type="ModelExchange",
            start_values={"u": 0.5},
            stop_time=5.0,
            output_interval=0.1,
            relative_tolerance=1e-10,
        )
    else:
        res = cosim.simulate(
            fmus3["Reactor"], fmi_type="ModelExchange", parameters={"u": 0.5}, stop_time=5.0, step_size=0.1
        )
        assert res.status == "complete", res.message
        rows = res.values
    assert np.allclose(rows["time"], t, rtol=0, atol=1e-12)
    assert np.max(np.abs(rows["w1"] - (0.1 + 0.5 * t))) < 1e-8
    assert np.max(np.abs(rows["w2"] - _reactor_radau(t)[1])) < 1e-6
