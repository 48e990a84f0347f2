"""``cstr-cosim crosscheck DIR``: the FMI Cross-Check (github.com/modelica/fmi-cross-check,
FMI-CROSS-CHECK-RULES.md 4.1), as exporter and as importer, checked as fmpy's
``fmpy.cross_check.validate_vendor_repo`` checks a vendor tree.

Exporter: our Reactor, Controller and Reference FMUs under
``DIR/fmus/2.0/cs/linux64/cstr-cosim/<version>/<Model>/`` with ``<Model>.fmu``,
``<Model>_ref.opt``, ``<Model>_in.csv`` (inputs), ``<Model>_ref.csv`` (computed by running
the FMU with those settings) and ``README.md``.

Importer: the master ``cosim`` runs every model of the exporters we wrote (ours, and the
Reference FMUs placed under ``DIR/fmus/.../Reference-FMUs/<version>/`` with their oracle as
``_ref.csv``) and writes ``passed``, ``failed`` or ``rejected``, ``<Model>_out.csv`` and
``README.md`` (the reason, the measured deviation, the command) under
``DIR/results/2.0/cs/linux64/cosim/<version>/<exporter>/<version>/<Model>/``. The decision
is fmpy's ``fmpy.cross_check.validate_result`` on the files as written, the rule the
validator applies to a ``passed`` result. A model's ``_in.csv`` drives its inputs
(``cosim.simulate(..., input=)``, fmpy's input semantics).

Every model folder is written in a staging folder inside DIR and moved into place when it
is complete: a failure keeps the folders already done.
"""

import csv
import io
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np

FMI_VERSION, FMI_TYPE, PLATFORM = "2.0", "cs", "linux64"
EXPORTER = "cstr-cosim"  # our tool's name in fmus/
IMPORTER = "cosim"  # our master's name in results/ (python -m cosim)
REFERENCE_FMUS = "Reference-FMUs"
REFERENCE_FMUS_VERSION = "1258711a"  # the development build in tests/fixtures/reference-fmi2
MARKER = ".cstr-cosim-crosscheck"  # a DIR this command wrote
MAX_FMU_BYTES, MAX_FILE_BYTES = 10e6, 1e6  # fmpy's validator: FMUs <= 10 MB, other files <= 1 MB
PASSED, FAILED, REJECTED = "passed", "failed", "rejected"

# our experiments: the .opt of each exported model (dimensionless time)
START, STOP, STEP, RELTOL = 0.0, 10.0, 0.02, 1e-10

# Reactor_in.csv: u(t); a repeated time is a step (the value after it applies from then on)
REACTOR_INPUT = (
    ("time", "u"),
    [(0.0, 0.0), (1.0, 0.0), (1.0, 0.5), (3.0, 0.5), (5.0, -0.5), (6.0, -0.5), (6.0, 0.0), (10.0, 0.0)],
)
# Controller_in.csv: measurements ramping, w2d ramping 0 -> 0.5 over [4, 6] with its slope
# w2d_der, and a w2d_der2 pulse on [7, 8]
CONTROLLER_INPUT = (
    ("time", "w1", "w2", "w2d", "w2d_der", "w2d_der2"),
    [
        (0.0, 0.1, 0.1, 0.0, 0.0, 0.0),
        (1.0, 0.1, 0.1, 0.0, 0.0, 0.0),
        (3.0, 1.1, 0.3, 0.0, 0.0, 0.0),
        (4.0, 1.1, 0.5, 0.0, 0.0, 0.0),
        (4.0, 1.1, 0.5, 0.0, 0.25, 0.0),
        (6.0, 1.1, 0.5, 0.5, 0.25, 0.0),
        (6.0, 1.1, 0.5, 0.5, 0.0, 0.0),
        (7.0, 1.1, 0.5, 0.5, 0.0, 0.0),
        (7.0, 1.1, 0.5, 0.5, 0.0, -0.2),
        (8.0, 1.1, 0.5, 0.5, 0.0, -0.2),
        (8.0, 1.1, 0.5, 0.5, 0.0, 0.0),
        (10.0, 0.6, 0.45, 0.5, 0.0, 0.0),
    ],
)

MODELS = {
    "Reactor": dict(
        input=REACTOR_INPUT,
        about="""\
The isothermal CSTR of the paper, dimensionless: `w1' = a w1 + u`, `w2' = Da1 w1 - w2 - Da2 w2^2`
with `a = 1 - Da1` (defaults Da1 = Da2 = 1, so w1 integrates u), w(0) = (0.1, 0.1), integrated
inside each communication step by Dormand-Prince 5(4) (rtol 1e-10). Input `u`, outputs `w1`, `w2`.
`Reactor_in.csv` steps u to 0.5 at t = 1, ramps it to -0.5 over [3, 5], steps it to 0 at t = 6:
w1 climbs to 1.1, stays, drops to 0.6; w2 follows to the root of w2 + w2^2 = 0.6.""",
    ),
    "Controller": dict(
        input=CONTROLLER_INPUT,
        about="""\
The exact state-feedback-linearization law for the CSTR: `u = (-f_v + k1 v1 + k2 v2)/Da1` with
`v1 = e2 = w2 - w2d`, `v2 = Da1 w1 - w2 - Da2 w2^2 - w2d'` and
`f_v = a[v1 + v2 + w2d + w2d' + Da2 (v1 + w2d)^2] - [1 + 2 Da2 (v1 + w2d)](v2 + w2d') - w2d''`
(defaults Da1 = Da2 = 1, k1 = -2, k2 = -3, no integral action, no limits). Inputs `w1`, `w2`,
`w2d`, `w2d_der`, `w2d_der2`; outputs `u` (direct feedthrough), `e2`, `v2`.
`Controller_in.csv` ramps the measurements, ramps w2d from 0 to 0.5 over [4, 6] with its slope
in w2d_der and pulses w2d_der2 to -0.2 on [7, 8], so that every term of the law acts.""",
    ),
    "Reference": dict(
        input=None,
        about="""\
The reference trajectory generator for w2: outputs `w2d`, `w2d_der`, `w2d_der2`; no inputs.
Its defaults (kind = 0: the constant w2d_start = 0) make every output 0 over the whole run, so
this reference shows that the FMU loads, initializes and steps, not more: the cross-check
rules give an importer no way to set parameters (kind = 1 step, 2 quintic transition).""",
    ),
}


class CrosscheckError(ValueError):
    """A bad DIR or Reference FMUs folder: one line naming it and what is valid (exit 2)."""


class CrosscheckFailure(RuntimeError):
    """A model that could not be exported (its reference not computed or too large): exit 1."""


# ---------------------------------------------------------------------------- CSV and files


def csv_text(values):
    """A structured array as cross-check CSV: the names quoted with double quotes, numbers as
    C float literals (shortest round-trip repr), booleans 0 and 1, no comments."""
    names = values.dtype.names
    lines = [",".join(f'"{n}"' for n in names)]
    for row in values:
        cells = []
        for v in row:
            if isinstance(v, (bool, np.bool_)):
                cells.append("1" if v else "0")
            elif isinstance(v, (int, np.integer)):
                cells.append(str(int(v)))
            else:
                cells.append(repr(float(v)))
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


def table(spec):
    """``(names, rows)`` -> a structured array of float64 columns."""
    names, rows = spec
    return np.array([tuple(map(float, r)) for r in rows], dtype=[(n, np.float64) for n in names])


def opt_text(start, stop, step, rtol):
    return f"StartTime, {start!r}\nStopTime, {stop!r}\nStepSize, {step!r}\nRelTol, {rtol!r}\n"


def _write(path, data):
    data = data.encode("utf-8") if isinstance(data, str) else data
    limit = MAX_FMU_BYTES if path.suffix == ".fmu" else MAX_FILE_BYTES
    if len(data) > limit:
        raise CrosscheckFailure(f"{path.name}: {len(data)} bytes, above the cross-check limit of {limit:.0f} bytes")
    path.write_bytes(data)


def read_xc_csv(path, variable_names=None):
    """A CSV as fmpy's cross-check validator reads it (``validate_vendor_repo.read_csv``)."""
    from fmpy.cross_check.validate_vendor_repo import read_csv

    return read_csv(str(path), variable_names=variable_names)


def validate(result_csv, ref_csv, opt):
    """fmpy's verdict on a result (None: it passes), as the validator computes it."""
    from fmpy.cross_check import validate_result

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy.ndimage.filters is deprecated
        return validate_result(
            result=read_xc_csv(result_csv),
            reference=read_xc_csv(ref_csv),
            t_start=opt["StartTime"],
            t_stop=opt["StopTime"],
        )


# ---------------------------------------------------------------------------- the tree


def check_dir(root):
    """DIR must be a new or empty folder, or one this command wrote (it holds MARKER), and
    writable; returns it as a Path. Raises CrosscheckError naming what is wrong."""
    root = Path(root)
    valid = "valid: a new or empty folder, or a tree an earlier 'cstr-cosim crosscheck' wrote"
    if root.exists() and not root.is_dir():
        raise CrosscheckError(f"crosscheck DIR {root}: is a file, not a folder ({valid})")
    existing = root
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise CrosscheckError(f"crosscheck DIR {root}: {existing} is a file, not a folder ({valid})")
    if root.is_dir():
        entries = sorted(p.name for p in root.iterdir())
        if entries and MARKER not in entries:
            shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
            raise CrosscheckError(f"crosscheck DIR {root}: holds files this command did not write ({shown}; {valid})")
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=root, prefix=".probe", delete=True)
        probe.close()
    except OSError as exc:
        raise CrosscheckError(
            f"crosscheck DIR {root}: cannot write there ({exc.strerror or exc}; {valid}, writable)"
        ) from None
    (root / MARKER).write_text("written by cstr-cosim crosscheck; it replaces its own folders\n")
    return root


def fmu_dir(root, tool, version):
    return Path(root, "fmus", FMI_VERSION, FMI_TYPE, PLATFORM, tool, version)


def result_dir(root, importer_version, exporter, exporter_version):
    return Path(
        root, "results", FMI_VERSION, FMI_TYPE, PLATFORM, IMPORTER, importer_version, exporter, exporter_version
    )


class Staging:
    """Model folders written in ``DIR/.staging.*`` and moved into place once complete."""

    def __init__(self, root):
        self.dir = Path(tempfile.mkdtemp(prefix=".staging.", dir=root))

    def folder(self, name):
        path = self.dir / f"{len(list(self.dir.iterdir()))}-{name}"
        path.mkdir()
        return path

    def install(self, staged, final):
        final.parent.mkdir(parents=True, exist_ok=True)
        old = None
        if final.exists():
            old = self.dir / f"old-{staged.name}"
            os.replace(final, old)
        os.replace(staged, final)
        if old is not None:
            shutil.rmtree(old)
        return final

    def close(self):
        shutil.rmtree(self.dir, ignore_errors=True)


# ---------------------------------------------------------------------------- exporter


def _outputs(md):
    return [v.name for v in md.modelVariables if v.causality == "output"]


def _rename(values, prefix):
    """``comp.var`` columns of a cosim result -> ``var``."""
    names = ["time"] + [n[len(prefix) + 1 :] if n.startswith(prefix + ".") else n for n in values.dtype.names[1:]]
    out = values.copy()
    out.dtype.names = names
    return out


def reference_result(name, fmu, inputs):
    """``(values, how)``: the model's outputs over our experiment. With inputs fmpy's
    simulate_fmu (a tool other than the importer makes the oracle), else our master."""
    from fmpy import read_model_description, simulate_fmu
    import fmpy

    outputs = _outputs(read_model_description(str(fmu)))
    if inputs is not None:
        res = simulate_fmu(
            str(fmu),
            start_time=START,
            stop_time=STOP,
            output_interval=STEP,
            relative_tolerance=RELTOL,
            input=inputs,
            output=outputs,
        )
        how = (
            f'fmpy {fmpy.__version__} `simulate_fmu("{name}.fmu", start_time={START!r}, '
            f"stop_time={STOP!r}, output_interval={STEP!r}, relative_tolerance={RELTOL!r}, "
            f'input=read_csv("{name}_in.csv"), output={outputs!r})`: at each communication '
            "point it sets the inputs (linearly interpolated, the value after a step at a "
            "repeated time) and holds them over the step; a direct-feedthrough output is "
            "recorded after the step, from the inputs set at its start"
        )
        return res, how
    import cosim
    from cosim import Component, System

    with System([Component(name, fmu)], name=name) as system:
        res = cosim.simulate(
            system, start_time=START, stop_time=STOP, step_size=STEP, record=[f"{name}.{o}" for o in outputs]
        )
    if not res.success:
        raise CrosscheckFailure(f"{name}: the reference run did not complete: {res.message}")
    how = (
        f"our master, `python -m cosim simulate {name}.fmu --start-time {START!r} --stop-time "
        f"{STOP!r} --step-size {STEP!r} --record {' '.join(outputs)}`"
    )
    return _rename(res.values, name), how


def export_model(name, fmu, folder, version):
    """Write one exported model's files into ``folder`` (a staging folder)."""
    spec = MODELS[name]
    inputs = table(spec["input"]) if spec["input"] is not None else None
    _write(folder / f"{name}.fmu", Path(fmu).read_bytes())
    _write(folder / f"{name}_ref.opt", opt_text(START, STOP, STEP, RELTOL))
    if inputs is not None:
        _write(folder / f"{name}_in.csv", csv_text(inputs))
    values, how = reference_result(name, folder / f"{name}.fmu", inputs)
    _write(folder / f"{name}_ref.csv", csv_text(values))
    inputs_line = (
        (
            f"- `{name}_in.csv`: the inputs {', '.join(inputs.dtype.names[1:])} (linear "
            "interpolation; a repeated time is a step)\n"
        )
        if inputs is not None
        else ""
    )
    _write(
        folder / "README.md",
        f"""# {name} (cstr-cosim {version})

{spec["about"]}

FMI 2.0 co-simulation FMU made with pythonfmu 0.7.0 by `cstr-cosim build` (cstr-cosim {version});
it needs a CPython 3.9+ whose shared libpython the host has loaded (see the project README).
Parameters stay at their defaults.

- `{name}_ref.opt`: StartTime {START!r}, StopTime {STOP!r}, StepSize {STEP!r} (the communication
  step), RelTol {RELTOL!r}
{inputs_line}- `{name}_ref.csv`: {len(values)} rows of {", ".join(values.dtype.names[1:])}, computed with
  {how}.
""",
    )


# ---------------------------------------------------------------------------- Reference FMUs

NUMERIC_TYPES = ("Real", "Integer", "Enumeration", "Boolean")


def reference_sources(src):
    """``[(model, fmu, oracle, inputs or None)]`` of a folder in the Reference FMUs' release
    layout (``<Model>.fmu`` beside ``<Model>_out.csv``)."""
    src = Path(src)
    valid = "valid: a folder of <Model>.fmu with <Model>_out.csv, as the Reference FMUs ship them"
    if not src.is_dir():
        raise CrosscheckError(
            f"--reference-fmus {src}: is {'a file' if src.exists() else 'missing'}, not a folder ({valid})"
        )
    from cosim.files import model_description

    found = []
    for fmu in sorted(src.glob("*.fmu")):
        oracle = fmu.with_name(f"{fmu.stem}_out.csv")
        if oracle.is_file():
            try:  # everything checked before anything is written
                oracle_as_reference(oracle, model_description(fmu))  # within cosim's archive limits
            except Exception as exc:
                raise CrosscheckError(
                    f"--reference-fmus {src}: {oracle.name} or {fmu.name} is not "
                    f"usable ({exc}; {valid}, numbers in the CSV)"
                ) from None
            inputs = fmu.with_name(f"{fmu.stem}_in.csv")
            if inputs.is_file():
                try:
                    inputs.read_text(encoding="utf-8")
                    read_xc_csv(inputs)
                except (UnicodeDecodeError, ValueError, IndexError) as exc:
                    raise CrosscheckError(
                        f"--reference-fmus {src}: {inputs.name} is not usable ({exc}; "
                        "valid: a UTF-8 CSV of numbers, time first, the inputs by name)"
                    ) from None
            found.append((fmu.stem, fmu, oracle, inputs if inputs.is_file() else None))
    if not found:
        raise CrosscheckError(f"--reference-fmus {src}: holds no <Model>.fmu with its <Model>_out.csv ({valid})")
    return found


def oracle_as_reference(oracle, md):
    """``(csv text, kept columns, dropped {column: why}, times)``: the oracle with the columns
    the cross-check rules allow (variables of the model description, numeric; Boolean 0/1),
    cells copied as written."""
    rows = list(csv.reader(io.StringIO(Path(oracle).read_text(encoding="utf-8"))))
    header, body = rows[0], [r for r in rows[1:] if r]
    types = {v.name: v.type for v in md.modelVariables}
    keep, dropped = [0], {}
    for j, name in enumerate(header[1:], 1):
        if name not in types:
            dropped[name] = "not a variable of this FMU's modelDescription.xml"
        elif types[name] not in NUMERIC_TYPES:
            dropped[name] = f"a {types[name]} (the rules allow only numbers)"
        else:
            keep.append(j)

    def cell(j, text):
        if types.get(header[j]) == "Boolean":
            text = {"true": "1", "false": "0"}.get(text.strip().lower(), text)
        try:
            float(text)
        except ValueError:
            raise ValueError(f"{header[j]} = {text!r} is not a number") from None
        return text.strip()

    if not header or header[0] != "time" or not body:
        raise ValueError("the first line must name the columns, time first, and rows follow")
    lines = [",".join(f'"{header[j]}"' for j in keep)]
    lines += [",".join(cell(j, r[j]) for j in keep) for r in body]
    times = [float(r[0]) for r in body]
    return "\n".join(lines) + "\n", [header[j] for j in keep[1:]], dropped, times


def place_reference_fmu(model, fmu, oracle, inputs, folder, license_text):
    """The Reference FMU as an exporter's folder: FMU, oracle as ``_ref.csv``, ``_ref.opt``
    (DefaultExperiment; the span of the oracle), the license, a README."""
    from fmpy import read_model_description

    md = read_model_description(str(fmu))
    text, kept, dropped, times = oracle_as_reference(oracle, md)
    de = md.defaultExperiment
    steps = np.diff(times)
    step = (
        float(de.stepSize) if de is not None and de.stepSize else float(f"{steps[steps > 0].min():.12g}")
    )  # 0.1, not 0.09999999999999987
    rtol = float(de.tolerance) if de is not None and de.tolerance else 1e-4
    _write(folder / f"{model}.fmu", Path(fmu).read_bytes())
    _write(folder / f"{model}_ref.csv", text)
    _write(folder / f"{model}_ref.opt", opt_text(times[0], times[-1], step, rtol))
    if inputs is not None:
        _write(folder / f"{model}_in.csv", Path(inputs).read_bytes())
    if license_text is not None:
        _write(folder / "LICENSE.txt", license_text)
    stop_note = ""
    if de is not None and de.stopTime and float(de.stopTime) != times[-1]:
        stop_note = (
            f" (the DefaultExperiment says stopTime {de.stopTime}; the model ends the "
            f"simulation itself and the oracle ends at {times[-1]!r})"
        )
    step_from = "the DefaultExperiment" if de is not None and de.stepSize else "the oracle's smallest time step"
    drop_note = "".join(f"\n  - dropped `{c}`: {why}" for c, why in dropped.items())
    _write(
        folder / "README.md",
        f"""# {model} (Reference FMUs {REFERENCE_FMUS_VERSION})

The Reference FMU {model} of the Modelica Association (BSD-2-Clause, `LICENSE.txt`), as the
importer received it: `{model}.fmu` and its oracle `{model}_out.csv`, the result of the
Reference FMUs' own fmusim over the default experiment.

- `{model}_ref.csv`: the oracle in cross-check CSV form (quoted names, Boolean 0/1, the numbers
  as written), columns {", ".join(kept)}{drop_note}
- `{model}_ref.opt`: StartTime and StopTime the oracle's first and last time{stop_note},
  StepSize {step!r} ({step_from}),
  RelTol {rtol!r}
""",
    )


# ---------------------------------------------------------------------------- importer


def simulate_model(model, fmu, opt, names, inputs=None):
    """Our master on one FMU (with the ``_in.csv`` table ``inputs`` as its input signals):
    ``(values with the reference's names or None, status, message)`` with status PASSED (ran;
    to be validated), FAILED or REJECTED."""
    import cosim
    from cosim import Component, CosimError, System, SystemDescriptionError

    if opt["StepSize"] == 0:
        return None, REJECTED, "StepSize 0 (a variable-step solver) in the .opt"
    table = None
    if inputs is not None:
        table = inputs.copy()
        table.dtype.names = [table.dtype.names[0]] + [f"{model}.{n}" for n in inputs.dtype.names[1:]]
    try:
        with System([Component(model, fmu)], name=model) as system:
            res = cosim.simulate(
                system,
                start_time=opt["StartTime"],
                stop_time=opt["StopTime"],
                step_size=opt["StepSize"],
                record=[f"{model}.{n}" for n in names],
                input=table,
            )
    except SystemDescriptionError as exc:
        return None, REJECTED, f"cosim refuses the model: {exc}"
    except CosimError as exc:
        rows = exc.result.values if exc.result is not None else None
        return (
            (_rename(rows, model) if rows is not None and len(rows) else None),
            FAILED,
            f"the run failed: {str(exc).splitlines()[0]}",
        )
    return _rename(res.values, model), PASSED, f"{res.status}: {res.message}"


def deviation(values, reference):
    """The largest |ours - reference| per column at the reference's times inside our span
    (ours interpolated linearly), as text."""
    t, t_ref = values["time"], reference[reference.dtype.names[0]]
    inside = (t_ref >= t[0]) & (t_ref <= t[-1])
    parts = []
    for n in reference.dtype.names[1:]:
        if n in values.dtype.names and inside.any():
            ours = np.interp(t_ref[inside], t, values[n].astype(float))
            parts.append(f"{n} {np.max(np.abs(ours - reference[n][inside])):.3g}")
    span = f" (ours ends at t = {t[-1]!r}, the reference at {t_ref[-1]!r})" if t[-1] < t_ref[-1] else ""
    return ", ".join(parts) + span if parts else ""


def import_model(model_dir, folder, version):
    """Import one exported model with our master; write the outcome file, ``_out.csv`` (when
    there are rows) and README.md into ``folder``. Returns ``(outcome, reason)``."""
    from fmpy import read_model_description
    from fmpy.util import read_ref_opt_file

    model = model_dir.name
    fmu = model_dir / f"{model}.fmu"
    ref_csv = model_dir / f"{model}_ref.csv"
    opt = read_ref_opt_file(str(model_dir / f"{model}_ref.opt"))
    reference = read_xc_csv(ref_csv)
    names = list(reference.dtype.names[1:])
    md = read_model_description(str(fmu))
    values, measured = None, ""
    inputs = None
    if (model_dir / f"{model}_in.csv").is_file():
        inputs = read_xc_csv(model_dir / f"{model}_in.csv")
    if md.coSimulation is None:
        outcome, reason = REJECTED, "not a co-simulation FMU"
    else:
        values, outcome, reason = simulate_model(model, fmu, opt, names, inputs)
    out_csv = folder / f"{model}_out.csv"
    if values is not None:
        _write(out_csv, csv_text(values))
        measured = deviation(read_xc_csv(out_csv), reference)
    if outcome == PASSED:  # ran: fmpy's rule decides
        problem = validate(out_csv, ref_csv, opt)
        if problem is not None:
            outcome, reason = FAILED, f"{problem} ({reason})"
        else:
            reason = f"fmpy.cross_check.validate_result finds no problem ({reason})"
    (folder / outcome).write_bytes(b"")
    _write(
        folder / "README.md",
        _import_readme(model, opt, names, inputs is not None, (outcome, reason, measured), version),
    )
    return outcome, reason


def _import_readme(model, opt, names, has_inputs, result, version):
    """The README.md of one imported model: the same run from the shell, the outcome
    (``result``: outcome, reason, largest deviation) and who decided it."""
    outcome, reason, measured = result
    command = (
        f"python -m cosim simulate {model}.fmu --start-time {opt['StartTime']!r} --stop-time "
        f"{opt['StopTime']!r} --step-size {opt['StepSize']!r} --record "
        + " ".join(names)
        + (f" --input-file {model}_in.csv" if has_inputs else "")
        + f" --output-file {model}_out.csv"
    )
    import fmpy

    return f"""# {model}: {outcome}

Imported by cosim, the co-simulation master of cstr-cosim {version} (on fmpy {fmpy.__version__}),
with `cstr-cosim crosscheck`; the same run from the shell (one FMU: its outputs are recorded
too, every column named as the reference names it):

    {command}

Outcome: **{outcome}**: {reason}.
{f"Largest deviation from {model}_ref.csv at its times: {measured}." if measured else ""}
The decision is fmpy's `fmpy.cross_check.validate_result` on `{model}_out.csv` against the
exporter's `{model}_ref.csv` and `{model}_ref.opt` (every reference variable present, the run
covering StartTime to StopTime, at most 10 % of the samples outside the epsilon band).
"""


# ---------------------------------------------------------------------------- the command


def run(root, artifacts, reference_fmus=None, log=print):
    """Write the cross-check tree into ``root``; returns ``[(exporter, model, outcome,
    reason)]`` of the imports and the problems fmpy's validator reports on the tree."""
    from cosim.console import package_version
    from .fmu_sets import ensure_built

    version = package_version("cstr_cosim")
    sources = reference_sources(reference_fmus) if reference_fmus is not None else []
    root = check_dir(root)  # both checked before anything is written
    built, _ = ensure_built(artifacts, log=log)
    staging = Staging(root)
    outcomes = []
    try:
        exporters = [(EXPORTER, version)]
        ours = fmu_dir(root, EXPORTER, version)
        for name in MODELS:
            folder = staging.folder(name)
            export_model(name, Path(built, f"{name}.fmu"), folder, version)
            log(f"exported {staging.install(folder, ours / name)}")
        if sources:
            exporters.append((REFERENCE_FMUS, REFERENCE_FMUS_VERSION))
            theirs = fmu_dir(root, REFERENCE_FMUS, REFERENCE_FMUS_VERSION)
            license_file = Path(reference_fmus, "LICENSE.txt")
            license_text = license_file.read_text(encoding="utf-8") if license_file.is_file() else None
            for model, fmu, oracle, inputs in sources:
                folder = staging.folder(model)
                place_reference_fmu(model, fmu, oracle, inputs, folder, license_text)
                staging.install(folder, theirs / model)
        for exporter, exporter_version in exporters:
            models = fmu_dir(root, exporter, exporter_version)
            dest = result_dir(root, version, exporter, exporter_version)
            for model_dir in sorted(p for p in models.iterdir() if p.is_dir()):
                if (model_dir / "notCompliantWithLatestRules").exists():
                    continue
                folder = staging.folder(model_dir.name)
                outcome, reason = import_model(model_dir, folder, version)
                staging.install(folder, dest / model_dir.name)
                outcomes.append((exporter, model_dir.name, outcome, reason))
    finally:
        staging.close()
    return outcomes, validate_tree(root)


def validate_tree(root):
    """fmpy's ``validate_vendor_repo.validate_repo`` on the tree: ``(fmus, results, problems)``."""
    from fmpy.cross_check.validate_vendor_repo import validate_repo

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return validate_repo(str(Path(root).resolve()))
