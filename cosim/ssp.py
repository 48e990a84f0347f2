"""SSP 1.0 system descriptions: read an ``.ssp`` archive or an ``.ssd`` file, write ``.ssp``.

Read: components, typed connectors, connections, parameter bindings (inline
``ssv:ParameterSet`` and ``.ssv`` files) and the DefaultExperiment; the communication
step, which SSP 1.0 has no attribute for, travels in an annotation of type
``org.cstr-cosim.experiment``. Written SSDs validate against the SSP 1.0 schema that
fmpy ships, type every connector and run in ``fmpy.ssp.simulation.simulate_ssp`` too.
"""
import io
import os
import shutil
import tempfile
import weakref
import zipfile
from pathlib import Path

from lxml import etree

from .errors import SystemDescriptionError
from .system import Component, Connection, System

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}
EXPERIMENT_ANNOTATION = "org.cstr-cosim.experiment"
EXPERIMENT_NS = "urn:cstr-cosim:experiment"
SSP_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def _schema_dir():
    import fmpy.ssp
    return Path(fmpy.ssp.__file__).parent / "schema"


def _validate(root, schema, where):
    xsd = etree.XMLSchema(file=str(_schema_dir() / schema))
    if not xsd.validate(root):
        errors = "; ".join(f"line {e.line}: {e.message}" for e in xsd.error_log)
        raise SystemDescriptionError(where, f"does not validate against the SSP 1.0 schema: {errors}")


def _q(prefix, tag):
    return f"{{{NS[prefix]}}}{tag}"


def _parse_parameter_set(node, where):
    values = {}
    for p in node.findall("ssv:Parameters/ssv:Parameter", NS):
        name = p.get("name")
        for typ in ("Real", "Integer", "Boolean", "String", "Enumeration"):
            v = p.find(f"ssv:{typ}", NS)
            if v is not None:
                values[name] = _typed(typ, v.get("value"), f"{where}, parameter {name!r}")
                break
        else:
            raise SystemDescriptionError(f"{where}, parameter {name!r}", "has no supported value type")
    return values


def _typed(typ, text, where):
    try:
        if typ == "Real":
            return float(text)
        if typ in ("Integer", "Enumeration"):
            return int(text)
        if typ == "Boolean":
            return text in ("true", "1")
        return text
    except (TypeError, ValueError):
        raise SystemDescriptionError(where, f"value {text!r} is not a valid {typ}") from None


def _read_bindings(element, base, where):
    values = {}
    for b in element.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        prefix = b.get("prefix") or ""
        sets = []
        source = b.get("source")
        if source is not None:
            path = base / source
            if not path.is_file():
                raise SystemDescriptionError(f"{where}, parameter binding", f"file {source!r} does not exist")
            root = etree.parse(str(path)).getroot()
            _validate(root, "SystemStructureParameterValues.xsd", str(source))
            sets.append((root, source))
        for s in b.findall("ssd:ParameterValues/ssv:ParameterSet", NS):
            sets.append((s, "inline ParameterSet"))
        for node, label in sets:
            for name, value in _parse_parameter_set(node, f"{where}, {label}").items():
                values[prefix + name] = value
    return values


def load_system(path):
    """Read an ``.ssp`` archive or an ``.ssd`` file into a :class:`System`.

    An ``.ssp`` is extracted into a temporary folder owned by the returned System
    (removed by ``System.close()``, at the end of ``simulate`` when it was given a path,
    or when the object is garbage-collected).
    """
    path = Path(path)
    if not path.is_file():
        raise SystemDescriptionError(f"system description {str(path)!r}", "does not exist")
    cleanup = None
    if path.suffix.lower() == ".ssp":
        tmp = tempfile.mkdtemp(prefix="cosim_ssp_")
        try:
            with zipfile.ZipFile(path) as z:
                z.extractall(tmp)
        except zipfile.BadZipFile:
            shutil.rmtree(tmp, ignore_errors=True)
            raise SystemDescriptionError(f"{path.name}", "is not a zip archive (.ssp)") from None
        ssd = Path(tmp) / "SystemStructure.ssd"
        if not ssd.is_file():
            shutil.rmtree(tmp, ignore_errors=True)
            raise SystemDescriptionError(path.name, "has no SystemStructure.ssd")
        cleanup = tmp
    elif path.suffix.lower() == ".ssd":
        ssd = path
    else:
        raise SystemDescriptionError(str(path), "is neither an .ssp archive nor an .ssd file")
    try:
        system = _read_ssd(ssd, path.name)
    except BaseException:
        if cleanup:
            shutil.rmtree(cleanup, ignore_errors=True)
        raise
    if cleanup:
        finalizer = weakref.finalize(system, shutil.rmtree, cleanup, True)
        system._cleanup = finalizer
    system.source = path
    return system


def _read_ssd(ssd, label):
    base = ssd.parent
    try:
        root = etree.parse(str(ssd)).getroot()
    except etree.XMLSyntaxError as exc:
        raise SystemDescriptionError(label, f"SystemStructure.ssd is not well-formed XML: {exc}") from None
    _validate(root, "SystemStructureDescription.xsd", label)
    node = root.find("ssd:System", NS)
    name = node.get("name")
    if node.find("ssd:Elements/ssd:System", NS) is not None:
        raise SystemDescriptionError(f"system {name!r}", "nested systems are not supported",
                                     "flatten them into one system of components")
    components = []
    for c in node.findall("ssd:Elements/ssd:Component", NS):
        cname = c.get("name")
        where = f"component {cname!r}"
        typ = c.get("type", "application/x-fmu-sharedlibrary")
        if typ != "application/x-fmu-sharedlibrary":
            raise SystemDescriptionError(where, f"type {typ!r} is not supported", "FMUs only")
        params = _read_bindings(c, base, where)
        comp = Component(cname, base / c.get("source"), params)
        for k in c.findall("ssd:Connectors/ssd:Connector", NS):
            types = [t.tag.split("}")[1] for t in k if t.tag.split("}")[1] in SSP_TYPES]
            comp.connectors[k.get("name")] = (k.get("kind"), types[0] if types else None)
        components.append(comp)
    by_name = {c.name: c for c in components}
    for path, value in _read_bindings(node, base, f"system {name!r}").items():
        cname, _, var = path.partition(".")
        if cname not in by_name or not var:
            raise SystemDescriptionError(f"system {name!r}, parameter {path!r}",
                                         "names no component's variable",
                                         "system-level names are 'component.variable'")
        by_name[cname].parameters[var] = value
    connections = []
    for k in node.findall("ssd:Connections/ssd:Connection", NS):
        a, b = k.get("startElement"), k.get("endElement")
        if a is None or b is None:
            raise SystemDescriptionError(f"connection {k.get('startConnector')} -> {k.get('endConnector')}",
                                         "connects a system connector, which is not supported",
                                         "connect component connectors")
        for el, conn in ((a, k.get("startConnector")), (b, k.get("endConnector"))):
            if el not in by_name:
                raise SystemDescriptionError(f"connection {a}.{k.get('startConnector')} -> "
                                             f"{b}.{k.get('endConnector')}", f"unknown component {el!r}")
            if conn not in by_name[el].connectors:
                raise SystemDescriptionError(f"connection {a}.{k.get('startConnector')} -> "
                                             f"{b}.{k.get('endConnector')}",
                                             f"component {el!r} declares no connector {conn!r}")
        connections.append(Connection(f"{a}.{k.get('startConnector')}", f"{b}.{k.get('endConnector')}"))
    system = System(components, connections, name=name)
    de = root.find("ssd:DefaultExperiment", NS)
    if de is not None:
        if de.get("startTime") is not None:
            system.start_time = float(de.get("startTime"))
        if de.get("stopTime") is not None:
            system.stop_time = float(de.get("stopTime"))
        for ann in de.findall("ssd:Annotations/ssc:Annotation", NS):
            if ann.get("type") == EXPERIMENT_ANNOTATION:
                exp = ann.find(f"{{{EXPERIMENT_NS}}}Experiment")
                if exp is not None and exp.get("stepSize") is not None:
                    system.step_size = float(exp.get("stepSize"))
    return system


def _value_node(parent, value):
    if isinstance(value, bool):
        etree.SubElement(parent, _q("ssv", "Boolean"), value="true" if value else "false")
    elif isinstance(value, int):
        etree.SubElement(parent, _q("ssv", "Integer"), value=str(value))
    elif isinstance(value, float):
        etree.SubElement(parent, _q("ssv", "Real"), value=repr(value))
    else:
        etree.SubElement(parent, _q("ssv", "String"), value=str(value))


def ssd_xml(system):
    """The SystemStructure.ssd of a system whose FMUs are stored as ``resources/<file>``."""
    from fmpy import read_model_description
    root = etree.Element(_q("ssd", "SystemStructureDescription"), nsmap=NS, version="1.0",
                         name=system.name)
    node = etree.SubElement(root, _q("ssd", "System"), name=system.name)
    elements = etree.SubElement(node, _q("ssd", "Elements"))
    ins = {}
    outs = {}
    for conn in system.connections:
        a, _, o = conn.start.partition(".")
        b, _, i = conn.end.partition(".")
        outs.setdefault(a, []).append(o)
        ins.setdefault(b, []).append(i)
    for c in system.components:
        md = read_model_description(str(c.fmu))
        variables = {v.name: v for v in md.modelVariables}
        el = etree.SubElement(elements, _q("ssd", "Component"), name=c.name,
                              type="application/x-fmu-sharedlibrary",
                              source=f"resources/{Path(c.fmu).name}")
        connectors = []
        for kind, names in (("input", ins.get(c.name, [])), ("output", outs.get(c.name, [])),
                            ("parameter", list(c.parameters))):
            for n in dict.fromkeys(names):
                if n not in variables:
                    raise SystemDescriptionError(f"component {c.name!r}", f"{Path(c.fmu).name} has "
                                                 f"no variable {n!r}")
                if kind == "parameter" and variables[n].causality == "input":
                    continue          # an input start value: no parameter connector for it
                connectors.append((n, kind, variables[n].type))
        if connectors:
            cs = etree.SubElement(el, _q("ssd", "Connectors"))
            for n, kind, typ in connectors:
                k = etree.SubElement(cs, _q("ssd", "Connector"), name=n, kind=kind)
                etree.SubElement(k, _q("ssc", typ if typ != "Enumeration" else "Integer"))
        if c.parameters:
            pbs = etree.SubElement(el, _q("ssd", "ParameterBindings"))
            pb = etree.SubElement(pbs, _q("ssd", "ParameterBinding"))
            pv = etree.SubElement(pb, _q("ssd", "ParameterValues"))
            ps = etree.SubElement(pv, _q("ssv", "ParameterSet"), version="1.0", name=f"{c.name}")
            params = etree.SubElement(ps, _q("ssv", "Parameters"))
            for n, value in c.parameters.items():
                p = etree.SubElement(params, _q("ssv", "Parameter"), name=n)
                if variables[n].type == "Real":
                    value = float(value)
                elif variables[n].type in ("Integer", "Enumeration"):
                    value = int(value)
                _value_node(p, value)
    if system.connections:
        cons = etree.SubElement(node, _q("ssd", "Connections"))
        for conn in system.connections:
            a, _, o = conn.start.partition(".")
            b, _, i = conn.end.partition(".")
            etree.SubElement(cons, _q("ssd", "Connection"), startElement=a, startConnector=o,
                             endElement=b, endConnector=i)
    attrs = {"startTime": repr(float(system.start_time))}
    if system.stop_time is not None:
        attrs["stopTime"] = repr(float(system.stop_time))
    de = etree.SubElement(root, _q("ssd", "DefaultExperiment"), **attrs)
    if system.step_size is not None:
        anns = etree.SubElement(de, _q("ssd", "Annotations"))
        ann = etree.SubElement(anns, _q("ssc", "Annotation"), type=EXPERIMENT_ANNOTATION)
        etree.SubElement(ann, f"{{{EXPERIMENT_NS}}}Experiment", nsmap={"cc": EXPERIMENT_NS},
                         stepSize=repr(float(system.step_size)))
    _validate(root, "SystemStructureDescription.xsd", f"SSD of system {system.name!r}")
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def save_ssp(system, path):
    """Write ``system`` as a self-contained, reproducible ``.ssp`` archive (atomically)."""
    path = Path(path)
    ssd = ssd_xml(system)
    entries = {"SystemStructure.ssd": ssd}
    for c in system.components:
        entries[f"resources/{Path(c.fmu).name}"] = Path(c.fmu).read_bytes()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name in ["SystemStructure.ssd"] + sorted(n for n in entries if n != "SystemStructure.ssd"):
            info = zipfile.ZipInfo(name, date_time=ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, entries[name])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)
    return path
