"""Input signals (``simulate(input=table)``, ``--input-file``) with the semantics
of fmpy's Input class, checked against fmpy.simulate_fmu on the same FMU (issue 19 item 3)."""

import subprocess
import sys
from pathlib import Path

import fmpy
import numpy as np
import pytest

import cosim
from cosim.system import Component, Connection, System

FEEDTHROUGH = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi2" / "Feedthrough.fmu"
OUTPUTS = ["Float64_continuous_output", "Float64_discrete_output", "Int32_output", "Boolean_output"]
# a ramp, a step (0.5 given twice), values held before the first and after the last row,
# discrete Real, Integer and Boolean inputs that hold; every row time on the grid of 0.05
# (fmpy lands its steps on input events, we on our communication points)
TABLE = [
    (0.1, 0.0, 0.5, 0, False),
    (0.3, 1.0, 0.7, 2, True),
    (0.5, 1.0, 1.5, 2, True),
    (0.5, -2.0, 2.5, 7, False),
    (0.85, 0.25, 3.0, -1, True),
    (1.2, 3.0, 4.0, 5, False),
]
NAMES = ["Float64_continuous_input", "Float64_discrete_input", "Int32_input", "Boolean_input"]


def signals(prefix=""):
    return np.array(
        TABLE, dtype=[("time", float)] + [(prefix + n, t) for n, t in zip(NAMES, (float, float, np.int32, np.bool_))]
    )


def test_input_table_equals_fmpy_simulate_fmu(capsys):
    want = fmpy.simulate_fmu(str(FEEDTHROUGH), stop_time=1.5, output_interval=0.05, input=signals(), output=OUTPUTS)
    res = cosim.simulate(
        System([Component("feed", FEEDTHROUGH)], stop_time=1.5, step_size=0.05),
        input=signals("feed."),
        record=["feed." + o for o in OUTPUTS],
    )
    np.testing.assert_allclose(res["time"], want["time"], rtol=0, atol=1e-12)
    worst = 0.0
    for o in OUTPUTS:
        ours, theirs = res["feed." + o].astype(float), want[o].astype(float)
        # fmpy records at t_{k+1} the output before it applies the input of t_{k+1}, that is
        # the value of the step from t_k; our row at t_k holds the values in effect from t_k on
        assert ours[0] == theirs[0]
        worst = max(worst, np.max(np.abs(ours[:-1] - theirs[1:])))
    assert worst <= 1e-12
    print(f"max |cosim - fmpy| over {len(res)} rows: {worst:.3g}")
    c = res["feed.Float64_continuous_output"]
    t = res["time"]
    assert c[t < 0.1].tolist() == [0.0, 0.0]  # the first value before row 0
    assert c[np.isclose(t, 0.5)][0] == -2.0  # the later value of the step
    assert c[np.isclose(t, 0.2)][0] == pytest.approx(0.5, abs=1e-15)  # interpolated
    assert c[-1] == 3.0  # the last value after the last row
    i = res["feed.Int32_output"]
    assert i[np.isclose(t, 0.8)][0] == 7 and i[np.isclose(t, 0.85)][0] == -1  # held


def test_an_input_propagates_at_once_with_gauss_seidel(fixture_fmus):
    system = System(
        [Component("feed", FEEDTHROUGH), Component("gain", fixture_fmus["Gain"], {"k": 2.0})],
        [Connection("feed.Float64_continuous_output", "gain.u")],
        stop_time=1.0,
        step_size=0.1,
    )
    table = np.array([(0.0, 0.0), (1.0, 1.0)], dtype=[("time", float), ("feed.Float64_continuous_input", float)])
    res = cosim.simulate(system, input=table, record=["gain.y"])
    np.testing.assert_allclose(res["gain.y"], 2.0 * res["time"], rtol=0, atol=1e-15)
    steps = cosim.simulate(system, input=table, record=["gain.y"], variable_step=True)
    np.testing.assert_allclose(steps["gain.y"], 2.0 * steps["time"], rtol=0, atol=1e-15)


def _bad(table_rows, dtype):
    return np.array(table_rows, dtype=dtype)


@pytest.mark.parametrize(
    "table, words",
    [
        (_bad([(0.0, 1.0)], [("time", float), ("feed.nope", float)]), "'feed.nope'.*no variable"),
        (_bad([(0.0, 1.0)], [("time", float), ("nofeed.x", float)]), "'nofeed.x'.*no variable"),
        (
            _bad([(0.0, 1.0), (0.5, 2.0), (0.4, 3.0)], [("time", float), ("feed.Float64_continuous_input", float)]),
            "'time'.*row 2",
        ),
        (
            _bad([(0.0, 1.0), (0.5, np.nan)], [("time", float), ("feed.Float64_continuous_input", float)]),
            "'feed.Float64_continuous_input'.*row 1.*not finite",
        ),
        (_bad([(0.0, 1.0)], [("time", float), ("feed.Float64_continuous_output", float)]), "output.*not an input"),
        (_bad([(0.0, 1.0)], [("time", float), ("gain.u", float)]), "'gain.u'.*connected"),
        (np.array([0.0, 1.0]), "structured array"),
    ],
)
def test_a_bad_table_is_refused_before_any_fmu_is_instantiated(fixture_fmus, monkeypatch, table, words):
    import cosim.fmi as fmi

    calls = []
    monkeypatch.setattr(fmi, "extract_fmu", lambda *a, **k: calls.append(a))
    system = System(
        [Component("feed", FEEDTHROUGH), Component("gain", fixture_fmus["Gain"])],
        [Connection("feed.Float64_continuous_output", "gain.u")],
        stop_time=1.0,
        step_size=0.1,
    )
    with pytest.raises(cosim.SystemDescriptionError, match=words):
        cosim.simulate(system, input=table)
    assert calls == []


def test_a_table_input_cannot_be_set_by_hand():
    table = np.array([(0.0, 1.0)], dtype=[("time", float), ("feed.Float64_continuous_input", float)])
    with cosim.Simulation(System([Component("feed", FEEDTHROUGH)], stop_time=1.0, step_size=0.5), input=table) as sim:
        sim.initialize()
        with pytest.raises(cosim.SystemDescriptionError, match="input table"):
            sim.set("feed.Float64_continuous_input", 2.0)


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True, cwd=cwd)


def test_cli_input_file_equals_the_python_call(tmp_path):
    from cosim.results import write_csv

    table = signals("")  # a single FMU: plain names
    as_float = np.empty(len(table), dtype=[(n, float) for n in table.dtype.names])
    for n in table.dtype.names:
        as_float[n] = table[n]
    write_csv(tmp_path / "in.csv", as_float)
    proc = _cli(
        "simulate",
        str(FEEDTHROUGH),
        "--stop-time",
        "1.5",
        "--step-size",
        "0.05",
        "--input-file",
        "in.csv",
        "--record",
        *OUTPUTS[:3],
        "--output-file",
        "out.csv",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    import csv  # every output of the FMU (its String and Boolean ones too)

    with open(tmp_path / "out.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    want = cosim.simulate(
        System([Component("Feedthrough", FEEDTHROUGH)], stop_time=1.5, step_size=0.05),
        input=signals("Feedthrough."),
        record=["Feedthrough." + o for o in OUTPUTS[:3]],
    )
    for o in OUTPUTS[:3]:
        np.testing.assert_array_equal([float(r[o]) for r in rows], want["Feedthrough." + o].astype(float))
    same = cosim.simulate(FEEDTHROUGH, stop_time=1.5, step_size=0.05, input=table)  # the Python call
    for o in OUTPUTS[:3]:
        np.testing.assert_array_equal(same[o], want["Feedthrough." + o])


@pytest.mark.slow
@pytest.mark.parametrize(
    "text, words",
    [
        ('"time","Feedthrough.nope"\n0,1\n', "'Feedthrough.nope'"),
        ('"time","Feedthrough.Float64_continuous_input"\n0,1\n1,x\n', "row 1"),
        ('"time","Feedthrough.Float64_continuous_input"\n1,1\n0,2\n', "'time'.*row 1"),
    ],
)
def test_cli_bad_input_file_is_one_line_exit_2(tmp_path, text, words):
    import re

    (tmp_path / "in.csv").write_text(text)
    run = ["simulate", str(FEEDTHROUGH), "--stop-time", "1", "--step-size", "0.1", "--input-file"]
    proc = _cli(*run, "in.csv", cwd=tmp_path)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and re.search(words, proc.stderr), proc.stderr
    proc = _cli(*run, "missing.csv", cwd=tmp_path)
    assert proc.returncode == 2 and "missing.csv" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_variable_steps_land_on_the_events_of_the_table():
    table = np.array(
        [(0.0, 0.0, 0), (0.37, 1.0, 0), (0.37, 5.0, 0), (0.61, 5.0, 3), (1.0, 5.0, 3)],
        dtype=[("time", float), ("feed.Float64_continuous_input", float), ("feed.Int32_input", np.int32)],
    )
    res = cosim.simulate(
        System([Component("feed", FEEDTHROUGH)], stop_time=1.0, step_size=0.1),
        input=table,
        variable_step=True,
        record=["feed.Float64_continuous_output", "feed.Int32_output"],
    )
    t = res["time"].tolist()
    assert 0.37 in t and 0.61 in t
    assert res["feed.Float64_continuous_output"][t.index(0.37)] == 5.0  # the later value from 0.37 on
    assert res["feed.Int32_output"][t.index(0.61)] == 3


FEEDTHROUGH3 = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi3" / "Feedthrough.fmu"
NAMES3 = [
    "Float64_continuous_input",
    "Float32_continuous_input",
    "Int64_input",
    "UInt64_input",
    "Int8_input",
    "Boolean_input",
]
TABLE3 = [
    (0.1, 0.0, 0.5, -(2**63), 2**64 - 1, -128, False),
    (0.5, 1.0, 1.5, 2**53 + 1, 7, 127, True),
    (0.5, -2.0, 2.5, 3, 0, 0, False),
    (1.2, 3.0, 4.0, 2**63 - 1, 2**63, -1, True),
]


def signals3(prefix=""):
    return np.array(
        TABLE3,
        dtype=[("time", float)]
        + [(prefix + n, t) for n, t in zip(NAMES3, (float, np.float32, np.int64, np.uint64, np.int8, np.bool_))],
    )


def test_fmi3_inputs_from_a_table_equal_fmpy_and_keep_64_bit_integers():
    """An FMI 3.0 FMU's Float64, Float32, Int64, UInt64, Int8 and Boolean inputs driven by a table
    (a single FMU: plain names) equal fmpy's simulate_fmu on the same FMU (one row apart, as
    above), and the 64-bit extremes reach the FMU exactly."""
    outputs = [n.replace("_input", "_output") for n in NAMES3]
    want = fmpy.simulate_fmu(str(FEEDTHROUGH3), stop_time=1.5, output_interval=0.05, input=signals3(), output=outputs)
    res = cosim.simulate(FEEDTHROUGH3, stop_time=1.5, step_size=0.05, input=signals3())
    assert res.status == "complete", res.message
    for o in outputs:
        ours, theirs = res[o], want[o]
        assert ours[0] == theirs[0], o
        assert np.array_equal(ours[:-1].astype(float), theirs[1:].astype(float)), o
    t = res["time"]
    assert res["Int64_output"][0] == -(2**63) and res["UInt64_output"][0] == 2**64 - 1
    assert res["Int64_output"][np.isclose(t, 0.4)][0] == -(2**63)  # held, not interpolated
    assert res["Int64_output"][-1] == 2**63 - 1 and res["UInt64_output"][-1] == 2**63
    assert res["Float32_continuous_output"][np.isclose(t, 0.3)][0] == np.float32(1.0)


def test_a_table_value_outside_an_fmi3_integer_type_is_refused_by_row():
    table = np.array([(0.0, 200)], dtype=[("time", float), ("Int8_input", np.int64)])
    with pytest.raises(cosim.SystemDescriptionError, match=r"'Int8_input'.*row 0: 200 is not a value"):
        cosim.simulate(FEEDTHROUGH3, stop_time=1.0, step_size=0.5, input=table)
