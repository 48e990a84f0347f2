"""Case files (TOML): a closed-loop experiment as data, validated with clear errors.

Tables and keys::

    description = "..."                   # one line for `cstr-cosim list`
    label = "..."                         # the main run in figure legends (default: "exact law")
    compare_paper_law = false             # also integrate the paper's printed law
    [experiment] stop_time, step_size, method ("gauss-seidel" | "jacobi" | "model-exchange":
                 reactor and controller as FMI 3.0 Model Exchange FMUs, one ODE on the
                 master's solver, step_size the output interval), output_interval
    [plant]      Da1, Da2, model_form ("paper" | "mass_balance"), w0 = [w1, w2]
    [controller] law ("exact" | "linear"), k1, k2, k0, u_min, u_max (either one switches the
                 Controller FMU's limits on, limit_u = 1; a side left out has no limit),
                 Da1, Da2, model_form (its internal model; default: the plant's)
    [reference]  kind ("constant" | "step" | "smooth"), w2d, w1d (constant),
                 w2d_start, w2d_end, t_start, duration (step, smooth)
    [sensor]     noise_std, seed: measurement noise (a Sensor FMU between plant and controller)
    [fmus]       reactor, controller, reference, sensor: FMU files (default: the built ones)
    [variants.NAME] controller = {...}, plant = {...}, label: a further run with overrides
    [[claims]]   text, metric (dotted metrics key), min, max: a claim of the paper to check

A section's defaults are written once, in :data:`FILLED` (put into a loaded case) and
:data:`IMPLIED` (what a left-out key means).
"""

import copy
import math
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from cosim.fmitypes import RANGES
from cosim.schedule import METHODS

from cstr_sfl import ControllerParameters, ModelForm, ParameterError, PlantParameters, make_reference

# a case's experiment.method: the master's coupling schemes, or the loop in continuous time
# (reactor and controller as Model Exchange components of the FMI 3.0 set)
MODEL_EXCHANGE = "model-exchange"
CASE_METHODS = METHODS + (MODEL_EXCHANGE,)


SCHEMA = {
    "": {
        "description": str,
        "label": str,
        "compare_paper_law": bool,
        "experiment": dict,
        "plant": dict,
        "controller": dict,
        "reference": dict,
        "fmus": dict,
        "variants": dict,
        "claims": list,
        "sensor": dict,
    },
    "experiment": {"stop_time": float, "step_size": float, "method": str, "output_interval": float},
    "plant": {"Da1": float, "Da2": float, "model_form": str, "w0": list},
    "controller": {
        "law": str,
        "k1": float,
        "k2": float,
        "k0": float,
        "u_min": float,
        "u_max": float,
        "Da1": float,
        "Da2": float,
        "model_form": str,
    },
    "reference": {
        "kind": str,
        "w2d": float,
        "w1d": float,
        "w2d_start": float,
        "w2d_end": float,
        "t_start": float,
        "duration": float,
    },
    "fmus": {"reactor": str, "controller": str, "reference": str, "sensor": str},
    "sensor": {"noise_std": float, "seed": int},
    "variant": {"controller": dict, "plant": dict, "label": str},
    "claim": {"text": str, "metric": str, "min": float, "max": float},
}
REQUIRED = {"experiment": ("stop_time", "step_size"), "controller": ("k1", "k2")}
SECTIONS = ("experiment", "plant", "controller", "reference", "fmus", "sensor")
# A section's defaults, written once. FILLED: put into the case when it is loaded (a loaded
# case always holds them). IMPLIED: what a key left out means; the key stays out (a left-out
# limit is no limit, a left-out reference or sensor key is the FMU's own start value, these).
FILLED = {
    "experiment": {"method": "gauss-seidel"},
    "plant": {"Da1": 1.0, "Da2": 1.0, "model_form": "paper", "w0": [0.1, 0.1]},
    "controller": {"law": "exact"},
    "reference": {"kind": "constant"},
}
IMPLIED = {
    "controller": {"k0": 0.0, "u_min": -math.inf, "u_max": math.inf},
    "reference": {"w2d": 0.0, "w2d_start": 0.0, "w2d_end": 1.0, "t_start": 1.0, "duration": 2.0},
    "sensor": {"noise_std": 0.0, "seed": 0},
}


def default(section, key):
    """The value a left-out ``section.key`` stands for (:data:`FILLED` or :data:`IMPLIED`)."""
    return {**FILLED.get(section, {}), **IMPLIED.get(section, {})}[key]


LAWS = {"exact": "Controller", "linear": "LinearController"}
KINDS = {"constant": 0, "step": 1, "smooth": 2}


class CaseError(ValueError):
    """A bad case file: names the file, the key and what would be valid."""

    def __init__(self, file, key, problem, valid=""):
        self.file, self.key = str(file), key
        msg = f"{file}: {key}: {problem}" + (f" (valid: {valid})" if valid else "")
        super().__init__(msg)


@dataclass
class Case:
    """A validated case."""

    name: str
    path: Path
    description: str
    experiment: dict
    plant: dict
    controller: dict
    reference: dict
    fmus: dict = field(default_factory=dict)
    variants: dict = field(default_factory=dict)
    compare_paper_law: bool = False
    claims: list = field(default_factory=list)
    sensor: dict = field(default_factory=dict)
    label: str = ""

    @property
    def shipped(self):
        """Whether this is one of the cases shipped with the package."""
        p = list_cases().get(self.name)
        return p is not None and Path(p).resolve() == Path(self.path).resolve()

    def run_label(self, run):
        """The legend label of a run ("main" or a variant's name)."""
        if run == "main":
            return self.label or f"{self.controller['law']} law"
        return self.variants[run].get("label") or run.replace("_", " ")

    # -- derived objects --------------------------------------------------------------
    def plant_parameters(self, plant=None):
        p = plant or self.plant
        return PlantParameters(p["Da1"], p["Da2"], p["model_form"])

    def controller_parameters(self, controller=None, plant=None):
        c = controller or self.controller
        p = plant or self.plant
        model = PlantParameters(c.get("Da1", p["Da1"]), c.get("Da2", p["Da2"]), c.get("model_form", p["model_form"]))
        return ControllerParameters(
            model, c["k1"], c["k2"], *(c.get(k, default("controller", k)) for k in ("k0", "u_min", "u_max"))
        )

    def reference_trajectory(self):
        r = {**FILLED["reference"], **IMPLIED["reference"], **self.reference}
        kind = r["kind"]
        if kind == "constant":
            return make_reference("constant", value=r["w2d"])
        if kind == "step":
            return make_reference("step", r0=r["w2d_start"], r1=r["w2d_end"], t_step=r["t_start"])
        return make_reference("smooth", r0=r["w2d_start"], r1=r["w2d_end"], t0=r["t_start"], T=r["duration"])

    def step_time(self):
        """When the setpoint starts its last change (where the metrics' window starts): the
        start time for a constant setpoint, the step's time, the smooth transition's start;
        the start time when that lies beyond the stop time."""
        ref = self.reference_trajectory()
        t = {"step": getattr(ref, "t_step", 0.0), "smooth": getattr(ref, "t0", 0.0)}.get(ref.kind, 0.0)
        return t if 0.0 <= t <= self.experiment["stop_time"] else 0.0

    def targets(self, plant=None):
        """Where w1, w2 and u of the real plant ``plant`` (default: the case's) settle at the
        final setpoint: ``{"w1": w1d, "w2": w2d, "u": u_ss}`` (the plant's steady state)."""
        w2d = self.reference_trajectory()(self.experiment["stop_time"])[0]
        w1d, u_ss = self.plant_parameters(plant).setpoint(w2d)
        return {"w1": w1d, "w2": w2d, "u": u_ss}

    def runs(self):
        """``{run name: (plant dict, controller dict)}``: the case itself, then its variants."""
        out = {"main": (self.plant, self.controller)}
        for name, v in self.variants.items():
            p = dict(self.plant, **v.get("plant", {}))
            c = dict(self.controller, **v.get("controller", {}))
            out[name] = (p, c)
        return out

    def fmu_parameters(self, plant, controller):
        """``{"component.variable": value}`` for the closed-loop system."""
        model = self.controller_parameters(controller, plant).model
        params = {
            "reactor.Da1": plant["Da1"],
            "reactor.Da2": plant["Da2"],
            "reactor.model_form": int(ModelForm.parse(plant["model_form"])),
            "reactor.w1_0": plant["w0"][0],
            "reactor.w2_0": plant["w0"][1],
            "controller.Da1": model.Da1,
            "controller.Da2": model.Da2,
            "controller.model_form": int(model.model_form),
            "controller.k1": controller["k1"],
            "controller.k2": controller["k2"],
            "controller.k0": controller.get("k0", default("controller", "k0")),
        }
        if "u_min" in controller or "u_max" in controller:
            # a case's limit switches the Controller's limits on; the side it leaves out has none
            params["controller.limit_u"] = 1
            for key in ("u_min", "u_max"):
                params[f"controller.{key}"] = controller.get(key, default("controller", key))
        for key, value in self.sensor.items():
            params[f"sensor.{key}"] = value
        r = self.reference
        if self.uses_reference_fmu:
            params["reference.kind"] = KINDS[r["kind"]]
            for key in ("w2d_start", "w2d_end", "t_start", "duration"):
                if key in r:
                    params[f"reference.{key}"] = r[key]
        else:
            params["controller.w2d"] = r.get("w2d", default("reference", "w2d"))
        return params

    @property
    def uses_reference_fmu(self):
        return self.reference.get("kind", default("reference", "kind")) != "constant"


def shipped(folder):
    """``{name: path}`` of the TOML files shipped in this package's ``folder`` (resources)."""
    base = resources.files(__package__) / folder
    return {
        Path(f.name).stem: Path(str(f))
        for f in sorted(base.iterdir(), key=lambda f: f.name)
        if f.name.endswith(".toml")
    }


def list_cases():
    """``{name: path}`` of the shipped cases."""
    return shipped("case_files")


INT32 = RANGES["Integer"]  # an FMI 2.0 Integer is 32 bits


def check_value(path, key, value, want):
    """``value`` of the case key ``key`` checked against its type ``want``; returns it (a
    number as float). Raises :class:`CaseError` naming the file and the key."""
    if want is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif want is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, want)
    if not ok:
        expected = {float: "number", int: "integer"}.get(want, want.__name__)
        raise CaseError(path, key, f"{value!r} is a {type(value).__name__}, expected a {expected}")
    if want is int and not INT32[0] <= value <= INT32[1]:
        raise CaseError(path, key, f"{value!r} does not fit an FMI Integer", f"an integer {INT32[0]} .. {INT32[1]}")
    return float(value) if want is float else value


def _check_table(path, prefix, table, schema):
    for key, value in table.items():
        full = f"{prefix}{key}"
        if key not in schema:
            raise CaseError(path, full, "unknown key", ", ".join(sorted(schema)))
        table[key] = check_value(path, full, value, schema[key])


def check_sensor(case):
    """The measurement noise of a case: a finite standard deviation >= 0, a seed in the
    range the Sensor FMU declares (:data:`cstr_sfl.noise.SEED_RANGE`, the same constant)."""
    from cstr_sfl.noise import SEED_RANGE

    std = case.sensor.get("noise_std", default("sensor", "noise_std"))
    if not (math.isfinite(std) and std >= 0):
        raise CaseError(case.path, "sensor.noise_std", f"{std!r}", "a finite number >= 0")
    seed = case.sensor.get("seed", default("sensor", "seed"))
    if not SEED_RANGE[0] <= seed <= SEED_RANGE[1]:
        raise CaseError(
            case.path,
            "sensor.seed",
            f"{seed!r} is outside the Sensor FMU's range",
            f"an integer {SEED_RANGE[0]} .. {SEED_RANGE[1]}",
        )


# the reference trajectories' own parameter names -> the case file's keys
REFERENCE_KEYS = {
    "value": "w2d",
    "r0": "w2d_start",
    "r1": "w2d_end",
    "t_step": "t_start",
    "t0": "t_start",
    "T": "duration",
}
VARIANT_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")


def check_experiment(path, experiment):
    """Stop time, step and output interval: finite, > 0, the interval a whole multiple of
    the step (as the master requires)."""
    for key in ("stop_time", "step_size", "output_interval"):
        v = experiment.get(key)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise CaseError(path, f"experiment.{key}", f"{v!r}", "a finite number > 0")
    h, every = experiment["step_size"], experiment.get("output_interval")
    if every is not None:
        k = round(every / h)
        if k < 1 or abs(k * h - every) > 1e-9 * every:
            raise CaseError(
                path,
                "experiment.output_interval",
                f"{every!r} is not a whole multiple of experiment.step_size = {h!r}",
                f"k * {h!r} for an integer k >= 1, e.g. {max(k, 1) * h!r}",
            )


def check_claims(path, claims):
    """Each claim names a metric the case computes and a range with min <= max."""
    from .metrics import CASE_METRICS

    for i, claim in enumerate(claims):
        if claim["metric"] not in CASE_METRICS:
            raise CaseError(
                path, f"claims[{i}].metric", f"{claim['metric']!r} is not a metric", ", ".join(CASE_METRICS)
            )
        if claim.get("min", -math.inf) > claim.get("max", math.inf):
            raise CaseError(path, f"claims[{i}]", f"min {claim['min']!r} > max {claim['max']!r}")


def validate_case(case):
    """Every setting of ``case`` (and of its variants) checked through the model's own
    containers; raises :class:`CaseError` naming the case file and its key."""
    path = case.path
    for where, value, valid in (
        ("controller.law", case.controller.get("law"), LAWS),
        ("experiment.method", case.experiment.get("method"), CASE_METHODS),
        ("reference.kind", case.reference.get("kind", default("reference", "kind")), KINDS),
    ):
        if value not in valid:
            raise CaseError(path, where, f"{value!r}", ", ".join(valid))
    check_experiment(path, case.experiment)
    check_sensor(case)
    check_claims(path, case.claims)
    for name in case.variants:
        if name == "main" or not VARIANT_NAME.match(name):
            raise CaseError(
                path,
                f"variants.{name}",
                "is not a usable variant name",
                "letters, digits, '_' and '-', not 'main' (it names a CSV file)",
            )
    ctrl = None
    for run, (p, c) in case.runs().items():
        params = _check_run(case, "" if run == "main" else f"variants.{run}.", p, c)
        ctrl = params if run == "main" else ctrl
    _check_reference(case, ctrl)
    return case


def _finite_pair(w0):
    return (
        isinstance(w0, list)
        and len(w0) == 2
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in w0)
    )


def _check_run(case, where, p, c):
    """One run's plant ``p`` and controller ``c`` (``where``: the keys' prefix) through the
    model's containers; returns its :class:`ControllerParameters`."""
    path = case.path
    if not _finite_pair(p.get("w0")):
        raise CaseError(path, f"{where}plant.w0", f"{p.get('w0')!r} is not two finite numbers", "[w1_0, w2_0]")
    try:
        case.plant_parameters(p)
    except ParameterError as exc:
        raise CaseError(path, f"{where}plant.{exc.name}", f"{exc.value!r}", exc.valid) from None
    if c.get("law") not in LAWS:
        raise CaseError(path, f"{where}controller.law", f"{c.get('law')!r}", ", ".join(LAWS))
    try:
        return case.controller_parameters(c, p)
    except ParameterError as exc:
        raise CaseError(path, f"{where}controller.{exc.name}", f"{exc.value!r}", exc.valid) from None


def _check_reference(case, ctrl):
    """The reference trajectory, and a constant one's ``w1d`` against the main run's
    controller model ``ctrl``."""
    path, reference = case.path, case.reference
    try:
        ref = case.reference_trajectory()
    except ParameterError as exc:
        key = REFERENCE_KEYS.get(exc.name, exc.name)
        raise CaseError(
            path, f"reference.{key}", f"{exc.value!r}", exc.valid.replace(f"{exc.name} ", f"{key} ")
        ) from None
    if "w1d" in reference:
        if case.uses_reference_fmu:
            raise CaseError(path, "reference.w1d", "is only meaningful for a constant reference")
        try:
            ctrl.model.setpoint(ref.value, reference["w1d"])
        except ParameterError as exc:
            raise CaseError(path, f"reference.{exc.name}", f"{exc.value!r}", exc.valid) from None


def read_toml(name_or_path, shipped, what):
    """``(path, data)`` of a shipped file by name or of a file path; raises :class:`CaseError`."""
    path = shipped.get(str(name_or_path)) or Path(name_or_path)
    if path.is_dir():
        raise CaseError(path, what, f"is a folder, not a {what} file", ", ".join(shipped) + " or a .toml path")
    if not path.is_file():
        raise CaseError(path, what, f"no such {what} or file", ", ".join(shipped) + " or a .toml path")
    try:
        return path, tomllib.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise CaseError(
            path, "file", f"is not UTF-8 text (byte {exc.start}: {exc.reason})", "a TOML file in UTF-8"
        ) from None
    except OSError as exc:
        raise CaseError(path, "file", f"cannot be read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(path, "file", f"is not valid TOML: {exc}") from None


def load_case(name_or_path):
    """Load and validate a case by shipped name or file path; raises :class:`CaseError`.
    Stages: read the file, check its tables' keys and types, fill in the defaults
    (:data:`FILLED`), resolve the FMU files, validate (:func:`validate_case`)."""
    path, data = read_toml(name_or_path, list_cases(), "case")
    _check_tables(path, data)
    _check_variant_tables(path, data.get("variants", {}))
    _check_claim_tables(path, data.get("claims", []))
    sections = _with_defaults(path, data)
    case = Case(
        path.stem,
        path,
        data.get("description", ""),
        sections["experiment"],
        sections["plant"],
        sections["controller"],
        sections["reference"],
        _fmu_files(path, data["fmus"]),
        copy.deepcopy(data.get("variants", {})),
        data.get("compare_paper_law", False),
        data.get("claims", []),
        data["sensor"],
        data.get("label", ""),
    )
    return validate_case(case)


def _check_tables(path, data):
    """The top level's and every section's keys and types, the required keys present; every
    section is in ``data`` afterwards (empty when left out)."""
    _check_table(path, "", data, SCHEMA[""])
    for table in SECTIONS:
        data.setdefault(table, {})
        _check_table(path, f"{table}.", data[table], SCHEMA[table])
    for table, keys in REQUIRED.items():
        for key in keys:
            if key not in data[table]:
                raise CaseError(path, f"{table}.{key}", "is required")


def _check_variant_tables(path, variants):
    for vname, v in variants.items():
        if not isinstance(v, dict):
            raise CaseError(path, f"variants.{vname}", "must be a table")
        _check_table(path, f"variants.{vname}.", v, SCHEMA["variant"])
        for table in ("controller", "plant"):
            if table in v:
                _check_table(path, f"variants.{vname}.{table}.", v[table], SCHEMA[table])


def _check_claim_tables(path, claims):
    for i, claim in enumerate(claims):
        if not isinstance(claim, dict):
            raise CaseError(path, f"claims[{i}]", "must be a table", "text, metric, min, max")
        _check_table(path, f"claims[{i}].", claim, SCHEMA["claim"])
        for key in ("text", "metric"):
            if key not in claim:
                raise CaseError(path, f"claims[{i}].{key}", "is required")


def _with_defaults(path, data):
    """``{section: its table with the defaults of FILLED under it}`` for the sections with
    defaults; the plant's ``w0`` two finite numbers, as floats."""
    out = {table: {**copy.deepcopy(FILLED[table]), **data[table]} for table in FILLED}
    w0 = out["plant"]["w0"]
    if not _finite_pair(w0):
        raise CaseError(path, "plant.w0", f"{w0!r} is not two finite numbers", "[w1_0, w2_0]")
    out["plant"]["w0"] = [float(x) for x in w0]
    return out


def _fmu_files(path, fmus):
    """``{component: resolved path}`` of the case's ``[fmus]`` (relative to the case file)."""
    out = {}
    for key, rel in fmus.items():
        p = (path.parent / rel).resolve()
        if not p.is_file():
            raise CaseError(path, f"fmus.{key}", f"FMU file {str(p)!r} does not exist")
        out[key] = p
    return out
