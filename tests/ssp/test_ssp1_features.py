"""SSP 1.0 features applied (or refused by name), on fixture FMUs, each against a
value derived by hand; SSDs written the way Dymola, OpenModelica/OMSimulator and libcosim
write them; archive safety (issue 11)."""

import os
import re
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim import Component, Connection, System, SystemDescriptionError
from cosim.system import Mapping
from support.ssd_text import _ssp, conn, gain, inline, integrator, ssd


def run(folder, text, name="s.ssd", **kw):
    (folder / name).write_text(text)
    kw.setdefault("step_size", 0.5)
    kw.setdefault("record", ["gain.y"] if 'name="gain"' in text else [])
    return cosim.simulate(folder / name, **kw)


X0 = inline({"x0": 3.0})


def test_linear_transformation_on_a_connection(folder):
    text = ssd(
        integrator(bind=X0) + gain(),
        conn("integrator.x", "gain.u", '<ssc:LinearTransformation factor="2" offset="1"/>'),
    )
    res = run(folder, text)
    assert res["gain.y"][0] == 2 * 3.0 + 1  # y = k*u + c, k = 1, c = 0


UNITS = """<ssd:Units>
  <ssc:Unit name="km"><ssc:BaseUnit m="1" factor="1000"/></ssc:Unit>
  <ssc:Unit name="m"><ssc:BaseUnit m="1"/></ssc:Unit>
  <ssc:Unit name="degC"><ssc:BaseUnit K="1" offset="273.15"/></ssc:Unit>
  <ssc:Unit name="degF"><ssc:BaseUnit K="1" factor="0.5555555555555556" offset="255.3722222222222"/></ssc:Unit>
  <ssc:Unit name="s"><ssc:BaseUnit s="1"/></ssc:Unit>
</ssd:Units>"""


@pytest.mark.parametrize("src,dst,want", [("km", "m", 3000.0), ("m", "km", 0.003), ("degC", "degF", 37.4)])
def test_units_of_connectors_are_converted(folder, src, dst, want):
    text = ssd(integrator(x_unit=src, bind=X0) + gain(u_unit=dst), conn("integrator.x", "gain.u"), units=UNITS)
    assert run(folder, text)["gain.y"][0] == pytest.approx(want, rel=1e-14)


def test_units_convert_before_the_linear_transformation_and_can_be_suppressed(folder):
    lt = '<ssc:LinearTransformation factor="2" offset="1"/>'
    text = ssd(integrator(x_unit="km", bind=X0) + gain(u_unit="m"), conn("integrator.x", "gain.u", lt), units=UNITS)
    assert run(folder, text)["gain.y"][0] == 2 * 3000.0 + 1
    text = text.replace('endConnector="u">', 'endConnector="u" suppressUnitConversion="true">')
    assert run(folder, text)["gain.y"][0] == 2 * 3.0 + 1


def test_incompatible_or_undefined_units_are_refused_by_name(folder):
    text = ssd(integrator(x_unit="km", bind=X0) + gain(u_unit="s"), conn("integrator.x", "gain.u"), units=UNITS)
    with pytest.raises(SystemDescriptionError, match=r"incompatible units 'km' \(m\^1\) and 's' \(s\^1\)"):
        run(folder, text)
    text = ssd(integrator(x_unit="furlong", bind=X0) + gain(u_unit="m"), conn("integrator.x", "gain.u"), units=UNITS)
    with pytest.raises(SystemDescriptionError, match="unit 'furlong' is not defined"):
        run(folder, text)


def test_fmu_units_are_converted_without_any_declaration(fixture_fmus):
    f = fixture_fmus["Types"]  # x_out is in km, x_in in m (the FMU's units)
    system = System(
        [Component("a", f), Component("b", f)], [Connection("a.x_out", "b.x_in")], stop_time=0.2, step_size=0.1
    )
    res = cosim.simulate(system, parameters={"a.x_in": 1.5}, record=["b.x_out"])
    assert res["b.x_out"][0] == 1500.0


def test_parameter_mapping_inline_with_a_transformation(folder):
    mapping = """<ssd:ParameterMapping><ssm:ParameterMapping version="1.0">
      <ssm:MappingEntry source="gain_factor" target="k"><ssc:LinearTransformation factor="3"/></ssm:MappingEntry>
    </ssm:ParameterMapping></ssd:ParameterMapping>"""
    text = ssd(
        integrator(bind=X0) + gain(bind=inline({"gain_factor": 2.0, "c": 0.5}, mapping)), conn("integrator.x", "gain.u")
    )
    assert run(folder, text)["gain.y"][0] == 6.0 * 3.0 + 0.5  # k = 3*2, c unmapped: by name


def test_parameter_mapping_from_an_ssm_file_with_a_prefix_on_the_system(folder):
    (folder / "values.ssv").write_text("""<?xml version="1.0"?>
<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="v">
  <ssv:Parameters>
    <ssv:Parameter name="start"><ssv:Real value="4"/></ssv:Parameter>
    <ssv:Parameter name="k"><ssv:Real value="0.5"/></ssv:Parameter>
  </ssv:Parameters></ssv:ParameterSet>""")
    (folder / "map.ssm").write_text("""<?xml version="1.0"?>
<ssm:ParameterMapping xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping"
  xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" version="1.0">
  <ssm:MappingEntry source="integrator.start" target="integrator.x0"/>
  <ssm:MappingEntry source="integrator.k" target="gain.k"/>
</ssm:ParameterMapping>""")
    binding = """<ssd:ParameterBindings><ssd:ParameterBinding source="values.ssv" prefix="integrator.">
      <ssd:ParameterMapping source="map.ssm"/></ssd:ParameterBinding></ssd:ParameterBindings>"""
    text = ssd(integrator() + gain(), conn("integrator.x", "gain.u"), system_extra=binding)
    res = run(folder, text)
    assert res["integrator.x"][0] == 4.0 and res["gain.y"][0] == 0.5 * 4.0


def test_system_bindings_override_component_bindings(folder):
    binding = inline({"integrator.x0": 5.0})
    text = ssd(integrator(bind=X0) + gain(), conn("integrator.x", "gain.u"), system_extra=binding)
    assert run(folder, text)["integrator.x"][0] == 5.0


def test_nested_system_is_flattened_with_hierarchical_names(folder):
    sub = f"""<ssd:System name="plant">
  <ssd:Connectors>
    <ssd:Connector name="out" kind="output"><ssc:Real unit="km"/></ssd:Connector>
  </ssd:Connectors>{inline({"integrator.x0": 2.0})}
  <ssd:Elements>{integrator(x_unit="km")}</ssd:Elements>
  <ssd:Connections>
    <ssd:Connection startElement="integrator" startConnector="x" endConnector="out"/>
  </ssd:Connections>
</ssd:System>"""
    text = ssd(
        sub + gain(u_unit="m"), conn("plant.out", "gain.u", '<ssc:LinearTransformation offset="1"/>'), units=UNITS
    )
    res = run(folder, text)
    assert "plant.integrator.x" in res.columns
    assert res["plant.integrator.x"][0] == 2.0  # the sub-system's binding
    assert res["gain.y"][0] == 2.0 * 1000 + 1  # km -> m, then the offset
    # the root binds the sub-system's variable by its hierarchical name
    text2 = text.replace('<ssd:System name="sys">', '<ssd:System name="sys">' + inline({"plant.integrator.x0": 7.0}))
    assert run(folder, text2, "s2.ssd")["plant.integrator.x"][0] == 7.0


def test_every_fmi_type_with_mappings_through_an_ssd(folder):
    types = """<ssd:Component name="{n}" source="Types.fmu"><ssd:Connectors>
      <ssd:Connector name="i_in" kind="input"><ssc:Integer/></ssd:Connector>
      <ssd:Connector name="b_in" kind="input"><ssc:Boolean/></ssd:Connector>
      <ssd:Connector name="s_in" kind="input"><ssc:String/></ssd:Connector>
      <ssd:Connector name="e_in" kind="input"><ssc:Enumeration name="Mode"/></ssd:Connector>
      <ssd:Connector name="i_out" kind="output"><ssc:Integer/></ssd:Connector>
      <ssd:Connector name="b_out" kind="output"><ssc:Boolean/></ssd:Connector>
      <ssd:Connector name="s_out" kind="output"><ssc:String/></ssd:Connector>
      <ssd:Connector name="e_out" kind="output"><ssc:Enumeration name="Mode"/></ssd:Connector>
    </ssd:Connectors>{b}</ssd:Component>"""
    bind = """<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
      <ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>
        <ssv:Parameter name="offset"><ssv:Integer value="4"/></ssv:Parameter>
        <ssv:Parameter name="s_in"><ssv:String value="hi"/></ssv:Parameter>
        <ssv:Parameter name="b_in"><ssv:Boolean value="true"/></ssv:Parameter>
        <ssv:Parameter name="e_in"><ssv:Enumeration value="High"/></ssv:Parameter>
      </ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>"""
    conns = (
        conn(
            "a.i_out",
            "b.i_in",
            '<ssc:IntegerMappingTransformation><ssc:MapEntry source="5" target="40"/>'
            "</ssc:IntegerMappingTransformation>",
        )
        + conn(
            "a.b_out",
            "b.b_in",
            "<ssc:BooleanMappingTransformation>"
            '<ssc:MapEntry source="false" target="false"/>'
            '<ssc:MapEntry source="true" target="true"/></ssc:BooleanMappingTransformation>',
        )
        + conn("a.s_out", "b.s_in")
        + conn(
            "a.e_out",
            "b.e_in",
            '<ssc:EnumerationMappingTransformation><ssc:MapEntry source="Off" '
            'target="Low"/></ssc:EnumerationMappingTransformation>',
        )
    )
    text = ssd(types.format(n="a", b=bind) + types.format(n="b", b=""), conns)
    res = run(folder, text, record=["b.i_out", "b.b_out", "b.s_out", "b.e_out"])
    row = res.values[0]
    # a: i_out = 0 + 1 + 4 = 5 -> 40; b_out = not true = false; s_out = "hi!"; e_out = (2 + 1) % 3 = 0 (Off) -> Low
    assert (row["a.i_out"], row["b.i_out"]) == (5, 40 + 1)
    assert (row["a.b_out"], row["b.b_out"]) == (False, True)
    assert (row["a.s_out"], row["b.s_out"]) == ("hi!", "hi!!")
    assert (row["a.e_out"], row["b.e_out"]) == (0, (1 + 1) % 3)
    assert res.values.dtype["a.i_out"] == np.int32 and res.values.dtype["a.b_out"] == np.bool_
    assert res.values.dtype["a.s_out"] == np.dtype(object)
    csv = folder / "out.csv"
    res.to_csv(csv)
    head, first = csv.read_text().splitlines()[:2]
    cells = dict(zip([h.strip('"') for h in head.split(",")], first.split(",")))
    assert (cells["a.i_out"], cells["a.b_out"], cells["a.s_out"], cells["a.e_out"]) == ("5", "False", "hi!", "0")


def test_resolved_transforms_are_typed_records_and_give_the_rows_by_hand(fixture_fmus):
    """Issue 28, item 4: a resolved connection's op is a ResolvedLinear(factor, offset) or a
    ResolvedMapping(table), not a tuple read by position; the exchange applies them exactly."""
    from cosim.system import Linear, ResolvedLinear, ResolvedMapping, check

    f = fixture_fmus
    system = System(
        [
            Component("i", f["Integrator"], {"x0": 3.0}),
            Component("g", f["Gain"], {"k": 1.5, "c": 0.25}),
            Component("a", f["Types"], {"offset": 4}),
            Component("b", f["Types"]),
        ],
        [
            Connection("g.y", "i.u", Linear(0.1, -0.3)),
            Connection("i.x", "g.u", Linear(2.0, 1.0)),
            Connection("a.i_out", "b.i_in", Mapping("Integer", ((5, 40), (6, 7)))),
            Connection("a.b_out", "b.b_in", Mapping("Boolean", ((False, True), (True, False)))),
        ],
        stop_time=0.2,
        step_size=0.1,
    )
    ops = check(system).transforms
    assert ops == {
        ("i", "u"): ResolvedLinear(0.1, -0.3),
        ("g", "u"): ResolvedLinear(2.0, 1.0),
        ("b", "i_in"): ResolvedMapping({5: 40, 6: 7}),
        ("b", "b_in"): ResolvedMapping({0.0: 1.0, 1.0: 0.0}),
    }
    assert all(type(op) in (ResolvedLinear, ResolvedMapping) for op in ops.values())
    with pytest.raises(AttributeError):
        ops[("i", "u")].factor = 2.0  # frozen
    res = cosim.simulate(system, record=["g.u", "i.u", "b.i_in", "b.i_out", "b.b_in", "b.b_out"])
    row0, row1 = res.values[0], res.values[1]
    # g.u = 2*3 + 1 = 7; g.y = 1.5*7 + 0.25 = 10.75; i.u = 0.1*10.75 - 0.3; x1 = x0 + h*u
    assert (row0["g.u"], row0["g.y"], row0["i.u"]) == (7.0, 10.75, 0.1 * 10.75 - 0.3)
    assert row1["i.x"] == 3.0 + 0.1 * (0.1 * 10.75 - 0.3)
    # a.i_out = 0 + 1 + 4 = 5 -> 40, b.i_out = 40 + 1; a.b_out = not false = true -> false, b.b_out = true
    assert (row0["a.i_out"], row0["b.i_in"], row0["b.i_out"]) == (5, 40, 41)
    assert (row0["a.b_out"], row0["b.b_in"], row0["b.b_out"]) == (True, False, True)


def test_a_value_missing_from_a_mapping_is_a_cosim_error(fixture_fmus):
    f = fixture_fmus["Types"]
    system = System(
        [Component("a", f), Component("b", f)],
        [Connection("a.i_out", "b.i_in", Mapping("Integer", ((7, 1),)))],
        stop_time=0.2,
        step_size=0.1,
    )
    with pytest.raises(cosim.CosimError, match=r"a.i_out -> b.i_in: value 1 is not in its Integer mapping"):
        cosim.simulate(system)


@pytest.mark.parametrize(
    "value,words",
    [(2**31, "does not fit 32 bits"), ("Medium", "does not fit the Enumeration"), (7, "no item of the enumeration")],
)
def test_values_outside_a_type_are_refused_by_name(fixture_fmus, value, words):
    f = fixture_fmus["Types"]
    key = "a.offset" if value == 2**31 else "a.e_in"
    with pytest.raises(SystemDescriptionError, match=words):
        cosim.simulate(System([Component("a", f)], stop_time=0.2, step_size=0.1), parameters={key: value})


def test_comments_and_processing_instructions_anywhere(folder):
    text = ssd(
        integrator(bind=X0).replace('<ssd:Connector name="u"', '<!-- a comment --><?pi x?><ssd:Connector name="u"')
        + gain(),
        conn("integrator.x", "gain.u"),
    )
    text = text.replace("<ssd:Connectors>", "<ssd:Connectors><!-- first -->", 1)
    assert run(folder, text)["gain.y"][0] == 3.0


def test_unused_connector_naming_no_variable_is_a_warning(folder):
    extra = '<ssd:Connector name="protected_thing" kind="output"><ssc:Real/></ssd:Connector>'
    text = ssd(integrator(bind=X0, extra=extra) + gain(), conn("integrator.x", "gain.u"))
    with pytest.warns(UserWarning, match="protected_thing"):
        res = run(folder, text)
    assert res["gain.y"][0] == 3.0


def test_libcosim_and_omsimulator_step_annotations(folder):
    osp = """<ssd:DefaultExperiment startTime="0" stopTime="1"><ssd:Annotations>
      <ssc:Annotation type="com.opensimulationplatform"><osp:Algorithm>
        <osp:FixedStepAlgorithm baseStepSize="0.25"/></osp:Algorithm></ssc:Annotation>
    </ssd:Annotations></ssd:DefaultExperiment>"""
    text = ssd(integrator(bind=X0) + gain(), conn("integrator.x", "gain.u"), experiment=osp)
    (folder / "osp.ssd").write_text(text)
    assert cosim.load_system(folder / "osp.ssd").step_size == 0.25
    oms = """<ssd:Annotations><ssc:Annotation type="org.openmodelica">
      <oms:Annotations xmlns:oms="https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd">
        <oms:SimulationInformation><oms:FixedStepMaster description="oms-ma" stepSize="0.125"/>
        </oms:SimulationInformation></oms:Annotations></ssc:Annotation></ssd:Annotations>"""
    text = ssd(integrator(bind=X0) + gain(), conn("integrator.x", "gain.u"), system_tail=oms)
    (folder / "oms.ssd").write_text(text)
    system = cosim.load_system(folder / "oms.ssd")
    assert system.step_size == 0.125
    res = cosim.simulate(system)
    assert res.settings["step_size"] == 0.125


def test_written_ssp_carries_the_libcosim_step(fixture_fmus, tmp_path):
    system = System([Component("integrator", fixture_fmus["Integrator"], {"x0": 1.0})], stop_time=1.0, step_size=0.05)
    path = cosim.save_ssp(system, tmp_path / "w.ssp")
    with zipfile.ZipFile(path) as z:
        xml = z.read("SystemStructure.ssd").decode()
    assert 'type="com.opensimulationplatform"' in xml and 'baseStepSize="0.05"' in xml
    assert cosim.load_system(path).step_size == 0.05


def test_written_parameter_sets_are_named_per_component_or_all_alike(fixture_fmus, tmp_path):
    """ecos applies one parameter set by name (--parameterSet): parameter_set= names them all."""
    system = System(
        [Component("a", fixture_fmus["Gain"], {"k": 2.0}), Component("b", fixture_fmus["Gain"], {"k": 3.0})],
        stop_time=1.0,
        step_size=0.5,
    )
    for kwargs, names in (({}, ["a", "b"]), ({"parameter_set": "case"}, ["case", "case"])):
        path = cosim.save_ssp(system, tmp_path / "p.ssp", **kwargs)
        with zipfile.ZipFile(path) as z:
            xml = z.read("SystemStructure.ssd").decode()
        assert re.findall(r'<ssv:ParameterSet version="1.0" name="(\w+)"', xml) == names
        assert [c.parameters for c in cosim.load_system(path).components] == [{"k": 2.0}, {"k": 3.0}]


def test_bad_ssv_and_step_are_one_line_errors_naming_the_file(folder):
    (folder / "bad.ssv").write_text("<ssv:ParameterSet")
    bind = '<ssd:ParameterBindings><ssd:ParameterBinding source="bad.ssv"/></ssd:ParameterBindings>'
    with pytest.raises(SystemDescriptionError, match=r"s.ssd: bad.ssv: is not well-formed XML"):
        run(folder, ssd(integrator(bind=bind), ""))
    osp = (
        '<ssd:DefaultExperiment><ssd:Annotations><ssc:Annotation type="com.opensimulationplatform"><osp:Algorithm>'
        '<osp:FixedStepAlgorithm baseStepSize="fast"/></osp:Algorithm></ssc:Annotation></ssd:Annotations>'
        "</ssd:DefaultExperiment>"
    )
    with pytest.raises(SystemDescriptionError, match="step size 'fast' is not a number"):
        run(folder, ssd(integrator(bind=X0), "", experiment=osp), "t.ssd")


def test_unsupported_elements_are_refused_by_name(folder):
    text = ssd(integrator(bind=X0) + '<ssd:SignalDictionaryReference name="bus" dictionary="d"/>')
    with pytest.raises(SystemDescriptionError, match=r"sys/bus: signal dictionaries are not supported"):
        run(folder, text)
    text = ssd(
        integrator(bind=X0).replace(
            'source="Integrator.fmu"', 'source="Integrator.fmu" type="application/x-ssp-package"'
        )
    )
    with pytest.raises(SystemDescriptionError, match=r"sys/integrator: component type 'application/x-ssp-package'"):
        run(folder, text, "u.ssd")


# -- archives and sources -------------------------------------------------------------


@pytest.mark.parametrize(
    "source,words",
    [
        ("http://example.com/x.fmu", "is not a file (URI scheme 'http')"),
        ("file://elsewhere/x.fmu", "names the host 'elsewhere'"),
        ("../Missing.fmu", "file '../Missing.fmu' does not exist"),
    ],
)
def test_ssd_sources_that_name_no_local_file_are_refused(folder, source, words):
    """Issue 19 item 7: an .ssd on disk may name files above it (tests/ssp/test_ssp2_files.py); other
    URI schemes, other hosts and missing files are one-line errors naming the source."""
    inner = folder / "inner"
    inner.mkdir()
    text = ssd(integrator(bind=X0, source=source))
    (inner / "s.ssd").write_text(text)
    with pytest.raises(SystemDescriptionError) as info:
        cosim.simulate(inner / "s.ssd", step_size=0.5)
    assert words in str(info.value) and "s.ssd: sys/integrator" in str(info.value)


def _temp_folders():
    return {p for p in os.listdir(tempfile.gettempdir()) if p.startswith(("cosim_ssp_", "cosim_fmu_"))}


def test_archive_extracts_only_what_it_uses_and_refuses_escapes(fixture_fmus, tmp_path, monkeypatch):
    private = tmp_path / "tmp"  # a private temp folder: no neighbour's files
    private.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(private))
    fmu = fixture_fmus["Integrator"].read_bytes()
    text = ssd(integrator(bind=X0, source="resources/Integrator.fmu"))
    before = _temp_folders()
    big = tmp_path / "big.ssp"
    with zipfile.ZipFile(big, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", text)
        z.writestr("resources/Integrator.fmu", fmu)
        z.writestr("resources/unused.bin", b"\0" * (64 * 1024 * 1024))  # 64 MB, compresses to ~64 KB
    system = cosim.load_system(big)
    extracted = sum(f.stat().st_size for f in Path(system.components[0].fmu).parent.rglob("*") if f.is_file())
    assert extracted == len(fmu)
    assert cosim.simulate(system, step_size=0.5, record=["integrator.x"])["integrator.x"][0] == 3.0
    system.close()
    for source, words in (("../Integrator.fmu", "leaves the archive"), ("resources/missing.fmu", "is not in")):
        bad = _ssp(
            tmp_path / "bad.ssp",
            {"SystemStructure.ssd": ssd(integrator(bind=X0, source=source)), "resources/Integrator.fmu": fmu},
        )
        with pytest.raises(SystemDescriptionError, match=words):
            cosim.load_system(bad)
    link = _ssp(
        tmp_path / "link.ssp", {"SystemStructure.ssd": text}, links=[("resources/Integrator.fmu", "/etc/passwd")]
    )
    with pytest.raises(SystemDescriptionError, match="is a symbolic link"):
        cosim.load_system(link)
    with pytest.raises(SystemDescriptionError, match="max_extract_bytes= raises it"):
        cosim.load_system(big, max_extract_bytes=1000)
    assert _temp_folders() == before  # nothing left behind


# -- SSDs the way other tools write them -------------------------------------------------

DYMOLA = """<?xml version="1.0" encoding="UTF-8"?>
<!-- exported by Dymola -->
<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
  xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
  version="1.0" name="Loop" generationTool="Dymola Version 2024x" generationDateAndTime="2024-01-01T00:00:00Z">
  <ssd:System name="Loop" description="from Dymola">
    <ssd:Elements>
      <ssd:Component name="integrator" type="application/x-fmu-sharedlibrary" source="resources/Integrator.fmu"
                     implementation="CoSimulation">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"><ssc:Real unit="m"/><ssd:ConnectorGeometry x="0"
            y="0.5"/></ssd:Connector>
          <ssd:Connector name="x" kind="output"><ssc:Real unit="km"/><ssd:ConnectorGeometry x="1"
            y="0.5"/></ssd:Connector>
          <ssd:Connector name="der(x)" kind="output"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="x0" kind="parameter"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ElementGeometry x1="-10" y1="-10" x2="10" y2="10"/>
        <ssd:ParameterBindings><ssd:ParameterBinding source="resources/integrator.ssv"/></ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="gain" type="application/x-fmu-sharedlibrary" source="resources/Gain.fmu"
          implementation="CoSimulation">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"><ssc:Real unit="m"/></ssd:Connector>
          <ssd:Connector name="y" kind="output"><ssc:Real unit="m"/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ElementGeometry x1="20" y1="-10" x2="40" y2="10"/>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="integrator" startConnector="x" endElement="gain" endConnector="u">
        <ssd:ConnectionGeometry pointsX="10 20" pointsY="0 0"/>
      </ssd:Connection>
    </ssd:Connections>
  </ssd:System>
  <ssd:Units>
    <ssc:Unit name="m"><ssc:BaseUnit m="1"/></ssc:Unit>
    <ssc:Unit name="km"><ssc:BaseUnit m="1" factor="1000"/></ssc:Unit>
  </ssd:Units>
  <ssd:DefaultExperiment startTime="0" stopTime="1"/>
</ssd:SystemStructureDescription>
"""

SSV = """<?xml version="1.0" encoding="UTF-8"?>
<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="p">
  <ssv:Parameters><ssv:Parameter name="x0"><ssv:Real value="2"/></ssv:Parameter></ssv:Parameters>
</ssv:ParameterSet>
"""


def _archive(path, fixture_fmus, ssd_text, extra=None):
    entries = {
        "SystemStructure.ssd": ssd_text,
        "resources/Integrator.fmu": fixture_fmus["Integrator"].read_bytes(),
        "resources/Gain.fmu": fixture_fmus["Gain"].read_bytes(),
        **(extra or {}),
    }
    return _ssp(path, entries)


def test_dymola_style_ssp(fixture_fmus, tmp_path):
    path = _archive(tmp_path / "dymola.ssp", fixture_fmus, DYMOLA, {"resources/integrator.ssv": SSV})
    with pytest.warns(UserWarning, match=r"der\(x\)"):  # a connector naming no FMU variable
        res = cosim.simulate(path, step_size=0.5, record=["gain.y"])
    assert res["gain.y"][0] == 2000.0  # 2 km into an input in m


OMSIMULATOR = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
  xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
  xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping"
  xmlns:ssb="http://ssp-standard.org/SSP1/SystemStructureSignalDictionary"
  xmlns:oms="https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
  name="model" version="1.0">
  <ssd:System name="root">
    <ssd:Elements>
      <ssd:System name="wc">
        <ssd:Connectors>
          <ssd:Connector name="y" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="parameters"><ssv:Parameters>
            <ssv:Parameter name="integrator.x0"><ssv:Real value="1.5"/></ssv:Parameter>
            <ssv:Parameter name="gain.k"><ssv:Real value="4"/></ssv:Parameter>
          </ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
        <ssd:Elements>
          <ssd:Component name="integrator" type="application/x-fmu-sharedlibrary"
              source="resources/0001_integrator.fmu">
            <ssd:Connectors>
              <ssd:Connector name="u" kind="input"><ssc:Real/><ssd:ConnectorGeometry x="0" y="0.5"/></ssd:Connector>
              <ssd:Connector name="x" kind="output"><ssc:Real/><ssd:ConnectorGeometry x="1" y="0.5"/></ssd:Connector>
            </ssd:Connectors>
          </ssd:Component>
          <ssd:Component name="gain" type="application/x-fmu-sharedlibrary" source="resources/0002_gain.fmu">
            <ssd:Connectors>
              <ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>
              <ssd:Connector name="y" kind="output"><ssc:Real/></ssd:Connector>
            </ssd:Connectors>
          </ssd:Component>
        </ssd:Elements>
        <ssd:Connections>
          <ssd:Connection startElement="integrator" startConnector="x" endElement="gain" endConnector="u"/>
          <ssd:Connection startElement="gain" startConnector="y" endConnector="y"/>
        </ssd:Connections>
        <ssd:Annotations><ssc:Annotation type="org.openmodelica"><oms:Annotations>
          <oms:SimulationInformation><oms:FixedStepMaster description="oms-ma"
              stepSize="0.25"/></oms:SimulationInformation>
        </oms:Annotations></ssc:Annotation></ssd:Annotations>
      </ssd:System>
      <ssd:Component name="sink" type="application/x-fmu-sharedlibrary" source="resources/0002_gain.fmu">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="y" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="wc" startConnector="y" endElement="sink" endConnector="u">
        <ssc:LinearTransformation factor="0.5"/>
      </ssd:Connection>
    </ssd:Connections>
    <ssd:Annotations><ssc:Annotation type="org.openmodelica"><oms:Annotations>
      <oms:SimulationInformation><oms:FixedStepMaster description="oms-ma" stepSize="0.25"/></oms:SimulationInformation>
    </oms:Annotations></ssc:Annotation></ssd:Annotations>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0" stopTime="1">
    <ssd:Annotations><ssc:Annotation type="org.openmodelica"><oms:Annotations>
      <oms:SimulationInformation resultFile="model_res.mat" loggingInterval="0" bufferSize="10"
          signalFilter="resources/signalFilter.xml"/>
    </oms:Annotations></ssc:Annotation></ssd:Annotations>
  </ssd:DefaultExperiment>
</ssd:SystemStructureDescription>
"""


def test_omsimulator_style_ssp_with_a_nested_system(fixture_fmus, tmp_path):
    path = _ssp(
        tmp_path / "oms.ssp",
        {
            "SystemStructure.ssd": OMSIMULATOR,
            "resources/0001_integrator.fmu": fixture_fmus["Integrator"].read_bytes(),
            "resources/0002_gain.fmu": fixture_fmus["Gain"].read_bytes(),
        },
    )
    system = cosim.load_system(path)
    assert system.step_size == 0.25
    assert [c.name for c in system.components] == ["wc.integrator", "wc.gain", "sink"]
    res = cosim.simulate(system, record=["sink.y"])
    assert res["wc.gain.y"][0] == 4 * 1.5  # the nested system's bindings
    assert res["sink.y"][0] == 0.5 * 4 * 1.5  # through the system connector


LIBCOSIM = """<?xml version="1.0" encoding="utf-8" ?>
<ssd:SystemStructureDescription name="osp-demo" version="1.0"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
    xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations">
    <ssd:System name="osp-demo" description="libcosim test system">
        <ssd:Elements>
            <ssd:Component name="integrator" source="resources/Integrator.fmu">
                <ssd:Connectors>
                    <ssd:Connector name="x" kind="output"><ssc:Real/></ssd:Connector>
                    <ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>
                </ssd:Connectors>
                <ssd:ParameterBindings>
                    <ssd:ParameterBinding source="resources/params.ssv"/>
                </ssd:ParameterBindings>
                <ssd:Annotations>
                    <ssc:Annotation type="com.opensimulationplatform"><osp:StepSizeHint value="0.1"/></ssc:Annotation>
                </ssd:Annotations>
            </ssd:Component>
            <ssd:Component name="gain" source="resources/Gain.fmu">
                <ssd:Connectors>
                    <ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>
                    <ssd:Connector name="y" kind="output"><ssc:Real/></ssd:Connector>
                </ssd:Connectors>
            </ssd:Component>
        </ssd:Elements>
        <ssd:Connections>
            <ssd:Connection startElement="integrator" startConnector="x" endElement="gain" endConnector="u">
                <ssc:LinearTransformation offset="50" factor="1.3"/>
            </ssd:Connection>
        </ssd:Connections>
    </ssd:System>
    <ssd:DefaultExperiment startTime="0.0" stopTime="1.0">
        <ssd:Annotations>
            <ssc:Annotation type="com.opensimulationplatform">
                <osp:Algorithm><osp:FixedStepAlgorithm baseStepSize="0.2"/></osp:Algorithm>
            </ssc:Annotation>
        </ssd:Annotations>
    </ssd:DefaultExperiment>
</ssd:SystemStructureDescription>
"""


def test_libcosim_style_ssp(fixture_fmus, tmp_path):
    path = _archive(tmp_path / "osp.ssp", fixture_fmus, LIBCOSIM, {"resources/params.ssv": SSV})
    with pytest.warns(UserWarning, match="StepSizeHint|annotation"):
        system = cosim.load_system(path)
    assert system.step_size == 0.2
    res = cosim.simulate(system, record=["gain.y"])
    assert res.settings["step_size"] == 0.2 and len(res) == 6
    assert res["gain.y"][0] == 1.3 * 2.0 + 50


def test_parameter_values_with_units_are_converted(folder):
    bind = """<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
      <ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>
        <ssv:Parameter name="x0"><ssv:Real value="2" unit="km"/></ssv:Parameter>
      </ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>"""
    extra = '<ssd:Connector name="x0" kind="parameter"><ssc:Real unit="m"/></ssd:Connector>'
    text = ssd(integrator(bind=bind, extra=extra) + gain(), conn("integrator.x", "gain.u"), units=UNITS)
    assert run(folder, text)["integrator.x"][0] == 2000.0


def test_an_fmu_whose_binary_cannot_load_is_a_cosim_error(fixture_fmus, tmp_path):
    import fmpy

    broken = tmp_path / "Broken.fmu"
    with zipfile.ZipFile(fixture_fmus["Gain"]) as src, zipfile.ZipFile(broken, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            binary = info.filename.startswith(f"binaries/{fmpy.platform}/")
            dst.writestr(info, b"not a shared library" if binary else data)
    with pytest.raises(cosim.CosimError) as info:
        cosim.simulate(System([Component("b", broken)], stop_time=0.1, step_size=0.1))
    e = info.value
    assert e.function == "load" and fmpy.platform in str(e) and "Broken.fmu" in str(e)
    assert Path(os.getcwd()).is_dir()  # fmpy's chdir into the removed folder is undone
