"""Studies: many co-simulations of a base case, as data (TOML), run serially or as tasks on
dask.distributed, written as one table plus figures and a report section.

Study file::

    description = "..."
    base = "case2"                       # a shipped case, or a case file relative to the study
    seed = 1                             # for [random]
    continuous_reference = false         # also compute max_abs_error_continuous (costs a solve_ivp)
    [overrides] "table.key" = value      # on every run (false removes the key)
    [axes]      "table.key" = [v, ...] | {linspace = [a, b, n]} | {logspace = [a, b, n]}
    [random]    n = 200, "table.key" = {uniform = [lo, hi], relative = true}
    [[figures]] kind = "histogram" | "lines" | "loglog", x, y, group, title, file, fit_below

Tables are those of a case file: experiment, plant, controller, reference, sensor.
"""
import copy
import csv
import io
import itertools
import json
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.results import atomic_write_text

from .cases import CaseError, SCHEMA, load_case, read_toml

STUDY_DIR = Path(__file__).resolve().parent.parent / "studies"
TABLES = ("experiment", "plant", "controller", "reference", "sensor")
STUDY_KEYS = {"description", "base", "seed", "continuous_reference", "overrides", "axes", "random",
              "figures"}
FIGURE_KINDS = ("histogram", "lines", "loglog")
METRIC_COLUMNS = ["settling_time.w1", "settling_time.w2", "settling_time.u", "overshoot.w1",
                  "overshoot.w2", "iae", "ise", "itae", "peak_abs_u", "final.w1", "final.w2",
                  "final.u", "offset_w2", "growth", "stable"]
CONT_COLUMNS = ["max_abs_error_continuous.w1", "max_abs_error_continuous.w2",
                "max_abs_error_continuous.u"]


@dataclass
class Study:
    name: str
    path: Path
    description: str
    base: Path
    runs: list                         # [{dotted key: value}] in run order
    parameters: list                   # the dotted keys that vary
    figures: list
    continuous_reference: bool = False
    overrides: dict = field(default_factory=dict)


def list_studies():
    return {p.stem: p for p in sorted(STUDY_DIR.glob("*.toml"))}


def _key(path, key, where):
    table, _, name = key.partition(".")
    if table not in TABLES or name not in SCHEMA[table]:
        valid = ", ".join(f"{t}.{k}" for t in TABLES for k in SCHEMA[t])
        raise CaseError(path, f"{where}.{key}", "is not a case parameter", valid)
    return table, name


def _values(path, key, spec):
    if isinstance(spec, list):
        if not spec:
            raise CaseError(path, f"axes.{key}", "is an empty list")
        return spec
    if isinstance(spec, dict) and len(spec) == 1:
        (kind, args), = spec.items()
        if kind in ("linspace", "logspace") and isinstance(args, list) and len(args) == 3:
            a, b, n = args
            if not isinstance(n, int) or n < 1:
                raise CaseError(path, f"axes.{key}.{kind}", f"count {n!r} must be an integer >= 1")
            if kind == "linspace":
                return [float(x) for x in np.linspace(a, b, n)]
            if not (a > 0 and b > 0):
                raise CaseError(path, f"axes.{key}.logspace", "bounds must be > 0")
            return [float(x) for x in np.geomspace(a, b, n)]
    raise CaseError(path, f"axes.{key}", f"{spec!r}", "a list, {linspace = [a, b, n]} or {logspace = [a, b, n]}")


def load_study(name_or_path):
    """Load, validate and expand a study; raises :class:`CaseError` (file, key, what is valid)."""
    path, data = read_toml(name_or_path, list_studies(), "study")
    for key in data:
        if key not in STUDY_KEYS:
            raise CaseError(path, key, "unknown key", ", ".join(sorted(STUDY_KEYS)))
    if "base" not in data:
        raise CaseError(path, "base", "is required", "a shipped case name or a case file")
    base = data["base"]
    from .cases import list_cases
    base_path = list_cases().get(base) or (path.parent / base)
    if not Path(base_path).is_file():
        raise CaseError(path, "base", f"{base!r} is neither a shipped case nor a file")
    overrides = data.get("overrides", {})
    for key in overrides:
        _key(path, key, "overrides")
    axes = {}
    for key, spec in data.get("axes", {}).items():
        _key(path, key, "axes")
        axes[key] = _values(path, key, spec)
    random_spec = dict(data.get("random", {}))
    n = random_spec.pop("n", 0)
    if not isinstance(n, int) or n < 0:
        raise CaseError(path, "random.n", f"{n!r} must be an integer >= 0")
    seed = data.get("seed", 0)
    rng = np.random.default_rng(seed)
    samples = [{} for _ in range(max(n, 1))]
    for key in sorted(random_spec):
        spec = random_spec[key]
        _key(path, key, "random")
        if not (isinstance(spec, dict) and isinstance(spec.get("uniform"), list) and len(spec["uniform"]) == 2):
            raise CaseError(path, f"random.{key}", f"{spec!r}", "{uniform = [lo, hi], relative = true|false}")
        lo, hi = spec["uniform"]
        draws = rng.uniform(lo, hi, size=n)
        for s, x in zip(samples, draws):
            s[key] = ("relative", float(x)) if spec.get("relative", False) else float(x)
    names = list(axes)
    runs = []
    for sample in samples:
        for combo in itertools.product(*(axes[k] for k in names)) if names else [()]:
            run = dict(sample)
            run.update(zip(names, combo))
            runs.append(run)
    figures = data.get("figures", [])
    for i, fig in enumerate(figures):
        if fig.get("kind") not in FIGURE_KINDS:
            raise CaseError(path, f"figures[{i}].kind", f"{fig.get('kind')!r}", ", ".join(FIGURE_KINDS))
        for key in ("x", "file"):
            if key not in fig:
                raise CaseError(path, f"figures[{i}].{key}", "is required")
    study = Study(path.stem, path, data.get("description", ""), Path(base_path), runs,
                  names + sorted(random_spec), figures, data.get("continuous_reference", False),
                  overrides)
    # every run must make a valid case: check them all before anything runs
    for i, run in enumerate(study.runs):
        try:
            make_case(study.base, overrides, run)
        except CaseError as exc:
            raise CaseError(path, f"run {i} ({_label(run)})", str(exc)) from None
    return study


def _label(run):
    return ", ".join(f"{k}={_plain(v)}" for k, v in run.items())


def _plain(v):
    return v[1] if isinstance(v, tuple) else v


def make_case(base_path, overrides, run):
    """The base case with the study's overrides and one run's values applied, re-validated."""
    case = load_case(base_path)
    case = copy.deepcopy(case)
    for key, value in list(overrides.items()) + list(run.items()):
        table, name = key.split(".", 1)
        target = getattr(case, table)
        if isinstance(value, tuple):                  # ("relative", factor) of the base value
            base_value = target.get(name)
            if base_value is None:
                raise CaseError(base_path, key, "has no base value to scale")
            value = base_value * value[1]
        if value is False and SCHEMA[table].get(name) is not bool:
            target.pop(name, None)
        else:
            target[name] = float(value) if SCHEMA[table][name] is float else value
    from .cases import ParameterError
    try:
        case.plant_parameters()
        ctrl = case.controller_parameters()
        ref = case.reference_trajectory()
        if "w1d" in case.reference:
            ctrl.model.setpoint(ref.value, case.reference["w1d"])
    except ParameterError as exc:
        raise CaseError(base_path, exc.name, f"{exc.value!r}", exc.valid) from None
    return case


def run_task(task):
    """One co-simulation of a study (runs in a worker process). Never raises: a failure is
    a row with its error."""
    index, base_path, overrides, run, fmu_dir, continuous = task
    row = {"run": index}
    row.update({k: _plain(v) for k, v in run.items()})
    try:
        case = make_case(base_path, overrides, run)
        for k, v in run.items():                       # the value actually used
            table, name = k.split(".", 1)
            row[k] = getattr(case, table).get(name)
        import cosim
        from .runner import case_system
        from .metrics import trace_metrics
        exp = case.experiment
        res = cosim.simulate(case_system(case, Path(fmu_dir), case.controller["law"]),
                             parameters=case.fmu_parameters(case.plant, case.controller),
                             method=exp["method"])
        ref = case.reference_trajectory()
        t = res["time"]
        w2d = np.array([ref(x)[0] for x in t])
        m = trace_metrics(t, res["reactor.w1"], res["reactor.w2"], res["controller.u"], w2d)
        e2 = np.abs(res["reactor.w2"] - w2d)
        k = max(1, len(t) // 5)
        growth = float(e2[-k:].max() / max(e2[:k].max(), 1e-300))
        flat = {f"{a}.{b}": v for a in ("settling_time", "overshoot", "final") for b, v in m[a].items()}
        flat.update(iae=m["iae"], ise=m["ise"], itae=m["itae"], peak_abs_u=m["peak_abs_u"],
                    offset_w2=m["final"]["w2"] - w2d[-1], growth=growth,
                    stable=bool(np.all(np.isfinite(e2)) and growth < 1.0))
        if continuous:
            from cstr_sfl import references as R
            cont = R.continuous(case.plant_parameters(), case.controller_parameters(),
                                case.plant["w0"], t, ref, law=case.controller["law"])
            flat.update({"max_abs_error_continuous.w1": float(np.max(np.abs(res["reactor.w1"] - cont.w1))),
                         "max_abs_error_continuous.w2": float(np.max(np.abs(res["reactor.w2"] - cont.w2))),
                         "max_abs_error_continuous.u": float(np.max(np.abs(res["controller.u"] - cont.u)))})
        row.update(flat)
        row["status"], row["error"] = "ok", ""
    except Exception as exc:  # a failed run is a row with its error, not a lost study
        row["status"] = "failed"
        row["error"] = (str(exc).splitlines() or [type(exc).__name__])[0] or traceback.format_exc(limit=1)
        row["stable"] = False
    return row


def tasks(study, fmu_dir):
    return [(i, str(study.base), study.overrides, run, str(fmu_dir), study.continuous_reference)
            for i, run in enumerate(study.runs)]


def run_serial(study, fmu_dir, progress=None):
    rows = []
    for i, task in enumerate(tasks(study, fmu_dir)):
        rows.append(run_task(task))
        if progress:
            progress(i + 1, len(study.runs))
    return rows


def run_dask(study, fmu_dir, *, workers=None, scheduler=None, progress=None):
    """Run every task on dask.distributed: an embedded LocalCluster of worker processes, or
    the existing cluster at ``scheduler``. Rows come back in run order."""
    import os
    from dask.distributed import Client, LocalCluster, as_completed
    cluster = None
    if scheduler:
        client = Client(scheduler, timeout="30s")
    else:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=40)
        client = Client(cluster)
    try:
        futures = client.map(run_task, tasks(study, fmu_dir), pure=False)
        rows = []
        for done, fut in enumerate(as_completed(futures), start=1):
            rows.append(fut.result())
            if progress:
                progress(done, len(futures))
        return sorted(rows, key=lambda r: r["run"])
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def columns(study, rows):
    cols = ["run"] + study.parameters + ["status", "error"] + METRIC_COLUMNS
    if study.continuous_reference:
        cols += CONT_COLUMNS
    return cols


def table_csv(study, rows):
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    cols = columns(study, rows)
    writer.writerow(cols)
    for r in rows:
        writer.writerow(["" if r.get(c) is None else (repr(r[c]) if isinstance(r.get(c), float) else r[c])
                         for c in cols])
    return buf.getvalue()


def write_outputs(study, rows, out_dir):
    """Table, figures, summary and the report section, each written atomically."""
    from . import study_figures
    out_dir = Path(out_dir)
    atomic_write_text(out_dir / "results.csv", table_csv(study, rows))
    summaries = []
    for fig in study.figures:
        summaries.append(study_figures.draw(study, rows, fig, out_dir))
    failed = [r for r in rows if r["status"] != "ok"]
    doc = {"study": study.name, "description": study.description, "runs": len(rows),
           "failed": len(failed), "figures": summaries}
    atomic_write_text(out_dir / "summary.json", json.dumps(doc, indent=2, default=str) + "\n")
    atomic_write_text(out_dir / "section.md", study_figures.section(study, rows, summaries))
    return doc
