"""``cstr-cosim bench``: our master against the FMI floor and fmpy's SSP runner, FMU load
time, and sweep throughput on 1 and 2 Dask workers. Every figure is measured in the same
run, medians of several repetitions; the targets are checked here, never in timed tests."""

import json
import statistics
import time
import warnings
from ctypes import c_double, c_uint
from pathlib import Path

import cosim
from cosim.instances import instantiate_fmu
from cosim.files import atomic_write_text
from cosim.system import check

from .case_run import case_system
from .cases import load_case
from .fmu_sets import case_fmus, ensure_built
from .row_status import RowStatus
from .runner import versions

TARGETS = {
    "master_over_floor": 1.15,
    "speedup_vs_simulate_ssp": 2.0,
    "sweep_efficiency_2_workers": 0.85,
    "instances_128_over_8": 1.2,
    "run_all_over_cosim": 2.0,
    "memory_over_budget": 1.0,
    "ring_8_sweeps_per_step": 5.0,
    "c_host_over_in_process": 1.3,
    "variable_over_fixed_steps": 0.25,
    "me_over_fmpy": 1.0,
    "workers_2_speedup": 1.6,
}
# the direction of each target: a measured value must be <= (max) or >= (min) it
TARGET_KIND = {
    "master_over_floor": "max",
    "speedup_vs_simulate_ssp": "min",
    "sweep_efficiency_2_workers": "min",
    "instances_128_over_8": "max",
    "run_all_over_cosim": "max",
    "memory_over_budget": "max",
    "ring_8_sweeps_per_step": "max",
    "c_host_over_in_process": "max",
    "variable_over_fixed_steps": "max",
    "me_over_fmpy": "max",
    "workers_2_speedup": "min",
}


def ring_sweeps(fmu_dir, mix_fmu, steps=1000):
    """Gauss-Seidel sweeps per step of a ring of 8 Mix FMUs (y = 0.5*u1 + u2, so the loop gain
    is 0.5^8), driven through m0.u2 by the Reference FMU's smooth transition, which changes
    the ring's input at every step (h = 1 ms)."""
    from cosim.system import Component, Connection, System

    comps = [Component(f"m{i}", mix_fmu) for i in range(8)]
    comps.append(
        Component(
            "reference",
            Path(fmu_dir) / "Reference.fmu",
            {"kind": 2, "w2d_start": 0.0, "w2d_end": 1.0, "t_start": 0.0, "duration": steps * 1e-3},
        )
    )
    conns = [Connection(f"m{i}.y", f"m{(i + 1) % 8}.u1") for i in range(8)]
    conns.append(Connection("reference.w2d", "m0.u2"))
    res = cosim.simulate(System(comps, conns, stop_time=steps * 1e-3, step_size=1e-3))
    return res.stats["loop_sweeps_per_solve"], res.stats["loop_sweeps_max"]


def run_all_over_cosim(artifacts):
    """Wall seconds of ``cstr-cosim run`` (every shipped case, FMUs built, a new process) and
    of a new process co-simulating the same runs and nothing else, and the steps."""
    import shutil
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory(prefix="cstr_bench_run_") as tmp:
        shutil.copytree(Path(artifacts) / "fmus", Path(tmp) / "fmus")
        shutil.copytree(Path(artifacts) / "ssp", Path(tmp) / "ssp")
        start = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "cstr_cosim", "--artifacts", tmp, "run"],
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        run_all = time.perf_counter() - start
        start = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-m", "cstr_cosim.bench_cosim_only", str(Path(tmp) / "fmus")],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        cosim_only = time.perf_counter() - start
    return run_all, cosim_only, int(out.split()[-1])


def memory_peaks(fmu_dir, steps=10**6):
    """Peak RSS above a 1000-step run for ``steps`` steps, without and with ``output_file``, and
    with an output interval of 100 steps, beside the budget 1.5 x rows x columns x 8 + 5 MiB."""
    import subprocess
    import sys
    import tempfile

    def peak(n, out="-", every="-"):
        got = subprocess.run(
            [sys.executable, "-m", "cstr_cosim.bench_memory", str(fmu_dir), str(n), out, every],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.split()
        return int(got[0]), int(got[1]), int(got[2])

    with tempfile.TemporaryDirectory(prefix="cstr_bench_mem_") as tmp:
        base = peak(1000)[2]
        out = {}
        for label, args in (("memory", ()), ("output_file", (f"{tmp}/r.csv",)), ("output_interval", ("-", "0.1"))):
            rows, cols, rss = peak(steps, *args)
            budget = 1.5 * rows * cols * 8 + 5 * 2**20
            out[label] = {
                "rows": rows,
                "columns": cols,
                "above_1000_steps_bytes": rss - base,
                "budget_bytes": budget,
                "ratio": (rss - base) / budget,
            }
    return out


def instances_floor_cost(fmu_dir, n, steps=1000):
    """The FMI floor of :func:`instances_step_cost`: the same chain stepped by a hand-written
    loop (one get, one set per link, one doStep per FMU, no checks, no recording): how much
    of the growth with the number of instances is the FMUs' own."""
    from cosim.fmi import Extractions
    from cosim.system import Component, Connection, System

    comps = [Component(f"r{i}", Path(fmu_dir) / "Reactor.fmu") for i in range(n)]
    resolved = check(
        System(
            comps, [Connection(f"r{i}.w1", f"r{i + 1}.u") for i in range(n - 1)], stop_time=steps * 1e-3, step_size=1e-3
        )
    )
    extractions = Extractions()
    insts = [instantiate_fmu(resolved.components[f"r{i}"], extractions=extractions) for i in range(n)]
    try:
        for inst in insts:
            inst.fmu.setupExperiment(startTime=0.0)
            inst.fmu.enterInitializationMode()
            inst.initialized = True
        for inst in insts:
            inst.fmu.exitInitializationMode()
        v = resolved.components["r0"].variables
        w1, u, buf = (c_uint * 1)(v["w1"].valueReference), (c_uint * 1)(v["u"].valueReference), (c_double * 1)()
        links = [(insts[i].get_real, insts[i].handle, insts[i + 1].set_real, insts[i + 1].handle) for i in range(n - 1)]
        steppers = [(inst.do_step, inst.handle) for inst in insts]
        start = time.perf_counter()
        for k in range(steps):
            t = k * 1e-3
            for g, gh, s, sh in links:
                g(gh, w1, 1, buf)
                s(sh, u, 1, buf)
            for step, h in steppers:
                step(h, t, 1e-3, 1)
        return (time.perf_counter() - start) / steps / n
    finally:
        for inst in insts:
            inst.close()
        extractions.close()


def instances_step_cost(fmu_dir, n, steps=1000):
    """Seconds per component and macro step for ``n`` instances of Reactor.fmu in a chain
    (reactor_i.w1 -> reactor_i+1.u), and the setup time (load + instantiate + initialize)."""
    from cosim.system import Component, Connection, System

    comps = [Component(f"r{i}", Path(fmu_dir) / "Reactor.fmu") for i in range(n)]
    conns = [Connection(f"r{i}.w1", f"r{i + 1}.u") for i in range(n - 1)]
    res = cosim.simulate(System(comps, conns, stop_time=steps * 1e-3, step_size=1e-3), parameters={"r0.u": 0.5})
    setup = res.stats["wall_time"] - res.stats["loop_time"]
    return res.stats["loop_time"] / res.stats["steps"] / n, setup


def _case2(fmu_dir):
    case = load_case("case2")
    system = case_system(case, case_fmus(case, fmu_dir, "exact"))
    return case, system, case.fmu_parameters(case.plant, case.controller)


# the variable-step tolerances tuned on case 2 (rtol = atol; the error held per unit step), the
# generic defaults of cosim.settings were taken from: passed explicitly, with the case's step as
# min_step (what the defaults take), so that the bench does not depend on the generic defaults
CASE2_TOLERANCE = 0.03


def case2_variable_step(system):
    """The variable-step algorithm of the bench on case 2: :data:`CASE2_TOLERANCE`, min_step the step."""
    return cosim.VariableStep(rtol=CASE2_TOLERANCE, atol=CASE2_TOLERANCE, min_step=system.step_size)


def variable_step_economy(fmu_dir, fixed_steps=(10000, 20000, 40000, 80000)):
    """Case 2 (10 s) with the variable-step tolerances tuned on it (:data:`CASE2_TOLERANCE`)
    against fixed steps: the variable run's steps and its largest error against the closed
    form (w1, w2), the fixed runs' errors, and the fixed steps for the same error, interpolated
    in log-log between the two fixed runs that bracket it (the error is first order in h).
    Returns a dict; ``ratio`` is variable steps over the fixed steps for equal error."""
    case, system, params = _case2(fmu_dir)
    exp = case.experiment
    t1 = exp["stop_time"]
    with warnings.catch_warnings():
        # the defaults' min_step is the fixed step, which case 2 reaches over the tolerance
        # (said by a MinStepWarning); the bench reports the error itself, against the closed form
        warnings.simplefilter("ignore", cosim.MinStepWarning)
        var = cosim.simulate(
            system, run=cosim.RunSettings(parameters=params, stop_time=t1), algorithm=case2_variable_step(system)
        )
    e_var = _closed_form_error(case, var)
    fixed = []
    for n in fixed_steps:
        res = cosim.simulate(system, parameters=params, stop_time=t1, step_size=t1 / n)
        fixed.append((n, _closed_form_error(case, res)))
        if fixed[-1][1] <= e_var:
            break
    equal = _equal_error_steps(fixed, e_var)
    return {
        "variable_steps": var.stats["steps"],
        "variable_rejected": var.stats["rejected"],
        "variable_error": e_var,
        "variable_settings": {k: var.settings[k] for k in ("rtol", "atol", "min_step", "max_step")},
        "fixed": [{"steps": n, "error": e} for n, e in fixed],
        "fixed_steps_for_equal_error": equal,
        "ratio": var.stats["steps"] / equal,
        # each accepted step is one step H and two of H/2 (step doubling): per component
        "do_step_calls_ratio": var.stats["do_step_calls"] / len(system.components) / equal,
    }


def _closed_form_error(case, res):
    """The largest error of the result ``res`` of ``case`` in w1 and w2 against the closed form."""
    import numpy as np
    from cstr_sfl import references as R

    cf = R.closed_form(
        case.plant_parameters(),
        case.controller_parameters(),
        tuple(case.plant["w0"]),
        res["time"],
        case.reference_trajectory(),
    )
    return float(max(np.max(np.abs(res["reactor.w1"] - cf.w1)), np.max(np.abs(res["reactor.w2"] - cf.w2))))


def _equal_error_steps(fixed, e_var):
    """The fixed steps whose error would be ``e_var``, from the fixed runs ``fixed`` (``(steps,
    error)``, coarsest first): interpolated in log-log between the two that bracket it, else
    first order from the nearest end."""
    import math

    equal = None
    for (n0, e0), (n1, e1) in zip(fixed, fixed[1:]):
        if e1 <= e_var <= e0:
            slope = (math.log(e1) - math.log(e0)) / (math.log(n1) - math.log(n0))
            equal = n0 * math.exp((math.log(e_var) - math.log(e0)) / slope)
    if equal is None and fixed[0][1] <= e_var:
        equal = fixed[0][0] * fixed[0][1] / e_var  # first order below the coarsest run
    if equal is None:
        equal = fixed[-1][0] * fixed[-1][1] / e_var  # first order beyond the finest run
    return equal


def master_step_cost(fmu_dir):
    """Seconds per macro step of ``cosim.simulate`` on case 2 (10 s, h = 1 ms, Gauss-Seidel,
    recording every step): the step loop only, and the whole call."""
    _, system, params = _case2(fmu_dir)
    res = cosim.simulate(system, parameters=params)
    return res.stats["loop_time"] / res.stats["steps"], res.stats["wall_time"], res


def isolated_step_cost(fmu_dir):
    """Seconds per macro step of case 2 (as :func:`master_step_cost`) with both FMUs isolated
    (``isolation="process"``: a round trip per FMI call), and the rows equal to the in-process
    run's (else the figure is refused)."""
    _, system, params = _case2(fmu_dir)
    res = cosim.simulate(system, parameters=params, isolation="process")
    plain = cosim.simulate(system, parameters=params)
    if res.values.tobytes() != plain.values.tobytes():
        raise RuntimeError("the isolated run's rows differ from the in-process run's")
    return res.stats["loop_time"] / res.stats["steps"]


def workers_cost(fmu_dir, repeats, log):
    """Four case-2 loops on 1 and 2 workers (:mod:`cstr_cosim.bench_workers`)."""
    from .bench_workers import workers_figures

    _, system, params = _case2(fmu_dir)
    w = workers_figures(system, params, repeats)
    log(f"  workers: stepping {w['speedup']:.2f}x on 2, the whole run {w['whole_speedup']:.2f}x")
    return w


def floor_step_cost(fmu_dir):
    """The FMI floor: the same FMUs initialized alike, then a hand-written loop making only the
    calls a step cannot avoid (one fmi2GetReal and one fmi2SetReal per FMU, one fmi2DoStep per
    FMU) through ctypes with preallocated arrays, no status checks, no recording."""
    _, system, params = _case2(fmu_dir)
    resolved = check(system, parameters=params)
    insts = {n: instantiate_fmu(rc) for n, rc in resolved.components.items()}
    try:
        r, c = insts["reactor"], insts["controller"]
        for name, inst in insts.items():
            inst.fmu.setupExperiment(startTime=0.0, stopTime=10.0)
            for var, value in resolved.components[name].start_values:
                inst.set_value(var, value)
            inst.fmu.enterInitializationMode()
            inst.initialized = True
        rv, cv = resolved.components["reactor"].variables, resolved.components["controller"].variables
        r_out = (c_uint * 2)(rv["w1"].valueReference, rv["w2"].valueReference)
        c_in = (c_uint * 2)(cv["w1"].valueReference, cv["w2"].valueReference)
        c_out = (c_uint * 1)(cv["u"].valueReference)
        r_in = (c_uint * 1)(rv["u"].valueReference)
        w, u = (c_double * 2)(), (c_double * 1)()
        rg, rs, rd, rh = r.get_real, r.set_real, r.do_step, r.handle
        cg, cs, cd, ch = c.get_real, c.set_real, c.do_step, c.handle
        rg(rh, r_out, 2, w)
        cs(ch, c_in, 2, w)
        cg(ch, c_out, 1, u)
        rs(rh, r_in, 1, u)
        for inst in insts.values():
            inst.fmu.exitInitializationMode()
        n, h = 10000, 1e-3
        start = time.perf_counter()
        for k in range(n):
            t = k * h
            rg(rh, r_out, 2, w)
            cs(ch, c_in, 2, w)
            cg(ch, c_out, 1, u)
            rs(rh, r_in, 1, u)
            rd(rh, t, h, 1)
            cd(ch, t, h, 1)
        elapsed = time.perf_counter() - start
        rg(rh, r_out, 2, w)
        return elapsed / n, (w[0], w[1])
    finally:
        for inst in insts.values():
            inst.close()


C_HOST_STEPS = 10000


def compile_step_host(dest):
    """The C host of ``native/step_host.c`` (package data), compiled with the system C compiler
    into ``dest``; None when there is no compiler."""
    import shutil
    import subprocess
    from importlib import resources

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    src = dest / "step_host.c"
    src.write_bytes((resources.files(__package__) / "native" / "step_host.c").read_bytes())
    exe = dest / "step_host"
    subprocess.run([cc, "-O2", "-o", str(exe), str(src), "-ldl"], check=True, capture_output=True)
    return exe


def _reactor_unzipped(fmu_dir, where):
    import zipfile
    from fmpy import read_model_description

    fmu = Path(fmu_dir) / "Reactor.fmu"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(where)
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return md, vr


def c_host_step_cost(exe, fmu_dir, workdir):
    """Seconds per step of the Reactor alone (fmi2SetReal u, fmi2DoStep, fmi2GetReal w1, w2) in
    a C program run with an empty environment (``env -i``: no preload, no PYTHONHOME), and the
    last outputs."""
    import subprocess

    where = Path(workdir) / "Reactor"
    md, vr = _reactor_unzipped(fmu_dir, where)
    lib = where / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    out = subprocess.run(
        [
            str(exe),
            str(lib),
            md.guid,
            (where / "resources").as_uri(),
            str(C_HOST_STEPS),
            "0.001",
            str(vr["u"]),
            "0.5",
            str(vr["w1"]),
            str(vr["w2"]),
        ],
        env={},
        capture_output=True,
        text=True,
        timeout=600,
    )
    if out.returncode != 0:
        raise RuntimeError(f"the C host failed (exit {out.returncode}): {out.stderr.strip()[-500:]}")
    cost, w1, w2 = out.stdout.split()
    return float(cost), (float(w1), float(w2))


def in_process_step_cost(fmu_dir):
    """The same loop in this process through ctypes (fmpy's FMU2Slave functions)."""
    import shutil
    import tempfile
    from fmpy.fmi2 import FMU2Slave

    where = tempfile.mkdtemp(prefix="cstr-bench-")
    try:
        md, vr = _reactor_unzipped(fmu_dir, where)
        fmu = FMU2Slave(
            guid=md.guid, unzipDirectory=where, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench"
        )
        fmu.instantiate()
        try:
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            fmu.setReal([vr["u"]], [0.5])
            fmu.exitInitializationMode()
            u_ref, w_ref = (c_uint * 1)(vr["u"]), (c_uint * 2)(vr["w1"], vr["w2"])
            u, w = (c_double * 1)(0.5), (c_double * 2)()
            lib = fmu.dll  # the raw ctypes functions, no status wrapper
            sr, st, gr, c = lib.fmi2SetReal, lib.fmi2DoStep, lib.fmi2GetReal, fmu.component
            n, h = C_HOST_STEPS, 1e-3
            start = time.perf_counter()
            for k in range(n):
                sr(c, u_ref, 1, u)
                st(c, k * h, h, 1)
                gr(c, w_ref, 2, w)
            elapsed = time.perf_counter() - start
            return elapsed / n, (w[0], w[1])
        finally:
            fmu.terminate()
            fmu.freeInstance()
    finally:
        shutil.rmtree(where, ignore_errors=True)


def simulate_ssp_time(ssp):
    from fmpy.ssp.simulation import simulate_ssp

    start = time.perf_counter()
    simulate_ssp(str(ssp), stop_time=10.0, step_size=1e-3)
    return time.perf_counter() - start


def master_ssp_time(ssp):
    start = time.perf_counter()
    cosim.simulate(ssp, stop_time=10.0, step_size=1e-3)
    return time.perf_counter() - start


def load_time(fmu_dir):
    """Seconds to extract, load and instantiate each FMU (fmpy + pythonfmu)."""
    _, system, params = _case2(fmu_dir)
    resolved = check(system, parameters=params)
    out = {}
    for name, rc in resolved.components.items():
        start = time.perf_counter()
        inst = instantiate_fmu(rc)
        out[name] = time.perf_counter() - start
        inst.close()
    return out


def sweep_rates(fmu_dir, workers, runs=48, repeats=3):
    """Runs per second of a fixed batch of co-simulations (the mismatch study's first runs)
    on a warm embedded cluster (the one `cstr-cosim sweep` uses) of ``workers`` processes,
    for ``repeats`` batches."""
    from .cluster import open_client
    from .studies import load_study
    from .study_executors import blob
    from .study_tasks import prepare, run_task

    tasks, files = prepare(load_study("mismatch"), fmu_dir)
    batch = tasks[:runs]
    rates = []
    with open_client(workers=workers) as client:
        blobs = {
            d: client.submit(blob, Path(p).read_bytes(), key=f"cstr-fmu-{d}", pure=False) for d, p in files.items()
        }
        client.gather(client.map(run_task, batch[: 2 * workers], blobs=blobs, pure=False))  # warm every worker
        for _ in range(repeats):
            start = time.perf_counter()
            rows = client.gather(client.map(run_task, batch, blobs=blobs, pure=False))
            rates.append(len(batch) / (time.perf_counter() - start))
            if not all(r["status"] == RowStatus.OK for r in rows):
                failed = next(r["error"] for r in rows if r["status"] != RowStatus.OK)
                raise RuntimeError("a benchmark run failed: " + failed)
    return rates


def process_ceiling(fmu_dir, runs=24):
    """What this machine gives two independent processes running the same batch serially
    (no Dask): runs/s of one process alone and of two at once. Their ratio bounds any
    scheduler's scaling efficiency on this workload here."""
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "cstr_cosim.bench_ceiling", str(fmu_dir), str(runs)]
    alone = float(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True) for _ in range(2)]
    pair = [float(p.communicate()[0]) for p in procs]
    return alone, sum(pair)


def run_bench(artifacts, *, repeats=5, sweep_runs=48, memory_steps=10**6, log=print):
    """Every measurement of the bench in a fixed order, the document of their figures (with
    each target met or not) written to ``artifacts/bench/bench.json`` and returned."""
    fmu_dir, ssp = ensure_built(artifacts, log=log)
    fmu_dir = fmu_dir.resolve()
    m = _master_and_floor(fmu_dir, repeats, log)
    m.update(_c_host_and_in_process(fmu_dir, repeats, log))
    m.update(_ssp_and_loads(fmu_dir, ssp, repeats))
    m.update(_instances(fmu_dir, repeats))
    m["run_all"] = [run_all_over_cosim(artifacts) for _ in range(max(1, min(3, repeats)))]
    m["memory"] = memory_peaks(fmu_dir, memory_steps)
    m["me"] = _model_exchange(repeats, log)
    m["isolated"] = [isolated_step_cost(fmu_dir) for _ in range(max(1, min(3, repeats)))]
    m["workers"] = workers_cost(fmu_dir, max(1, min(3, repeats)), log)
    m.update(_loops_and_sweeps(artifacts, fmu_dir, sweep_runs, repeats, log))
    doc = _bench_doc(m)
    doc.update(_bench_setup(repeats, sweep_runs, memory_steps))
    doc["meets_targets"] = _meets_targets(doc)
    atomic_write_text(Path(artifacts) / "bench" / "bench.json", json.dumps(doc, indent=2) + "\n")
    return doc


def _master_and_floor(fmu_dir, repeats, log):
    """The master's and the floor's step costs, interleaved so that drift hits both alike;
    their final states must agree."""
    master, floor, whole = [], [], []
    for i in range(repeats):
        m, w, res = master_step_cost(fmu_dir)
        f, final = floor_step_cost(fmu_dir)
        master.append(m)
        whole.append(w)
        floor.append(f)
        if i == 0 and (final[0], final[1]) != (float(res["reactor.w1"][-1]), float(res["reactor.w2"][-1])):
            raise RuntimeError(
                f"the floor loop and the master disagree: {final} vs {(res['reactor.w1'][-1], res['reactor.w2'][-1])}"
            )
        log(f"  repetition {i + 1}/{repeats}: master {m * 1e6:.2f} us/step, floor {f * 1e6:.2f} us/step")
    return {"master": master, "floor": floor, "whole": whole}


def _c_host_and_in_process(fmu_dir, repeats, log):
    """The Reactor's step cost in the C host and in this process, interleaved (none without a
    C compiler); their final states must agree."""
    import tempfile

    c_host, in_proc = [], []
    with tempfile.TemporaryDirectory(prefix="cstr-bench-c-") as tmp:
        exe = compile_step_host(tmp)
        if exe is None:
            log("  C host: no C compiler, not measured")
        for i in range(max(3, repeats) if exe else 0):  # interleaved
            ch, ch_final = c_host_step_cost(exe, fmu_dir, Path(tmp) / f"run{i}")
            ip, ip_final = in_process_step_cost(fmu_dir)
            if ch_final != ip_final:
                raise RuntimeError(f"the C host and the in-process loop disagree: {ch_final} vs {ip_final}")
            c_host.append(ch)
            in_proc.append(ip)
            log(f"  repetition {i + 1}: C host {ch * 1e6:.2f} us/step, in-process {ip * 1e6:.2f} us/step")
    return {"c_host": c_host, "in_proc": in_proc}


def _model_exchange(repeats, log):
    """The master's Model Exchange run against fmpy's (:mod:`cstr_cosim.bench_me`); None
    without a C compiler."""
    import tempfile

    from .bench_me import me_against_fmpy

    with tempfile.TemporaryDirectory(prefix="cstr-bench-me-") as tmp:
        me = me_against_fmpy(tmp, repeats)
    if me is None:
        log("  Model Exchange: no C compiler, not measured")
    else:
        log(f"  Model Exchange: ours {me['ours_s'] * 1e3:.1f} ms, fmpy {me['fmpy_s'] * 1e3:.1f} ms")
    return me


def _ssp_and_loads(fmu_dir, ssp, repeats):
    """fmpy's SSP runner against ours on the closed-loop SSP (after a warm-up of both), and
    the FMUs' load times."""
    ssp_fmpy, ssp_ours = [], []
    simulate_ssp_time(ssp)  # warm-up of both (imports, first loads)
    master_ssp_time(ssp)
    for _ in range(max(3, repeats)):
        ssp_fmpy.append(simulate_ssp_time(ssp))
        ssp_ours.append(master_ssp_time(ssp))
    return {"ssp_fmpy": ssp_fmpy, "ssp_ours": ssp_ours, "loads": [load_time(fmu_dir) for _ in range(3)]}


def _instances(fmu_dir, repeats):
    """Chains of 8 and 128 Reactors, on the master and on the floor, interleaved."""
    out = {"inst8": [], "inst128": [], "floor8": [], "floor128": []}
    for _ in range(max(3, repeats)):  # interleaved: drift hits all alike
        out["inst8"].append(instances_step_cost(fmu_dir, 8))
        out["inst128"].append(instances_step_cost(fmu_dir, 128))
        out["floor8"].append(instances_floor_cost(fmu_dir, 8))
        out["floor128"].append(instances_floor_cost(fmu_dir, 128))
    return out


def _loops_and_sweeps(artifacts, fmu_dir, sweep_runs, repeats, log):
    """The ring's loop sweeps, the study's runs per second on 1 and 2 workers, two processes
    without Dask, the variable-step economy."""
    from .fmu_build.build import BENCH_FMUS, build_spec

    mix = build_spec(BENCH_FMUS["Mix"], Path(artifacts) / "bench" / "fmus")
    out = {"ring": ring_sweeps(fmu_dir, mix)}
    out["rates1"] = sweep_rates(fmu_dir, 1, sweep_runs, max(1, min(3, repeats)))
    out["rates2"] = sweep_rates(fmu_dir, 2, sweep_runs, max(1, min(3, repeats)))
    out["ceiling"] = process_ceiling(fmu_dir, max(4, sweep_runs // 2))
    economy = out["economy"] = variable_step_economy(fmu_dir)
    log(
        f"  variable step: {economy['variable_steps']} steps, error {economy['variable_error']:.3g}; "
        f"fixed steps for that error {economy['fixed_steps_for_equal_error']:.0f}"
    )
    log(
        f"  sweep: {statistics.median(out['rates1']):.2f} runs/s on 1 worker, "
        f"{statistics.median(out['rates2']):.2f} runs/s on 2 workers"
    )
    return out


def _bench_doc(m):
    """The figures of the measurements ``m``: medians and their ratios, then the raw values."""
    return {**_master_figures(m), **_scaling_figures(m), "raw": _raw_figures(m)}


def _master_figures(m):
    """The master's cost: per step, against the floor and simulate_ssp, loading, sweeps, run."""
    med = statistics.median
    rate1, rate2 = med(m["rates1"]), med(m["rates2"])
    run_all = m["run_all"]
    return {
        "master_step_s": med(m["master"]),
        "floor_step_s": med(m["floor"]),
        "master_over_floor": med(m["master"]) / med(m["floor"]),
        "master_simulate_s": med(m["whole"]),
        "simulate_ssp_s": med(m["ssp_fmpy"]),
        "master_on_ssp_s": med(m["ssp_ours"]),
        "speedup_vs_simulate_ssp": med(m["ssp_fmpy"]) / med(m["ssp_ours"]),
        "fmu_load_instantiate_s": {k: med(load[k] for load in m["loads"]) for k in m["loads"][0]},
        "sweep_runs_per_s_1_worker": rate1,
        "sweep_runs_per_s_2_workers": rate2,
        "sweep_efficiency_2_workers": rate2 / (2 * rate1),
        "run_all_s": med(r for r, _, _ in run_all),
        "cosim_only_s": med(c for _, c, _ in run_all),
        "run_all_over_cosim": med(r / c for r, c, _ in run_all),
        "run_all_steps": run_all[0][2],
    }


def _scaling_figures(m):
    """Memory, the ring, many instances, two processes, the variable step, the C host."""
    med = statistics.median
    (alone, pair), economy = m["ceiling"], m["economy"]
    inst8, inst128, c_host, in_proc = m["inst8"], m["inst128"], m["c_host"], m["in_proc"]
    return {
        "memory": m["memory"],
        "memory_over_budget": max(v["ratio"] for v in m["memory"].values()),
        "ring_8_sweeps_per_step": m["ring"][0],
        "ring_8_sweeps_max": m["ring"][1],
        "step_per_component_8_instances_s": med(c for c, _ in inst8),
        "step_per_component_128_instances_s": med(c for c, _ in inst128),
        "instances_128_over_8": med(c for c, _ in inst128) / med(c for c, _ in inst8),
        "floor_128_over_8": med(m["floor128"]) / med(m["floor8"]),
        "instances_master_over_floor_128": med(c for c, _ in inst128) / med(m["floor128"]),
        "setup_8_instances_s": med(s for _, s in inst8),
        "setup_128_instances_s": med(s for _, s in inst128),
        "two_processes_without_dask_runs_per_s": {"one": alone, "two": pair, "efficiency": pair / (2 * alone)},
        "variable_step": economy,
        "variable_over_fixed_steps": economy["ratio"],
        "c_host_step_s": med(c_host) if c_host else None,
        "in_process_step_s": med(in_proc) if in_proc else None,
        "c_host_over_in_process": med(c_host) / med(in_proc) if c_host else None,
        "model_exchange": None if m["me"] is None else {k: v for k, v in m["me"].items() if k not in ("ours", "fmpy")},
        "me_over_fmpy": None if m["me"] is None else m["me"]["ratio"],
        "isolated_step_s": med(m["isolated"]),
        "isolated_over_in_process": med(m["isolated"]) / med(m["master"]),
        "workers": m["workers"],
        "workers_2_speedup": m["workers"]["speedup"],
    }


def _raw_figures(m):
    """The raw values behind the medians."""
    c_host, in_proc = m["c_host"], m["in_proc"]
    return {
        "c_host_step_s": c_host,
        "in_process_step_s": in_proc,
        "master_step_s": m["master"],
        "floor_step_s": m["floor"],
        "master_simulate_s": m["whole"],
        "simulate_ssp_s": m["ssp_fmpy"],
        "master_on_ssp_s": m["ssp_ours"],
        "fmu_load_s": m["loads"],
        "sweep_runs_per_s_1_worker": m["rates1"],
        "sweep_runs_per_s_2_workers": m["rates2"],
        "model_exchange_s": None if m["me"] is None else {"ours": m["me"]["ours"], "fmpy": m["me"]["fmpy"]},
    }


def _bench_setup(repeats, sweep_runs, memory_steps):
    return {
        "targets": TARGETS,
        "setup": {
            "case": "case2",
            "stop_time": 10.0,
            "step_size": 1e-3,
            "method": "gauss-seidel",
            "repeats": repeats,
            "sweep_runs": sweep_runs,
            "memory_steps": memory_steps,
        },
        "versions": versions(),
    }


# the order of bench.json's "meets_targets"
MEETS_ORDER = (
    "master_over_floor",
    "speedup_vs_simulate_ssp",
    "sweep_efficiency_2_workers",
    "instances_128_over_8",
    "run_all_over_cosim",
    "memory_over_budget",
    "ring_8_sweeps_per_step",
    "variable_over_fixed_steps",
    "c_host_over_in_process",
    "me_over_fmpy",
    "workers_2_speedup",
)


def _meets_targets(doc):
    """``{target: met}``: each figure <= (max) or >= (min) its target; not met when it was not
    measured (the C host without a C compiler)."""

    def met(name):
        value, target = doc[name], TARGETS[name]
        return value is not None and (value <= target if TARGET_KIND[name] == "max" else value >= target)

    return {name: met(name) for name in MEETS_ORDER}


def table(doc):
    """The bench document as a two-column text table."""
    rows = _step_rows(doc) + _run_rows(doc) + _scale_rows(doc)
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"{a:<{width}}  {b}" for a, b in rows)


def _step_rows(doc):
    """The master, the floor, fmpy's runner and the C host."""
    us = 1e6
    rows = [
        ("master, per macro step (case 2, GS, recording)", f"{doc['master_step_s'] * us:.2f} us"),
        ("FMI floor, per macro step", f"{doc['floor_step_s'] * us:.2f} us"),
        ("master / floor", f"{doc['master_over_floor']:.3f}  (target <= {TARGETS['master_over_floor']})"),
        ("fmpy simulate_ssp, 10 s at 1 ms", f"{doc['simulate_ssp_s']:.3f} s"),
        ("cosim.simulate on the same .ssp", f"{doc['master_on_ssp_s']:.3f} s"),
        (
            "speedup vs simulate_ssp",
            f"{doc['speedup_vs_simulate_ssp']:.2f}x  (target >= {TARGETS['speedup_vs_simulate_ssp']})",
        ),
    ]
    if doc.get("c_host_over_in_process") is not None:
        rows += [
            ("Reactor step in a C host (env -i, no preload)", f"{doc['c_host_step_s'] * us:.2f} us"),
            ("the same loop in-process (ctypes)", f"{doc['in_process_step_s'] * us:.2f} us"),
            (
                "C host / in-process",
                f"{doc['c_host_over_in_process']:.3f}  (target <= {TARGETS['c_host_over_in_process']})",
            ),
        ]
    else:
        rows += [("Reactor step in a C host", "not measured (no C compiler)")]
    rows += [
        (
            "isolated (a process per FMU), per macro step",
            f"{doc['isolated_step_s'] * us:.1f} us = {doc['isolated_over_in_process']:.0f} x the master's (no target)",
        )
    ]
    return rows + _workers_rows(doc) + _me_rows(doc)


def _workers_rows(doc):
    """Four CSTR loops on 1 and 2 workers."""
    w = doc["workers"]
    pays = "never" if w["pays_from_steps"] is None else f"from {w['pays_from_steps']:.0f} macro steps"
    return [
        (
            f"4 CSTR loops ({w['fmus']} FMUs, {w['steps']} steps), stepping on 2 workers / 1",
            f"{w['speedup']:.2f}x  (target >= {TARGETS['workers_2_speedup']}); "
            f"{w['step_1_s'] * 1e6:.1f} us per macro step on 1",
        ),
        (
            "  the whole run on 2 workers / 1",
            f"{w['whole_speedup']:.2f}x ({w['whole_1_s']:.3f} s / {w['whole_2_s']:.3f} s; a worker's start "
            f"{w['start_s']:.3f} s: 2 workers pay {pays} of this system)",
        ),
        ("  hand-over per FMU step", f"{w['hand_over_per_fmu_step_s'] * 1e6:.2f} us (no target)"),
        (
            "4 CSTR loops chained into one group, split over 2 workers / 1",
            f"{w['split']['speedup']:.2f}x ({w['split']['step_1_s'] * 1e6:.1f} / {w['split']['step_2_s'] * 1e6:.1f} us "
            f"per macro step; hand-over {w['split']['hand_over_per_step_s'] * 1e6:.1f} us per macro step: splitting "
            f"pays from {w['split']['pays_from_step_s'] * 1e6:.0f} us per macro step; no target)",
        ),
    ]


def _me_rows(doc):
    """The Model Exchange run against fmpy's."""
    me = doc.get("model_exchange")
    if me is None:
        return [("Model Exchange against fmpy", "not measured (no C compiler)")]
    return [
        (
            f"Model Exchange, van der Pol 20 s, {me['rows']} rows",
            f"{me['ours_s'] * 1e3:.1f} ms (error {me['ours_error']:.2g}); "
            f"fmpy.simulate_fmu {me['fmpy_s'] * 1e3:.1f} ms (error {me['fmpy_error']:.2g})",
        ),
        ("Model Exchange / fmpy", f"{doc['me_over_fmpy']:.3f}  (target <= {TARGETS['me_over_fmpy']})"),
    ]


def _run_rows(doc):
    """Loading, the ring, a whole run, the variable step, memory."""
    rows = [(f"load + instantiate {k}", f"{v * 1e3:.1f} ms") for k, v in doc["fmu_load_instantiate_s"].items()]
    rows += [
        (
            "ring of 8 feedthrough FMUs, sweeps per step",
            f"{doc['ring_8_sweeps_per_step']:.2f} (most {doc['ring_8_sweeps_max']}; "
            f"target <= {TARGETS['ring_8_sweeps_per_step']})",
        ),
        ("cstr-cosim run (all cases, new process)", f"{doc['run_all_s']:.2f} s"),
        (f"the same {doc['run_all_steps']} steps co-simulated alone", f"{doc['cosim_only_s']:.2f} s"),
        ("run / co-simulation", f"{doc['run_all_over_cosim']:.2f}  (target <= {TARGETS['run_all_over_cosim']})"),
    ]
    if doc.get("variable_step"):
        v = doc["variable_step"]
        rows += [
            ("variable step, defaults (case 2, 10 s)", f"{v['variable_steps']} steps, error {v['variable_error']:.3g}"),
            (
                "fixed steps for the same error",
                f"{v['fixed_steps_for_equal_error']:.0f} "
                f"(fmi2DoStep calls variable / fixed {v['do_step_calls_ratio']:.3f})",
            ),
            (
                "variable / fixed steps",
                f"{doc['variable_over_fixed_steps']:.3f}  (target <= {TARGETS['variable_over_fixed_steps']})",
            ),
        ]
    rows += [
        (
            f"peak memory above 1000 steps, {m['rows'] - 1} steps, {k.replace('_', ' ')}",
            f"{m['above_1000_steps_bytes'] / 2**20:.1f} MiB (budget {m['budget_bytes'] / 2**20:.1f} MiB)",
        )
        for k, m in doc["memory"].items()
    ]
    return rows


def _scale_rows(doc):
    """Many instances, the sweep on 1 and 2 workers."""
    us = 1e6
    rows = [
        ("step per component, 8 Reactor instances", f"{doc['step_per_component_8_instances_s'] * us:.2f} us"),
        ("step per component, 128 Reactor instances", f"{doc['step_per_component_128_instances_s'] * us:.2f} us"),
        ("128 / 8 instances", f"{doc['instances_128_over_8']:.3f}  (target <= {TARGETS['instances_128_over_8']})"),
        ("the same on the FMI floor (the FMUs' own growth)", f"{doc['floor_128_over_8']:.3f}"),
        ("master / floor at 128 instances", f"{doc['instances_master_over_floor_128']:.3f}"),
        (
            "setup, 8 / 128 instances",
            f"{doc['setup_8_instances_s'] * 1e3:.0f} / {doc['setup_128_instances_s'] * 1e3:.0f} ms",
        ),
    ]
    rows += [
        ("sweep, 1 worker", f"{doc['sweep_runs_per_s_1_worker']:.2f} runs/s"),
        ("sweep, 2 workers", f"{doc['sweep_runs_per_s_2_workers']:.2f} runs/s"),
        (
            "scaling efficiency, 2 workers",
            f"{doc['sweep_efficiency_2_workers']:.3f}  (target >= {TARGETS['sweep_efficiency_2_workers']})",
        ),
        (
            "same runs, 2 plain processes, no Dask",
            f"{doc['two_processes_without_dask_runs_per_s']['efficiency']:.3f} efficiency (this machine's ceiling)",
        ),
    ]
    return rows


def missed(doc):
    """The targets a bench document misses, as lines ``name: value vs target``."""
    out = []
    for name, target in TARGETS.items():
        value = doc.get(name)
        if value is None:
            out.append(f"{name}: not measured")
            continue
        ok = value <= target if TARGET_KIND[name] == "max" else value >= target
        if not ok:
            out.append(f"{name}: {value:.3f} ({'<=' if TARGET_KIND[name] == 'max' else '>='} {target} wanted)")
    return out
