"""The Controller's "no limit" is limit_u = 0, not a bound of 309 digits.
A case (or study) that sets u_min or u_max switches the limits on, the side it leaves out has
none, and the traces stay what they were (the committed ones: tests/app/test_artifacts.py) (issue 27 item 14)."""

import math

import pytest
from fmpy.fmi1 import FMICallException

import cosim
from cstr_cosim.cases import load_case
from cstr_cosim.fmu_build.closed_loop import closed_loop_system
from support.fmi_helpers import open_slave

ONE_SIDED = """description = "case 2 with u <= 3 only"
[experiment]
stop_time = 2.0
step_size = 0.01
[controller]
k1 = -7.0
k2 = -8.0
u_max = 3.0
[reference]
w2d = 1.0
"""


@pytest.mark.slow
def test_a_case_limit_switches_the_limits_on_and_the_side_left_out_has_none(fmus, tmp_path):
    path = tmp_path / "one_sided.toml"
    path.write_text(ONE_SIDED)
    case = load_case(str(path))
    params = case.fmu_parameters(case.plant, case.controller)
    assert (params["controller.limit_u"], params["controller.u_min"], params["controller.u_max"]) == (1, -math.inf, 3.0)
    res = cosim.simulate(closed_loop_system(fmus["Reactor"].parent), parameters=params, stop_time=2.0, step_size=0.01)
    u = res["controller.u"]
    assert u.max() == 3.0  # clamped
    free = dict(params, **{"controller.limit_u": 0, "controller.u_min": -1000.0, "controller.u_max": 1000.0})
    unclamped = cosim.simulate(
        closed_loop_system(fmus["Reactor"].parent), parameters=free, stop_time=2.0, step_size=0.01
    )["controller.u"]
    assert unclamped[0] == 6.368 and u[0] == 3.0  # case 2's peak, clamped from the start
    case2 = load_case("case2")  # no limits: nothing new is set
    assert not any(
        k.startswith(("controller.limit_u", "controller.u_m"))
        for k in case2.fmu_parameters(case2.plant, case2.controller)
    )


@pytest.mark.parametrize("name", ["Controller", "LinearController"])
def test_limit_u_outside_0_1_is_refused_by_name(fmus, name):
    with open_slave(fmus[name]) as s:
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        with pytest.raises(FMICallException):
            s.set(limit_u=2)
        assert any("limit_u = 2" in m and "[0, 1]" in m for _, _, m in s.log), s.log


@pytest.mark.slow
@pytest.mark.parametrize("fmi", [2, 3])
def test_a_bound_set_while_the_limits_are_off_is_refused_by_name_on_both_fmi_versions(fmus, fmus3, fmi):
    fmu_dir = (fmus if fmi == 2 else fmus3)["Reactor"].parent
    with pytest.raises(cosim.CosimError, match=r"u_min = -1\.0 is not applied: limit_u = 0 .*set limit_u = 1"):
        cosim.simulate(closed_loop_system(fmu_dir), stop_time=0.1, parameters={"controller.u_min": -1.0})
    res = cosim.simulate(
        closed_loop_system(fmu_dir),
        stop_time=0.1,
        step_size=0.01,
        parameters={"controller.limit_u": 1, "controller.u_min": -0.1},
    )
    assert res["controller.u"].min() == -0.1  # paper case 1: u from -0.182
    off = cosim.simulate(
        closed_loop_system(fmu_dir),
        stop_time=0.1,
        step_size=0.01,
        parameters={"controller.u_min": -math.inf, "controller.u_max": math.inf},
    )
    assert off["controller.u"].min() < -0.18  # +-inf with the limits off: none, accepted
