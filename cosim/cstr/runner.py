"""Run a case: build what is missing or stale, co-simulate, compare with the references,
write ``artifacts/results/<case>.csv|json`` and ``artifacts/figures/<case>_*.png``."""
import json
import platform
from importlib import metadata
from pathlib import Path

import numpy as np

import cosim
from cosim.console import last_words
from cosim.files import atomic_write_text

from .cases import LAWS
from .metrics import max_abs_errors, trace_metrics
from .text_files import read_text

STAMP = ".build-stamp"
HELPERS = 1       # helper processes for references and figures (2 measured slower on 2 cores: 12 s against 10.6)


# FMI version -> (FMU folder, closed-loop SSP) under the artifacts folder; the SSP of the FMI 3.0
# set is an SSP 2.0 file (SSP 2.0 carries FMI 3.0 FMUs), the FMI 2.0 one SSP 1.0
FMU_SETS = {2: ("fmus", "CSTRClosedLoop.ssp", "1.0"), 3: ("fmus3", "CSTRClosedLoopFMI3.ssp", "2.0")}


def ensure_built(artifacts, force=False, log=print, fmi=2):
    """Build the FMUs of FMI version ``fmi`` (2 or 3; ``None``: both) and their closed-loop SSP
    unless they are there and up to date (each set's stamp holds
    :func:`cstr_cosim.fmu_build.build.source_digest` of its specs, a hash of content); returns
    the FMU folder and SSP of version ``fmi`` (of 2.0 for ``None``)."""
    from .fmu_build.build import FMUS, FMUS3, build_all, source_digest
    from .fmu_build.closed_loop import build_closed_loop_ssp
    out = {}
    for version in ((2, 3) if fmi is None else (fmi,)):
        folder, ssp_name, ssp_version = FMU_SETS[version]
        specs = FMUS3 if version == 3 else FMUS
        fmu_dir = Path(artifacts) / folder
        ssp = Path(artifacts) / "ssp" / ssp_name
        digest = source_digest(list(specs.values()))
        stamp = fmu_dir / STAMP
        fresh = (not force and stamp.is_file() and read_text(stamp).strip() == digest and ssp.is_file()
                 and all((fmu_dir / f"{n}.fmu").is_file() for n in specs))
        if not fresh:
            for name, path in build_all(fmu_dir, fmi=version).items():
                log(f"built {path}")
            log(f"built {build_closed_loop_ssp(fmu_dir, ssp, version=ssp_version)}")
            atomic_write_text(stamp, digest + "\n")
        out[version] = (fmu_dir, ssp)
    return out[fmi or 2]


def versions():
    out = {"python": platform.python_version()}
    for dist in ("cstr-cosim", "fmpy", "pythonfmu", "pythonfmu3", "numpy", "scipy", "matplotlib"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def require_complete(res, output_file=None):
    """A case run must reach its stop time: an FMU that ended the simulation itself (status
    "terminated": our FMUs do so when a step fails, e.g. the state blew up) fails the run,
    its rows kept in ``<stem>.incomplete.csv``."""
    if res.status == "complete":
        return
    if output_file is not None and Path(output_file).exists():
        p = Path(output_file)
        Path(output_file).replace(p.with_name(p.stem + ".incomplete" + (p.suffix or ".csv")))
    comp = res.stats.get("terminated_by", "?")
    exc = cosim.CosimError(comp, "fmi2DoStep", 2, res.stats.get("last_successful_time"), [], res.message)
    exc.result = res
    raise exc


def case_fmus(case, fmu_dir, law=None):
    """``{role: path}`` of the FMUs one run of ``case`` uses: the built ones in ``fmu_dir``
    unless the case's ``[fmus]`` table names others."""
    fmu_dir = Path(fmu_dir)
    law = law or case.controller["law"]
    files = {"reactor": fmu_dir / "Reactor.fmu", "controller": fmu_dir / f"{LAWS[law]}.fmu",
             "reference": fmu_dir / "Reference.fmu", "sensor": fmu_dir / "Sensor.fmu", **case.fmus}
    roles = ["reactor", "controller"] + (["sensor"] if case.sensor else []) + \
        (["reference"] if case.uses_reference_fmu else [])
    return {role: files[role] for role in roles}


def _case_key(run, param):
    """The case-file key a closed-loop parameter (``component.variable``) comes from."""
    role, var = param.split(".", 1)
    if role == "reactor":
        key = "plant.w0" if var in ("w1_0", "w2_0") else f"plant.{var}"
    elif role == "controller":
        key = "reference.w2d" if var == "w2d" else f"controller.{var}"
    else:
        key = f"{role}.{var}"
    return key if run == "main" or role in ("sensor", "reference") else f"variants.{run}.{key}"


def _bound(text):
    try:
        return float(text) if text is not None else None
    except ValueError:
        return None


def check_case_fmus(case, fmu_dir):
    """Before any run of ``case``: every FMU it uses is a readable FMU with the variables the
    closed loop sets (else a CaseError naming the component, the file and, when the case gave
    it, the ``fmus.<role>`` key), and every value is within the min .. max its model
    description declares (the FMU's own range, so that the case check and the FMU cannot
    disagree; a CaseError naming the case key)."""
    from cosim.files import model_description
    from .cases import CaseError
    variables = {}
    for run, (plant, controller) in case.runs().items():
        files = case_fmus(case, fmu_dir, controller["law"])

        def where(role):
            return (f"fmus.{role}" if role in case.fmus else "FMU") + f" (component {role!r}, {files[role]})"

        for role, f in files.items():
            if f in variables:
                continue
            try:
                md = model_description(f)       # within cosim's archive limits
            except Exception as exc:            # fmpy raises plain exceptions for broken archives
                raise CaseError(case.path, where(role), "is not a readable FMU: " +
                                " ".join(str(exc).split())[:200]) from None
            variables[f] = {v.name: v for v in md.modelVariables}
        for param, value in case.fmu_parameters(plant, controller).items():
            role, name = param.split(".", 1)
            var = variables[files[role]].get(name)
            if var is None:
                raise CaseError(case.path, where(role), f"has no variable {name!r}",
                                f"an FMU of the {role} (the built one: leave fmus.{role} out)")
            lo, hi = _bound(var.min), _bound(var.max)
            if (lo is not None and value < lo) or (hi is not None and value > hi):
                lo_t = var.min if lo is not None else "-inf"
                hi_t = var.max if hi is not None else "inf"
                raise CaseError(case.path, _case_key(run, param), f"{value!r} is outside the range of "
                                f"{param} in {Path(files[role]).name}", f"{lo_t} .. {hi_t}")


def case_system(case, fmus):
    """The closed loop of ``case`` on the FMU files ``fmus`` (``{role: path}``, see
    :func:`case_fmus`)."""
    from .fmu_build.closed_loop import wiring
    roles = ["reactor", "controller"] + (["sensor"] if case.sensor else []) + \
        (["reference"] if case.uses_reference_fmu else [])
    return wiring({role: fmus[role] for role in roles}, f"CSTR_{case.name}",
                  case.experiment["stop_time"], case.experiment["step_size"])


def run_trace(res):
    """A run's result as ``{time, w1, w2, u}``."""
    return {"time": res["time"], "w1": res["reactor.w1"], "w2": res["reactor.w2"],
            "u": res["controller.u"]}


def reference_dict(tr):
    """A reference trajectory as ``{time, w1, w2, u}``."""
    return {"time": tr.t, "w1": tr.w1, "w2": tr.w2, "u": tr.u}


def lookup(metrics, dotted):
    value = metrics
    for part in dotted.split("."):
        value = value[part]
    return value


def evaluate_claim(claim, metrics):
    """A claim of the paper ``{text, metric, min, max}`` beside the measured value (a claim
    on a settling time that was never reached does not hold)."""
    value = lookup(metrics, claim["metric"])          # None: a settling time never reached
    value = None if value is None else float(value)
    lo, hi = claim.get("min", -np.inf), claim.get("max", np.inf)
    return {"text": claim["text"], "metric": claim["metric"], "measured": value,
            "expected": [None if lo == -np.inf else lo, None if hi == np.inf else hi],
            "holds": value is not None and bool(lo <= value <= hi)}


def output_times(case):
    """The times the co-simulation of ``case`` records: ``k*h`` for every ``every``-th step
    (as the master computes them), then the stop time."""
    from cosim.master import grid_steps
    exp = case.experiment
    h, stop = exp["step_size"], exp["stop_time"]
    n = grid_steps(0.0, stop, h)
    every = round(exp["output_interval"] / h) if exp.get("output_interval") else 1
    return np.array([0.0 + k * h for k in range(0, n, every)] + [stop])


def case_references(case, run_name, law=None):
    """The continuous reference on the output times and the sampled-data reference of one run
    of ``case`` (``law`` overrides the run's, e.g. "paper"). Needs only the case: it can run in
    another process while the co-simulation runs here."""
    from cstr_sfl import references as R            # scipy: only where references are computed
    plant, controller = case.runs()[run_name]
    exp = case.experiment
    pp, cp = case.plant_parameters(plant), case.controller_parameters(controller, plant)
    ref = case.reference_trajectory()
    law = law or controller["law"]
    times = output_times(case)
    cont = R.continuous(pp, cp, plant["w0"], times, ref, law=law)
    samp = None if law == "paper" else \
        R.sampled(pp, cp, plant["w0"], 0.0, exp["stop_time"], exp["step_size"], ref, law=law)
    return times, cont, samp


def simulate_run(case, fmus, plant=None, controller=None, *, output_file=None, progress=None):
    """The co-simulation of one run of ``case`` (``plant``/``controller``: one of its variants;
    default the case's own) on ``fmus`` (role -> path) with the case's experiment, complete or
    raised: what ``cstr-cosim run``, the studies and the benchmark co-simulate."""
    plant = case.plant if plant is None else plant
    controller = case.controller if controller is None else controller
    exp = case.experiment
    res = cosim.simulate(case_system(case, fmus), parameters=case.fmu_parameters(plant, controller),
                         method=exp["method"], output_interval=exp.get("output_interval"),
                         output_file=output_file, progress=progress)
    require_complete(res, output_file)
    return res


def run_metrics(case, res, plant=None):
    """``(metrics, w2d)``: :func:`~cstr_cosim.metrics.trace_metrics` of the result ``res`` of a
    run of ``case`` (its ``plant``, default the case's own) from the setpoint's last change,
    against its setpoint, and the setpoint on the result's times."""
    ref = case.reference_trajectory()
    t = res["time"]
    w2d = np.array([ref(x)[0] for x in t])
    return trace_metrics(t, res["reactor.w1"], res["reactor.w2"], res["controller.u"], w2d,
                         start=case.step_time(), targets=case.targets(plant)), w2d


def run_one(case, fmu_dir, plant, controller, output_file=None, progress=None, *, run_name=None,
            references=None):
    """One co-simulation of a case (or of one of its variants) with its references
    (``references``: a job of :func:`case_references` shared with the helper)."""
    res = simulate_run(case, case_fmus(case, fmu_dir, controller["law"]), plant, controller,
                       output_file=output_file, progress=progress)
    exp = case.experiment
    if run_name is None:
        run_name = next(n for n, (p, c) in case.runs().items() if p == plant and c == controller)
    times, cont, samp = _take(references, case_references, case, run_name)
    if not np.array_equal(times, res["time"]):       # never expected: the grids are the same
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
            trace, {"w1": samp.w1[idx], "w2": samp.w2[idx], "u": samp.u[idx]})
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


def run_case(case, artifacts, *, progress=None, log=print, references=None, work=None, background=None,
             fmi=2):
    """Run a case and its variants; write its CSVs, JSON and figures as one set (see
    :mod:`cstr_cosim.outputs`). Returns the JSON dict. ``references``: from
    :func:`share_references` (else computed here); with ``work`` the figures are a job shared
    with the helper, the set is moved into place when they are drawn, and ``(job, outputs,
    args)`` is appended to ``background``. ``fmi``: the FMU set (2: FMI 2.0, 3: FMI 3.0), the
    same traces."""
    from .outputs import CaseOutputs
    references = references or {}
    artifacts = Path(artifacts)
    fmu_dir, _ = ensure_built(artifacts, log=log, fmi=fmi)
    outputs = None
    try:
        outputs = CaseOutputs(artifacts, case.name)     # (inside: a signal right after it goes too)
        with last_words(outputs.fail):           # a command ended at once keeps the rows too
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
    except BaseException as exc:        # noqa: B036 - raised again in the calling thread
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
    A failure stops the helper at once (nothing of the failed case is waited for) and leaves the sets of the cases finished so far in
    place, their figures drawn here where the helper had not drawn them. Ctrl-C stops the
    helper at once and keeps the rows of every case whose set is not complete as
    ``.incomplete.csv``. ``progress(name)`` gives a case's progress callback; ``fmi`` the FMU
    set (2 or 3)."""
    from . import helper_pool
    # the references' module imported once, before the fork (cheap: numpy is there already);
    # not matplotlib (0.7 s before anything could start): the helper draws the figures
    import cstr_sfl.references  # noqa: F401
    pool = helper_pool.start(HELPERS)         # (stops its helper itself when interrupted)
    work, drawn, docs = None, [], []
    try:
        work = helper_pool.SharedWork(pool)
        return _run_all(cases, artifacts, work, pool, drawn, docs, progress, log, fmi)
    except Exception:                     # a case failed: the finished ones are still written
        _stop_helper(work, pool)
        _finish_figures(work, drawn, here=True)
        raise
    except BaseException:                 # Ctrl-C, SIGTERM, SIGHUP: stop now, keep the rows
        _stop_helper(work, pool)
        _fail_all(drawn)
        raise


def _fail_all(drawn):
    for _, outputs, _ in drawn:
        outputs.fail()                    # (nothing when its set is already in place)


def _run_all(cases, artifacts, work, pool, drawn, docs, progress, log, fmi):
    with last_words(lambda: _fail_all(drawn)):     # ended at once: the rows kept, no staging left
        shared = [share_references(work, case) for case in cases]
        ensure_built(artifacts, log=log, fmi=fmi)
        for case, refs in zip(cases, shared):
            log(f"running {case.name}: {case.description}")
            docs.append(run_case(case, artifacts, progress=progress(case.name) if progress else None,
                                 references=refs, work=work, background=drawn, log=log, fmi=fmi))
        _finish_figures(work, drawn)      # (a Ctrl-C while the helper draws the last: as above)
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
            if not work.handed(job) or not job.future.done() or job.future.cancelled() \
                    or job.future.exception() is not None:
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
        outputs.done("figures")         # (already in place unless its callback has not run yet)


def _fmi_version(fmu_dir):
    """The fmiVersion of the FMU set a case ran on (``cstr-cosim run --fmi``), as its Reactor says."""
    from fmpy import read_model_description
    return read_model_description(str(Path(fmu_dir) / "Reactor.fmu"), validate=False).fmiVersion


def _run_case(case, fmu_dir, outputs, progress, references):
    check_case_fmus(case, fmu_dir)
    runs, traces, refs, all_metrics = {}, {}, {}, {}
    for name, (plant, controller) in case.runs().items():
        out = outputs.path("results", f"{case.name}.csv" if name == "main" else f"{case.name}__{name}.csv")
        res, trace, ref, metrics = run_one(case, fmu_dir, plant, controller, out,
                                           progress if name == "main" else None, run_name=name,
                                           references=references.get(name))
        runs[name], traces[name], refs[name], all_metrics[name] = res, trace, ref, metrics
    extra = {}
    paper = None
    if case.compare_paper_law:
        times, tr, _ = _take(references.get("paper"), case_references, case, "main", "paper")
        if not np.array_equal(times, runs["main"]["time"]):
            raise RuntimeError(f"{case.name}: the recorded times differ from the case's output times")
        extra["paper's printed law"] = reference_dict(tr)
        paper = trace_metrics(tr.t, tr.w1, tr.w2, tr.u,
                              np.array([case.reference_trajectory()(t)[0] for t in tr.t]),
                              start=case.step_time(), targets=case.targets())
    doc = {
        "case": case.name,
        "description": case.description,
        "source": "shipped" if case.shipped else str(Path(case.path).resolve()),
        "status": "complete",
        "experiment": runs["main"].settings,
        "fmi_version": _fmi_version(fmu_dir),
        "parameters": case.fmu_parameters(case.plant, case.controller),
        "law": case.controller["law"],
        "label": case.run_label("main"),
        "metrics": all_metrics["main"],
        "variants": {n: {"label": case.run_label(n), "parameters": case.fmu_parameters(*case.runs()[n]),
                         "metrics": m} for n, m in all_metrics.items() if n != "main"},
        "paper_law_metrics": paper,
        "claims": [evaluate_claim(c, all_metrics["main"]) for c in case.claims],
        "stats": {k: v for k, v in runs["main"].stats.items() if k != "wall_time"},
        "versions": versions(),
    }
    labels = {n: (case.run_label(n)) for n in traces}
    title = f"{case.name}: {case.description}"
    args = (outputs.path("figures", "x").parent, case.name, title,
            {labels[n]: _plain_trace(t) for n, t in traces.items()},
            dict(_plain_trace(refs["main"]), **setpoints(case, refs["main"]["time"])),
            {k: _plain_trace(v) for k, v in extra.items()})
    atomic_write_text(outputs.path("results", f"{case.name}.json"), json.dumps(doc, indent=2, default=float) + "\n")
    return doc, args


def setpoints(case, times):
    """``{"w1d", "w2d"}``: the setpoint of w2 at ``times`` and the plant's steady state of w1
    that belongs to it (``w1 = (w2d + Da2*w2d**2)/Da1`` for the real plant)."""
    from cstr_sfl.plant import steady_state
    ref = case.reference_trajectory()
    pp = case.plant_parameters()
    w2d = np.array([ref(t)[0] for t in times])
    w1d = np.array([steady_state(r, pp.Da1, pp.Da2, pp.a)[0] for r in w2d])
    return {"w1d": w1d, "w2d": w2d}


def _plain_trace(trace):
    return {k: np.asarray(v, dtype=float) for k, v in trace.items()}


def draw_case_figures(fig_dir, name, title, runs, reference, extra):
    """The two figures of a case (states, input), each written atomically."""
    from . import figures                            # matplotlib: only when figures are drawn
    figures.states_figure(Path(fig_dir) / f"{name}_states.png", title, runs, reference, extra)
    figures.input_figure(Path(fig_dir) / f"{name}_input.png", title, runs, reference, extra)
