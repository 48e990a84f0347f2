"""Metrics that mean what they say - settling counted from the setpoint's
step and against the setpoint (2 % of the step's height), the offset on its own, IAE/ISE/ITAE
over the same window; study grids and settling times as the decimals users write (issue 21, item 3)."""

import math

import pytest

from cstr_cosim.metrics import settling_time, trace_metrics, tidy
from cstr_cosim.studies import linspace, logspace

H = 0.001
T = [k * H for k in range(12001)]  # 0 .. 12


def first_order(target, t_step, start=0.0, tau=1.0):
    return [start if t < t_step else target + (start - target) * math.exp(-(t - t_step) / tau) for t in T]


def test_settling_is_counted_from_the_step_against_the_setpoint():
    x = first_order(1.0, 2.0)
    w2d = [0.0 if t < 2.0 else 1.0 for t in T]
    m = trace_metrics(T, x, x, x, w2d, start=2.0, targets={"w1": 1.0, "w2": 1.0, "u": 1.0})
    want = math.log(50.0)  # e^-s = 0.02
    assert abs(m["settling_time"]["w2"] - want) <= H  # from the step, not from t = 0
    assert m["offset"]["w2"] == pytest.approx(x[-1] - 1.0)
    # the errors before the step are not the loop's: the window starts at the step
    assert m["iae"] == pytest.approx(1.0 - math.exp(-10.0), rel=1e-6)  # integral of e^-s over [0, 10]
    assert m["itae"] == pytest.approx(1.0 - 11.0 * math.exp(-10.0), rel=1e-6)
    assert m["ise"] == pytest.approx((1.0 - math.exp(-20.0)) / 2.0, rel=1e-6)


def test_a_run_that_settles_with_an_offset_is_not_settled_and_reports_the_offset():
    x = first_order(1.1, 0.0)  # settles at 1.1 for a setpoint of 1
    w2d = [1.0] * len(T)
    m = trace_metrics(T, x, x, x, w2d, targets={"w1": 1.0, "w2": 1.0, "u": 1.0})
    assert m["settling_time"]["w2"] is None  # it never enters 2 % of the step around 1
    assert m["offset"]["w2"] == pytest.approx(0.1, rel=1e-4)
    assert settling_time(T, x) == pytest.approx(math.log(50.0), abs=H)  # against its own final value it looks settled


def test_overshoot_is_measured_beyond_the_setpoint():
    x = [1.0 - math.exp(-t) * math.cos(3 * t) for t in T]  # overshoots 1 from 0
    m = trace_metrics(T, x, x, x, [1.0] * len(T), targets={"w1": 1.0, "w2": 1.0, "u": 1.0})
    peak = max(x) - 1.0
    assert m["overshoot"]["w2"] == pytest.approx(100.0 * peak)


def test_settling_times_and_grids_are_the_decimals_users_write():
    assert tidy(812 * 0.005) == 4.06 and repr(tidy(4.0600000000000005)) == "4.06"
    assert linspace(0.1, 0.3, 3) == [0.1, 0.2, 0.3]
    assert [repr(v) for v in linspace(2.0, 2.1, 11)][3] == "2.03"
    assert linspace(0.25, 5.0, 20)[1] == 0.5 and linspace(3.0, 3.0, 1) == [3.0]
    assert logspace(1e-4, 1e-1, 4) == [1e-4, 1e-3, 1e-2, 1e-1]
    assert [repr(v) for v in linspace(0.0, 1.0, 4)] == ["0.0", "0.3333333333333333", "0.6666666666666666", "1.0"]
