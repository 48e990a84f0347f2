"""Build every FMU of the project, reproducibly, into ``artifacts/fmus/``.

Each FMU is staged in a temporary folder as its slave script plus one package with an
FMU-specific name (``cstr_reactor_lib`` ...) that holds a copy of the package ``cstr_sfl``
(the model and the law, stdlib only) and the base class ``fmi_support.py``. The sources are
read as package resources (``importlib.resources``) of ``cstr_sfl`` and of this package, so the
build works the same from a source checkout and from an installed wheel. pythonfmu
builds it; the archive is then rewritten with sorted entries, fixed timestamps and
permissions, ``documentation/index.html``, and a GUID derived from the content, so that
building twice from the same sources gives byte-identical files.

Usage: ``python -m cstr_cosim.fmu_build.build [--dest DIR] [NAME ...]`` (default
``./artifacts/fmus``) or ``cstr-cosim build``.
"""
import argparse
import hashlib
import html
import sys
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from importlib import metadata, resources
from pathlib import Path
from xml.etree import ElementTree as ET

from cosim import files

CORE_PACKAGE = "cstr_sfl"                 # the model and the law, bundled into every FMU
CORE_EXCLUDE = {"references.py", "dop853.py"}    # the references' own: never bundled
DEFAULT_DEST = Path("artifacts") / "fmus"   # relative to the working folder
GUID_PLACEHOLDER = "{00000000-0000-0000-0000-000000000000}"
# The FMI rules in front of pythonfmu's binary (guard/fmi_guard.c, built once with
# guard/build_guard.sh and shipped, so that building FMUs needs no compiler).
GUARD_BINARY = "guard/fmi_guard_linux64.so"
GUARD_RULES = "resources/fmi_guard.txt"


@dataclass(frozen=True)
class FmuSpec:
    name: str            # model identifier and file name
    script: str          # slave script in build_scripts/ (module name unique across FMUs)
    lib: str             # bundled package name, unique across FMUs
    extra: tuple = ()    # further modules of build_scripts/ bundled into the lib
    equations: str = ""  # HTML for documentation/index.html
    source_dir: object = None  # a folder holding the script (default: this package's resources)

    def source(self, name):
        """The file ``name`` of this FMU's sources (a Path or importlib.resources Traversable)."""
        base = resources.files(__package__) if self.source_dir is None else Path(self.source_dir)
        return base / name


FMUS = {
    "Reactor": FmuSpec("Reactor", "cstr_reactor_slave.py", "cstr_reactor_lib", (), """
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
before the call.</p>"""),
    "Controller": FmuSpec("Controller", "cstr_controller_slave.py", "cstr_controller_lib",
                          ("controller_base.py",), """
<p>Exact state-feedback linearization (errata of the paper fixed). With r = w2d:</p>
<pre>v1  = e2 = w2 - r
v2  = Da1*w1 - w2 - Da2*w2^2 - r'
f_v = a*[v1 + v2 + r + r' + Da2*(v1 + r)^2] - [1 + 2*Da2*(v1 + r)]*(v2 + r') - r''
u   = sat((-f_v + k1*v1 + k2*v2 + k0*z)/Da1, u_min, u_max)
z(t+h) = z(t) + h*e2(t)</pre>
<p>gives v1' = v2, v2' = k1 v1 + k2 v2 + k0 z exactly; s^2 - k2 s - k1 (or
s^3 - k2 s^2 - k1 s - k0) must be Hurwitz. u is a direct feedthrough of the inputs,
computed whenever it is read.</p>"""),
    "LinearController": FmuSpec("LinearController", "cstr_linear_controller_slave.py",
                                "cstr_linear_controller_lib", ("controller_base.py",), """
<p>Linear comparison design: Jacobian of the plant at (w1d, w2d, u_ss),
A = [[a, 0], [Da1, b]], b = -1 - 2 Da2 w2d, B = [1, 0];</p>
<pre>w1d = (w2d + Da2*w2d^2)/Da1,  u_ss = -a*w1d
K1 = a + b - k2,  K2 = (-k1 - b*(k2 - b))/Da1,  K3 = -k0/Da1
u  = sat(u_ss - K1*(w1 - w1d) - K2*(w2 - w2d) - K3*z, u_min, u_max)</pre>
<p>places the poles of the linearization at the roots of s^2 - k2 s - k1
(s^3 - k2 s^2 - k1 s - k0), those of the exact design.</p>"""),
    "Reference": FmuSpec("Reference", "cstr_reference_slave.py", "cstr_reference_lib", (), """
<p>Reference trajectory for w2 with its first two derivatives:</p>
<pre>kind 0: w2d = w2d_start
kind 1: w2d = w2d_start for t &lt; t_start, w2d_end after (derivatives 0)
kind 2: w2d = w2d_start + (w2d_end - w2d_start)*p(s), s = (t - t_start)/duration in [0, 1],
        p(s) = 10 s^3 - 15 s^4 + 6 s^5 (C2)</pre>"""),
    "Sensor": FmuSpec("Sensor", "cstr_sensor_slave.py", "cstr_sensor_lib", (), """
<p>Measurement with additive Gaussian noise, one sample pair per communication step:</p>
<pre>w1_meas = w1 + n1,  w2_meas = w2 + n2,  n1, n2 ~ N(0, noise_std^2)</pre>
<p>The samples come from Python's <code>random.Random(seed)</code>; its state is part of the
FMU state, so a rerun or a restored state gives the same samples.</p>"""),
}


def core_sources():
    """``[(file name, bytes)]`` of the model package bundled into every FMU, sorted."""
    files = [f for f in resources.files(CORE_PACKAGE).iterdir()
             if f.name.endswith(".py") and f.name not in CORE_EXCLUDE and f.is_file()]
    return [(f.name, f.read_bytes()) for f in sorted(files, key=lambda f: f.name)]


def spec_sources(spec):
    """``[(path in the staging folder, bytes)]`` of everything one FMU is built from."""
    out = [(spec.script, spec.source(spec.script).read_bytes())]
    out += [(f"{spec.lib}/cstr_sfl/{name}", data) for name, data in core_sources()]
    here = resources.files(__package__)
    out += [(f"{spec.lib}/{name}", (here / name).read_bytes())
            for name in ("fmi_support.py", "fmi_unguarded.py") + spec.extra]
    return out


def guard_binary():
    """The bytes of the prebuilt guard library (linux64)."""
    return (resources.files(__package__) / GUARD_BINARY).read_bytes()


_TYPES = {"Real": "R", "Integer": "I", "Boolean": "B", "String": "S", "Enumeration": "E"}


def built_with_libpython():
    """The shared libpython of the Python running the build ("" if it has none): the guard's
    second choice when a host has no libpython loaded (after $CSTR_FMU_LIBPYTHON)."""
    import sysconfig
    libdir, soname = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
    if not (sysconfig.get_config_var("Py_ENABLE_SHARED") and libdir and soname and ".so" in soname):
        return ""
    path = Path(libdir) / soname
    return str(path) if path.is_file() and "\n" not in str(path) else ""


def guard_rules(md_xml):
    """``resources/fmi_guard.txt``, read by the guard at instantiation: the GUID, the texts of
    the rules on setting a variable (``r N TEXT``, :data:`fmi_unguarded.SET_RULES`) and per
    variable its value reference, type, the numbers of the rules that refuse setting it before
    and in step mode (0: settable; from :func:`fmi_unguarded.set_rule`, the rule the Python
    layer applies where no guard is in front), min, max and name."""
    from .fmi_unguarded import SET_RULES, default_initial, set_rule
    root = ET.fromstring(md_xml)
    lines = [f"guid {root.get('guid')}"]
    lib = built_with_libpython()
    if lib:
        lines.append(f"libpython {lib}")
    lines += [f"r {n} {text}" for n, text in enumerate(SET_RULES) if n]
    for sv in root.find("ModelVariables"):
        typed = sv[0]
        causality = sv.get("causality", "local")
        variability = sv.get("variability", "continuous" if typed.tag == "Real" else "discrete")
        initial = sv.get("initial") or default_initial(causality, "start" in typed.attrib)
        before, step = (set_rule(causality, variability, initial, s) for s in (False, True))
        lo, hi = typed.get("min", "-"), typed.get("max", "-")
        lines.append(f"v {sv.get('valueReference')} {_TYPES[typed.tag]} {before} {step} {lo} {hi} "
                     f"{''.join(ch if ch.isalnum() or ch in '._[]' else '_' for ch in sv.get('name'))}")
    return ("\n".join(lines) + "\n").encode()


def source_digest(specs=None):
    """SHA-256 over every source file of the FMUs and the pythonfmu version: the same value
    from a source checkout and from an installed wheel (it hashes content, not paths)."""
    h = hashlib.sha256(metadata.version("pythonfmu").encode() + b"\0" + built_with_libpython().encode())
    for spec in (specs or FMUS.values()):
        for name, data in spec_sources(spec) + [(GUARD_BINARY, guard_binary())]:
            h.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
    return h.hexdigest()


# built only by `cstr-cosim bench` (its algebraic-loop ring), not by `cstr-cosim build`
BENCH_FMUS = {
    "Mix": FmuSpec("Mix", "cstr_mix_slave.py", "cstr_mix_lib", (), """
<p>y = a*u1 + b*u2, a direct feedthrough of both inputs (benchmark of algebraic loops).</p>"""),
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
    for sv in root.find("ModelVariables"):
        typed = sv[0]
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in (
            sv.get("name"), typed.tag, sv.get("causality", "local"), sv.get("variability", "continuous"),
            typed.get("start", ""), typed.get("unit", ""), sv.get("description", ""))) + "</tr>")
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
{spec.equations.strip()}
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
    md = entries["modelDescription.xml"]
    if GUID_PLACEHOLDER.encode() not in md:
        raise RuntimeError(f"{spec.name}: modelDescription.xml lacks the GUID placeholder")
    entries["documentation/index.html"] = _documentation(spec, md)
    linux = f"binaries/linux64/{spec.name}.so"
    if linux not in entries:
        raise RuntimeError(f"{spec.name}: pythonfmu wrote no {linux}")
    entries[f"binaries/linux64/{spec.name}.pythonfmu.so"] = entries.pop(linux)
    entries[linux] = guard_binary()
    entries[GUARD_RULES] = guard_rules(md)
    digest = hashlib.sha256()
    for name in sorted(entries):
        digest.update(name.encode() + b"\0" + hashlib.sha256(entries[name]).digest())
    guid = "{" + str(uuid.UUID(bytes=digest.digest()[:16], version=5)) + "}"
    entries["modelDescription.xml"] = md.replace(GUID_PLACEHOLDER.encode(), guid.encode())
    entries[GUARD_RULES] = entries[GUARD_RULES].replace(GUID_PLACEHOLDER.encode(), guid.encode())
    order = ["modelDescription.xml"] + sorted(n for n in entries if n != "modelDescription.xml")
    files.atomic_write_bytes(dest, files.zip_bytes(
        entries, order, compresslevel=9, create_system=3,
        mode=lambda name: 0o755 if name.startswith("binaries/") else 0o644))
    return guid


def build_fmu(name, dest_dir=DEFAULT_DEST):
    """Build one of the project's FMUs by name into ``dest_dir``; returns its path."""
    try:
        spec = FMUS[name]
    except KeyError:
        raise ValueError(f"unknown FMU {name!r}: valid names are {', '.join(FMUS)}") from None
    return build_spec(spec, dest_dir)


def build_spec(spec, dest_dir):
    """Build the FMU described by an :class:`FmuSpec` into ``dest_dir``; returns its path."""
    FmuBuilder = _installed_pythonfmu_builder()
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
        try:
            raw = FmuBuilder.build_FMU(script, dest=Path(tmp) / "out", project_files=[lib],
                                       canGetAndSetFMUstate=True, canSerializeFMUstate=True)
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


def _installed_pythonfmu_builder():
    """pythonfmu's FmuBuilder from the installed distribution. An FMU made with pythonfmu that
    ran in this process imports its own bundled copy of pythonfmu (without the binaries the
    builder needs) from its resources folder, which pythonfmu puts first on sys.path."""
    installed = Path(metadata.distribution("pythonfmu").locate_file("pythonfmu")).resolve()
    loaded = sys.modules.get("pythonfmu")
    if loaded is not None and Path(loaded.__file__).resolve().parent != installed:
        for name in [n for n in sys.modules if n == "pythonfmu" or n.startswith("pythonfmu.")]:
            del sys.modules[name]
        saved = list(sys.path)
        sys.path.insert(0, str(installed.parent))
        try:
            from pythonfmu.builder import FmuBuilder
        finally:
            sys.path[:] = saved
        return FmuBuilder
    from pythonfmu.builder import FmuBuilder
    return FmuBuilder


def build_all(dest_dir=DEFAULT_DEST, names=None):
    """Build the named FMUs (all by default); returns ``{name: path}``."""
    return {n: build_fmu(n, dest_dir) for n in (names or FMUS)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dest", default=str(DEFAULT_DEST), help="output folder")
    parser.add_argument("names", nargs="*", help=f"FMUs to build (default all: {', '.join(FMUS)})")
    args = parser.parse_args(argv)
    for name, path in build_all(args.dest, args.names).items():
        print(f"built {path}")


if __name__ == "__main__":
    main()
