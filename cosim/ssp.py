"""SSP 1.0 and 2.0 system descriptions: read an ``.ssp`` archive or an ``.ssd`` file, write ``.ssp``.

Read: components, typed connectors, connections, parameter bindings (inline
``ssv:ParameterSet`` and ``.ssv`` files) and the DefaultExperiment; the communication
step, which SSP has no attribute for, travels in an annotation of type
``org.cstr-cosim.experiment``. SSP 2.0 files (same namespaces, ``version="2.0"``) validate
against the SSP 2.0 XSDs bundled in ``schema/ssp-2.0``; their types that map onto FMI 2.0
apply, their type names are kept as written, and what SSP 2.0 adds that cannot be applied
(clocks, arrays, structural parameters, components without source) is refused by name. An
SSD without components is run by :mod:`cosim.no_fmu`. Written SSDs are SSP 1.0 unless
``version="2.0"`` is asked for; they validate against the schema of their version, type
every connector and run in ``fmpy.ssp.simulation.simulate_ssp`` too.
"""

import decimal
import os
import urllib.parse
import warnings
import weakref
from pathlib import Path

from lxml import etree

from . import files
from .arguments import check_path
from .errors import SystemDescriptionError
from .files import remove_temporary_folder, temporary_folder
from .fmitypes import FLOAT_TYPES, RANGES
from .no_fmu import SystemConnectors
from .single_fmu import load_fmu
from .system import IMPLEMENTATIONS, SI_BASE, Component, Connection, Hop, Linear, Mapping, System, Unit

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "ssm": "http://ssp-standard.org/SSP1/SystemStructureParameterMapping",
}
EXPERIMENT_ANNOTATION = "org.cstr-cosim.experiment"
EXPERIMENT_NS = "urn:cstr-cosim:experiment"
# a component's isolation (cosim.isolation): <cc:Isolation kind="process"/> in this annotation
ISOLATION_ANNOTATION = "org.cstr-cosim.isolation"


def _schema_dir(version="1.0"):
    """The folder of the XSDs of an SSP version: fmpy's copy of the SSP 1.0 schemas (with the
    non-normative 1.1 one), or the SSP 2.0 schemas bundled with this package (modelica/ssp-standard
    tag v2.0, BSD 2-Clause: see its LICENSE.txt and README.md)."""
    if version == "2.0":
        return Path(__file__).parent / "schema" / "ssp-2.0"
    import fmpy.ssp

    return Path(fmpy.ssp.__file__).parent / "schema"


SCHEMAS = {
    "ssd": {
        "1.0": "SystemStructureDescription.xsd",
        "1.1": "SystemStructureDescription11.xsd",
        "2.0": "SystemStructureDescription.xsd",
    },
    "ssv": {"1.0": "SystemStructureParameterValues.xsd", "2.0": "SystemStructureParameterValues.xsd"},
    "ssm": {"1.0": "SystemStructureParameterMapping.xsd", "2.0": "SystemStructureParameterMapping.xsd"},
}
# SSP 2.0 types (ssc:GTypeChoice) and how they map onto FMI 2.0's; the type names travel as
# written (Component.connectors, parameter values), for FMI 3.0 FMUs to match them later
INT_RANGES = {name: r for name, r in RANGES.items() if name != "Enumeration"}  # (an enumeration is its own kind)
VALUE_TYPES = FLOAT_TYPES + tuple(INT_RANGES) + ("Boolean", "String", "Enumeration", "Binary")
CONNECTOR_KINDS = ("input", "output", "parameter", "calculatedParameter", "constant", "local", "inout")
# comments, processing instructions and entities never reach the reader; no network access
_PARSER = dict(remove_comments=True, remove_pis=True, resolve_entities=False, no_network=True)
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
OSP_ANNOTATION = "com.opensimulationplatform"
OMS_NS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
OMS_ANNOTATION = "org.openmodelica"
OMS_SOLVER = "cosim_fixed_step"  # the name of the solver written SSPs give OMSimulator
OMS_ME_SOLVER = "cosim_me"  # the one of their Model Exchange components (CVODE at our tolerance)
OMS_TOLERANCE = "0.0001"  # OMSimulator's own default relativeTolerance
# every namespace a written SSD uses, declared once on its root element (libcosim's parser
# reads an xmlns attribute on an inner element as a child and fails on it)
WRITE_NSMAP = {**NS, "cc": EXPERIMENT_NS, "osp": OSP_NS, "oms": OMS_NS}


_XSD: dict[Path, object] = {}


def _validate(root, schema, where, version="1.0"):
    path = _schema_dir(version) / schema
    if path not in _XSD:
        _XSD[path] = etree.XMLSchema(file=str(path))
    xsd = _XSD[path]
    try:
        valid = xsd.validate(root)
    except etree.XMLSchemaValidateError as exc:  # libxml2 on what the schema cannot see
        raise SystemDescriptionError(where, f"cannot be validated against the SSP {version} schema ({exc})") from None
    if not valid:
        errors = "; ".join(f"line {e.line}: {e.message}" for e in list(xsd.error_log)[:5])
        raise SystemDescriptionError(where, f"does not validate against the SSP {version} schema: {errors}")


def _q(prefix, tag):
    return f"{{{NS[prefix]}}}{tag}"


def _local(el):
    return etree.QName(el).localname if isinstance(el.tag, str) else ""


def _supported_source(el, what, media_type, suffix):
    """Refuse, naming ``what``, an element whose ``type`` is not ``media_type`` (the only kind
    read: ``suffix`` files) or whose ``sourceBase`` is not SSD."""
    kind = el.get("type", media_type)
    if kind != media_type:
        raise SystemDescriptionError(what, f"type {kind!r} is not supported", f"{media_type} ({suffix})")
    if el.get("sourceBase", "SSD") != "SSD":
        raise SystemDescriptionError(
            what,
            f"sourceBase={el.get('sourceBase')!r} (a source inside the component) is not supported",
            "sourceBase 'SSD': a file of the .ssp or beside the .ssd",
        )


def _parse_xml(data, label, kind):
    """Parse and schema-validate one SSP file (``kind``: ssd, ssv or ssm)."""
    try:
        root = etree.fromstring(data, etree.XMLParser(**_PARSER))
    except etree.XMLSyntaxError as exc:
        raise SystemDescriptionError(label, f"is not well-formed XML: {exc}") from None
    for ent in root.iter(etree.Entity):  # not resolved (no DTD entities are read)
        raise SystemDescriptionError(
            label,
            f"line {ent.sourceline}: the entity reference {ent.text} is not supported",
            "plain text, or a character reference such as &#233;",
        )
    version = root.get("version", "1.0")
    schema = SCHEMAS[kind].get(version)
    if schema is None:
        raise SystemDescriptionError(
            label, f"SSP version {version!r} is not supported", "versions " + ", ".join(SCHEMAS[kind])
        )
    _validate(root, schema, label, version)
    return root


def _passed_over(root, label):
    """Warnings for SSP 2.0's ssc:MetaData and ssc:Signature in a file: meta-data and digital
    signatures change nothing of a run; they are listed, not read, and signatures not verified."""
    out = []
    for tag in ("MetaData", "Signature"):
        n = sum(1 for _ in root.iter(_q("ssc", tag)))
        if n:
            out.append(
                f"{label}: {n} ssc:{tag} element(s) passed over (not read"
                + (", not verified)" if tag == "Signature" else ")")
            )
    return out


def _float_attr(el, name, where, default=None):
    text = el.get(name)
    if text is None:
        return default
    try:
        return float(text)
    except ValueError:
        raise SystemDescriptionError(where, f"{name}={text!r} is not a number") from None


class _Files:
    """Where the files an SSD names come from: an ``.ssp`` archive (only the entries in use are
    read or extracted, within ``limits``: :class:`cosim.files.Archive`; absolute names, ``..``,
    links and other URI schemes are refused: an archive may not reach outside itself), or the
    disk around an ``.ssd`` file: a relative path resolves against the .ssd's folder (``..``
    included, as libcosim's demo names ``../../fmi2/CraneController.fmu``), an absolute path or
    a ``file:`` URI (of this host) is taken as it is; other URI schemes are refused."""

    def __init__(self, path, limits):
        self.path = Path(path)
        self.tmp = None
        self.zip = None
        if self.path.suffix.lower() == ".ssp":
            self.zip = files.Archive(self.path, limits)
            self.entries = {i.filename: i for i in self.zip.infos}
        else:
            self.base = self.path.parent.resolve()

    def name(self, source, where):
        """The normalized name of ``source`` (a relative URI) inside the archive."""
        parsed = urllib.parse.urlsplit(source or "")
        if parsed.scheme or parsed.netloc or not parsed.path:
            raise SystemDescriptionError(
                where, f"source {source!r} is not a relative path", "a file inside the .ssp archive"
            )
        rel = urllib.parse.unquote(parsed.path).replace("\\", "/")
        parts = [p for p in rel.split("/") if p not in ("", ".")]
        if rel.startswith("/") or ".." in parts or not parts:
            raise SystemDescriptionError(where, f"source {source!r} leaves the archive", "a relative path inside it")
        return "/".join(parts)

    def _on_disk(self, source, where):
        """The file ``source`` names, beside (or above) the .ssd, or where an absolute path or a
        ``file:`` URI puts it; it must exist."""
        parsed = urllib.parse.urlsplit(source or "")
        valid = "a path relative to the folder of the .ssd, an absolute path or a file: URI"
        if parsed.scheme == "file":
            if parsed.netloc not in ("", "localhost"):
                raise SystemDescriptionError(where, f"source {source!r} names the host {parsed.netloc!r}", valid)
        elif parsed.scheme or parsed.netloc:
            raise SystemDescriptionError(
                where, f"source {source!r} is not a file (URI scheme {parsed.scheme or '//'!r})", valid
            )
        rel = urllib.parse.unquote(parsed.path).replace("\\", "/")
        if not rel:
            raise SystemDescriptionError(where, f"source {source!r} names no file", valid)
        path = (self.base / rel).resolve()  # an absolute rel replaces the base
        if not path.is_file():
            raise SystemDescriptionError(where, f"file {source!r} does not exist ({str(path)!r})")
        return path

    def _entry(self, name, where):
        info = self.entries.get(name)
        if info is None:
            raise SystemDescriptionError(where, f"{name!r} is not in {self.path.name}")
        mode = (info.external_attr >> 16) & 0o170000
        if mode == 0o120000:
            raise SystemDescriptionError(
                where, f"{name!r} in {self.path.name} is a symbolic link", "regular files only"
            )
        if info.is_dir():
            raise SystemDescriptionError(where, f"{name!r} in {self.path.name} is a folder")
        return info

    def read(self, source, where):
        """The bytes of a small file (an .ssd, .ssv or .ssm)."""
        if self.zip is not None:
            return self.zip.read(self._entry(self.name(source, where), where))
        return self._on_disk(source, where).read_bytes()

    def file(self, source, where):
        """A local path of ``source`` (an FMU): the file itself beside an .ssd, or the archive
        entry extracted (streamed, counted against the budget) into this reader's temp folder."""
        if self.zip is None:
            return self._on_disk(source, where)
        name = self.name(source, where)
        info = self._entry(name, where)
        if self.tmp is None:
            self.tmp = temporary_folder("cosim_ssp_")
        target = Path(self.tmp, *name.split("/"))
        if target.is_file():
            return target
        try:
            return self.zip.extract(info, self.tmp)
        except OSError as exc:
            raise SystemDescriptionError(where, f"cannot extract {name!r} from {self.path.name}: {exc}") from None

    def close(self):
        if self.zip is not None:
            self.zip.close()

    def discard(self):
        self.close()
        if self.tmp:
            remove_temporary_folder(self.tmp)
            self.tmp = None


def _value_of(typed, where):
    """``(type, value, unit)`` of an ``ssv:<type>`` value element (any SSP 2.0 type; the type
    name as written, e.g. "Float64"); array values (several items, ssv:Value children) are
    refused."""
    typ = _local(typed)
    text = typed.get("value")
    items = text.split() if text is not None and typ not in ("String", "Enumeration", "Binary") else None
    if typed.find("ssv:Value", NS) is not None or (items is not None and len(items) != 1):
        n = len(typed.findall("ssv:Value", NS)) or len(items or ())
        raise SystemDescriptionError(
            where,
            f"an array value ({n} items of ssv:{typ}) is not supported",
            "one value per parameter: arrays (SSP 2.0) cannot be applied",
        )
    try:
        if typ in FLOAT_TYPES:
            return typ, float(items[0]), typed.get("unit")
        if typ in INT_RANGES:
            v = int(items[0])
            lo, hi = INT_RANGES[typ]
            if not lo <= v <= hi:
                raise ValueError(text)
            return typ, v, None
        if typ == "Boolean":
            if items[0] not in ("true", "false", "1", "0"):
                raise ValueError(text)
            return typ, items[0] in ("true", "1"), None
        if typ == "Enumeration":
            return typ, text, None  # an item name; check() maps it to its value
        if typ == "String":
            return typ, text if text is not None else "", None
    except (TypeError, ValueError, IndexError):
        raise SystemDescriptionError(where, f"value {text!r} is not a valid {typ}") from None
    raise SystemDescriptionError(
        where, f"{typ} parameter values are not supported", ", ".join(t for t in VALUE_TYPES if t != "Binary")
    )


def _parameter_set(node, where):
    """``[(name, (type, value, unit))]`` of an ``ssv:ParameterSet``."""
    out = []
    for p in node.iterfind("ssv:Parameters/ssv:Parameter", NS):
        name = p.get("name")
        pwhere = f"{where}, parameter {name!r}"
        typed = [c for c in p if _local(c) in VALUE_TYPES]
        if not typed:
            raise SystemDescriptionError(pwhere, "has no value element")
        if p.find("ssc:Dimension", NS) is not None:
            raise SystemDescriptionError(
                pwhere,
                "an array parameter (ssc:Dimension) is not supported",
                "scalar parameters: arrays (SSP 2.0) cannot be applied",
            )
        out.append((name, _value_of(typed[0], pwhere)))
    return out


def _transformation(parent, where):
    """The ``ssc:*Transformation`` child of ``parent`` as a Linear or Mapping, or None."""
    for t in parent:
        tag = _local(t)
        if tag == "LinearTransformation":
            return Linear(_float_attr(t, "factor", where, 1.0), _float_attr(t, "offset", where, 0.0))
        if tag in ("BooleanMappingTransformation", "IntegerMappingTransformation", "EnumerationMappingTransformation"):
            kind = tag[: -len("MappingTransformation")]
            entries = []
            for e in t.iterfind("ssc:MapEntry", NS):
                s, d = e.get("source"), e.get("target")
                if kind == "Integer":
                    s, d = int(s), int(d)
                elif kind == "Boolean":
                    s, d = s in ("true", "1"), d in ("true", "1")
                entries.append((s, d))
            return Mapping(kind, tuple(entries))
    return None


def _connectors(element, where):
    """``{name: (kind, type, unit)}`` of an element's ``ssd:Connectors``; the type is the name
    of its ssc type element as written ("Real", "Float64", "Int8" ...), None when untyped. SSP
    2.0's clocks, clocked connectors, arrays and the kinds structuralParameter and unspecified
    are refused by name."""
    out = {}
    for k in element.iterfind("ssd:Connectors/ssd:Connector", NS):
        name = k.get("name")
        kwhere = f"{where}, connector {name!r}"
        kind = k.get("kind")
        if kind not in CONNECTOR_KINDS:
            raise SystemDescriptionError(
                kwhere, f"connector kind {kind!r} is not supported", "kinds " + ", ".join(CONNECTOR_KINDS)
            )
        children = {_local(c): c for c in k}
        if "Clock" in children:
            what = (
                "a clock connector (ssc:Clock)"
                if children["Clock"].tag == _q("ssc", "Clock")
                else f"a clocked connector (ssd:Clock {children['Clock'].get('name')!r})"
            )
            raise SystemDescriptionError(
                kwhere, f"{what} is not supported", "connectors without clocks: this master has no clocks"
            )
        if "Dimension" in children:
            raise SystemDescriptionError(
                kwhere, "an array connector (ssc:Dimension) is not supported", "scalar connectors"
            )
        typed = [c for c in k if _local(c) in VALUE_TYPES]
        typ = _local(typed[0]) if typed else None
        unit = typed[0].get("unit") if typed and typ in FLOAT_TYPES else None
        out[name] = (kind, typ, unit)
    return out


class _Reader:
    """One SSD, flattened: nested systems become components named ``sub.comp``; connections
    through system connectors become component-to-component connections (their hops carry
    the connectors' units and transformations); parameter bindings of systems and
    components, with their mappings, become parameter values of components."""

    def __init__(self, files, label):
        self.files = files
        self.label = label
        self.components = []
        self.comp_by_name = {}
        self.edges = {}  # node -> [(node, Hop)]
        self.kinds = {}  # node -> connector kind; nodes of components are terminals
        self.comp_nodes = set()
        self.system_values = []  # (node or flat path, (type, value, unit), where) bound on systems
        self.connector_values = {}  # system connector node -> ((type, value, unit), where)
        self.warnings = []

    def where(self, path):
        return f"{self.label}: {path}"

    def system(self, el, prefix, path):
        name = el.get("name")
        path = f"{path}/{name}" if path else name
        for k, decl in _connectors(el, self.where(path)).items():
            self.kinds[self._node(prefix, None, k)] = decl
        elements = el.find("ssd:Elements", NS)
        for child in elements if elements is not None else ():
            tag = _local(child)
            cname = child.get("name")
            cpath = f"{path}/{cname}"
            if tag == "Component":
                self.component(child, prefix, cpath)
            elif tag == "System":
                self.system(child, f"{prefix}{cname}.", path)
            elif tag == "SignalDictionaryReference":
                raise SystemDescriptionError(
                    self.where(cpath), "signal dictionaries are not supported", "connect the components directly"
                )
            elif tag:
                raise SystemDescriptionError(
                    self.where(cpath), f"element ssd:{tag} is not supported", "ssd:Component (FMU) and ssd:System"
                )
        for conn in el.iterfind("ssd:Connections/ssd:Connection", NS):
            a = self._node(prefix, conn.get("startElement"), conn.get("startConnector"))
            b = self._node(prefix, conn.get("endElement"), conn.get("endConnector"))
            cwhere = self.where(f"{path}/connection {a} -> {b}")
            for att in ("startIndices", "endIndices"):
                if conn.get(att) is not None:
                    raise SystemDescriptionError(
                        cwhere,
                        f"{att}={conn.get(att)!r} (a connection of array elements) is not supported",
                        "connections of scalar connectors",
                    )
            hop = Hop(
                self.kinds.get(b, (None, None, None))[2],
                _transformation(conn, cwhere),
                conn.get("suppressUnitConversion") in ("true", "1"),
            )
            for node in (a, b):
                if node not in self.kinds:
                    raise SystemDescriptionError(
                        cwhere, f"{node} is not a declared connector", "declare it in the element's ssd:Connectors"
                    )
            self.edges.setdefault(a, []).append((b, hop))
            for ann in conn.iterfind("ssd:Annotations/ssc:Annotation", NS):
                self.warnings.append(f"{cwhere}: annotation {ann.get('type')!r} ignored")
        for value in self._bindings(el, self.where(path)):
            self.system_values.append((prefix, *value))

    def _node(self, prefix, element, connector):
        return (
            f"{prefix}{element}.{connector}"
            if element
            else f"{prefix[:-1] or '<root>'}.{connector}"
            if prefix
            else f"<root>.{connector}"
        )

    def component(self, el, prefix, path):
        where = self.where(path)
        typ = el.get("type", "application/x-fmu-sharedlibrary")
        if typ != "application/x-fmu-sharedlibrary":
            raise SystemDescriptionError(
                where, f"component type {typ!r} is not supported", "application/x-fmu-sharedlibrary (FMUs)"
            )
        impl = el.get("implementation", "any")
        if impl not in IMPLEMENTATIONS:
            raise SystemDescriptionError(
                where, f"implementation {impl!r} is not supported", " or ".join(IMPLEMENTATIONS)
            )
        flat = prefix + el.get("name")
        if el.get("source") is None:
            raise SystemDescriptionError(
                where,
                "has no source: a component without an implementation (an SSP 2.0 architecture placeholder) cannot run",
                "source naming its FMU",
            )
        fmu = self.files.file(el.get("source"), where)
        comp = Component(flat, fmu, implementation=impl)
        comp.connectors = _connectors(el, where)
        for k, decl in comp.connectors.items():
            node = f"{flat}.{k}"
            self.kinds[node] = decl
            self.comp_nodes.add(node)
        for name, (vtyp, value, unit), vwhere in self._bindings(el, where):
            comp.parameters[name] = value
            comp.bound.add(name)
            if unit:
                comp.parameter_units[name] = unit
        for ann in el.iterfind("ssd:Annotations/ssc:Annotation", NS):
            if ann.get("type") == ISOLATION_ANNOTATION:
                comp.isolation = _isolation(ann, where)
            elif not _names_a_solver(ann):
                self.warnings.append(
                    f"{where}: annotation {ann.get('type')!r} ignored (e.g. a step size "
                    "hint: every component runs at the master's step)"
                )
        self.components.append(comp)
        self.comp_by_name[flat] = comp

    def _bindings(self, el, where):
        """``[(name, (type, value, unit), where)]`` of an element's parameter bindings, in order,
        with the binding's prefix and ParameterMapping applied (a mapped name replaces its
        source name; a mapping's transformation applies to the value)."""
        out = []
        for b in el.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            _supported_source(b, f"{where}, parameter binding", "application/x-ssp-parameter-set", ".ssv")
            prefix = b.get("prefix") or ""
            values = []
            source = b.get("source")
            if source is not None:
                if source.startswith("#"):
                    raise SystemDescriptionError(
                        f"{where}, parameter binding",
                        f"source {source!r} (a fragment reference) is not supported",
                        "a .ssv file",
                    )
                root = _parse_xml(
                    self.files.read(source, f"{where}, parameter binding"), f"{self.label}: {source}", "ssv"
                )
                self.warnings += _passed_over(root, f"{self.label}: {source}")
                values += _parameter_set(root, f"{self.label}: {source}")
            for s in b.iterfind("ssd:ParameterValues/ssv:ParameterSet", NS):
                values += _parameter_set(s, f"{where}, inline ParameterSet")
            mapping = self._mapping(b, where)
            for name, value in values:
                name = prefix + name
                if mapping is not None and name in mapping:  # unmapped names apply as they are
                    target, t = mapping[name]
                    name, value = target, _apply_parameter_transformation(value, t, f"{where}, mapping of {name!r}")
                out.append((name, value, f"{where}, parameter {name!r}"))
        return out

    def _mapping(self, b, where):
        m = b.find("ssd:ParameterMapping", NS)
        if m is None:
            return None
        _supported_source(m, f"{where}, parameter mapping", "application/x-ssp-parameter-mapping", ".ssm")
        if m.get("source") is not None:
            label = f"{self.label}: {m.get('source')}"
            root = _parse_xml(self.files.read(m.get("source"), f"{where}, parameter mapping"), label, "ssm")
            self.warnings += _passed_over(root, label)
        else:
            root = m.find(_q("ssm", "ParameterMapping"))
            label = f"{where}, inline ParameterMapping"
            if root is None:
                raise SystemDescriptionError(label, "is empty", "ssm:ParameterMapping with ssm:MappingEntry")
        table = {}
        for e in root.iterfind("ssm:MappingEntry", NS):
            table[e.get("source")] = (e.get("target"), _transformation(e, f"{label}, entry {e.get('source')!r}"))
        return table

    def flatten(self):
        """Component-to-component connections, following paths through system connectors."""
        conns = []
        starts = [n for n in self.edges if n in self.comp_nodes]
        for a in starts:
            stack = [(b, (hop,), {a}) for b, hop in self.edges[a]]
            while stack:
                node, hops, seen = stack.pop()
                if node in self.comp_nodes:
                    conns.append(Connection(a, node, hops=hops, start_unit=self.kinds[a][2]))
                    continue
                if node in seen:
                    raise SystemDescriptionError(self.where(node), "connections through system connectors form a cycle")
                onward = self.edges.get(node, [])
                if not onward and self.kinds.get(node, (None,))[0] in ("output", "inout"):
                    self.warnings.append(
                        f"{self.where(node)}: system output fed by {a}, connected to nothing further, not recorded"
                    )
                for b, hop in onward:
                    stack.append((b, hops + (hop,), seen | {node}))
        conns.sort(key=lambda c: (c.start, c.end))
        return conns

    def apply_system_values(self):
        """Values bound on systems: ``comp.var`` relative to the system (nested names too), or a
        parameter connector of the system, propagated along its connections."""
        for prefix, name, value, where in self.system_values:
            flat = prefix + name
            comp = max((c for c in self.comp_by_name if flat.startswith(c + ".")), key=len, default=None)
            node = f"{prefix[:-1] or '<root>'}.{name}" if prefix else f"<root>.{name}"
            if comp is not None:
                self._set(comp, flat[len(comp) + 1 :], value)
                continue
            if node in self.kinds:  # a connector of the system: its value (an SSD without FMUs)
                self.connector_values[node] = (value, where)
            if node in self.edges:
                for target, hops in self._reach(node):
                    comp, _, var = target.rpartition(".")
                    self._set(comp, var, _apply_hops(value, hops, where))
            elif self.components or node not in self.kinds:  # SSP: a name that matches nothing is ignored
                self.warnings.append(
                    f"{where}: {flat!r} names no component and no connected connector of the system; ignored"
                )

    def _reach(self, node):
        out, stack = [], [(b, (hop,)) for b, hop in self.edges.get(node, [])]
        while stack:
            n, hops = stack.pop()
            if n in self.comp_nodes:
                out.append((n, hops))
            else:
                stack.extend((b, hops + (hop,)) for b, hop in self.edges.get(n, []))
        return out

    def _set(self, comp, var, value):
        vtyp, v, unit = value
        c = self.comp_by_name[comp]
        c.parameters[var] = v
        c.bound.add(var)
        if unit:
            c.parameter_units[var] = unit
        else:
            c.parameter_units.pop(var, None)


def _apply_parameter_transformation(value, t, where):
    vtyp, v, unit = value
    if t is None:
        return value
    if isinstance(t, Linear):
        if vtyp not in FLOAT_TYPES:
            raise SystemDescriptionError(where, f"a linear transformation of the {vtyp} value {v!r}", "Real values")
        return vtyp, t.factor * v + t.offset, unit
    table = dict(t.entries)
    if v not in table:
        raise SystemDescriptionError(
            where, f"value {v!r} is not in the {t.kind} mapping", "sources: " + ", ".join(map(str, table))
        )
    return vtyp, table[v], unit


def _apply_hops(value, hops, where):
    for hop in hops:
        value = _apply_parameter_transformation(value, hop.transformation, where)
    return value


def _units(root, label):
    table = {}
    for u in root.iterfind("ssd:Units/ssc:Unit", NS):
        b = u.find("ssc:BaseUnit", NS)
        where = f"{label}: unit {u.get('name')!r}"
        exps = tuple(int(b.get(k, 0)) for k in SI_BASE)
        table[u.get("name")] = Unit(
            u.get("name"), exps, _float_attr(b, "factor", where, 1.0), _float_attr(b, "offset", where, 0.0)
        )
    return table


def _experiment(root, system, label):
    """Start, stop and communication step: the DefaultExperiment, and the step annotations
    other tools write there or on the root system (ours, libcosim's
    ``com.opensimulationplatform`` FixedStepAlgorithm, OMSimulator's ``org.openmodelica``
    FixedStepMaster)."""
    de = root.find("ssd:DefaultExperiment", NS)
    places = []
    if de is not None:
        where = f"{label}: DefaultExperiment"
        system.start_time = _float_attr(de, "startTime", where, system.start_time)
        system.stop_time = _float_attr(de, "stopTime", where, system.stop_time)
        places.append((de, where))
    node = root.find("ssd:System", NS)
    places.append((node, f"{label}: {node.get('name')}"))
    for el, where in places:
        for ann in el.iterfind("ssd:Annotations/ssc:Annotation", NS):
            _step_annotation(ann, system, where)


def _isolation(ann, where):
    """The isolation a component's org.cstr-cosim.isolation annotation asks for ("process")."""
    node = ann.find(f"{{{EXPERIMENT_NS}}}Isolation")
    kind = node.get("kind") if node is not None else None
    if kind != "process":
        raise SystemDescriptionError(
            where,
            f"annotation {ISOLATION_ANNOTATION}: isolation {kind!r} is not supported",
            '<cc:Isolation kind="process"/>',
        )
    return kind


def _names_a_solver(ann):
    """True for a component's ``org.openmodelica`` annotation that only names the solver the
    component runs with (OMSimulator 3's ``<oms:SimulationInformation name=.../>``): every
    component here runs at the master's step, so there is nothing to apply or to warn about."""
    if ann.get("type") != OMS_ANNOTATION:
        return False
    infos = [el for el in ann.iter() if _local(el) not in ("Annotation", "Annotations")]
    return bool(infos) and all(_local(el) == "SimulationInformation" and set(el.attrib) == {"name"} for el in infos)


def _step_annotation(ann, system, where):
    typ = ann.get("type")
    step = None
    if typ == EXPERIMENT_ANNOTATION:
        exp = ann.find(f"{{{EXPERIMENT_NS}}}Experiment")
        step = exp.get("stepSize") if exp is not None else None
    elif typ in (OSP_ANNOTATION, OMS_ANNOTATION):
        for el in ann.iter():
            tag = _local(el)
            method = el.get("method") if tag == "SimulationInformation" else None
            if tag in ("FixedStepAlgorithm", "FixedStepMaster"):
                step = el.get("baseStepSize") or el.get("stepSize")
            elif method == "oms_ma":  # OMSimulator 3's named fixed-step solver
                step = el.get("fixedStepSize", step)
            elif tag in ("VariableStepMaster", "VariableStepSolver", "EccoAlgorithm") or method in (
                "oms_mav",
                "oms_mav2",
            ):
                system.warnings.append(
                    f"{where}: {method or tag} ignored: this master runs fixed steps unless "
                    "simulate(variable_step=True) is asked for"
                )
    else:
        system.warnings.append(f"{where}: annotation {typ!r} ignored")
    if step is not None:
        try:
            system.step_size = float(step)
        except ValueError:
            raise SystemDescriptionError(
                f"{where}, annotation {typ!r}", f"step size {step!r} is not a number"
            ) from None


def load_system(
    path: str | os.PathLike[str],
    *,
    max_extract_bytes: int = files.MAX_EXTRACT_BYTES,
    max_entry_bytes: int = files.MAX_ENTRY_BYTES,
    max_entries: int = files.MAX_ENTRIES,
) -> System:
    """Read an ``.ssp`` archive or an ``.ssd`` file into one flat :class:`System`.

    Nested systems are flattened (components named ``sub.comp``, connections through system
    connectors followed, their units and transformations composed); parameter bindings of
    components and systems, inline or in ``.ssv`` files, with ``.ssm`` or inline parameter
    mappings, become component parameter values (outer systems' values override inner ones).
    What the reader cannot apply is a :class:`SystemDescriptionError` naming the file, the
    element and what is supported; what it passes over is listed in ``System.warnings``.

    From an ``.ssp`` only the entries in use are extracted, into a temporary folder owned by the
    returned System (removed by ``System.close()``, at the end of ``simulate`` when it was given
    a path, or when the object is collected). Every archive (the ``.ssp``, each ``.fmu``, an FMU
    inside the ``.ssp``) is read within limits, counted while inflating: ``max_entry_bytes`` per
    entry (default 256 MiB), ``max_extract_bytes`` for all the entries read from one archive
    (1 GiB), ``max_entries`` entries (65535); they hold for the returned System's checks and
    extractions too (``System.archive_limits``). An archive over a limit is a
    :class:`cosim.errors.ArchiveError` naming it, the entry and the keyword that raises the limit.

    An ``.fmu`` is one FMU alone (:func:`cosim.single_fmu.load_fmu`: plain variable names, the
    FMU's DefaultExperiment, its outputs recorded).
    """
    path = Path(check_path("load_system path", path))
    limits = files.ArchiveLimits(max_entry_bytes, max_extract_bytes, max_entries)
    if path.suffix.lower() == ".fmu":  # one FMU alone: cosim.single_fmu
        return load_fmu(path, limits)
    _check_description_file(path)
    source = _Files(path, limits)
    try:
        system = _read_description(source, path, limits)
        for w in system.warnings:
            warnings.warn(w, stacklevel=2)
    except BaseException:
        source.discard()
        raise
    source.close()
    if source.tmp:
        system._cleanup = weakref.finalize(system, remove_temporary_folder, source.tmp)
    system.source = path
    return system


def _check_description_file(path):
    """Refuses a ``path`` that is no file, or neither an ``.ssp`` nor an ``.ssd``."""
    if not path.is_file():
        raise SystemDescriptionError(f"system description {str(path)!r}", "does not exist")
    if path.suffix.lower() not in (".ssp", ".ssd"):
        raise SystemDescriptionError(str(path), "is neither an .ssp archive nor an .ssd file (nor an .fmu)")


def _read_description(source, path, limits):
    """The flat :class:`System` of the SystemStructure.ssd of ``source`` (the archive's entry, or
    the ``.ssd`` file itself): its components and flattened connections, units, the connector
    values of a system without components, its experiment and the warnings of what was passed
    over (not yet issued)."""
    data = source.read("SystemStructure.ssd", path.name) if source.zip is not None else path.read_bytes()
    label = path.name
    root = _parse_xml(data, label, "ssd")
    reader = _Reader(source, label)
    reader.warnings += _passed_over(root, label)
    node = root.find("ssd:System", NS)
    reader.system(node, "", "")
    reader.apply_system_values()
    system = System(reader.components, reader.flatten(), name=node.get("name"), archive_limits=limits)
    system.units = _units(root, label)
    if not reader.components:  # run as the system's connector values (cosim.no_fmu)
        system.system_connectors = SystemConnectors(
            reader.kinds, reader.edges, reader.connector_values, system.units, label
        )
    system.warnings = reader.warnings
    _experiment(root, system, label)
    return system


def _ssp_type(md, var, component):
    """The SSP 1.0 connector type of an FMU variable: its FMI 2.0 type; for FMI 3.0 the types
    that are SSP 1.0 types (Float64 as Real, Int32 as Integer, Boolean, String); any other
    FMI 3.0 type has no SSP 1.0 connector and is refused by name."""
    if not str(md.fmiVersion).startswith("3."):
        return var.type
    typ = {"Float64": "Real", "Int32": "Integer", "Boolean": "Boolean", "String": "String"}.get(var.type)
    if typ is None:
        raise SystemDescriptionError(
            f"connector {component}.{var.name}",
            f"the FMI 3.0 type {var.type} has no SSP 1.0 connector type",
            "FMI 3.0 Float64, Int32, Boolean or String variables in a saved SSP",
        )
    return typ


def _value_node(parent, value):
    if isinstance(value, bool):
        etree.SubElement(parent, _q("ssv", "Boolean"), value="true" if value else "false")
    elif isinstance(value, int):
        etree.SubElement(parent, _q("ssv", "Integer"), value=str(value))
    elif isinstance(value, float):
        etree.SubElement(parent, _q("ssv", "Real"), value=repr(value))
    else:
        etree.SubElement(parent, _q("ssv", "String"), value=str(value))


def _decimal(x):
    """``x`` in plain positional notation (``xs:decimal``, as OMSimulator's schema types it),
    exactly the float: ``float(_decimal(x)) == x``."""
    return format(decimal.Decimal(repr(float(x))), "f")


def _oms_annotation(parent):
    """An ``org.openmodelica`` annotation in ``parent``; returns its ``oms:Annotations``."""
    anns = etree.SubElement(parent, _q("ssd", "Annotations"))
    ann = etree.SubElement(anns, _q("ssc", "Annotation"), type=OMS_ANNOTATION)
    return etree.SubElement(ann, f"{{{OMS_NS}}}Annotations")


def _oms_solver(node, step_size, model_exchange=False):
    """OMSimulator's fixed-step master on the root system, in both forms OMSimulator writes
    there: OMSimulator 3 (Python) reads the attributes of ``oms:SimulationInformation`` (a
    named solver, which the components name), OMSimulator 2 (C++) its ``oms:FixedStepMaster``;
    with ``model_exchange``, OMSimulator 3's CVODE for the Model Exchange components too (their
    own strongly coupled system there), at the relative tolerance of ours."""
    from .cvode import ME_RTOL

    annotations = _oms_annotation(node)
    if model_exchange:
        etree.SubElement(
            annotations,
            f"{{{OMS_NS}}}SimulationInformation",
            name=OMS_ME_SOLVER,
            method="cvode",
            relativeTolerance=_decimal(ME_RTOL),
        )
    info = etree.SubElement(
        annotations,
        f"{{{OMS_NS}}}SimulationInformation",
        name=OMS_SOLVER,
        method="oms_ma",
        fixedStepSize=_decimal(step_size),
        relativeTolerance=OMS_TOLERANCE,
    )
    etree.SubElement(
        info,
        f"{{{OMS_NS}}}FixedStepMaster",
        description="oms-ma",
        stepSize=_decimal(step_size),
        relativeTolerance=OMS_TOLERANCE,
    )


WRITE_VERSIONS = ("1.0", "2.0")


def ssd_xml(system, parameter_set=None, version="1.0"):
    """The SystemStructure.ssd of a system whose FMUs are stored as ``resources/<file>``.

    Each component's parameter values are one inline ``ssv:ParameterSet``, named after the
    component, or ``parameter_set`` for all of them (tools that apply one set by name, such
    as ecos's ``--parameterSet``, then apply every component's values). ``version``: "1.0"
    (default: what every tool reads) or "2.0" (the same content, FMI 2.0's type names, valid
    SSP 2.0 as OMSimulator 3 writes it)."""
    if version not in WRITE_VERSIONS:
        raise SystemDescriptionError(
            "version", f"SSP version {version!r} cannot be written", "versions " + ", ".join(WRITE_VERSIONS)
        )
    if system.system_connectors is not None:
        raise SystemDescriptionError(
            f"system {system.name!r}",
            "has system connectors of an SSD without components, which the writer does not write",
            "components (FMUs)",
        )
    root = etree.Element(_q("ssd", "SystemStructureDescription"), nsmap=WRITE_NSMAP, version=version, name=system.name)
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
        _ssd_component(elements, system, c, ins, outs, parameter_set, version)
    if system.connections:
        cons = etree.SubElement(node, _q("ssd", "Connections"))
        for conn in system.connections:
            a, _, o = conn.start.partition(".")
            b, _, i = conn.end.partition(".")
            etree.SubElement(
                cons, _q("ssd", "Connection"), startElement=a, startConnector=o, endElement=b, endConnector=i
            )
    if system.step_size is not None:
        _oms_solver(node, system.step_size, any(c.implementation == "ModelExchange" for c in system.components))
    _ssd_experiment(root, system)
    _validate(root, SCHEMAS["ssd"][version], f"SSD of system {system.name!r}", version)
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def _ssd_component(elements, system, c, ins, outs, parameter_set, version):
    """The ``ssd:Component`` of one component: its connectors (connected inputs and outputs,
    parameters), its parameter values, and the OMSimulator solver it names."""
    from fmpy import read_model_description

    md = read_model_description(str(c.fmu))
    variables = {v.name: v for v in md.modelVariables}
    el = etree.SubElement(
        elements,
        _q("ssd", "Component"),
        name=c.name,
        type="application/x-fmu-sharedlibrary",
        source=f"resources/{Path(c.fmu).name}",
    )
    implementation = c.implementation
    if implementation is None and md.coSimulation is not None and md.modelExchange is not None:
        implementation = "CoSimulation"  # what this master runs it as: another tool would choose
    if implementation is not None and implementation != "any":
        el.set("implementation", implementation)
    connectors = []
    for kind, names in (
        ("input", ins.get(c.name, [])),
        ("output", outs.get(c.name, [])),
        ("parameter", list(c.parameters)),
    ):
        for n in dict.fromkeys(names):
            if n not in variables:
                raise SystemDescriptionError(f"component {c.name!r}", f"{Path(c.fmu).name} has no variable {n!r}")
            if kind == "parameter" and variables[n].causality == "input":
                continue  # an input start value: no parameter connector for it
            connectors.append((n, kind, _ssp_type(md, variables[n], c.name)))
    if connectors:
        cs = etree.SubElement(el, _q("ssd", "Connectors"))
        for n, kind, typ in connectors:
            k = etree.SubElement(cs, _q("ssd", "Connector"), name=n, kind=kind)
            etree.SubElement(k, _q("ssc", typ if typ != "Enumeration" else "Integer"))
    if c.parameters:
        _ssd_parameters(el, c, md, variables, parameter_set, version)
    if system.step_size is not None:  # OMSimulator 3 runs a component by the solver it names
        solver = OMS_ME_SOLVER if c.implementation == "ModelExchange" else OMS_SOLVER
        etree.SubElement(_oms_annotation(el), f"{{{OMS_NS}}}SimulationInformation", name=solver)
    if c.isolation is not None:  # this master's own annotation (other tools pass over it)
        anns = el.find(_q("ssd", "Annotations"))
        anns = etree.SubElement(el, _q("ssd", "Annotations")) if anns is None else anns
        ann = etree.SubElement(anns, _q("ssc", "Annotation"), type=ISOLATION_ANNOTATION)
        etree.SubElement(ann, f"{{{EXPERIMENT_NS}}}Isolation", kind=c.isolation)


def _ssd_parameters(el, c, md, variables, parameter_set, version):
    """A component's parameter values as one inline ``ssv:ParameterSet`` (named ``parameter_set``,
    else after the component), each value of its variable's type."""
    pbs = etree.SubElement(el, _q("ssd", "ParameterBindings"))
    pb = etree.SubElement(pbs, _q("ssd", "ParameterBinding"))
    pv = etree.SubElement(pb, _q("ssd", "ParameterValues"))
    ps = etree.SubElement(pv, _q("ssv", "ParameterSet"), version=version, name=parameter_set or c.name)
    params = etree.SubElement(ps, _q("ssv", "Parameters"))
    for n, value in c.parameters.items():
        p = etree.SubElement(params, _q("ssv", "Parameter"), name=n)
        typ = _ssp_type(md, variables[n], c.name)
        if typ == "Real":
            value = float(value)
        elif typ in ("Integer", "Enumeration"):
            value = int(value)
        _value_node(p, value)


def _ssd_experiment(root, system):
    """The ``ssd:DefaultExperiment``: start and stop time, and the step size in the annotations
    that tools read it from (the experiment annotation, libcosim's OSP algorithm)."""
    attrs = {"startTime": repr(float(system.start_time))}
    if system.stop_time is not None:
        attrs["stopTime"] = repr(float(system.stop_time))
    de = etree.SubElement(root, _q("ssd", "DefaultExperiment"), **attrs)
    if system.step_size is not None:
        anns = etree.SubElement(de, _q("ssd", "Annotations"))
        ann = etree.SubElement(anns, _q("ssc", "Annotation"), type=EXPERIMENT_ANNOTATION)
        etree.SubElement(ann, f"{{{EXPERIMENT_NS}}}Experiment", stepSize=repr(float(system.step_size)))
        # libcosim (OSP) reads its fixed-step algorithm from this annotation
        ann = etree.SubElement(anns, _q("ssc", "Annotation"), type=OSP_ANNOTATION)
        alg = etree.SubElement(ann, f"{{{OSP_NS}}}Algorithm")
        etree.SubElement(alg, f"{{{OSP_NS}}}FixedStepAlgorithm", baseStepSize=repr(float(system.step_size)))


def save_ssp(
    system: System, path: str | os.PathLike[str], parameter_set: str | None = None, version: str = "1.0"
) -> Path:
    """Write ``system`` as a self-contained, reproducible ``.ssp`` archive (atomically);
    ``parameter_set``: the name of every component's parameter set, ``version``: SSP "1.0"
    (default) or "2.0" (see :func:`ssd_xml`)."""
    if not isinstance(system, System):
        raise SystemDescriptionError("save_ssp system", f"a {type(system).__name__} is not a cosim.System")
    path = Path(check_path("save_ssp path", path))
    if parameter_set is not None and not isinstance(parameter_set, str):
        raise SystemDescriptionError(
            "save_ssp parameter_set", f"a {type(parameter_set).__name__}", "a name (str), or None"
        )
    ssd = ssd_xml(system, parameter_set, version)
    entries = {"SystemStructure.ssd": ssd}
    for c in system.components:
        entries[f"resources/{Path(c.fmu).name}"] = Path(c.fmu).read_bytes()
    order = ["SystemStructure.ssd"] + sorted(n for n in entries if n != "SystemStructure.ssd")
    return files.atomic_write_bytes(path, files.zip_bytes(entries, order))


def as_system(system: System | str | Path) -> tuple[System, bool]:
    """``(system, owned)``: a :class:`cosim.System` as it is, or the one loaded from the path of an
    ``.ssp``/``.ssd`` file (``owned``: the caller closes it)."""
    if isinstance(system, System):
        return system, False
    if isinstance(system, (str, Path)) and str(system):
        return load_system(system), True
    raise SystemDescriptionError("system", f"{system!r} is neither a cosim.System nor the path of an .ssp/.ssd file")
