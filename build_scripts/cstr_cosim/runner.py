"""Run cases: each case's runs with their references (shared with a helper process), written
as one set, ``artifacts/results/<case>.csv|json`` and ``artifacts/figures/<case>_*.png``
(:mod:`cstr_cosim.outputs`). The FMU sets are :mod:`cstr_cosim.fmu_sets`, one run
:mod:`cstr_cosim.case_run`; their names are importable from here too."""

import json
import platform
from importlib import metadata
from pathlib import Path

import numpy as np

from cosim.console import last_words
from cosim.files import atomic_write_text

from .case_run import case_references, evaluate_claim, reference_dict, run_metrics, run_trace, setpoints, simulate_run
from .case_run import case_system, lookup, output_times, require_complete  # noqa: F401 (this module's interface too)
from .fmu_sets import (  # noqa: F401
    FMU_SETS,
    STAMP,
    case_fmu_dir,
    case_fmus,
    check_case_fmus,
    ensure_built,
    ensure_built_for,
    fmi_version,
)
from .metrics import max_abs_errors, trace_metrics

HELPERS = 1  # helper processes for references and figures (2 measured slower on 2 cores: 12 s against 10.6)


def versions():
    out = {"python": platform.python_version()}
    for dist in ("cstr-cosim", "fmpy", "pythonfmu", "pythonfmu3", "numpy", "scipy", "matplotlib"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def run_one(case, fmu_dir, plant, controller, output_file=None, progress=None, *, run_name=None, references=None):
    """One co-simulation of a case (or of one of its variants) with its references
    (``references``: a job of :func:`case_references` shared with the helper)."""
    res = simulate_run(
        case, case_fmus(case, fmu_dir, controller["law"]), plant, controller, output_file=output_file, progress=progress
    )
    exp = case.experiment
    if run_name is None:
        run_name = next(n for n, (p, c) in case.runs().items() if p == plant and c == controller)
    times, cont, samp = _take(references, case_references, case, run_name)
    if not np.array_equal(times, res["time"]):  # never expected: the grids are the same
        times, cont, samp = case_references(case, run_name)
        if not np.array_equal(times, res["time"]):
            raise RuntimeError(f"{case.name}: the recorded times differ from the case's output times")
    trace = run_trace(res)
    metrics, _ = run_metrics(case, res, plant)
    metrics["max_abs_error_continuous"] = max_abs_errors(trace, reference_dict(cont))
    if exp.get("output_interval") is None:
        metrics["max_abs_error_sampled"] = max_abs_errors(trace, reference_dict(samp))
    else:
        idx = np.searchsorted(samp.t, res["time"])
        metrics["max_abs_error_sampled"] = max_abs_errors(
            trace, {"w1": samp.w1[idx], "w2": samp.w2[idx], "u": samp.u[idx]}
        )
    return res, trace, reference_dict(cont), metrics


def _take(shared, fn, *args):
    """``fn(*args)``: ``shared`` is ``(work, job)`` of the same call shared with the helper
    (the helper's result, or computed here when it has not been handed it), or None."""
    if shared is None:
        return fn(*args)
    work, job = shared
    return work.take(job)


def share_references(work, case):
    """Every reference of ``case`` (its runs, and the paper's law when it is compared) as
    jobs shared with the helper (:class:`helper_pool.SharedWork`): ``{run: (work, job)}``."""
    out = {name: (work, work.add(case_references, case, name)) for name in case.runs()}
    if case.compare_paper_law:
        out["paper"] = (work, work.add(case_references, case, "main", "paper"))
    return out


def run_case(case, artifacts, *, progress=None, log=print, references=None, work=None, background=None, fmi=2):
    """Run a case and its variants; write its CSVs, JSON and figures as one set (see
    :mod:`cstr_cosim.outputs`). Returns the JSON dict. ``references``: from
    :func:`share_references` (else computed here); with ``work`` the figures are a job shared
    with the helper, the set is moved into place when they are drawn, and ``(job, outputs,
    args)`` is appended to ``background``. ``fmi``: the FMU set (2: FMI 2.0, 3: FMI 3.0), the
    same traces."""
    from .outputs import CaseOutputs

    references = references or {}
    artifacts = Path(artifacts)
    fmu_dir, _ = ensure_built_for(artifacts, [case], log=log, fmi=fmi)
    outputs = None
    try:
        outputs = CaseOutputs(artifacts, case.name)  # (inside: a signal right after it goes too)
        with last_words(outputs.fail):  # a command ended at once keeps the rows too
            doc, args = _run_case(case, fmu_dir, outputs, progress, references)
        outputs.done("data")
    except BaseException:
        if outputs is not None:
            outputs.fail()
        raise
    if work is None:
        _draw_and_commit(outputs, args)
        return doc
    job = work.add(draw_case_figures, *args, on_done=lambda _: _figures_done(outputs))
    background.append((job, outputs, args))
    return doc


def _figures_done(outputs):
    """The set moves into place as soon as the helper has drawn its figures (in the thread
    that feeds the helper); a failure to move it is kept and raised by :func:`_finish_figures`."""
    try:
        outputs.done("figures")
    except BaseException as exc:  # noqa: B036 - raised again in the calling thread
        outputs.error = exc


def _draw_and_commit(outputs, args):
    try:
        draw_case_figures(*args)
    except BaseException:
        outputs.discard()
        raise
    outputs.done("figures")


def run_cases(cases, artifacts, *, progress=None, log=print, fmi=2):
    """Run ``cases`` in order (see :func:`run_case`); returns their JSON dicts. The references
    are computed and the figures drawn in one helper process meanwhile (forked before any FMU
    is loaded here; it dies with this process), shared: the helper takes them from the last
    case backwards, this process does what the helper has not been handed when it needs it.
    A failure stops the helper at once (nothing of the failed case is waited for) and leaves the
    sets of the cases finished so far in place, their figures drawn here where the helper had
    not drawn them. Ctrl-C stops the helper at once and keeps the rows of every case whose set is not complete as
    ``.incomplete.csv``. ``progress(name)`` gives a case's progress callback; ``fmi`` the FMU
    set (2 or 3)."""
    from . import helper_pool

    # the references' module imported once, before the fork (cheap: numpy is there already);
    # not matplotlib (0.7 s before anything could start): the helper draws the figures
    import cstr_sfl.references  # noqa: F401

    pool = helper_pool.start(HELPERS)  # (stops its helper itself when interrupted)
    work, drawn, docs = None, [], []
    try:
        work = helper_pool.SharedWork(pool)
        return _run_all(cases, artifacts, work, pool, drawn, docs, progress, log, fmi)
    except Exception:  # a case failed: the finished ones are still written
        _stop_helper(work, pool)
        _finish_figures(work, drawn, here=True)
        raise
    except BaseException:  # Ctrl-C, SIGTERM, SIGHUP: stop now, keep the rows
        _stop_helper(work, pool)
        _fail_all(drawn)
        raise


def _fail_all(drawn):
    for _, outputs, _ in drawn:
        outputs.fail()  # (nothing when its set is already in place)


def _run_all(cases, artifacts, work, pool, drawn, docs, progress, log, fmi):
    with last_words(lambda: _fail_all(drawn)):  # ended at once: the rows kept, no staging left
        shared = [share_references(work, case) for case in cases]
        ensure_built_for(artifacts, cases, log=log, fmi=fmi)
        for case, refs in zip(cases, shared):
            log(f"running {case.name}: {case.description}")
            docs.append(
                run_case(
                    case,
                    artifacts,
                    progress=progress(case.name) if progress else None,
                    references=refs,
                    work=work,
                    background=drawn,
                    log=log,
                    fmi=fmi,
                )
            )
        _finish_figures(work, drawn)  # (a Ctrl-C while the helper draws the last: as above)
    work.close()
    pool.shutdown()
    return docs


def _stop_helper(work, pool):
    from . import helper_pool

    if work is not None:
        work.close()
    helper_pool.stop(pool)


def _finish_figures(work, drawn, here=False):
    """Every set of ``drawn`` in place when this returns: the figures the helper has not been
    handed are drawn here, the rest waited for (``here``: the helper is stopped; what it did
    not finish is drawn here)."""
    for job, outputs, args in drawn:
        if here:
            if (
                not work.handed(job)
                or not job.future.done()
                or job.future.cancelled()
                or job.future.exception() is not None
            ):
                _draw_and_commit(outputs, args)
                continue
        else:
            try:
                # the figures of several cases are drawn here too; the last one is left to the
                # helper (matplotlib is imported there, not here: 0.7 s)
                work.take(job) if work.pending() > 1 else work.wait(job)
            except BaseException:
                outputs.discard()
                raise
        if outputs.error is not None:
            raise outputs.error
        outputs.done("figures")  # (already in place unless its callback has not run yet)


def _run_case(case, fmu_dir, outputs, progress, references):
    check_case_fmus(case, fmu_dir)
    runs, traces, refs, all_metrics = _run_variants(case, fmu_dir, outputs, progress, references)
    extra, paper = _paper_law(case, runs, references)
    doc = _case_doc(case, fmu_dir, runs, all_metrics, paper)
    labels = {n: (case.run_label(n)) for n in traces}
    title = f"{case.name}: {case.description}"
    args = (
        outputs.path("figures", "x").parent,
        case.name,
        title,
        {labels[n]: _plain_trace(t) for n, t in traces.items()},
        dict(_plain_trace(refs["main"]), **setpoints(case, refs["main"]["time"])),
        {k: _plain_trace(v) for k, v in extra.items()},
    )
    atomic_write_text(outputs.path("results", f"{case.name}.json"), json.dumps(doc, indent=2, default=float) + "\n")
    return doc, args


def _run_variants(case, fmu_dir, outputs, progress, references):
    """Co-simulate the case's runs (main and its variants), each written to its CSV: the
    ``(runs, traces, refs, metrics)`` dicts by run name."""
    runs, traces, refs, all_metrics = {}, {}, {}, {}
    for name, (plant, controller) in case.runs().items():
        out = outputs.path("results", f"{case.name}.csv" if name == "main" else f"{case.name}__{name}.csv")
        res, trace, ref, metrics = run_one(
            case,
            fmu_dir,
            plant,
            controller,
            out,
            progress if name == "main" else None,
            run_name=name,
            references=references.get(name),
        )
        runs[name], traces[name], refs[name], all_metrics[name] = res, trace, ref, metrics
    return runs, traces, refs, all_metrics


def _paper_law(case, runs, references):
    """With ``compare_paper_law``: the paper's printed law's trace (as the figures' extra) and its
    metrics; else ``({}, None)``."""
    extra = {}
    paper = None
    if case.compare_paper_law:
        times, tr, _ = _take(references.get("paper"), case_references, case, "main", "paper")
        if not np.array_equal(times, runs["main"]["time"]):
            raise RuntimeError(f"{case.name}: the recorded times differ from the case's output times")
        extra["paper's printed law"] = reference_dict(tr)
        paper = trace_metrics(
            tr.t,
            tr.w1,
            tr.w2,
            tr.u,
            np.array([case.reference_trajectory()(t)[0] for t in tr.t]),
            start=case.step_time(),
            targets=case.targets(),
        )
    return extra, paper


def _case_doc(case, fmu_dir, runs, all_metrics, paper):
    """The case's JSON document: its settings, the runs' metrics, the claims, the versions."""
    return {
        "case": case.name,
        "description": case.description,
        "source": "shipped" if case.shipped else str(Path(case.path).resolve()),
        "status": "complete",
        "experiment": runs["main"].settings,
        "fmi_version": fmi_version(case_fmu_dir(case, fmu_dir)),
        "parameters": case.fmu_parameters(case.plant, case.controller),
        "law": case.controller["law"],
        "label": case.run_label("main"),
        "metrics": all_metrics["main"],
        "variants": {
            n: {"label": case.run_label(n), "parameters": case.fmu_parameters(*case.runs()[n]), "metrics": m}
            for n, m in all_metrics.items()
            if n != "main"
        },
        "paper_law_metrics": paper,
        "claims": [evaluate_claim(c, all_metrics["main"]) for c in case.claims],
        "stats": {k: v for k, v in runs["main"].stats.items() if k != "wall_time"},
        "versions": versions(),
    }


def _plain_trace(trace):
    return {k: np.asarray(v, dtype=float) for k, v in trace.items()}


def draw_case_figures(fig_dir, name, title, runs, reference, extra):
    """The two figures of a case (states, input), each written atomically."""
    from . import figures  # matplotlib: only when figures are drawn

    figures.states_figure(Path(fig_dir) / f"{name}_states.png", title, runs, reference, extra)
    figures.input_figure(Path(fig_dir) / f"{name}_input.png", title, runs, reference, extra)
