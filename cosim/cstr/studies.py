"""Studies: many co-simulations of a base case, as data (TOML), run serially or as tasks on
dask.distributed, written as one table plus figures and a report section.

Study file::

    description = "..."
    base = "case2"                       # a shipped case, or a case file relative to the study
    seed = 1                             # for [random]
    continuous_reference = false         # also compute max_abs_error_continuous (costs a solve_ivp)
    [overrides] "table.key" = value      # on every run (false removes the key)
    [axes]      "table.key" = [v, ...] | {linspace = [a, b, n]} | {logspace = [a, b, n]}
    [linked]    "table.key" = [v, ...]: lists of equal length taken together, element by
                element, as one axis (outermost), e.g. u_min and u_max, or k0, k1, k2
    [random]    n = 200, "table.key" = {uniform = [lo, hi], relative = true}
    [[figures]] kind = "histogram" | "lines" | "loglog", x, y, group, title, file, fit_below

Tables are those of a case file: experiment, plant, controller, reference, sensor. Every
setting (keys, values, figure specs, seed, sizes) and every run's case is validated when the
study is loaded, before anything runs.
"""
import atexit
import copy
import csv
import hashlib
import io
import itertools
import json
import math
import os
import re
import shutil
import tempfile
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.errors import CosimError
from cosim import files as cosim_files
from cosim.files import atomic_write_text
from cstr_sfl import ParameterError

from .cases import CaseError, SCHEMA, check_value, load_case, read_toml, shipped, validate_case
from .runner import case_fmus, case_system, require_complete

TABLES = ("experiment", "plant", "controller", "reference", "sensor")
STUDY_KEYS = {"description", "base", "seed", "continuous_reference", "overrides", "axes", "linked",
              "random", "figures"}
FIGURE_KINDS = ("histogram", "lines", "loglog")
FIGURE_KEYS = {"kind", "x", "y", "group", "title", "file", "fit_below"}
FIGURE_REQUIRED = {"histogram": ("x", "file"), "lines": ("x", "y", "file"), "loglog": ("x", "y", "file")}
FIGURE_FILE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*\.png$")
MAX_RUNS = 100_000                     # a study larger than this is refused when it is loaded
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
    cases: list = field(default_factory=list)   # the validated case of every run, in run order


def list_studies():
    """``{name: path}`` of the shipped studies."""
    return shipped("studies")


def _key(path, key, where):
    table, _, name = key.partition(".")
    if table not in TABLES or name not in SCHEMA[table]:
        valid = ", ".join(f"{t}.{k}" for t in TABLES for k in SCHEMA[t])
        raise CaseError(path, f"{where}.{key}", "is not a case parameter", valid)
    return table, name


def linspace(a, b, n):
    """``n`` equally spaced values from ``a`` to ``b``, each the float nearest to the exact
    decimal grid point (computed in decimals from the bounds as written): ``0.1 .. 0.3`` in 3
    is ``0.1, 0.2, 0.3``, never ``0.30000000000000004``; the values users read and filter on."""
    import decimal
    if n == 1:
        return [float(a)]
    with decimal.localcontext(decimal.Context(prec=40)):
        lo, hi = decimal.Decimal(repr(float(a))), decimal.Decimal(repr(float(b)))
        return [float(lo + (hi - lo) * k / (n - 1)) for k in range(n)]


def logspace(a, b, n):
    """``n`` geometrically spaced values from ``a`` to ``b`` (both > 0), rounded to 12
    significant digits (``1e-4 .. 1e-1`` in 4 is ``0.0001, 0.001, 0.01, 0.1``); plain floats."""
    if n == 1:
        return [float(a)]
    ratio = math.log(float(b) / float(a))
    out = [float(f"{float(a) * math.exp(ratio * k / (n - 1)):.12g}") for k in range(n)]
    out[0], out[-1] = float(a), float(b)
    return out


def _values(path, key, spec, table="axes"):
    if isinstance(spec, list):
        if not spec:
            raise CaseError(path, f"{table}.{key}", "is an empty list")
        return spec
    if isinstance(spec, dict) and len(spec) == 1:
        (kind, args), = spec.items()
        if kind in ("linspace", "logspace") and isinstance(args, list) and len(args) == 3:
            a, b, n = args
            if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_RUNS:
                raise CaseError(path, f"{table}.{key}.{kind}", f"count {n!r}", f"an integer 1..{MAX_RUNS}")
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                       for v in (a, b)):
                raise CaseError(path, f"{table}.{key}.{kind}", f"bounds {[a, b]!r}", "two finite numbers")
            if kind == "linspace":
                return linspace(a, b, n)
            if not (a > 0 and b > 0):
                raise CaseError(path, f"{table}.{key}.logspace", "bounds must be > 0")
            return logspace(a, b, n)
    raise CaseError(path, f"{table}.{key}", f"{spec!r}", "a list, {linspace = [a, b, n]} or {logspace = [a, b, n]}")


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
    for table in ("overrides", "axes", "linked", "random"):
        if not isinstance(data.get(table, {}), dict):
            raise CaseError(path, table, "must be a table")
    axes = {}
    for key, spec in data.get("axes", {}).items():
        _key(path, key, "axes")
        axes[key] = _values(path, key, spec)
    linked = {}
    for key, spec in data.get("linked", {}).items():
        _key(path, key, "linked")
        if key in axes:
            raise CaseError(path, f"linked.{key}", "is also in [axes]", "each key in one of them")
        linked[key] = _values(path, key, spec, "linked")
    lengths = {len(v) for v in linked.values()}
    if len(lengths) > 1:
        raise CaseError(path, "linked", "the lists have different lengths "
                        f"({', '.join(f'{k}: {len(v)}' for k, v in linked.items())})", "lists of one length")
    random_spec = dict(data.get("random", {}))
    n = random_spec.pop("n", 0)
    if not isinstance(n, int) or isinstance(n, bool) or not 0 <= n <= MAX_RUNS:
        raise CaseError(path, "random.n", f"{n!r}", f"an integer 0..{MAX_RUNS}")
    seed = data.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**63:
        raise CaseError(path, "seed", f"{seed!r}", "an integer 0 .. 2**63 - 1")
    for key, want in (("description", str), ("base", str), ("continuous_reference", bool)):
        if key in data and not isinstance(data[key], want):
            raise CaseError(path, key, f"{data[key]!r} is a {type(data[key]).__name__}",
                            f"a {want.__name__}")
    total = max(n, 1) * math.prod(len(v) for v in axes.values()) * (lengths.pop() if lengths else 1)
    if total > MAX_RUNS:
        raise CaseError(path, "axes", f"the study expands to {total} runs", f"at most {MAX_RUNS}")
    rng = np.random.default_rng(seed)
    samples = [{} for _ in range(max(n, 1))]
    for key in sorted(random_spec):
        spec = random_spec[key]
        _key(path, key, "random")
        if not (isinstance(spec, dict) and isinstance(spec.get("uniform"), list) and len(spec["uniform"]) == 2):
            raise CaseError(path, f"random.{key}", f"{spec!r}", "{uniform = [lo, hi], relative = true|false}")
        lo, hi = spec["uniform"]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                   for v in (lo, hi)) or lo > hi:
            raise CaseError(path, f"random.{key}.uniform", f"{[lo, hi]!r}", "[lo, hi], finite, lo <= hi")
        if set(spec) - {"uniform", "relative"} or not isinstance(spec.get("relative", False), bool):
            raise CaseError(path, f"random.{key}", f"{spec!r}", "{uniform = [lo, hi], relative = true|false}")
        draws = rng.uniform(lo, hi, size=n)
        for s, x in zip(samples, draws):
            s[key] = ("relative", float(x)) if spec.get("relative", False) else float(x)
    names = list(axes)
    together = [dict(zip(linked, values)) for values in zip(*linked.values())] if linked else [{}]
    runs = []
    for sample in samples:
        for group in together:
            for combo in itertools.product(*(axes[k] for k in names)) if names else [()]:
                run = dict(sample)
                run.update(group)
                run.update(zip(names, combo))
                runs.append(run)
    study = Study(path.stem, path, data.get("description", ""), Path(base_path), runs,
                  list(linked) + names + sorted(random_spec), data.get("figures", []),
                  data.get("continuous_reference", False), overrides)
    _check_figures(study)
    # every run must make a valid case: build them all before anything runs
    base_case = load_case(study.base)
    for i, run in enumerate(study.runs):
        try:
            study.cases.append(make_case(base_case, overrides, run))
        except CaseError as exc:
            raise CaseError(path, f"run {i} ({_label(run)})", str(exc)) from None
    return study


def _check_figures(study):
    figures = study.figures
    if not isinstance(figures, list):
        raise CaseError(study.path, "figures", "must be an array of tables ([[figures]])")
    cols = columns(study)
    for i, fig in enumerate(figures):
        where = f"figures[{i}]"
        if not isinstance(fig, dict):
            raise CaseError(study.path, where, "must be a table", ", ".join(sorted(FIGURE_KEYS)))
        for key in fig:
            if key not in FIGURE_KEYS:
                raise CaseError(study.path, f"{where}.{key}", "unknown key", ", ".join(sorted(FIGURE_KEYS)))
        kind = fig.get("kind")
        if kind not in FIGURE_KINDS:
            raise CaseError(study.path, f"{where}.kind", f"{kind!r}", ", ".join(FIGURE_KINDS))
        for key in FIGURE_REQUIRED[kind]:
            if key not in fig:
                raise CaseError(study.path, f"{where}.{key}", "is required")
        for key in ("x", "y", "group"):
            if key not in fig:
                continue
            names = fig[key] if (key == "y" and kind == "lines" and isinstance(fig[key], list)) else [fig[key]]
            for name in names:
                if not isinstance(name, str) or name not in cols:
                    raise CaseError(study.path, f"{where}.{key}", f"{name!r} is not a column of the table",
                                    ", ".join(cols))
        if not (isinstance(fig["file"], str) and FIGURE_FILE.match(fig["file"])):
            raise CaseError(study.path, f"{where}.file", f"{fig['file']!r}",
                            "a plain file name ending in .png, no folders")
        if "title" in fig and not isinstance(fig["title"], str):
            raise CaseError(study.path, f"{where}.title", f"{fig['title']!r}", "a string")
        fb = fig.get("fit_below", 1.0)
        if not (isinstance(fb, (int, float)) and not isinstance(fb, bool) and fb > 0):
            raise CaseError(study.path, f"{where}.fit_below", f"{fb!r}", "a number > 0")


def _label(run):
    return ", ".join(f"{k}={_plain(v)}" for k, v in run.items())


def _plain(v):
    return v[1] if isinstance(v, tuple) else v


def make_case(base, overrides, run):
    """The base case (a :class:`Case`, or its file) with the study's overrides and one run's
    values applied, re-validated."""
    case = copy.deepcopy(base if not isinstance(base, (str, os.PathLike)) else load_case(base))
    base_path = case.path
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
            target[name] = check_value(base_path, key, value, SCHEMA[table][name])
    return validate_case(case)


# -- tasks: everything a worker needs travels with the work ------------------------------
# A task carries its case (built and validated here, on the client) and names its FMUs by
# content (SHA-256); the FMU bytes are one task each (keyed by the digest), fetched once per worker and
# cached in the worker's own local directory. No task reads a path of the client.

MODEL_FAILURES = (CosimError, ParameterError, CaseError)     # the run's own outcome
STATUS_OK, STATUS_FAILED, STATUS_INFRA = "ok", "failed", "infrastructure"


@dataclass(frozen=True)
class FmuFile:
    """An FMU by content: its file name and the SHA-256 of its bytes."""
    name: str
    digest: str


@dataclass
class Task:
    """One co-simulation of a study, self-contained."""
    index: int
    values: dict              # the run's values {dotted key: value}
    case: object              # the Case with the study's overrides and the values applied
    fmus: dict                # {role: FmuFile}
    continuous: bool = False


def prepare(study, fmu_dir):
    """``(tasks, files)``: one :class:`Task` per run and ``{digest: path}`` of the client's
    FMU files they use (each read and hashed once). A missing FMU is a :class:`CaseError`."""
    digests, files, out = {}, {}, []
    for i, (run, case) in enumerate(zip(study.runs, study.cases)):
        refs = {}
        for role, path in case_fmus(case, fmu_dir).items():
            path = Path(path).resolve()
            if path not in digests:
                if not path.is_file():
                    raise CaseError(study.path, f"fmus.{role}", f"FMU file {str(path)!r} does not exist",
                                    "build the FMUs with `cstr-cosim build` or name an existing file")
                digests[path] = hashlib.sha256(path.read_bytes()).hexdigest()
                files[digests[path]] = path
            refs[role] = FmuFile(path.name, digests[path])
        out.append(Task(i, dict(run), case, refs, study.continuous_reference))
    return out, files


_CACHE = {}


def _cache_root():
    """The worker's own local directory (Dask), else a private folder of this process."""
    try:
        from distributed import get_worker
        return Path(get_worker().local_directory) / "cstr-cosim-fmus"
    except (ImportError, ValueError):
        if "private" not in _CACHE:
            folder = tempfile.mkdtemp(prefix="cstr_cosim_fmus_")
            atexit.register(shutil.rmtree, folder, ignore_errors=True)
            _CACHE["private"] = Path(folder)
        return _CACHE["private"]


def fmu_path(ref, source):
    """A local path of the FMU ``ref``: ``source`` is the client's path (serial runs) or the
    FMU's bytes (on a worker), written once into the cache under its digest and checked."""
    if isinstance(source, (str, os.PathLike)):
        return Path(source)
    root = _cache_root()
    key = (str(root), ref.digest)
    path = _CACHE.get(key)
    if path is not None and path.is_file():
        return path
    if hashlib.sha256(source).hexdigest() != ref.digest:
        raise ValueError(f"the bytes received for {ref.name} do not match its digest {ref.digest[:12]}")
    path = root / ref.digest / ref.name
    if not path.is_file():
        cosim_files.atomic_write_bytes(path, source)
    _CACHE[key] = path
    return path


def _failed(row, status, reason):
    row["status"], row["error"], row["stable"] = status, reason, False
    return row


def _reason(exc):
    return (str(exc).splitlines() or [""])[0] or type(exc).__name__


def run_task(task, blobs):
    """One co-simulation of a study (runs in a worker process). Never raises: a failure is a
    row with its error, ``status`` "failed" when the run itself failed (an FMU refused a value,
    the plant blew up) and "infrastructure" when something around it did."""
    row = {"run": task.index}
    case = task.case
    for k, v in task.values.items():                      # the value actually used
        table, name = k.split(".", 1)
        row[k] = getattr(case, table).get(name, _plain(v))
    try:
        fmus = {role: fmu_path(ref, blobs[ref.digest]) for role, ref in task.fmus.items()}
    except Exception as exc:
        return _failed(row, STATUS_INFRA, f"FMU not available on this worker: {_reason(exc)}")
    try:
        import cosim
        from .metrics import trace_metrics
        exp = case.experiment
        res = cosim.simulate(case_system(case, fmus), parameters=case.fmu_parameters(case.plant, case.controller),
                             method=exp["method"])
        require_complete(res)
        ref = case.reference_trajectory()
        t = res["time"]
        w2d = np.array([ref(x)[0] for x in t])
        m = trace_metrics(t, res["reactor.w1"], res["reactor.w2"], res["controller.u"], w2d,
                          start=case.step_time(), targets=case.targets())
        e2 = np.abs(res["reactor.w2"] - w2d)
        k = max(1, len(t) // 5)
        growth = float(e2[-k:].max() / max(e2[:k].max(), 1e-300))
        flat = {f"{a}.{b}": v for a in ("settling_time", "overshoot", "final") for b, v in m[a].items()}
        flat.update(iae=m["iae"], ise=m["ise"], itae=m["itae"], peak_abs_u=m["peak_abs_u"],
                    offset_w2=m["offset"]["w2"], growth=growth,
                    stable=bool(np.all(np.isfinite(e2)) and growth < 1.0))
        if task.continuous:
            from cstr_sfl import references as R
            cont = R.continuous(case.plant_parameters(), case.controller_parameters(),
                                case.plant["w0"], t, ref, law=case.controller["law"])
            flat.update({"max_abs_error_continuous.w1": float(np.max(np.abs(res["reactor.w1"] - cont.w1))),
                         "max_abs_error_continuous.w2": float(np.max(np.abs(res["reactor.w2"] - cont.w2))),
                         "max_abs_error_continuous.u": float(np.max(np.abs(res["controller.u"] - cont.u)))})
        row.update({key: (float(v) if isinstance(v, np.floating) else v) for key, v in flat.items()})
        row["status"], row["error"] = STATUS_OK, ""
    except MODEL_FAILURES as exc:
        infra = isinstance(exc, CosimError) and (exc.function in INFRA_FUNCTIONS or exc.status == 4)
        _failed(row, STATUS_INFRA if infra else STATUS_FAILED, _reason(exc))
    except Exception as exc:  # anything else is not the model's doing
        _failed(row, STATUS_INFRA, f"{type(exc).__name__}: {_reason(exc)}")
    return row


# an FMU that cannot be loaded or instantiated, or that crashed (fmi2Fatal), is infrastructure
INFRA_FUNCTIONS = ("load", "fmi2Instantiate", "extract")


def lost_row(task, exc):
    """The row of a task whose result never came back (its worker died, the scheduler went)."""
    row = {"run": task.index}
    row.update({k: _plain(v) for k, v in task.values.items()})
    name = type(exc).__name__
    text = _reason(exc)
    if name == "KilledWorker":
        text = "its worker process died on every attempt (KilledWorker)"
    return _failed(row, STATUS_INFRA, f"{name}: {text}" if name not in text else text)


# What a sweep costs here, measured on this project's 2-core CI machine (cstr-cosim sweep,
# serial against --workers 2): one closed-loop step of one run, and the embedded cluster's
# start-up, TLS credentials and shipping the FMUs to every worker.
STEP_SECONDS = 75e-6
CLUSTER_SECONDS = 6.0


def cluster_pays_off(study, cores):
    """``(pays, why)``: whether the embedded cluster on ``cores`` worker processes would
    finish ``study`` sooner than a serial run here, estimated from its runs x steps."""
    steps = sum(max(1, round(c.experiment["stop_time"] / c.experiment["step_size"])) for c in study.cases)
    serial = steps * STEP_SECONDS
    workers = max(1, min(cores, len(study.cases)))
    parallel = CLUSTER_SECONDS + serial / workers
    why = (f"about {serial:.2g} s of work ({len(study.cases)} runs, {steps} steps) against "
           f"{parallel:.2g} s on {workers} worker process{'es' if workers > 1 else ''} with the "
           f"cluster's start")
    return parallel < serial, why


def run_serial(study, fmu_dir, progress=None, on_row=None):
    """Every run in this process, in order; ``on_row(row)`` is called as each finishes."""
    tasks, files = prepare(study, fmu_dir)
    rows = []
    for i, task in enumerate(tasks):
        rows.append(run_task(task, files))
        if on_row:
            on_row(rows[-1])
        if progress:
            progress(i + 1, len(tasks))
    return rows


def _blob(data):
    return data


def run_dask(study, fmu_dir, *, workers=None, scheduler=None, security=None,
             connect_timeout=None, progress=None, on_row=None, on_submitted=None):
    """Run every task on dask.distributed: the embedded secure LocalCluster (``workers``
    processes) or the existing cluster at ``scheduler``. The FMU bytes are read here and sent
    once to every worker; ``on_submitted()`` is called once the work is submitted (nothing of
    the client's files is read after it). A task whose worker keeps dying, or that the cluster
    loses, becomes an "infrastructure" row. Rows come back in run order."""
    import asyncio
    import concurrent.futures
    from distributed import as_completed
    from .cluster import DEFAULT_CONNECT_TIMEOUT, open_client
    tasks, files = prepare(study, fmu_dir)
    blobs = {digest: Path(path).read_bytes() for digest, path in files.items()}
    timeout = DEFAULT_CONNECT_TIMEOUT if connect_timeout is None else connect_timeout
    with open_client(workers=workers, scheduler=scheduler, security=security,
                     connect_timeout=timeout) as client:
        # each FMU's bytes as a task of its own (content-addressed key): a worker fetches the
        # result once; unlike scattered data it is recomputed if the worker holding it dies
        remote = {d: client.submit(_blob, data, key=f"cstr-fmu-{d}", pure=False) for d, data in blobs.items()}
        keys = [f"cstr-{study.name}-run-{t.index}-{uuid.uuid4().hex[:8]}" for t in tasks]
        futures = client.map(run_task, tasks, blobs=remote, key=keys, pure=False)
        by_key = dict(zip(keys, tasks))
        if on_submitted:
            on_submitted()
        rows = []
        for fut in as_completed(futures):
            try:
                row = fut.result()
            except (Exception, asyncio.CancelledError, concurrent.futures.CancelledError) as exc:
                row = lost_row(by_key[fut.key], exc)
            rows.append(row)
            if on_row:
                on_row(row)
            if progress:
                progress(len(rows), len(futures))
            fut.release()
    return sorted(rows, key=lambda r: r["run"])


def columns(study, rows=None):
    cols = ["run"] + study.parameters + ["status", "error"] + METRIC_COLUMNS
    if study.continuous_reference:
        cols += CONT_COLUMNS
    return cols


def _cell(v):
    """A table cell: numbers as plain decimal text (never a numpy repr), booleans as
    True/False, missing values empty."""
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, np.integer):
        return str(int(v))
    return v


def _csv_lines(cols, rows):
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    for r in rows:
        writer.writerow([_cell(r.get(c)) for c in cols])
    return buf.getvalue()


def table_csv(study, rows):
    cols = columns(study, rows)
    return _csv_lines(cols, [dict(zip(cols, cols))]) + _csv_lines(cols, rows)


PARTIAL = "results.partial.csv"


class PartialTable:
    """The append-only table of a running sweep, ``<out>/results.partial.csv``: every row is
    written and flushed as it finishes (in completion order), so an interrupted or failed
    sweep keeps every finished run. :func:`write_outputs` replaces it with the final table."""

    def __init__(self, study, out_dir):
        self.cols = columns(study)
        self.path = Path(out_dir) / PARTIAL
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "w", newline="")
        self._file.write(_csv_lines(self.cols, [dict(zip(self.cols, self.cols))]))
        self._file.flush()
        self.rows = 0

    def __call__(self, row):
        self._file.write(_csv_lines(self.cols, [row]))
        self._file.flush()
        self.rows += 1

    def close(self):
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _strict(value):
    """``value`` for strict JSON: non-finite numbers (no value, or an infinite limit) as
    null, numpy scalars as Python numbers."""
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def write_outputs(study, rows, out_dir):
    """Table, figures, summary and the report section, each written atomically."""
    from . import study_figures
    out_dir = Path(out_dir)
    atomic_write_text(out_dir / "results.csv", table_csv(study, rows))
    (out_dir / PARTIAL).unlink(missing_ok=True)
    summaries = []
    for fig in study.figures:
        summaries.append(study_figures.draw(study, rows, fig, out_dir))
    failed = [r for r in rows if r["status"] != "ok"]
    doc = {"study": study.name, "description": study.description, "runs": len(rows),
           "failed": len(failed), "figures": summaries}
    atomic_write_text(out_dir / "summary.json", json.dumps(_strict(doc), indent=2, default=str,
                                                           allow_nan=False) + "\n")
    atomic_write_text(out_dir / "section.md", study_figures.section(study, rows, summaries))
    return doc
