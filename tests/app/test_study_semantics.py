"""The studies do what they say. Limits |u| <= u_max are symmetric; the mismatch
comparison without integral action keeps the integral design's two complex poles; [linked]
axes move together and are checked like every other study key (issue 14)."""

import math
from pathlib import Path

import numpy as np
import pytest

from cstr_cosim.cases import CaseError, load_case
from cstr_cosim.studies import load_study
from cstr_cosim.study_tasks import prepare, run_task
from cstr_sfl.stability import closed_loop_poles


def _poles(c):
    return sorted(
        np.round(np.asarray(closed_loop_poles(c["k1"], c["k2"], c.get("k0", 0.0)), dtype=complex), 9),
        key=lambda z: (z.real, z.imag),
    )


@pytest.mark.slow
def test_saturation_study_limits_are_symmetric_and_hold_under_noise(fmus):
    study = load_study("saturation_noise")
    for run, case in zip(study.runs, study.cases):
        assert case.controller["u_min"] == -case.controller["u_max"], run
    tasks, files = prepare(study, Path(fmus["Reactor"]).parent)
    worst = [t for t in tasks if t.values["controller.u_max"] == 1.0 and t.values["sensor.noise_std"] == 0.05]
    assert worst
    for task in worst:
        row = run_task(task, files)
        assert row["status"] == "ok", row["error"]
        assert row["peak_abs_u"] <= 1.0 + 1e-12  # |u| <= u_max, both ways


def test_mismatch_without_integral_keeps_the_two_poles_of_the_integral_design():
    case = load_case("mismatch")
    with_integral = _poles(case.runs()["main"][1])
    without = _poles(case.runs()["no_integral"][1])
    pair = [complex(-3, -math.sqrt(2)), complex(-3, math.sqrt(2))]
    assert with_integral == pytest.approx(pair + [-1]) and without == pytest.approx(pair)
    study = load_study("mismatch")
    groups = {}
    for c in study.cases:
        groups.setdefault(c.controller["k0"], set()).add(tuple(_poles(c.controller)))
    assert {k: len(v) for k, v in groups.items()} == {0.0: 1, -11.0: 1}
    (p0,), (p11,) = groups[0.0], groups[-11.0]
    assert list(p0) == pytest.approx(pair) and list(p11) == pytest.approx(pair + [-1])


LINKED = """description = "linked"
base = "case2"
[overrides]
"experiment.stop_time" = 1.0
[linked]
"controller.u_max" = [inf, 2.0]
"controller.u_min" = [-inf, -2.0]
[axes]
"sensor.noise_std" = [0.0, 0.01, 0.02]
"""


def test_linked_keys_move_together_outermost(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(LINKED)
    study = load_study(path)
    assert study.parameters[:3] == ["controller.u_max", "controller.u_min", "sensor.noise_std"]
    pairs = [(r["controller.u_max"], r["controller.u_min"], r["sensor.noise_std"]) for r in study.runs]
    assert pairs == [
        (math.inf, -math.inf, 0.0),
        (math.inf, -math.inf, 0.01),
        (math.inf, -math.inf, 0.02),
        (2.0, -2.0, 0.0),
        (2.0, -2.0, 0.01),
        (2.0, -2.0, 0.02),
    ]


@pytest.mark.parametrize(
    "edit,key,words",
    [
        (('"controller.u_min" = [-inf, -2.0]', '"controller.u_min" = [-inf]'), "linked", "different lengths"),
        (
            ('"sensor.noise_std" = [0.0, 0.01, 0.02]', '"controller.u_min" = [-1.0]'),
            "linked.controller.u_min",
            "also in [axes]",
        ),
        (
            ('"controller.u_max" = [inf, 2.0]', '"controller.umax" = [inf, 2.0]'),
            "linked.controller.umax",
            "not a case parameter",
        ),
        (('"controller.u_min" = [-inf, -2.0]', '"controller.u_min" = [-inf, 3.0]'), "run 3", "u_min"),
        (('"controller.u_min" = [-inf, -2.0]', '"controller.u_min" = []'), "linked.controller.u_min", "empty"),
    ],
)
def test_bad_linked_axes_are_refused_by_name(tmp_path, edit, key, words):
    path = tmp_path / "s.toml"
    path.write_text(LINKED.replace(*edit))
    with pytest.raises(CaseError) as info:
        load_study(path)
    assert info.value.key.startswith(key) and words in str(info.value), str(info.value)


def test_linked_must_be_a_table(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("linked = 3\n" + LINKED.split("[linked]")[0] + "[axes]" + LINKED.split("[axes]")[1])
    with pytest.raises(CaseError) as info:
        load_study(path)
    assert info.value.key == "linked" and "must be a table" in str(info.value)


def test_a_study_whose_runs_break_a_case_rule_is_refused_before_any_run(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(LINKED + '"experiment.output_interval" = [0.0015]\n')
    with pytest.raises(CaseError) as info:
        load_study(path)
    assert "experiment.output_interval" in str(info.value) and "multiple" in str(info.value)
