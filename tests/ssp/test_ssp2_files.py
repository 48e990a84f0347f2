"""SSP 2.0 files read (what maps onto FMI 2.0 applied, the rest
refused by name), an .ssd on disk naming FMUs above it, SSDs with no FMU run as their
connector values. SSP 2.0 facts from the standard (modelica/ssp-standard, tag v2.0: its XSDs
are bundled in cosim/schema/ssp-2.0) (issue 19 items 2, 7, 8)."""

import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim import Component, System, SystemDescriptionError

from support.ssd_text import _ssp, conn, gain, inline, integrator, ssd

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
OMS3 = FIXTURES / "omsimulator3"
REF = FIXTURES / "reference-fmi2"

TYPES = """<ssd:Component name="{n}" source="Types.fmu"><ssd:Connectors>
  <ssd:Connector name="i_in" kind="input"><ssc:Integer/></ssd:Connector>
  <ssd:Connector name="b_in" kind="input"><ssc:Boolean/></ssd:Connector>
  <ssd:Connector name="s_in" kind="input"><ssc:String/></ssd:Connector>
  <ssd:Connector name="e_in" kind="input"><ssc:Enumeration name="Mode"/></ssd:Connector>
  <ssd:Connector name="x_in" kind="input"><ssc:Real/></ssd:Connector>
  <ssd:Connector name="i_out" kind="output"><ssc:Integer/></ssd:Connector>
  <ssd:Connector name="b_out" kind="output"><ssc:Boolean/></ssd:Connector>
  <ssd:Connector name="s_out" kind="output"><ssc:String/></ssd:Connector>
  <ssd:Connector name="e_out" kind="output"><ssc:Enumeration name="Mode"/></ssd:Connector>
</ssd:Connectors>{b}</ssd:Component>"""
TYPES_BIND = """<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
  <ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>
    <ssv:Parameter name="offset"><ssv:Integer value="4"/></ssv:Parameter>
    <ssv:Parameter name="s_in"><ssv:String value="hi"/></ssv:Parameter>
    <ssv:Parameter name="b_in"><ssv:Boolean value="true"/></ssv:Parameter>
    <ssv:Parameter name="e_in"><ssv:Enumeration value="High"/></ssv:Parameter>
  </ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>"""
UNITS = """<ssd:Units><ssc:Unit name="km"><ssc:BaseUnit m="1" factor="1000"/></ssc:Unit>
  <ssc:Unit name="m"><ssc:BaseUnit m="1"/></ssc:Unit></ssd:Units>"""


def ssp1_system():
    """An SSP 1.0 system of the fixture FMUs using every FMI 2.0 type, a unit conversion, a
    linear transformation, mappings and parameter values of four types."""
    conns = (
        conn("integrator.x", "gain.u", '<ssc:LinearTransformation factor="2" offset="1"/>')
        + conn("gain.y", "a.x_in").replace('endConnector="x_in"', 'endConnector="x_in" suppressUnitConversion="true"')
        + conn(
            "a.i_out",
            "b.i_in",
            '<ssc:IntegerMappingTransformation><ssc:MapEntry source="5" target="40"/>'
            "</ssc:IntegerMappingTransformation>",
        )
        + conn("a.b_out", "b.b_in")
        + conn("a.s_out", "b.s_in")
        + conn(
            "a.e_out",
            "b.e_in",
            '<ssc:EnumerationMappingTransformation><ssc:MapEntry source="Off" '
            'target="Low"/></ssc:EnumerationMappingTransformation>',
        )
    )
    elements = (
        integrator(bind=inline({"x0": 3.0}), x_unit="m")
        + gain(u_unit="km", bind=inline({"k": 0.5, "c": 0.25}))
        + TYPES.format(n="a", b=TYPES_BIND)
        + TYPES.format(n="b", b="")
    )
    return ssd(elements, conns, units=UNITS, experiment='<ssd:DefaultExperiment startTime="0" stopTime="1"/>')


def to_ssp2(text):
    """The same system in SSP 2.0's words: version 2.0, Float64 and Int32 for Real and Integer
    (connectors, parameter values), 2.0 parameter sets, a meta-data element."""
    out = (
        text.replace('version="1.0" name="sys"', 'version="2.0" name="sys"')
        .replace("<ssc:Real", "<ssc:Float64")
        .replace("<ssc:Integer/>", "<ssc:Int32/>")
        .replace("<ssv:Real ", "<ssv:Float64 ")
        .replace("<ssv:Integer ", "<ssv:Int32 ")
        .replace('<ssv:ParameterSet version="1.0"', '<ssv:ParameterSet version="2.0"')
    )
    out = out.replace("</ssd:DefaultExperiment>", "").replace(
        '<ssd:DefaultExperiment startTime="0" stopTime="1"/>',
        '<ssd:DefaultExperiment startTime="0" stopTime="1"/>'
        '<ssc:MetaData kind="general" type="text/plain" source="notes.txt"/>',
    )
    assert out.count("Float64") >= 4 and "Int32" in out and 'version="2.0" name="sys"' in out
    return out


RECORD = ["gain.y", "b.i_out", "b.b_out", "b.s_out", "b.e_out", "a.i_out"]


def same(a, b):
    assert a.values.dtype == b.values.dtype
    for name in a.values.dtype.names:
        if a.values.dtype[name] == np.dtype(object):
            assert list(a[name]) == list(b[name]), name
        else:
            assert a[name].tobytes() == b[name].tobytes(), name


def test_ssp2_ssd_and_ssp_run_bit_for_bit_like_ssp1(folder, fixture_fmus, tmp_path):
    one = ssp1_system()
    two = to_ssp2(one)
    (folder / "one.ssd").write_text(one)
    (folder / "two.ssd").write_text(two)
    r1 = cosim.simulate(folder / "one.ssd", step_size=0.1, record=RECORD)
    with pytest.warns(UserWarning, match=r"two.ssd: 1 ssc:MetaData element\(s\) passed over"):
        system = cosim.load_system(folder / "two.ssd")
    assert system.component("integrator").connectors["x"] == ("output", "Float64", "m")  # as written
    assert system.component("a").connectors["i_out"] == ("output", "Int32", None)
    r2 = cosim.simulate(system, step_size=0.1, record=RECORD)
    same(r1, r2)
    # by hand: x = 3 m (x0, u = 0) = 0.003 km, gain.u = 2*0.003 + 1, y = 0.5*u + 0.25;
    # a.i_out = 0 + 1 + 4 = 5 -> 40 -> b.i_out 41
    assert r2["gain.y"][0] == pytest.approx(0.753, rel=1e-15)
    assert r2["b.i_out"][0] == 41 and list(r2["b.s_out"][:1]) == ["hi!!"]
    assert len(r2) == 11
    # the same in an .ssp archive, the values of integrator from an SSP 2.0 .ssv file
    ssv = (
        '<?xml version="1.0"?><ssv:ParameterSet '
        'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
        'version="2.0" name="v"><ssv:Parameters><ssv:Parameter name="x0"><ssv:Float64 value="3"/></ssv:Parameter>'
        "</ssv:Parameters></ssv:ParameterSet>"
    )
    arch = two.replace(
        inline({"x0": 3.0}).replace("1.0", "2.0").replace("ssv:Real", "ssv:Float64"),
        '<ssd:ParameterBindings><ssd:ParameterBinding source="resources/x.ssv"/></ssd:ParameterBindings>',
    )
    assert "resources/x.ssv" in arch
    for name in ("Integrator", "Gain", "Types"):
        arch = arch.replace(f'source="{name}.fmu"', f'source="resources/{name}.fmu"')
    path = _ssp(
        tmp_path / "two.ssp",
        {
            "SystemStructure.ssd": arch,
            "resources/x.ssv": ssv,
            **{f"resources/{n}.fmu": fixture_fmus[n].read_bytes() for n in ("Integrator", "Gain", "Types")},
        },
    )
    with pytest.warns(UserWarning, match="MetaData"):
        r3 = cosim.simulate(path, step_size=0.1, record=RECORD)
    same(r1, r3)


def test_ssp2_files_are_validated_against_the_ssp2_schema(folder):
    two = to_ssp2(ssp1_system())
    bad = two.replace("<ssc:Float64", "<ssc:Float128", 1)
    (folder / "bad.ssd").write_text(bad)
    with pytest.raises(
        SystemDescriptionError,
        match=r"bad.ssd: does not validate against the SSP 2.0 schema: "
        r"line \d+: .*Float128",
    ):
        cosim.load_system(folder / "bad.ssd")
    # an SSP 2.0 type in a file that says 1.0 is refused by the 1.0 schema
    (folder / "mixed.ssd").write_text(two.replace('version="2.0" name="sys"', 'version="1.0" name="sys"'))
    with pytest.raises(SystemDescriptionError, match=r"mixed.ssd: does not validate against the SSP 1.0 schema"):
        cosim.load_system(folder / "mixed.ssd")
    (folder / "v3.ssd").write_text(two.replace('version="2.0" name="sys"', 'version="3.0" name="sys"'))
    with pytest.raises(
        SystemDescriptionError, match=r"v3.ssd: SSP version '3.0' is not supported \(versions 1.0, 1.1, 2.0\)"
    ):
        cosim.load_system(folder / "v3.ssd")


X_OUT = '<ssd:Connector name="x" kind="output"><ssc:Float64 unit="m"/></ssd:Connector>'
X0_V = '<ssv:Parameter name="x0"><ssv:Float64 value="3.0"/></ssv:Parameter>'


@pytest.mark.parametrize(
    "old,new,words",
    [
        (
            X_OUT,
            '<ssd:Connector name="x" kind="output"><ssc:Clock intervalVariability="constant" intervalDecimal="0.1"/>'
            "</ssd:Connector>",
            r"two.ssd: sys/integrator, connector 'x': a clock connector \(ssc:Clock\) is not supported",
        ),
        (
            X_OUT,
            '<ssd:Connector name="x" kind="output"><ssc:Float64/><ssd:Clock name="c1"/></ssd:Connector>',
            r"sys/integrator, connector 'x': a clocked connector \(ssd:Clock 'c1'\) is not supported",
        ),
        (
            X_OUT,
            '<ssd:Connector name="x" kind="output"><ssc:Float64/><ssc:Dimension size="3"/></ssd:Connector>',
            r"sys/integrator, connector 'x': an array connector \(ssc:Dimension\) is not supported "
            r"\(scalar connectors\)",
        ),
        (
            X_OUT,
            '<ssd:Connector name="x" kind="structuralParameter"><ssc:UInt64/></ssd:Connector>',
            r"sys/integrator, connector 'x': connector kind 'structuralParameter' is not supported",
        ),
        (
            X_OUT,
            '<ssd:Connector name="x" kind="unspecified"><ssc:Float64/></ssd:Connector>',
            r"connector 'x': connector kind 'unspecified' is not supported",
        ),
        (
            X0_V,
            '<ssv:Parameter name="x0"><ssv:Float64 value="3 4"/></ssv:Parameter>',
            r"sys/integrator, inline ParameterSet, parameter 'x0': "
            r"an array value \(2 items of ssv:Float64\) is not supported",
        ),
        (
            X0_V,
            '<ssv:Parameter name="x0"><ssv:Float64 value="3"/><ssc:Dimension size="1"/></ssv:Parameter>',
            r"parameter 'x0': an array parameter \(ssc:Dimension\) is not supported",
        ),
        (
            X0_V,
            '<ssv:Parameter name="x0"><ssv:Int8 value="300"/></ssv:Parameter>',
            r"parameter 'x0': value '300' is not a valid Int8",
        ),
        (
            'endConnector="u"',
            'endConnector="u" startIndices="1"',
            r"sys/connection integrator.x -> gain.u: startIndices='1' \(a connection of array elements\) "
            r"is not supported",
        ),
        (
            '<ssd:Component name="integrator" source="Integrator.fmu">',
            '<ssd:Component name="integrator">',
            r"sys/integrator: has no source: a component without an implementation \(an SSP 2.0 architecture "
            r"placeholder\) cannot run \(source naming its FMU\)",
        ),
        (
            '<ssd:Component name="integrator" source="Integrator.fmu">',
            '<ssd:Component name="integrator" source="Integrator.fmu" implementation="ScheduledExecution">',
            r"sys/integrator: implementation 'ScheduledExecution' is not supported",
        ),
        (
            "<ssd:ParameterBinding>",
            '<ssd:ParameterBinding sourceBase="component" source="x.ssv">',
            r"sys/integrator, parameter binding: sourceBase='component' \(a source inside the component\) "
            r"is not supported",
        ),
        (
            X_OUT,
            '<ssd:Connector name="x" kind="output"><ssc:Float32/></ssd:Connector>',
            r"two.ssd: connector integrator.x: type mismatch: declared Float32, the FMU's variable is Real "
            r"\(FMI 2.0 Real: ssc:Real or ssc:Float64\)",
        ),
        (
            '<ssd:Connector name="i_out" kind="output"><ssc:Int32/>',
            '<ssd:Connector name="i_out" kind="output"><ssc:Int64/>',
            r"connector a.i_out: type mismatch: declared Int64, the FMU's variable is Integer \(FMI 2.0 Integer: "
            r"ssc:Integer or ssc:Int32\)",
        ),
    ],
)
def test_ssp2_features_that_cannot_be_applied_are_refused_by_name(folder, old, new, words):
    two = to_ssp2(ssp1_system())
    assert old in two
    (folder / "two.ssd").write_text(two.replace(old, new, 1))
    with pytest.raises(SystemDescriptionError, match=words):
        cosim.simulate(folder / "two.ssd", step_size=0.1)


def _oms_archive(path, ssd_file):
    with zipfile.ZipFile(path, "w") as z:
        z.write(ssd_file, "SystemStructure.ssd")
        for n in ("Dahlquist", "Feedthrough"):
            z.write(REF / f"{n}.fmu", f"resources/{n}.fmu")
    return path


def test_an_ssp2_file_as_omsimulator_3_writes_it(tmp_path):
    """fixtures/omsimulator3/fmus.ssd: OMSimulator 3 exported it (make_fixtures.py there), SSP 2.0."""
    text = (OMS3 / "fmus.ssd").read_text()
    assert 'version="2.0"' in text and 'generationTool="OMSimulator v3' in text
    path = _oms_archive(tmp_path / "oms3.ssp", OMS3 / "fmus.ssd")
    system = cosim.load_system(path)
    assert system.warnings == [] and system.step_size == 0.1 and system.stop_time == 1.0
    res = cosim.simulate(system, record=["feedthrough.Float64_continuous_output"])
    # Dahlquist x' = -k x, x(0) = 1, k = 2 bound in the SSD, forward Euler in the FMU's doStep
    want = [1.0]
    for _ in range(10):
        want.append(want[-1] + 0.1 * -2.0 * want[-1])
    assert list(res["dahlquist.x"]) == want
    assert res["feedthrough.Float64_continuous_output"].tobytes() == res["dahlquist.x"].tobytes()
    # the same system from Python: the same bits
    by_hand = System(
        [Component("dahlquist", REF / "Dahlquist.fmu", {"k": 2.0}), Component("feedthrough", REF / "Feedthrough.fmu")],
        [cosim.Connection("dahlquist.x", "feedthrough.Float64_continuous_input")],
        stop_time=1.0,
        step_size=0.1,
    )
    same(res, cosim.simulate(by_hand, record=["feedthrough.Float64_continuous_output"]))


# -- item 7: an .ssd on disk names files beside or above it -----------------------------


def test_an_ssd_on_disk_may_name_fmus_above_it(folder):
    deep = folder / "ssd" / "demo"
    deep.mkdir(parents=True)
    (folder / "x0.ssv").write_text(
        '<?xml version="1.0"?><ssv:ParameterSet '
        'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
        'version="1.0" name="v"><ssv:Parameters><ssv:Parameter name="x0"><ssv:Real value="3"/></ssv:Parameter>'
        "</ssv:Parameters></ssv:ParameterSet>"
    )
    bind = '<ssd:ParameterBindings><ssd:ParameterBinding source="../../x0.ssv"/></ssd:ParameterBindings>'
    results = []
    for source in (
        "../../Integrator.fmu",
        str(folder / "Integrator.fmu"),
        (folder / "Integrator.fmu").as_uri(),
        "..%2F..%2FIntegrator.fmu".replace("%2F", "/"),
    ):
        text = ssd(
            integrator(source=source, bind=bind) + gain().replace('source="Gain.fmu"', 'source="../../Gain.fmu"'),
            conn("integrator.x", "gain.u"),
        )
        (deep / "s.ssd").write_text(text)
        res = cosim.simulate(deep / "s.ssd", step_size=0.5, record=["gain.y"])
        assert res["integrator.x"][0] == 3.0 and res["gain.y"][0] == 3.0  # k = 1, c = 0
        results.append(res)
    for r in results[1:]:
        same(results[0], r)


def test_an_archive_still_may_not_reach_outside_itself(fixture_fmus, tmp_path):
    shutil.copy(fixture_fmus["Integrator"], tmp_path / "Integrator.fmu")
    for source, words in (
        ("../Integrator.fmu", "leaves the archive"),
        (str(tmp_path / "Integrator.fmu"), "leaves the archive"),
        ((tmp_path / "Integrator.fmu").as_uri(), "is not a relative path"),
    ):
        path = _ssp(tmp_path / "a.ssp", {"SystemStructure.ssd": ssd(integrator(source=source))})
        with pytest.raises(SystemDescriptionError, match=f"a.ssp: sys/integrator: source .* {words}"):
            cosim.load_system(path)


# -- item 8: SSDs with no FMU --------------------------------------------------------------


def test_an_ssd_without_fmus_as_omsimulator_3_writes_it_runs(tmp_path):
    """fixtures/omsimulator3/nofmu.ssd: system connectors k (2.5), n (3) and y fed by k."""
    res = cosim.simulate(OMS3 / "nofmu.ssd", output_file=tmp_path / "out.csv")
    assert res.status == "complete" and res.columns == ["time", "default.k", "default.n", "default.y"]
    assert list(res["time"]) == [0.0, 0.25, 0.5, 0.75, 1.0]  # its oms_ma step 0.25
    assert list(res["default.k"]) == [2.5] * 5 and list(res["default.n"]) == [3] * 5
    assert list(res["default.y"]) == [2.5] * 5  # OMSimulator 3 gives 0.0 here
    assert res.values.dtype["default.n"] == np.int32
    assert (tmp_path / "out.csv").read_text().splitlines()[:2] == [
        '"time","default.k","default.n","default.y"',
        "0.0,2.5,3,2.5",
    ]
    res = cosim.simulate(OMS3 / "nofmu.ssd", parameters={"default.k": 4.0}, output_interval=0.5)
    assert list(res["time"]) == [0.0, 0.5, 1.0] and list(res["default.y"]) == [4.0] * 3  # k's value reaches y
    with pytest.raises(SystemDescriptionError, match=r"value 2.5 does not fit the Integer variable n"):
        cosim.simulate(OMS3 / "nofmu.ssd", parameters={"default.n": 2.5})
    with pytest.raises(SystemDescriptionError, match=r"experiment: 1000000000 steps .* over the budget of 1 MiB"):
        cosim.simulate(OMS3 / "nofmu.ssd", step_size=1e-9, max_memory=2**20)
    for bad in ("k", "default.q"):
        with pytest.raises(
            SystemDescriptionError,
            match=rf"parameter '{bad}': names no connector of the top system "
            r"\(connectors: default.k, default.n, default.y\)",
        ):
            cosim.simulate(OMS3 / "nofmu.ssd", parameters={bad: 1.0})


NOFMU_SUB = """<ssd:System name="sub">
  <ssd:Connectors>
    <ssd:Connector name="L" kind="parameter"><ssc:Float64 unit="km"/></ssd:Connector>
    <ssd:Connector name="out" kind="output"><ssc:Float64 unit="km"/></ssd:Connector>
  </ssd:Connectors>
  <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
    <ssv:ParameterSet version="2.0" name="p"><ssv:Parameters>
      <ssv:Parameter name="L"><ssv:Float64 value="1500" unit="m"/></ssv:Parameter>
    </ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
  <ssd:Connections><ssd:Connection startConnector="L" endConnector="out"/></ssd:Connections>
</ssd:System>"""


def nofmu(top_connectors, bindings="", connections="", sub=NOFMU_SUB):
    head = ssd("", "").split("<ssd:System name=", 1)[0].replace('version="1.0" name="sys"', 'version="2.0" name="sys"')
    return (
        head + f'<ssd:System name="sys"><ssd:Connectors>{top_connectors}</ssd:Connectors>{bindings}'
        f"<ssd:Elements>{sub}</ssd:Elements><ssd:Connections>{connections}</ssd:Connections></ssd:System>"
        + UNITS
        + '<ssd:DefaultExperiment startTime="0" stopTime="2"/></ssd:SystemStructureDescription>\n'
    )


def test_an_ssd_without_fmus_carries_values_through_nested_systems(tmp_path):
    top = (
        '<ssd:Connector name="length" kind="output"><ssc:Real unit="m"/></ssd:Connector>'
        '<ssd:Connector name="flag" kind="parameter"><ssc:Boolean/></ssd:Connector>'
        '<ssd:Connector name="label" kind="parameter"><ssc:String/></ssd:Connector>'
        '<ssd:Connector name="notflag" kind="output"><ssc:Boolean/></ssd:Connector>'
    )
    binds = inline({}).replace(
        "<ssv:Parameters>",
        '<ssv:Parameters><ssv:Parameter name="flag"><ssv:Boolean '
        'value="true"/></ssv:Parameter><ssv:Parameter name="label"><ssv:String value="a,b"/>'
        "</ssv:Parameter>",
    )
    conns = (
        conn("sub.out", "x.length")
        .replace('endElement="x" ', "")
        .replace(">", '><ssc:LinearTransformation factor="2" offset="1"/>', 1)
        + '<ssd:Connection startConnector="flag" endConnector="notflag"><ssc:BooleanMappingTransformation>'
        '<ssc:MapEntry source="true" target="false"/></ssc:BooleanMappingTransformation></ssd:Connection>'
    )
    (tmp_path / "n.ssd").write_text(nofmu(top, binds, conns))
    res = cosim.simulate(tmp_path / "n.ssd", step_size=1.0)
    # L = 1500 m = 1.5 km; out = L (km); length: 1.5 km -> 1500 m, then 2*1500 + 1
    assert res.columns == ["time", "sys.length", "sys.flag", "sys.label", "sys.notflag"]
    assert list(res["sys.length"]) == [3001.0] * 3 and list(res["sys.notflag"]) == [False] * 3
    assert list(res["sys.flag"]) == [True] * 3 and list(res["sys.label"]) == ["a,b"] * 3
    # what has no value, or no type this result can hold, is refused by name
    (tmp_path / "u.ssd").write_text(
        nofmu(top + '<ssd:Connector name="free" kind="output"><ssc:Real/></ssd:Connector>', binds, conns)
    )
    with pytest.raises(
        SystemDescriptionError,
        match=r"u.ssd: connector free: has no value: no parameter binding "
        r"and no connection feeds it",
    ):
        cosim.simulate(tmp_path / "u.ssd", step_size=1.0)
    (tmp_path / "e.ssd").write_text(
        nofmu(
            top + '<ssd:Connector name="big" kind="parameter"><ssc:UInt64/></ssd:Connector>',
            binds.replace(
                "<ssv:Parameters>",
                '<ssv:Parameters><ssv:Parameter name="big"><ssv:UInt64 value="18446744073709551615"/></ssv:Parameter>',
            ),
            conns,
        )
    )
    with pytest.raises(
        SystemDescriptionError,
        match=r"e.ssd: connector big: a UInt64 connector of a system without "
        r"components is not supported",
    ):
        cosim.simulate(tmp_path / "e.ssd", step_size=1.0)
    with pytest.raises(
        SystemDescriptionError,
        match=r"n.ssd: connector notflag: has a bound value and is fed by "
        r"flag: one of the two would be ignored",
    ):
        cosim.simulate(tmp_path / "n.ssd", step_size=1.0, parameters={"sys.notflag": True})
    with pytest.raises(SystemDescriptionError, match=r"variable_step: a system without components has nothing to step"):
        cosim.simulate(tmp_path / "n.ssd", variable_step=True)
    with pytest.raises(SystemDescriptionError, match="no step size"):
        cosim.simulate(tmp_path / "n.ssd")


def test_an_ssd_with_nothing_at_all_is_refused(tmp_path):
    text = ssd("", "").replace("<ssd:Elements></ssd:Elements>", "")
    (tmp_path / "empty.ssd").write_text(text)
    with pytest.raises(
        SystemDescriptionError,
        match=r"empty.ssd: system 'sys': has no components and no connectors "
        r"of its own: nothing to simulate",
    ):
        cosim.simulate(tmp_path / "empty.ssd", step_size=0.1)


def test_save_ssp_writes_ssp_1_0_and_on_request_2_0(fixture_fmus, tmp_path):
    system = System(
        [
            Component("integrator", fixture_fmus["Integrator"], {"x0": 1.5}),
            Component("gain", fixture_fmus["Gain"], {"k": 2.0}),
        ],
        [cosim.Connection("integrator.x", "gain.u")],
        stop_time=1.0,
        step_size=0.25,
    )
    assert b'version="1.0" name="System"' in cosim.ssp.ssd_xml(system)  # the default
    one = cosim.save_ssp(system, tmp_path / "one.ssp")
    two = cosim.save_ssp(system, tmp_path / "two.ssp", version="2.0")
    text = zipfile.ZipFile(two).read("SystemStructure.ssd")
    assert b'version="2.0" name="System"' in text and b'<ssv:ParameterSet version="2.0"' in text
    same(cosim.simulate(one, record=["gain.y"]), cosim.simulate(two, record=["gain.y"]))
    with pytest.raises(
        SystemDescriptionError, match=r"version: SSP version '1.1' cannot be written \(versions 1.0, 2.0\)"
    ):
        cosim.save_ssp(system, tmp_path / "x.ssp", version="1.1")


def test_checking_or_writing_an_ssd_without_fmus_says_why_not(tmp_path):
    with pytest.raises(
        SystemDescriptionError,
        match=r"system 'default': has system connectors of an SSD without "
        r"components, which the writer does not write",
    ):
        cosim.save_ssp(cosim.load_system(OMS3 / "nofmu.ssd"), tmp_path / "x.ssp")
    assert not (tmp_path / "x.ssp").exists()
    with pytest.raises(
        SystemDescriptionError,
        match=r"nofmu.ssd: system 'default': has no components: "
        r"cosim.simulate runs it as the values of its connectors",
    ):
        cosim.system.check(cosim.load_system(OMS3 / "nofmu.ssd"))


REF3 = FIXTURES / "reference-fmi3"


def test_an_ssp2_file_carries_fmi3_types_between_fmi3_and_fmi2_fmus(tmp_path):
    """SSP 2.0 and FMI 3.0 together: the FMI 3.0 Feedthrough's Int8, UInt64, Float32 and
    Float64 outputs into a second FMI 3.0 Feedthrough through ssc:Int8/UInt64/Float32/Float64
    connectors, and its Float64 output into the FMI 2.0 Feedthrough's Real input (ssc:Float64).
    Feedthrough's outputs equal its inputs; the parameter values are SSP 2.0 typed values."""
    shutil.copy(REF3 / "Feedthrough.fmu", tmp_path / "Feedthrough3.fmu")
    shutil.copy(REF / "Feedthrough.fmu", tmp_path / "Feedthrough2.fmu")
    pairs = [
        ("Int8", "Int8_output", "Int8_input"),
        ("UInt64", "UInt64_output", "UInt64_input"),
        ("Float32", "Float32_continuous_output", "Float32_continuous_input"),
        ("Float64", "Float64_continuous_output", "Float64_continuous_input"),
    ]
    conns3 = "".join(
        f'<ssd:Connector name="{o}" kind="output"><ssc:{t}/></ssd:Connector>'
        f'<ssd:Connector name="{i}" kind="input"><ssc:{t}/></ssd:Connector>'
        for t, o, i in pairs
    )
    bind = """<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
      <ssv:ParameterSet version="2.0" name="p"><ssv:Parameters>
        <ssv:Parameter name="Int8_input"><ssv:Int8 value="-100"/></ssv:Parameter>
        <ssv:Parameter name="UInt64_input"><ssv:UInt64 value="18446744073709551615"/></ssv:Parameter>
        <ssv:Parameter name="Float32_continuous_input"><ssv:Float32 value="0.1"/></ssv:Parameter>
        <ssv:Parameter name="Float64_continuous_input"><ssv:Float64 value="0.1"/></ssv:Parameter>
      </ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>"""
    elements = (
        f'<ssd:Component name="a" source="Feedthrough3.fmu"><ssd:Connectors>{conns3}</ssd:Connectors>'
        f"{bind}</ssd:Component>"
        f'<ssd:Component name="b" source="Feedthrough3.fmu"><ssd:Connectors>{conns3}</ssd:Connectors>'
        "</ssd:Component>"
        '<ssd:Component name="c" source="Feedthrough2.fmu"><ssd:Connectors>'
        '<ssd:Connector name="Float64_continuous_input" kind="input"><ssc:Float64/></ssd:Connector>'
        "</ssd:Connectors></ssd:Component>"
    )
    connections = "".join(conn(f"a.{o}", f"b.{i}") for _, o, i in pairs) + conn(
        "a.Float64_continuous_output", "c.Float64_continuous_input"
    )
    text = ssd(elements, connections).replace('version="1.0" name="sys"', 'version="2.0" name="sys"')
    (tmp_path / "mixed.ssd").write_text(text)
    res = cosim.simulate(
        tmp_path / "mixed.ssd",
        step_size=0.5,
        record=["b.Int8_output", "b.UInt64_output", "b.Float32_continuous_output", "c.Float64_continuous_output"],
    )
    assert res.status == "complete", res.message
    assert list(res["b.Int8_output"]) == [-100] * 3 and res.values.dtype["b.Int8_output"] == np.int8
    assert list(res["b.UInt64_output"]) == [2**64 - 1] * 3
    assert res.values.dtype["b.Float32_continuous_output"] == np.float32
    assert list(res["b.Float32_continuous_output"]) == [np.float32(0.1)] * 3
    assert list(res["c.Float64_continuous_output"]) == [0.1] * 3
    # an SSP 2.0 type that does not fit the FMI 3.0 variable is a mismatch by name
    with pytest.raises(SystemDescriptionError, match=r"declared Int16.*Int8"):
        bad = text.replace(
            '<ssd:Connector name="Int8_input" kind="input"><ssc:Int8/>',
            '<ssd:Connector name="Int8_input" kind="input"><ssc:Int16/>',
            1,
        )
        (tmp_path / "bad.ssd").write_text(bad)
        cosim.simulate(tmp_path / "bad.ssd", step_size=0.5)
