"""The study file: many co-simulations of a base case, as data (TOML), loaded and checked
here (every run's case built and validated before anything runs). Its tasks are
:mod:`cstr_cosim.study_tasks`, where they run :mod:`cstr_cosim.study_executors`, what a study
writes :mod:`cstr_cosim.study_outputs` (figures and report section:
:mod:`cstr_cosim.study_figures`).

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

import copy
import itertools
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


from .case_run import Placement
from .cases import CaseError, SCHEMA, check_value, load_case, read_toml, shipped, validate_case

TABLES = ("experiment", "plant", "controller", "reference", "sensor")
STUDY_KEYS = {"description", "base", "seed", "continuous_reference", "overrides", "axes", "linked", "random", "figures"}
FIGURE_KINDS = ("histogram", "lines", "loglog")
FIGURE_KEYS = {"kind", "x", "y", "group", "title", "file", "fit_below"}
FIGURE_REQUIRED = {"histogram": ("x", "file"), "lines": ("x", "y", "file"), "loglog": ("x", "y", "file")}
FIGURE_FILE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*\.png$")
MAX_RUNS = 100_000  # a study larger than this is refused when it is loaded
METRIC_COLUMNS = [
    "settling_time.w1",
    "settling_time.w2",
    "settling_time.u",
    "overshoot.w1",
    "overshoot.w2",
    "iae",
    "ise",
    "itae",
    "peak_abs_u",
    "final.w1",
    "final.w2",
    "final.u",
    "offset_w2",
    "growth",
    "stable",
]
CONT_COLUMNS = ["max_abs_error_continuous.w1", "max_abs_error_continuous.w2", "max_abs_error_continuous.u"]


@dataclass
class Study:
    name: str
    path: Path
    description: str
    base: Path
    runs: list  # [{dotted key: value}] in run order
    parameters: list  # the dotted keys that vary
    figures: list
    continuous_reference: bool = False
    overrides: dict = field(default_factory=dict)
    cases: list = field(default_factory=list)  # the validated case of every run, in run order
    placement: Placement = Placement()  # where every run's FMUs run (sweep --isolate, --run-workers)


def list_studies():
    """``{name: path}`` of the shipped studies."""
    return shipped("study_files")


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
        ((kind, args),) = spec.items()
        if kind in ("linspace", "logspace") and isinstance(args, list) and len(args) == 3:
            a, b, n = args
            if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_RUNS:
                raise CaseError(path, f"{table}.{key}.{kind}", f"count {n!r}", f"an integer 1..{MAX_RUNS}")
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in (a, b)):
                raise CaseError(path, f"{table}.{key}.{kind}", f"bounds {[a, b]!r}", "two finite numbers")
            if kind == "linspace":
                return linspace(a, b, n)
            if not (a > 0 and b > 0):
                raise CaseError(path, f"{table}.{key}.logspace", "bounds must be > 0")
            return logspace(a, b, n)
    raise CaseError(path, f"{table}.{key}", f"{spec!r}", "a list, {linspace = [a, b, n]} or {logspace = [a, b, n]}")


def load_study(name_or_path):
    """Load, validate and expand a study; raises :class:`CaseError` (file, key, what is valid).
    Stages: read the file, check its keys and tables, the values of the varied keys, expand
    the runs, check the figures, build every run's case."""
    path, data = read_toml(name_or_path, list_studies(), "study")
    base_path = _check_study_keys(path, data)
    axes, linked = _check_axes(path, data)
    random_spec, n, seed = _check_random_settings(path, data)
    _check_scalars(path, data)
    _check_size(path, n, axes, linked)
    samples = _samples(path, random_spec, n, seed)
    study = Study(
        path.stem,
        path,
        data.get("description", ""),
        Path(base_path),
        _expand(samples, axes, linked),
        list(linked) + list(axes) + sorted(random_spec),
        data.get("figures", []),
        data.get("continuous_reference", False),
        data.get("overrides", {}),
    )
    _check_figures(study)
    _build_cases(study)
    return study


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_count(n, lo, hi):
    return isinstance(n, int) and not isinstance(n, bool) and lo <= n <= hi


def _check_study_keys(path, data):
    """The study's keys known, ``base`` a shipped case or a file (returns its path), the
    overrides' keys case parameters, the tables tables."""
    for key in data:
        if key not in STUDY_KEYS:
            raise CaseError(path, key, "unknown key", ", ".join(sorted(STUDY_KEYS)))
    if "base" not in data:
        raise CaseError(path, "base", "is required", "a shipped case name or a case file")
    base = data["base"]
    if not isinstance(base, str):
        raise CaseError(path, "base", f"{base!r} is a {type(base).__name__}", "a str")
    from .cases import list_cases

    base_path = list_cases().get(base) or (path.parent / base)
    if not Path(base_path).is_file():
        raise CaseError(path, "base", f"{base!r} is neither a shipped case nor a file")
    for key in data.get("overrides", {}):
        _key(path, key, "overrides")
    for table in ("overrides", "axes", "linked", "random"):
        if not isinstance(data.get(table, {}), dict):
            raise CaseError(path, table, "must be a table")
    return base_path


def _check_axes(path, data):
    """``(axes, linked)``: ``{key: values}`` of ``[axes]`` and of ``[linked]`` (lists of one
    length, no key in both)."""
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
    if len({len(v) for v in linked.values()}) > 1:
        raise CaseError(
            path,
            "linked",
            f"the lists have different lengths ({', '.join(f'{k}: {len(v)}' for k, v in linked.items())})",
            "lists of one length",
        )
    return axes, linked


def _check_random_settings(path, data):
    """``(random specs by key, n, seed)``: the sample count and the seed checked."""
    random_spec = dict(data.get("random", {}))
    n = random_spec.pop("n", 0)
    if not _is_count(n, 0, MAX_RUNS):
        raise CaseError(path, "random.n", f"{n!r}", f"an integer 0..{MAX_RUNS}")
    seed = data.get("seed", 0)
    if not _is_count(seed, 0, 2**63 - 1):
        raise CaseError(path, "seed", f"{seed!r}", "an integer 0 .. 2**63 - 1")
    return random_spec, n, seed


def _check_scalars(path, data):
    for key, want in (("description", str), ("base", str), ("continuous_reference", bool)):
        if key in data and not isinstance(data[key], want):
            raise CaseError(path, key, f"{data[key]!r} is a {type(data[key]).__name__}", f"a {want.__name__}")


def _check_size(path, n, axes, linked):
    together = len(next(iter(linked.values()))) if linked else 1
    total = max(n, 1) * math.prod(len(v) for v in axes.values()) * together
    if total > MAX_RUNS:
        raise CaseError(path, "axes", f"the study expands to {total} runs", f"at most {MAX_RUNS}")


def _check_uniform(path, key, spec):
    """``(lo, hi, relative)`` of one ``[random]`` key's ``{uniform = [lo, hi], relative = ...}``."""
    form = "{uniform = [lo, hi], relative = true|false}"
    if not (isinstance(spec, dict) and isinstance(spec.get("uniform"), list) and len(spec["uniform"]) == 2):
        raise CaseError(path, f"random.{key}", f"{spec!r}", form)
    lo, hi = spec["uniform"]
    if not all(_is_number(v) and math.isfinite(v) for v in (lo, hi)) or lo > hi:
        raise CaseError(path, f"random.{key}.uniform", f"{[lo, hi]!r}", "[lo, hi], finite, lo <= hi")
    if set(spec) - {"uniform", "relative"} or not isinstance(spec.get("relative", False), bool):
        raise CaseError(path, f"random.{key}", f"{spec!r}", form)
    return lo, hi, spec.get("relative", False)


def _samples(path, random_spec, n, seed):
    """``max(n, 1)`` dicts of the random keys' draws (in sorted key order from one generator:
    a ``("relative", factor)`` or a value)."""
    rng = np.random.default_rng(seed)
    samples = [{} for _ in range(max(n, 1))]
    for key in sorted(random_spec):
        _key(path, key, "random")
        lo, hi, relative = _check_uniform(path, key, random_spec[key])
        draws = rng.uniform(lo, hi, size=n)
        for s, x in zip(samples, draws):
            s[key] = ("relative", float(x)) if relative else float(x)
    return samples


def _expand(samples, axes, linked):
    """The runs in order: for each sample, each element of the linked lists, the product of
    the axes (the last axis fastest)."""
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
    return runs


def _build_cases(study):
    """Every run must make a valid case: build them all before anything runs."""
    base_case = load_case(study.base)
    for i, run in enumerate(study.runs):
        try:
            study.cases.append(make_case(base_case, study.overrides, run))
        except CaseError as exc:
            raise CaseError(study.path, f"run {i} ({_label(run)})", str(exc)) from None


def _check_figures(study):
    figures = study.figures
    if not isinstance(figures, list):
        raise CaseError(study.path, "figures", "must be an array of tables ([[figures]])")
    cols = columns(study)
    for i, fig in enumerate(figures):
        where = f"figures[{i}]"
        kind = _check_figure_keys(study.path, where, fig)
        _check_figure_columns(study.path, where, fig, kind, cols)
        _check_figure_values(study.path, where, fig)


def _check_figure_keys(path, where, fig):
    """A figure is a table of known keys, a known kind and its kind's required keys; returns
    the kind."""
    if not isinstance(fig, dict):
        raise CaseError(path, where, "must be a table", ", ".join(sorted(FIGURE_KEYS)))
    for key in fig:
        if key not in FIGURE_KEYS:
            raise CaseError(path, f"{where}.{key}", "unknown key", ", ".join(sorted(FIGURE_KEYS)))
    kind = fig.get("kind")
    if kind not in FIGURE_KINDS:
        raise CaseError(path, f"{where}.kind", f"{kind!r}", ", ".join(FIGURE_KINDS))
    for key in FIGURE_REQUIRED[kind]:
        if key not in fig:
            raise CaseError(path, f"{where}.{key}", "is required")
    return kind


def _check_figure_columns(path, where, fig, kind, cols):
    """``x``, ``y`` (a list of them for lines) and ``group`` name columns of the table."""
    for key in ("x", "y", "group"):
        if key not in fig:
            continue
        names = fig[key] if (key == "y" and kind == "lines" and isinstance(fig[key], list)) else [fig[key]]
        for name in names:
            if not isinstance(name, str) or name not in cols:
                raise CaseError(path, f"{where}.{key}", f"{name!r} is not a column of the table", ", ".join(cols))


def _check_figure_values(path, where, fig):
    """The file a plain .png name, the title a string, ``fit_below`` a number > 0."""
    if not (isinstance(fig["file"], str) and FIGURE_FILE.match(fig["file"])):
        raise CaseError(path, f"{where}.file", f"{fig['file']!r}", "a plain file name ending in .png, no folders")
    if "title" in fig and not isinstance(fig["title"], str):
        raise CaseError(path, f"{where}.title", f"{fig['title']!r}", "a string")
    fb = fig.get("fit_below", 1.0)
    if not (_is_number(fb) and fb > 0):
        raise CaseError(path, f"{where}.fit_below", f"{fb!r}", "a number > 0")


def _label(run):
    return ", ".join(f"{k}={plain_value(v)}" for k, v in run.items())


def plain_value(v):
    return v[1] if isinstance(v, tuple) else v


def make_case(base, overrides, run):
    """The base case (a :class:`Case`, or its file) with the study's overrides and one run's
    values applied, re-validated."""
    case = copy.deepcopy(base if not isinstance(base, (str, os.PathLike)) else load_case(base))
    base_path = case.path
    for key, value in list(overrides.items()) + list(run.items()):
        table, name = key.split(".", 1)
        target = getattr(case, table)
        if isinstance(value, tuple):  # ("relative", factor) of the base value
            base_value = target.get(name)
            if base_value is None:
                raise CaseError(base_path, key, "has no base value to scale")
            value = base_value * value[1]
        if value is False and SCHEMA[table].get(name) is not bool:
            target.pop(name, None)
        else:
            target[name] = check_value(base_path, key, value, SCHEMA[table][name])
    return validate_case(case)


def columns(study, rows=None):
    cols = ["run"] + study.parameters + ["status", "error"] + METRIC_COLUMNS
    if study.continuous_reference:
        cols += CONT_COLUMNS
    return cols
