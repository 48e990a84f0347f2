"""FMI 3.0 co-simulation FMUs (issue 19 item 1) and the row at the last successful time of a
terminating FMU for both versions (issue 19 item 6).

Oracles: the FMI 3.0 Reference FMUs (tests/fixtures/reference-fmi3, BSD-2-Clause) against
fmpy.simulate_fmu on the same grid and against their repository's ``<Model>_out.csv``;
hand-computed values for the type round trips.
"""

import csv
import shutil
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import read_model_description

import cosim
from cosim import Component, Connection, System, SystemDescriptionError
from cosim.system import check

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
REF3 = FIXTURES / "reference-fmi3"
REF2 = FIXTURES / "reference-fmi2"
FEED3 = REF3 / "Feedthrough.fmu"
FEED2 = REF2 / "Feedthrough.fmu"

# (model, stop time, step size): the models' default experiments (Feedthrough has no step)
CASES = [
    ("BouncingBall", 3.0, 0.01),
    ("Dahlquist", 10.0, 0.1),
    ("VanDerPol", 20.0, 0.01),
    ("Stair", 10.0, 0.2),
    ("Feedthrough", 2.0, 0.1),
    ("StateSpace", 10.0, 1.0),
]
SCALAR_TYPES = [
    "Float32_continuous",
    "Float32_discrete",
    "Float64_continuous",
    "Float64_discrete",
    "Int8",
    "UInt8",
    "Int16",
    "UInt16",
    "Int32",
    "UInt32",
    "Int64",
    "UInt64",
    "Boolean",
    "String",
    "Enumeration",
]


def _outputs(fmu):
    md = read_model_description(str(fmu))
    return [v.name for v in md.modelVariables if v.causality == "output" and v.type != "Binary"]


def _read_oracle(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def _column(res, name):
    """Our column ``m.name``, or for an array (StateSpace's y) its element columns side by side."""
    if f"m.{name}" in res.columns:
        return res[f"m.{name}"]
    parts = [c for c in res.columns if c.startswith(f"m.{name}[")]
    assert parts, name
    return np.stack([res[c] for c in parts], axis=1)


def _alone(fmu, stop, h, **kwargs):
    outs = _outputs(fmu)
    return outs, cosim.simulate(
        System([Component("m", fmu)]), stop_time=stop, step_size=h, record=[f"m.{o}" for o in outs], **kwargs
    )


@pytest.mark.parametrize("model,stop,h", CASES, ids=[c[0] for c in CASES])
def test_reference_fmu_alone_equals_fmpy(model, stop, h):
    fmu = REF3 / f"{model}.fmu"
    outs, res = _alone(fmu, stop, h)
    numeric = [o for o in outs if o != "String_output"]  # fmpy does not record Strings
    ref = fmpy.simulate_fmu(
        str(fmu), fmi_type="CoSimulation", stop_time=stop, step_size=h, output_interval=h, output=numeric
    )
    assert res.status == ("terminated" if model == "Stair" else "complete"), res.message
    assert len(res) == len(ref)
    assert np.max(np.abs(res["time"] - ref["time"])) <= 1e-12
    for o in numeric:
        ours = _column(res, o)
        assert ours.dtype == ref[o].dtype and ours.shape == ref[o].shape, o
        diff = np.max(np.abs(ours.astype(float) - ref[o].astype(float)))
        assert diff <= 1e-12, (o, diff)


@pytest.mark.parametrize(
    "model,stop,h", [c for c in CASES if c[0] != "VanDerPol"], ids=[c[0] for c in CASES if c[0] != "VanDerPol"]
)
def test_reference_fmu_alone_equals_its_csv(model, stop, h):
    """The repository's own fmusim result (same grid): numbers to 1e-12, Booleans and Strings
    exactly (Binary_output is not recorded: Binary is refused)."""
    outs, res = _alone(REF3 / f"{model}.fmu", stop, h)
    header, rows = _read_oracle(REF3 / f"{model}_out.csv")
    assert len(rows) == len(res)
    times = np.array([float(r[0]) for r in rows])
    assert np.max(np.abs(times - res["time"])) <= 1e-12
    for j, name in enumerate(header[1:], start=1):
        if name not in outs:
            assert name == "Binary_output"
            continue
        col = _column(res, name)
        cells = [r[j] for r in rows]
        if col.ndim == 2:  # an array: its elements, space-separated
            want = np.array([[float(x) for x in c.split()] for c in cells])
            assert np.max(np.abs(col - want)) <= 1e-12, name
        elif col.dtype == object:
            assert list(col) == cells, name
        elif col.dtype == np.bool_:
            assert list(col) == [c == "true" for c in cells], name
        else:
            assert np.max(np.abs(col.astype(float) - np.array(cells, dtype=float))) <= 1e-12, name


@pytest.mark.parametrize("fmu", [REF3 / "Stair.fmu", REF2 / "Stair.fmu"], ids=["fmi3", "fmi2"])
def test_stair_ends_with_the_row_at_its_last_successful_time(fmu):
    """Stair ends the simulation in the step from 8.8 (FMI 2.0: fmi2Discard + fmi2Terminated,
    FMI 3.0: terminateSimulation) with last successful time 9: the last row is t = 9,
    counter = 10, as in fmpy's result and the repository's CSV."""
    res = cosim.simulate(System([Component("s", fmu)]), stop_time=10.0, step_size=0.2, record=["s.counter"])
    assert res.status == "terminated"
    assert res.stats["terminated_by"] == "s" and res.stats["last_successful_time"] == 9.0
    assert res["time"][-1] == 9.0 and res["s.counter"][-1] == 10
    assert res["time"][-2] == pytest.approx(8.8) and res["s.counter"][-2] == 9
    assert len(res) == 46
    # FMI 3.0 Stair has event mode: its last time event ends the run in fmi3UpdateDiscreteStates;
    # without event mode fmi3DoStep says it, with the same rows
    how = (
        "fmi3UpdateDiscreteStates set terminateSimulation" if fmu.parent == REF3 else "fmi2Discard with fmi2Terminated"
    )
    assert how in res.message
    if fmu.parent == REF3:
        inside = cosim.simulate(
            System([Component("s", fmu)]), stop_time=10.0, step_size=0.2, record=["s.counter"], event_mode=False
        )
        assert "fmi3DoStep set terminateSimulation" in inside.message
        assert inside.values.tobytes() == res.values.tobytes()


@pytest.mark.parametrize("stair_first", [True, False], ids=["stair-first", "stair-last"])
def test_terminating_fmu_in_a_system_gets_a_common_last_row(stair_first):
    """FMI 3.0 Stair feeds an FMI 2.0 Feedthrough (Int32 -> Integer). Whichever steps first,
    both reach t = 9 and the last row shows the counter 10 passed on (Gauss-Seidel)."""
    comps = [Component("s", REF3 / "Stair.fmu"), Component("f", FEED2)]
    system = System(comps if stair_first else comps[::-1], [Connection("s.counter", "f.Int32_input")])
    res = cosim.simulate(system, stop_time=10.0, step_size=0.2, record=["f.Int32_output"])
    assert res.status == "terminated"
    assert res["time"][-1] == 9.0 and len(res) == 46
    assert res["s.counter"][-1] == 10 and res["f.Int32_output"][-1] == 10
    assert list(res["s.counter"]) == list(res["f.Int32_output"])


def test_every_fmi3_type_through_a_connection_with_extremes():
    """Start values at the ends of each type's range pass a -> b unchanged (Int64/UInt64
    exactly); result columns get the numpy dtype of their FMI 3.0 type."""
    values = {
        "Float32_continuous": 1.5,
        "Float32_discrete": -float(np.finfo(np.float32).max),
        "Float64_continuous": 2.0**-1074,
        "Float64_discrete": -1.7976931348623157e308,
        "Int8": -128,
        "UInt8": 255,
        "Int16": -32768,
        "UInt16": 65535,
        "Int32": -(2**31),
        "UInt32": 2**32 - 1,
        "Int64": -(2**63),
        "UInt64": 2**64 - 1,
        "Boolean": True,
        "String": 'grüß, "dich"',
        "Enumeration": 2,
    }
    dtypes = {
        "Float32_continuous": np.float32,
        "Float32_discrete": np.float32,
        "Float64_continuous": np.float64,
        "Float64_discrete": np.float64,
        "Int8": np.int8,
        "UInt8": np.uint8,
        "Int16": np.int16,
        "UInt16": np.uint16,
        "Int32": np.int32,
        "UInt32": np.uint32,
        "Int64": np.int64,
        "UInt64": np.uint64,
        "Boolean": np.bool_,
        "String": object,
        "Enumeration": np.int64,
    }
    system = System(
        [Component("a", FEED3, {f"{t}_input": v for t, v in values.items()}), Component("b", FEED3)],
        [Connection(f"a.{t}_output", f"b.{t}_input") for t in SCALAR_TYPES],
    )
    res = cosim.simulate(system, stop_time=0.3, step_size=0.1, record=[f"b.{t}_output" for t in SCALAR_TYPES])
    assert res.status == "complete" and len(res) == 4
    for t, v in values.items():
        for comp in "ab":
            col = res[f"{comp}.{t}_output"]
            assert col.dtype == np.dtype(dtypes[t]), (t, col.dtype)
            assert all(x == v for x in col.tolist()), (comp, t, col.tolist())
    assert res["b.Int64_output"][0] == np.int64(-(2**63)) and res["b.UInt64_output"][0] == np.uint64(2**64 - 1)
    assert res["b.Int64_output"].tolist() == [-(2**63)] * 4


def test_int64_near_two_to_the_53_round_trips_exactly(tmp_path):
    """2**53 + 1 is no double: it must not pass through one (nor through a CSV cell)."""
    big, ubig = 2**53 + 1, 2**64 - 3
    system = System(
        [Component("a", FEED3, {"Int64_input": big, "UInt64_input": ubig}), Component("b", FEED3)],
        [Connection("a.Int64_output", "b.Int64_input"), Connection("a.UInt64_output", "b.UInt64_input")],
    )
    out = tmp_path / "r.csv"
    res = cosim.simulate(
        system, stop_time=0.2, step_size=0.1, record=["b.Int64_output", "b.UInt64_output"], output_file=out
    )
    assert res["b.Int64_output"].tolist() == [big] * 3 and res["b.UInt64_output"].tolist() == [ubig] * 3
    header, rows = _read_oracle(out)
    assert rows[-1][header.index("b.Int64_output")] == str(big)
    assert rows[-1][header.index("b.UInt64_output")] == str(ubig)


@pytest.mark.parametrize(
    "name,value,valid",
    [
        ("Int8_input", 128, "-128 .. 127"),
        ("UInt8_input", -1, "0 .. 255"),
        ("Int16_input", 2**15, "-32768 .. 32767"),
        ("UInt16_input", 2**16, "0 .. 65535"),
        ("Int32_input", 2**31, "-2147483648 .. 2147483647"),
        ("UInt32_input", 2**32, "0 .. 4294967295"),
        ("Int64_input", 2**63, str(-(2**63))),
        ("UInt64_input", 2**64, "0 .. 18446744073709551615"),
        ("UInt64_input", -1, "0 .. 18446744073709551615"),
        ("Float32_continuous_input", 1e39, "Float32"),
        ("Int8_input", 1.5, "Int8"),
        ("Boolean_input", 2, "Boolean"),
    ],
)
def test_out_of_range_start_values_are_refused_by_name(name, value, valid):
    system = System([Component("a", FEED3, {name: value})])
    with pytest.raises(SystemDescriptionError, match=rf"a\.{name}|{name}") as exc:
        cosim.simulate(system, stop_time=0.1, step_size=0.1)
    assert name in str(exc.value) and valid in str(exc.value), str(exc.value)


def test_binary_is_refused_by_name():
    with pytest.raises(SystemDescriptionError, match=r"a\.Binary_input is a Binary variable"):
        check(System([Component("a", FEED3, {"Binary_input": b"x"})]), stop_time=1, step_size=0.1)
    with pytest.raises(SystemDescriptionError, match=r"a\.Binary_output is a Binary variable"):
        check(
            System([Component("a", FEED3), Component("b", FEED3)], [Connection("a.Binary_output", "b.Binary_input")]),
            stop_time=1,
            step_size=0.1,
        )
    with pytest.raises(SystemDescriptionError, match=r"recorded variable 'a\.Binary_output'.*Binary"):
        check(System([Component("a", FEED3)]), stop_time=1, step_size=0.1, record=["a.Binary_output"])


def test_arrays_are_recorded_as_columns_and_refused_elsewhere():
    """StateSpace's u, y, A ... have Dimension elements (sized by structural parameters):
    recorded as one column per element, row-major (A[1,1], A[1,2] ...); connecting or setting
    them is refused by name, so is setting the structural parameters."""
    ss = REF3 / "StateSpace.fmu"
    res = cosim.simulate(System([Component("m", ss)]), stop_time=2.0, step_size=1.0, record=["m.A", "m.u", "m.y"])
    assert res.columns == ["time"] + [f"m.A[{i},{j}]" for i in (1, 2, 3) for j in (1, 2, 3)] + [
        "m.u[1]",
        "m.u[2]",
        "m.u[3]",
        "m.y[1]",
        "m.y[2]",
        "m.y[3]",
    ]
    assert [res[f"m.A[{i},{j}]"][0] for i in (1, 2, 3) for j in (1, 2, 3)] == [1, 0, 0, 0, 1, 0, 0, 0, 1]
    assert [res[f"m.u[{k}]"][-1] for k in (1, 2, 3)] == [1.0, 2.0, 3.0]
    assert [res[f"m.y[{k}]"][0] for k in (1, 2, 3)] == [1.0, 2.0, 3.0]  # y = C x + D u, x0 = 0
    with pytest.raises(SystemDescriptionError, match=r"m\.u is an array.*scalar variables"):
        check(System([Component("m", ss, {"u": [1.0, 2.0, 3.0]})]), stop_time=1, step_size=0.1)
    with pytest.raises(SystemDescriptionError, match=r"m\.y is an array"):
        check(
            System([Component("m", ss), Component("f", FEED3)], [Connection("m.y", "f.Float64_continuous_input")]),
            stop_time=1,
            step_size=0.1,
        )
    with pytest.raises(SystemDescriptionError, match=r"m\.n is a structural parameter"):
        check(System([Component("m", ss, {"n": 2})]), stop_time=1, step_size=0.1)
    res = cosim.simulate(System([Component("m", ss)]), stop_time=1.0, step_size=0.5)
    assert res.status == "complete" and res.columns == ["time"] and len(res) == 3
    res = cosim.simulate(System([Component("m", ss)]), stop_time=1.0, step_size=0.5, variable_step=True, record=["m.y"])
    assert res.status == "complete" and res["time"][-1] == 1.0 and "m.y[3]" in res.columns


def test_gauss_seidel_uses_fmi3_dependencies():
    """Dahlquist.x feeds Feedthrough f's Float64 input, whose output depends on it
    (ModelStructure), and f feeds g: Gauss-Seidel passes x through f in the same row, Jacobi
    (every output read before any input is set) one row late."""
    system = System(
        [Component("d", REF3 / "Dahlquist.fmu"), Component("f", FEED3), Component("g", FEED3)],
        [
            Connection("d.x", "f.Float64_continuous_input"),
            Connection("f.Float64_continuous_output", "g.Float64_continuous_input"),
        ],
    )
    rc = check(system, stop_time=1, step_size=0.1).components["f"]
    assert rc.outputs["Float64_continuous_output"] == {"Float64_continuous_input"}
    gs = cosim.simulate(system, stop_time=1.0, step_size=0.1)
    assert np.array_equal(gs["f.Float64_continuous_output"], gs["d.x"])
    assert gs["d.x"][1] == pytest.approx(0.9) and gs["d.x"][-1] == pytest.approx(0.9**10)
    jac = cosim.simulate(system, stop_time=1.0, step_size=0.1, method="jacobi")
    assert np.array_equal(jac["f.Float64_continuous_output"][1:], jac["d.x"][:-1])
    assert jac["f.Float64_continuous_output"][0] == 1.0  # initialization is Gauss-Seidel for both


def test_mixed_fmi2_and_fmi3_connections():
    """FMI 2.0 Feedthrough -> FMI 3.0 Feedthrough -> FMI 2.0 Feedthrough over the pairs that
    connect across versions: Real <-> Float64, Integer <-> Int32, Boolean, String."""
    pairs = [
        ("Float64_continuous", "Float64_continuous"),
        ("Int32", "Int32"),
        ("Boolean", "Boolean"),
        ("String", "String"),
    ]  # FMI 2.0's Int32_* are Integers
    start = {"Float64_continuous_input": -0.125, "Int32_input": -7, "Boolean_input": True, "String_input": "von zwei"}
    conns = [Connection(f"a.{p2}_output", f"b.{p3}_input") for p2, p3 in pairs] + [
        Connection(f"b.{p3}_output", f"c.{p2}_input") for p2, p3 in pairs
    ]
    system = System([Component("a", FEED2, start), Component("b", FEED3), Component("c", FEED2)], conns)
    res = cosim.simulate(system, stop_time=0.5, step_size=0.1, record=[f"c.{p2}_output" for p2, _ in pairs])
    assert res.status == "complete"
    expect = {"Float64_continuous": -0.125, "Int32": -7, "Boolean": True, "String": "von zwei"}
    for p2, p3 in pairs:
        for col in (f"a.{p2}_output", f"b.{p3}_output", f"c.{p2}_output"):
            assert res[col].tolist() == [expect[p2]] * 6, col
    assert res["b.Int32_output"].dtype == np.int32 and res["c.Int32_output"].dtype == np.int32


@pytest.mark.parametrize(
    "start,end",
    [
        ("a.Float64_continuous_output", "b.Float32_continuous_input"),
        ("a.Int32_output", "b.Int64_input"),
        ("a.Enumeration_output", "b.Enumeration_input"),
        ("b.UInt32_output", "a.Int32_input"),
    ],
)
def test_other_cross_version_pairs_are_a_type_mismatch(start, end):
    system = System([Component("a", FEED2), Component("b", FEED3)], [Connection(start, end)])
    with pytest.raises(
        SystemDescriptionError, match=r"type mismatch: .*FMI 2\.0.*FMI 3\.0|type mismatch: .*FMI 3\.0.*FMI 2\.0"
    ) as exc:
        check(system, stop_time=1, step_size=0.1)
    assert start in str(exc.value) and end in str(exc.value) and "Real <-> Float64" in str(exc.value)


def test_fmi3_types_mismatch_within_the_version():
    system = System([Component("a", FEED3), Component("b", FEED3)], [Connection("a.Int16_output", "b.Int32_input")])
    with pytest.raises(
        SystemDescriptionError, match=r"type mismatch: a\.Int16_output is Int16, b\.Int32_input is Int32"
    ):
        check(system, stop_time=1, step_size=0.1)


def _rewrite(src, dest, edit):
    """A copy of an FMU with its modelDescription.xml edited."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "modelDescription.xml":
                data = edit(data.decode()).encode()
            zout.writestr(item, data)
    return dest


def test_model_exchange_only_and_fmi1_are_refused(tmp_path):
    def drop_cs(xml):
        a = xml.index("<CoSimulation")
        end = xml.index("/>", a) + 2
        if "</CoSimulation>" in xml:  # FMI 2.0: it has SourceFiles inside
            end = xml.index("</CoSimulation>") + len("</CoSimulation>")
        return xml[:a] + xml[end:]

    # an ME-only FMU runs as Model Exchange (issue 29); asked to run as co-simulation it is refused
    me = _rewrite(REF3 / "Dahlquist.fmu", tmp_path / "DahlquistME.fmu", drop_cs)
    assert check(System([Component("m", me)]), stop_time=1, step_size=0.1).components["m"].implementation == (
        "ModelExchange"
    )
    with pytest.raises(
        SystemDescriptionError,
        match=r"component 'm': DahlquistME\.fmu has no co-simulation "
        r"interface \(FMI 3\.0, Model Exchange only\)",
    ):
        check(System([Component("m", me, implementation="CoSimulation")]), stop_time=1, step_size=0.1)
    me2 = _rewrite(REF2 / "Dahlquist.fmu", tmp_path / "Dahlquist2ME.fmu", drop_cs)
    with pytest.raises(SystemDescriptionError, match=r"no co-simulation interface \(FMI 2\.0, Model Exchange only"):
        check(System([Component("m", me2, implementation="CoSimulation")]), stop_time=1, step_size=0.1)
    v1 = tmp_path / "v1.fmu"
    with zipfile.ZipFile(v1, "w") as z:
        z.writestr(
            "modelDescription.xml",
            '<?xml version="1.0"?><fmiModelDescription fmiVersion="1.0" '
            'modelName="v1" modelIdentifier="v1" guid="{x}" numberOfContinuousStates="0" '
            'numberOfEventIndicators="0"><ModelVariables/></fmiModelDescription>',
        )
    with pytest.raises(SystemDescriptionError, match=r"v1\.fmu is an FMI 1\.0 FMU \(FMI 2\.0 or 3\.0 FMUs\)"):
        check(System([Component("m", v1)]), stop_time=1, step_size=0.1)


def test_clocks_are_refused_by_name(tmp_path):
    def add_clock(xml):
        clock = '<Clock name="tick" valueReference="99" causality="input" intervalVariability="triggered"/>'
        return xml.replace("</ModelVariables>", clock + "</ModelVariables>")

    fmu = _rewrite(FEED3, tmp_path / "Clocked.fmu", add_clock)
    with pytest.raises(SystemDescriptionError, match=r"component 'c': Clocked\.fmu has clocks \(tick\).*event mode"):
        check(System([Component("c", fmu)]), stop_time=1, step_size=0.1)


def test_fmi3_variable_step_and_state_rollback():
    """Variable-step mode on an FMI 3.0 FMU (fmi3Get/SetFMUState): Dahlquist x' = -x from 1."""
    res = cosim.simulate(
        System([Component("d", REF3 / "Dahlquist.fmu")]),
        stop_time=1.0,
        step_size=0.1,
        variable_step=True,
        record=["d.x"],
        rtol=1e-3,
    )
    assert res.status == "complete" and res["time"][-1] == 1.0
    assert res["d.x"][-1] == pytest.approx(np.exp(-1.0), abs=0.05)


def test_fixtures_are_the_shared_copies():
    """The fixtures are unchanged copies of the development machine's set (when present)."""
    shared = Path("/work/shared/fmus/reference-fmi3")
    if not shared.is_dir():
        pytest.skip("no shared FMU folder on this machine")
    for f in REF3.iterdir():
        if f.suffix in (".fmu", ".csv", ".txt"):
            assert f.read_bytes() == (shared / f.name).read_bytes(), f.name
    assert shutil.which  # keep the import used


@pytest.mark.parametrize("version,classname", [("3", "cosim.fmi3.Instance3"), ("2", "cosim.fmi2.Instance2")])
def test_an_instance_logs_and_a_failing_step_names_the_call(version, classname):
    """Both FMI versions behind one seam (instantiate_fmu picks the class): the FMU's log
    messages reach inst.log (each version's logger callback), a failing doStep returns
    Status.ERROR and step_failed raises the CosimError naming the function, its status and
    the log; close removes the extraction. The base class alone makes no instance."""
    from cosim.errors import CosimError, Status
    from cosim.fmi import Instance
    from cosim.instances import instantiate_fmu

    ref = REF3 if version == "3" else REF2
    rc = check(System([Component("d", ref / "Dahlquist.fmu")]), stop_time=1, step_size=0.1).components["d"]
    with pytest.raises(TypeError, match="instantiate_fmu"):
        Instance(rc)
    inst = instantiate_fmu(rc)
    try:
        assert f"{type(inst).__module__}.{type(inst).__name__}" == classname and isinstance(inst, Instance)
        assert inst.version == f"{version}.0" and inst.value_args(2) == ((2,) if version == "3" else ())
        inst.setup_experiment(0.0, 1.0)
        inst.enter_initialization_mode(0.0)
        inst.exit_initialization_mode(0.0)
        status = inst.do_step(inst.handle, 5.0, 0.1, 1)  # the FMU is at t = 0
        assert status == Status.ERROR
        assert "Expected currentCommunicationPoint = 0 but was 5" in " ".join(inst.log)
        with pytest.raises(
            CosimError,
            match=rf"d: fmi{version}DoStep failed with status 3 \(error\) at t = 5\.0.*"
            r"Expected currentCommunicationPoint",
        ) as info:
            inst.step_failed(status, 5.0, 0.1)
        assert info.value.status is Status.ERROR
    finally:
        inst.close()
    assert inst.unzip_dir is None


def test_mixed_system_through_an_ssp_archive(tmp_path):
    """save_ssp writes FMI 3.0 Float64/Int32 connectors as SSP 1.0 Real/Integer, the reader
    accepts them for those FMI 3.0 types, and the archive runs as the System does; a type
    without an SSP 1.0 connector (Int8) is refused by name."""
    from cosim import load_system, save_ssp

    system = System(
        [Component("d", REF3 / "Dahlquist.fmu", {"k": 2.0}), Component("f", FEED2, {"Int32_input": 5})],
        [Connection("d.x", "f.Float64_continuous_input")],
        stop_time=1.0,
        step_size=0.1,
    )
    direct = cosim.simulate(system, record=["f.Float64_continuous_output", "f.Int32_output"])
    path = save_ssp(system, tmp_path / "mixed.ssp") or tmp_path / "mixed.ssp"
    ssd = zipfile.ZipFile(path).read("SystemStructure.ssd").decode()
    assert "Float64" not in ssd.replace("Float64_continuous", "")
    with load_system(path) as loaded:
        again = cosim.simulate(loaded, record=["f.Float64_continuous_output", "f.Int32_output"])
    assert again.values.tolist() == direct.values.tolist()
    assert direct["d.x"][-1] == pytest.approx(0.8**10) and direct["f.Int32_output"].tolist() == [5] * 11
    bad = System([Component("a", FEED3), Component("b", FEED3)], [Connection("a.Int8_output", "b.Int8_input")])
    with pytest.raises(
        SystemDescriptionError,
        match=r"connector a\.Int8_output: the FMI 3\.0 type Int8 has no "
        r"SSP 1\.0 connector type",
    ):
        save_ssp(bad, tmp_path / "bad.ssp")


def test_fmi3_enumeration_by_item_name_and_float32_rounding():
    """An FMI 3.0 Enumeration start value by item name; a value that is no item is refused by
    name with the items; a Float32 start value is the float32 nearest to it."""
    res = cosim.simulate(
        System([Component("a", FEED3, {"Enumeration_input": "Option 2", "Float32_continuous_input": 0.1})]),
        stop_time=0.1,
        step_size=0.1,
        record=["a.Enumeration_output", "a.Float32_continuous_output"],
    )
    assert res["a.Enumeration_output"].tolist() == [2, 2]
    assert res["a.Float32_continuous_output"].dtype == np.float32
    assert float(res["a.Float32_continuous_output"][0]) == float(np.float32(0.1)) != 0.1
    with pytest.raises(
        SystemDescriptionError,
        match=r"value 3 is no item of the enumeration Enumeration_input "
        r"\(Option 1 = 1, Option 2 = 2\)",
    ):
        check(System([Component("a", FEED3, {"Enumeration_input": 3})]), stop_time=1, step_size=0.1)


def test_int64_algebraic_loop_compares_values_not_bit_patterns():
    """A ring of direct feedthrough over Int64 (-1 is a NaN as a double's bits) and Float64:
    the fixed-point iteration converges at once and keeps the values (y = u around the ring:
    every value is a fixed point, so both start from the same one)."""
    start = {"Int64_input": -1, "Float64_continuous_input": 0.5}
    system = System(
        [Component("a", FEED3, start), Component("b", FEED3, start)],
        [
            Connection("a.Int64_output", "b.Int64_input"),
            Connection("b.Int64_output", "a.Int64_input"),
            Connection("a.Float64_continuous_output", "b.Float64_continuous_input"),
            Connection("b.Float64_continuous_output", "a.Float64_continuous_input"),
        ],
    )
    res = cosim.simulate(system, stop_time=0.2, step_size=0.1)
    assert res.status == "complete" and res.stats["loop_solves"] >= 3
    assert res["a.Int64_output"].tolist() == [-1] * 3 and res["b.Int64_output"].tolist() == [-1] * 3
    assert res["b.Float64_continuous_output"].tolist() == [0.5] * 3


def test_transformations_on_fmi3_connections():
    """A linear transformation on Float64 and Float32 connections, an integer mapping on an
    Int8 connection, a boolean mapping; a mapping on Int64 is refused by name."""
    from cosim import Linear, Mapping

    system = System(
        [
            Component(
                "a",
                FEED3,
                {
                    "Float64_continuous_input": 1.5,
                    "Float32_continuous_input": 0.5,
                    "Int8_input": 5,
                    "Boolean_input": True,
                },
            ),
            Component("b", FEED3),
        ],
        [
            Connection("a.Float64_continuous_output", "b.Float64_continuous_input", Linear(2.0, 1.0)),
            Connection("a.Float32_continuous_output", "b.Float32_continuous_input", Linear(-4.0, 0.0)),
            Connection("a.Int8_output", "b.Int8_input", Mapping("Integer", ((5, -7),))),
            Connection("a.Boolean_output", "b.Boolean_input", Mapping("Boolean", ((True, False),))),
        ],
    )
    res = cosim.simulate(
        system,
        stop_time=0.1,
        step_size=0.1,
        record=["b.Float64_continuous_output", "b.Float32_continuous_output", "b.Int8_output", "b.Boolean_output"],
    )
    assert res["b.Float64_continuous_output"].tolist() == [4.0, 4.0]
    assert res["b.Float32_continuous_output"].tolist() == [-2.0, -2.0]
    assert res["b.Int8_output"].tolist() == [-7, -7] and res["b.Boolean_output"].tolist() == [False, False]
    bad = System(
        [Component("a", FEED3), Component("b", FEED3)],
        [Connection("a.Int64_output", "b.Int64_input", Mapping("Integer", ((1, 2),)))],
    )
    with pytest.raises(
        SystemDescriptionError,
        match=r"connection a\.Int64_output -> b\.Int64_input: a Mapping "
        r"transformation on an FMI 3\.0 Int64 connection",
    ):
        check(bad, stop_time=1, step_size=0.1)
    wide = System(
        [Component("a", FEED3), Component("b", FEED3)],
        [Connection("a.Int8_output", "b.Int8_input", Mapping("Integer", ((1, 200),)))],
    )
    with pytest.raises(SystemDescriptionError, match=r"integer mapping value 200 \(Int8: -128 \.\. 127\)"):
        check(wide, stop_time=1, step_size=0.1)
