"""One run of a case: its closed loop co-simulated (complete or raised), its trace, metrics and
claims, and its references (continuous and sampled-data, on the same output times) - what
``cstr-cosim run``, the studies and the benchmark share."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

import cosim
from cosim.errors import Status

from .cases import MODEL_EXCHANGE
from .metrics import trace_metrics


@dataclass(frozen=True)
class Placement:
    """Where a run's FMUs run (``cosim.RunSettings``' isolation and workers): ``isolation``
    "process" runs each FMU in a process of its own (a crash fails the run, not its caller);
    ``workers`` processes step the run's connected groups at the same time."""

    isolation: str | None = None
    workers: int = 1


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
    exc = cosim.CosimError(comp, "fmi2DoStep", Status.DISCARD, res.stats.get("last_successful_time"), [], res.message)
    exc.result = res
    raise exc


def case_system(case, fmus):
    """The closed loop of ``case`` on the FMU files ``fmus`` (``{role: path}``, see
    :func:`case_fmus`)."""
    from .fmu_build.closed_loop import wiring

    roles = (
        ["reactor", "controller"]
        + (["sensor"] if case.sensor else [])
        + (["reference"] if case.uses_reference_fmu else [])
    )
    return wiring(
        {role: fmus[role] for role in roles},
        f"CSTR_{case.name}",
        case.experiment["stop_time"],
        case.experiment["step_size"],
        "ModelExchange" if case.experiment["method"] == MODEL_EXCHANGE else None,
    )


def simulate_run(case, fmus, plant=None, controller=None, *, output_file=None, progress=None, placement=Placement()):
    """The co-simulation of one run of ``case`` (``plant``/``controller``: one of its variants;
    default the case's own) on ``fmus`` (role -> path) with the case's experiment, complete or
    raised: what ``cstr-cosim run``, the studies and the benchmark co-simulate; ``placement``:
    where its FMUs run (:class:`Placement`)."""
    plant = case.plant if plant is None else plant
    controller = case.controller if controller is None else controller
    exp = case.experiment
    run = cosim.RunSettings(
        parameters=case.fmu_parameters(plant, controller),
        output_interval=exp.get("output_interval"),
        isolation=placement.isolation,
        workers=placement.workers,
    )
    res = cosim.simulate(
        case_system(case, fmus),
        run=run,
        algorithm=cosim.FixedStep(method="gauss-seidel" if exp["method"] == MODEL_EXCHANGE else exp["method"]),
        output_file=output_file,
        progress=progress,
    )
    require_complete(res, output_file)
    return res


def run_trace(res):
    """A run's result as ``{time, w1, w2, u}``."""
    return {"time": res["time"], "w1": res["reactor.w1"], "w2": res["reactor.w2"], "u": res["controller.u"]}


def reference_dict(tr):
    """A reference trajectory as ``{time, w1, w2, u}``."""
    return {"time": tr.t, "w1": tr.w1, "w2": tr.w2, "u": tr.u}


def run_metrics(case, res, plant=None):
    """``(metrics, w2d)``: :func:`~cstr_cosim.metrics.trace_metrics` of the result ``res`` of a
    run of ``case`` (its ``plant``, default the case's own) from the setpoint's last change,
    against its setpoint, and the setpoint on the result's times."""
    ref = case.reference_trajectory()
    t = res["time"]
    w2d = np.array([ref(x)[0] for x in t])
    return trace_metrics(
        t,
        res["reactor.w1"],
        res["reactor.w2"],
        res["controller.u"],
        w2d,
        start=case.step_time(),
        targets=case.targets(plant),
    ), w2d


def output_times(case):
    """The times the co-simulation of ``case`` records: ``k*h`` for every ``every``-th step
    (as the master computes them), then the stop time."""
    from cosim.schedule import grid_steps

    exp = case.experiment
    h, stop = exp["step_size"], exp["stop_time"]
    n = grid_steps(0.0, stop, h)
    every = round(exp["output_interval"] / h) if exp.get("output_interval") else 1
    return np.array([0.0 + k * h for k in range(0, n, every)] + [stop])


def case_references(case, run_name, law=None):
    """The continuous reference on the output times and the sampled-data reference of one run
    of ``case`` (``law`` overrides the run's, e.g. "paper"). Needs only the case: it can run in
    another process while the co-simulation runs here."""
    from cstr_sfl import references as R  # scipy: only where references are computed

    plant, controller = case.runs()[run_name]
    exp = case.experiment
    pp, cp = case.plant_parameters(plant), case.controller_parameters(controller, plant)
    ref = case.reference_trajectory()
    law = law or controller["law"]
    times = output_times(case)
    cont = R.continuous(pp, cp, plant["w0"], times, ref, law=law)
    samp = (
        None
        if law == "paper"
        else R.sampled(pp, cp, plant["w0"], 0.0, exp["stop_time"], exp["step_size"], ref, law=law)
    )
    return times, cont, samp


def setpoints(case, times):
    """``{"w1d", "w2d"}``: the setpoint of w2 at ``times`` and the plant's steady state of w1
    that belongs to it (``w1 = (w2d + Da2*w2d**2)/Da1`` for the real plant)."""
    from cstr_sfl.plant import steady_state

    ref = case.reference_trajectory()
    pp = case.plant_parameters()
    w2d = np.array([ref(t)[0] for t in times])
    w1d = np.array([steady_state(r, pp.Da1, pp.Da2, pp.a)[0] for r in w2d])
    return {"w1d": w1d, "w2d": w2d}


def lookup(metrics, dotted):
    value = metrics
    for part in dotted.split("."):
        value = value[part]
    return value


def evaluate_claim(claim, metrics):
    """A claim of the paper ``{text, metric, min, max}`` beside the measured value (a claim
    on a settling time that was never reached does not hold)."""
    value = lookup(metrics, claim["metric"])  # None: a settling time never reached
    value = None if value is None else float(value)
    lo, hi = claim.get("min", -np.inf), claim.get("max", np.inf)
    return {
        "text": claim["text"],
        "metric": claim["metric"],
        "measured": value,
        "expected": [None if lo == -np.inf else lo, None if hi == np.inf else hi],
        "holds": value is not None and bool(lo <= value <= hi),
    }
