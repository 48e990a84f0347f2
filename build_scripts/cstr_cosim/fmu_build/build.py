"""Build every FMU of the project, reproducibly: FMI 2.0 into ``artifacts/fmus/`` (pythonfmu
0.7.0) and FMI 3.0 into ``artifacts/fmus3/`` (pythonfmu3 0.3.4), from the same model classes.

Each FMU is staged in a temporary folder as its slave script plus one package with an
FMU- and version-specific name (``cstr_reactor_lib``, ``cstr_reactor_fmi3_lib`` ...) that holds
a copy of the package ``cstr_sfl`` (the model and the law, stdlib only), the model module
(``reactor_model.py`` ...), the version-neutral base ``fmi_support.py`` and the version's base
(``fmi2_model.py`` or ``fmi3_model.py``). The slave script is written here (:func:`slave_script`):
a class line joining the model and the version's base. Distinct module names per FMU and
version matter: the first pythonfmu3 loaded in a process imports every FMI 3.0 FMU's slave
module by name. The sources are read as package resources (``importlib.resources``) of
``cstr_sfl`` and of this package, so the build works the same from a source checkout and from
an installed wheel. pythonfmu/pythonfmu3 builds it; the archive is then rewritten with sorted
entries, fixed timestamps and permissions, ``documentation/index.html``, our guard in front of
pythonfmu's binary, and a GUID (instantiation token) derived from the content, so that building
twice from the same sources gives byte-identical files.

Usage: ``python -m cstr_cosim.fmu_build.build [--dest DIR] [--fmi 2|3] [NAME ...]`` (default
``./artifacts/fmus``, FMI 2.0) or ``cstr-cosim build`` (both versions).
"""

import argparse
import hashlib
import html
import importlib
import re
import sys
import tempfile
import uuid
import zipfile
from dataclasses import dataclass, replace
from importlib import metadata, resources
from pathlib import Path
from xml.etree import ElementTree as ET

from cosim import files

CORE_PACKAGE = "cstr_sfl"  # the model and the law, bundled into every FMU
CORE_EXCLUDE = {"references.py", "dop853.py"}  # the references' own: never bundled
DEFAULT_DEST = Path("artifacts") / "fmus"  # relative to the working folder
DEFAULT_DEST3 = Path("artifacts") / "fmus3"
GUID_PLACEHOLDER = "{00000000-0000-0000-0000-000000000000}"
GUARD_RULES = "resources/fmi_guard.txt"


@dataclass(frozen=True)
class FmiVersion:
    """What differs between building an FMI 2.0 and an FMI 3.0 FMU."""

    number: int
    builder: str  # the distribution (and import name) that builds it
    base_module: str  # our base class module bundled into the FMU
    base_class: str
    binaries: str  # the Linux binaries folder
    # the FMI rules in front of pythonfmu's binary (guard/fmi_guard.c, guard/fmi3_guard.c, built
    # once with guard/build_guard.sh and shipped, so that building FMUs needs no compiler)
    guard: str
    token: str  # the root attribute that carries the GUID
    types: dict  # modelDescription type -> the guard's type letter


FMI = {
    2: FmiVersion(
        2,
        "pythonfmu",
        "fmi2_model.py",
        "Fmi2Model",
        "linux64",
        "guard/fmi_guard_linux64.so",
        "guid",
        {"Real": "R", "Integer": "I", "Boolean": "B", "String": "S", "Enumeration": "E"},
    ),
    3: FmiVersion(
        3,
        "pythonfmu3",
        "fmi3_model.py",
        "Fmi3Model",
        "x86_64-linux",
        "guard/fmi3_guard_linux64.so",
        "instantiationToken",
        {"Float64": "F", "Int32": "I", "Int64": "L", "UInt64": "U", "Boolean": "B", "String": "S", "Enumeration": "E"},
    ),
}


@dataclass(frozen=True)
class FmuSpec:
    name: str  # model identifier and file name
    script: str  # slave script (module name unique across FMUs and versions)
    lib: str  # bundled package name, unique across FMUs and versions
    extra: tuple = ()  # further modules of build_scripts/ bundled into the lib
    equations: str = ""  # HTML for documentation/index.html
    source_dir: object = None  # a folder holding the script (default: this package's resources)
    model: str = ""  # the module of build_scripts/ with the model class ``name``: the script is then written here
    fmi: int = 2  # 2 or 3

    def for_fmi3(self):
        """The same FMU as FMI 3.0: its own script and library names."""
        stem = self.script[: -len("_slave.py")]
        return replace(self, script=f"{stem}_fmi3_slave.py", lib=self.lib[: -len("_lib")] + "_fmi3_lib", fmi=3)

    def source(self, name):
        """The file ``name`` of this FMU's sources (a Path or importlib.resources Traversable)."""
        base = resources.files(__package__) if self.source_dir is None else Path(self.source_dir)
        return base / name


FMUS = {
    "Reactor": FmuSpec(
        "Reactor",
        "cstr_reactor_slave.py",
        "cstr_reactor_lib",
        (),
        model="reactor_model.py",
        equations="""
<p>Isothermal CSTR (paper eq. 1), normalized and dimensionless:</p>
<pre>w1' = a*w1 + u
w2' = Da1*w1 - w2 - Da2*w2^2
a   = 1 - Da1        (model_form = 0, paper)
a   = -(1 + Da1)     (model_form = 1, mass balance)</pre>
<p>Each <code>fmi2DoStep(t, h)</code> integrates exactly over [t, t+h] with u held, by an
adaptive Dormand-Prince 5(4) method (rtol from setupExperiment, else the parameter
<code>rtol</code>; atol = rtol/100) that never steps past t+h. The outputs have no direct
feedthrough from u. Open loop with constant u: w1(t) = e^{a t} w1_0 + u (e^{a t} - 1)/a.</p>
<p>A non-finite u or parameter, Da1 &lt;= 0, Da2 &lt; 0 or a state above 1e12 gives
fmi2Discard with a logged message naming the variable and the value; the state stays as
before the call.</p>""",
    ),
    "Controller": FmuSpec(
        "Controller",
        "cstr_controller_slave.py",
        "cstr_controller_lib",
        model="controller_model.py",
        equations="""
<p>Exact state-feedback linearization (errata of the paper fixed). With r = w2d:</p>
<pre>v1  = e2 = w2 - r
v2  = Da1*w1 - w2 - Da2*w2^2 - r'
f_v = a*[v1 + v2 + r + r' + Da2*(v1 + r)^2] - [1 + 2*Da2*(v1 + r)]*(v2 + r') - r''
u   = sat((-f_v + k1*v1 + k2*v2 + k0*z)/Da1, u_min, u_max)
z(t+h) = z(t) + h*e2(t)</pre>
<p>gives v1' = v2, v2' = k1 v1 + k2 v2 + k0 z exactly; s^2 - k2 s - k1 (or
s^3 - k2 s^2 - k1 s - k0) must be Hurwitz. u is a direct feedthrough of the inputs,
computed whenever it is read.</p>""",
    ),
    "LinearController": FmuSpec(
        "LinearController",
        "cstr_linear_controller_slave.py",
        "cstr_linear_controller_lib",
        model="controller_model.py",
        equations="""
<p>Linear comparison design: Jacobian of the plant at (w1d, w2d, u_ss),
A = [[a, 0], [Da1, b]], b = -1 - 2 Da2 w2d, B = [1, 0];</p>
<pre>w1d = (w2d + Da2*w2d^2)/Da1,  u_ss = -a*w1d
K1 = a + b - k2,  K2 = (-k1 - b*(k2 - b))/Da1,  K3 = -k0/Da1
u  = sat(u_ss - K1*(w1 - w1d) - K2*(w2 - w2d) - K3*z, u_min, u_max)</pre>
<p>places the poles of the linearization at the roots of s^2 - k2 s - k1
(s^3 - k2 s^2 - k1 s - k0), those of the exact design.</p>""",
    ),
    "Reference": FmuSpec(
        "Reference",
        "cstr_reference_slave.py",
        "cstr_reference_lib",
        model="reference_model.py",
        equations="""
<p>Reference trajectory for w2 with its first two derivatives:</p>
<pre>kind 0: w2d = w2d_start
kind 1: w2d = w2d_start for t &lt; t_start, w2d_end after (derivatives 0)
kind 2: w2d = w2d_start + (w2d_end - w2d_start)*p(s), s = (t - t_start)/duration in [0, 1],
        p(s) = 10 s^3 - 15 s^4 + 6 s^5 (C2)</pre>""",
    ),
    "Sensor": FmuSpec(
        "Sensor",
        "cstr_sensor_slave.py",
        "cstr_sensor_lib",
        model="sensor_model.py",
        equations="""
<p>Measurement with additive Gaussian noise, one sample pair per communication step:</p>
<pre>w1_meas = w1 + n1,  w2_meas = w2 + n2,  n1, n2 ~ N(0, noise_std^2)</pre>
<p>The samples come from Python's <code>random.Random(seed)</code>; its state is part of the
FMU state, so a rerun or a restored state gives the same samples.</p>""",
    ),
}
# the FMI 3.0 set: every FMU of FMUS (Mix, below, is FMI 2.0 only: the bench's ring)
FMUS3 = {name: spec.for_fmi3() for name, spec in FMUS.items()}


def core_sources():
    """``[(file name, bytes)]`` of the model package bundled into every FMU, sorted."""
    files = [
        f
        for f in resources.files(CORE_PACKAGE).iterdir()
        if f.name.endswith(".py") and f.name not in CORE_EXCLUDE and f.is_file()
    ]
    return [(f.name, f.read_bytes()) for f in sorted(files, key=lambda f: f.name)]


def slave_script(spec):
    """The slave script of an FMU with a ``model``: the class pythonfmu (pythonfmu3) instantiates,
    the model class with the version's base. pythonfmu3's builder and binary find the class with
    a regular expression that needs ``Fmi3Slave`` in its class line; pythonfmu takes the one
    class of the module that derives from Fmi2Slave (a module, not the base class, is imported)."""
    version = FMI[spec.fmi]
    base_module = version.base_module[:-3]
    model = spec.model[:-3]
    lines = [
        f'"""{spec.name}.fmu (FMI {spec.fmi}.0): the model {spec.lib}/{spec.model} on the base '
        f'{spec.lib}/{version.base_module} (written by cstr_cosim.fmu_build.build)."""'
    ]
    bases = f"{spec.name}Model, {base_module}.{version.base_class}"
    if spec.fmi == 3:
        lines.append("from pythonfmu3 import Fmi3Slave")
        lines.append("")
        bases += ", Fmi3Slave"
    lines += [
        f"from {spec.lib} import {base_module}",
        f"from {spec.lib}.{model} import {spec.name} as {spec.name}Model",
        "",
        "",
        f"class {spec.name}({bases}):",
        f'    """{spec.name}.fmu, FMI {spec.fmi}.0 co-simulation."""',
    ]
    if spec.fmi == 2:
        # pythonfmu 0.7.0 finds the class by running this script again in this module's
        # namespace at every fmi2Instantiate and then releases one reference to that namespace
        # that it does not own; it keeps the class it made, which holds one back here (without,
        # the namespace is freed after a few instantiations: "module has no attribute", crashes)
        lines.append("    _script_namespace = globals()")
    lines.append("")
    return "\n".join(lines).encode()


def spec_sources(spec):
    """``[(path in the staging folder, bytes)]`` of everything one FMU is built from."""
    script = slave_script(spec) if spec.model else spec.source(spec.script).read_bytes()
    out = [(spec.script, script)]
    out += [(f"{spec.lib}/cstr_sfl/{name}", data) for name, data in core_sources()]
    here = resources.files(__package__)
    modules = ("fmi_support.py", "fmi_unguarded.py", FMI[spec.fmi].base_module)
    modules += ((spec.model,) if spec.model else ()) + spec.extra
    out += [(f"{spec.lib}/{name}", bundled((here / name).read_bytes())) for name in modules]
    return out


def bundled(source):
    """A model script as bundled into an FMU: its imports of ``cstr_sfl`` made relative, to the
    copy inside the FMU's own uniquely named package (two FMUs, or two builds of one, in one
    process never share a module); in this package the script imports the installed ``cstr_sfl``."""
    return re.sub(rb"^from cstr_sfl([. ])", rb"from .cstr_sfl\1", source, flags=re.MULTILINE)


def guard_binary(fmi=2):
    """The bytes of the prebuilt guard library (Linux x86-64) of FMI version ``fmi``."""
    return (resources.files(__package__) / FMI[fmi].guard).read_bytes()


def variable_nodes(root):
    """``[(ScalarVariable or FMI 3.0 variable element, the element with the type's attributes,
    type name)]`` of a modelDescription root of either version."""
    out = []
    for sv in root.find("ModelVariables"):
        typed = sv if root.get("fmiVersion", "").startswith("3") else sv[0]
        out.append((sv, typed, typed.tag))
    return out


def built_with_libpython():
    """The shared libpython of the Python running the build ("" if it has none): the guard's
    second choice when a host has no libpython loaded (after $CSTR_FMU_LIBPYTHON)."""
    import sysconfig

    libdir, soname = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
    if not (sysconfig.get_config_var("Py_ENABLE_SHARED") and libdir and soname and ".so" in soname):
        return ""
    path = Path(libdir) / soname
    return str(path) if path.is_file() and "\n" not in str(path) else ""


def guard_rules(md_xml, fmi=2):
    """``resources/fmi_guard.txt``, read by the guard at instantiation: the GUID, the texts of
    the rules on setting a variable (``r N TEXT``, :data:`fmi_unguarded.SET_RULES`) and per
    variable its value reference, type, the numbers of the rules that refuse setting it before
    and in step mode (0: settable; from :func:`fmi_unguarded.set_rule`, the rule the Python
    layer applies where no guard is in front), min, max and name; for an FMU with Model
    Exchange (``me N M``) its numbers of continuous states and event indicators."""
    from .fmi_unguarded import SET_RULES, default_initial, set_rule

    version = FMI[fmi]
    root = ET.fromstring(md_xml)
    lines = [f"guid {root.get(version.token)}"]
    lib = built_with_libpython()
    if lib:
        lines.append(f"libpython {lib}")
    if root.find("ModelExchange") is not None:  # FMI 3.0 Model Exchange: the counts the guard checks
        structure = root.find("ModelStructure")
        counts = (len(structure.findall(tag)) for tag in ("ContinuousStateDerivative", "EventIndicator"))
        lines.append("me {} {}".format(*counts))
    lines += [f"r {n} {text}" for n, text in enumerate(SET_RULES) if n]
    for sv, typed, tag in variable_nodes(root):
        causality = sv.get("causality", "local")
        variability = sv.get("variability", "continuous" if tag in ("Real", "Float64", "Float32") else "discrete")
        initial = sv.get("initial") or default_initial(causality, "start" in typed.attrib)
        before, step = (set_rule(causality, variability, initial, s) for s in (False, True))
        lo, hi = typed.get("min", "-"), typed.get("max", "-")
        lines.append(
            f"v {sv.get('valueReference')} {version.types[tag]} {before} {step} {lo} {hi} "
            f"{''.join(ch if ch.isalnum() or ch in '._[]' else '_' for ch in sv.get('name'))}"
        )
    return ("\n".join(lines) + "\n").encode()


def source_digest(specs=None):
    """SHA-256 over every source file of the FMUs (both versions by default) and the pythonfmu
    and pythonfmu3 versions: the same value from a source checkout and from an installed wheel
    (it hashes content, not paths)."""
    h = hashlib.sha256(
        metadata.version("pythonfmu").encode()
        + b"\0"
        + metadata.version("pythonfmu3").encode()
        + b"\0"
        + built_with_libpython().encode()
    )
    for spec in specs or list(FMUS.values()) + list(FMUS3.values()):
        for name, data in spec_sources(spec) + [(FMI[spec.fmi].guard, guard_binary(spec.fmi))]:
            h.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
    return h.hexdigest()


# built only by `cstr-cosim bench` (its algebraic-loop ring), not by `cstr-cosim build`
BENCH_FMUS = {
    "Mix": FmuSpec(
        "Mix",
        "cstr_mix_slave.py",
        "cstr_mix_lib",
        model="mix_model.py",
        equations="""
<p>y = a*u1 + b*u2, a direct feedthrough of both inputs (benchmark of algebraic loops).</p>""",
    ),
}


def _stage(spec, staging):
    """Write the slave script and its uniquely named library package into ``staging``."""
    lib = staging / spec.lib
    (lib / "cstr_sfl").mkdir(parents=True)
    (lib / "__init__.py").write_text(f'"""Bundled support package of {spec.name}.fmu."""\n')
    for name, data in spec_sources(spec):
        (staging / name).write_bytes(data)
    return staging / spec.script, lib


def _variable_table(md_xml):
    root = ET.fromstring(md_xml)
    rows = []
    for sv, typed, tag in variable_nodes(root):
        rows.append(
            "<tr>"
            + "".join(
                f"<td>{html.escape(str(x))}</td>"
                for x in (
                    sv.get("name"),
                    tag,
                    sv.get("causality", "local"),
                    sv.get("variability", "continuous"),
                    typed.get("start", ""),
                    typed.get("unit", ""),
                    sv.get("description", ""),
                )
            )
            + "</tr>"
        )
    return root, "\n".join(rows)


def _documentation(spec, md_xml):
    root, rows = _variable_table(md_xml)
    desc = html.escape(root.get("description", ""))
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{spec.name}</title></head>
<body>
<h1>{spec.name}</h1>
<p>{desc}</p>
<h2>Equations</h2>
{spec.equations.strip().replace("fmi2", f"fmi{spec.fmi}")}
<h2>Variables</h2>
<p>All variables are normalized and dimensionless (unit "1").</p>
<table border="1">
<tr><th>name</th><th>type</th><th>causality</th><th>variability</th><th>start</th><th>unit</th><th>description</th></tr>
{rows}
</table>
</body></html>
""".encode("utf-8")


def _rewrite(raw_fmu, spec, dest):
    """Rewrite pythonfmu's archive reproducibly, with docs and a content GUID, atomically."""
    with zipfile.ZipFile(raw_fmu) as z:
        entries = {i.filename: z.read(i) for i in z.infolist() if not i.is_dir()}
    version = FMI[spec.fmi]
    md = entries["modelDescription.xml"]
    if GUID_PLACEHOLDER.encode() not in md:
        raise RuntimeError(f"{spec.name}: modelDescription.xml lacks the GUID placeholder")
    entries["documentation/index.html"] = _documentation(spec, md)
    linux = f"binaries/{version.binaries}/{spec.name}.so"
    if linux not in entries:
        raise RuntimeError(f"{spec.name}: {version.builder} wrote no {linux}")
    entries[f"binaries/{version.binaries}/{spec.name}.pythonfmu.so"] = entries.pop(linux)
    entries[linux] = guard_binary(spec.fmi)
    entries[GUARD_RULES] = guard_rules(md, spec.fmi)
    digest = hashlib.sha256()
    for name in sorted(entries):
        digest.update(name.encode() + b"\0" + hashlib.sha256(entries[name]).digest())
    guid = "{" + str(uuid.UUID(bytes=digest.digest()[:16], version=5)) + "}"
    entries["modelDescription.xml"] = md.replace(GUID_PLACEHOLDER.encode(), guid.encode())
    entries[GUARD_RULES] = entries[GUARD_RULES].replace(GUID_PLACEHOLDER.encode(), guid.encode())
    order = ["modelDescription.xml"] + sorted(n for n in entries if n != "modelDescription.xml")
    files.atomic_write_bytes(
        dest,
        files.zip_bytes(
            entries,
            order,
            compresslevel=9,
            create_system=3,
            mode=lambda name: 0o755 if name.startswith("binaries/") else 0o644,
        ),
    )
    return guid


def build_fmu(name, dest_dir=DEFAULT_DEST, fmi=2):
    """Build one of the project's FMUs by name (FMI version ``fmi``) into ``dest_dir``; returns its path."""
    specs = FMUS3 if fmi == 3 else FMUS
    try:
        spec = specs[name]
    except KeyError:
        raise ValueError(f"unknown FMU {name!r}: valid names are {', '.join(specs)}") from None
    return build_spec(spec, dest_dir)


def build_spec(spec, dest_dir):
    """Build the FMU described by an :class:`FmuSpec` into ``dest_dir``; returns its path."""
    FmuBuilder = _installed_builder(FMI[spec.fmi].builder)
    name = spec.name
    dest_dir = Path(dest_dir)
    with tempfile.TemporaryDirectory(prefix=f"cstr_build_{name}_") as tmp:
        staging = Path(tmp) / "src"
        staging.mkdir()
        script, lib = _stage(spec, staging)
        saved_path = list(sys.path)
        # an FMU of the same name that ran in this process left its own copies of these
        # modules (tied to its bundled pythonfmu): import the staged ones afresh
        staged = {p.stem for p in staging.glob("*.py")} | {Path(lib).name}
        for mod_name in [m for m in sys.modules if m in staged or m.split(".")[0] in staged]:
            del sys.modules[mod_name]
        # the capability flags as each builder spells them (FMUstate in FMI 2.0, FMUState in 3.0)
        flags = (
            dict(canGetAndSetFMUstate=True, canSerializeFMUstate=True)
            if spec.fmi == 2
            else dict(canGetAndSetFMUState=True, canSerializeFMUState=True, canHandleVariableCommunicationStepSize=True)
        )
        try:
            raw = FmuBuilder.build_FMU(script, dest=Path(tmp) / "out", project_files=[lib], **flags)
        finally:
            # pythonfmu imports the staged modules into this process: forget them, so an
            # FMU loaded later in this process imports its own bundled copy.
            sys.path[:] = saved_path
            for mod_name, mod in list(sys.modules.items()):
                if str(getattr(mod, "__file__", "") or "").startswith(str(staging)):
                    del sys.modules[mod_name]
        path = dest_dir / f"{name}.fmu"
        _rewrite(raw, spec, path)
    return path


def _installed_builder(dist):
    """The FmuBuilder of the installed distribution ``dist`` (pythonfmu, pythonfmu3). An FMU made
    with it that ran in this process imports its own bundled copy (without the binaries the
    builder needs) from its resources folder, which the binary puts first on sys.path."""
    installed = Path(metadata.distribution(dist).locate_file(dist)).resolve()
    loaded = sys.modules.get(dist)
    if loaded is not None and Path(loaded.__file__).resolve().parent != installed:
        for name in [n for n in sys.modules if n == dist or n.startswith(dist + ".")]:
            del sys.modules[name]
        saved = list(sys.path)
        sys.path.insert(0, str(installed.parent))
        try:
            return importlib.import_module(f"{dist}.builder").FmuBuilder
        finally:
            sys.path[:] = saved
    return importlib.import_module(f"{dist}.builder").FmuBuilder


def build_all(dest_dir=DEFAULT_DEST, names=None, fmi=2):
    """Build the named FMUs (all by default) of FMI version ``fmi``; returns ``{name: path}``."""
    return {n: build_fmu(n, dest_dir, fmi) for n in (names or (FMUS3 if fmi == 3 else FMUS))}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--dest", default=None, help=f"output folder (default {DEFAULT_DEST}, {DEFAULT_DEST3} with --fmi 3)"
    )
    parser.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version (default 2)")
    parser.add_argument("names", nargs="*", help=f"FMUs to build (default all: {', '.join(FMUS)})")
    args = parser.parse_args(argv)
    dest = args.dest or (DEFAULT_DEST3 if args.fmi == 3 else DEFAULT_DEST)
    for name, path in build_all(dest, args.names, args.fmi).items():
        print(f"built {path}")


if __name__ == "__main__":
    main()
