"""Where a study's tasks run: serially here, or on dask.distributed (the embedded secure
cluster, or an existing one), and which of the two pays off for a study."""

import uuid
from pathlib import Path

from .study_tasks import lost_row, prepare, run_task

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
    why = (
        f"about {serial:.2g} s of work ({len(study.cases)} runs, {steps} steps) against "
        f"{parallel:.2g} s on {workers} worker process{'es' if workers > 1 else ''} with the "
        f"cluster's start"
    )
    return parallel < serial, why


def dask_workers(cores, used, asked):
    """``(workers, over)``: the Dask workers beside runs that each step on ``used`` processes -
    as many as fit the ``cores`` (at least one), or ``asked`` when given - and whether the
    processes then outnumber the cores."""
    workers = max(1, cores // used) if asked is None else asked
    return workers, max(1, workers) * used > cores


def run_workers_used(study, fmu_dir, asked):
    """The processes a run of ``study`` steps on with ``workers=asked``: the most of any of its
    runs' systems (a closed CSTR loop splits into its components; as Model Exchange it is one ODE: 1)."""
    import cosim

    from .case_run import case_system
    from .fmu_sets import case_fmus

    used, seen = 1, set()
    for case in study.cases:
        fmus = case_fmus(case, fmu_dir)
        key = (tuple(sorted(fmus.items())), case.experiment["method"])
        if key in seen:
            continue
        seen.add(key)
        with cosim.Simulation(case_system(case, fmus), workers=asked) as sim:
            used = max(used, sim.workers)
    return used


def run_serial(study, fmu_dir, progress=None, on_row=None, skip=frozenset()):
    """Every run in this process (but those whose index is in ``skip``), in order;
    ``on_row(row)`` is called as each finishes."""
    tasks, files = prepare(study, fmu_dir)
    tasks = [t for t in tasks if t.index not in skip]
    rows = []
    for i, task in enumerate(tasks):
        rows.append(run_task(task, files))
        if on_row:
            on_row(rows[-1])
        if progress:
            progress(i + 1, len(tasks))
    return rows


def blob(data):
    """``data`` itself: submitted once per FMU, it holds the FMU's bytes on the cluster."""
    return data


def run_dask(
    study,
    fmu_dir,
    *,
    workers=None,
    scheduler=None,
    security=None,
    connect_timeout=None,
    progress=None,
    on_row=None,
    on_submitted=None,
    skip=frozenset(),
):
    """Run every task on dask.distributed: the embedded secure LocalCluster (``workers``
    processes) or the existing cluster at ``scheduler``. The FMU bytes are read here and sent
    once to every worker; ``on_submitted()`` is called once the work is submitted (nothing of
    the client's files is read after it). A task whose worker keeps dying, or that the cluster
    loses, becomes an "infrastructure" row. Rows come back in run order; the runs whose index
    is in ``skip`` are not run."""
    import asyncio
    import concurrent.futures
    from distributed import as_completed
    from .cluster import DEFAULT_CONNECT_TIMEOUT, open_client

    tasks, files = prepare(study, fmu_dir)
    tasks = [t for t in tasks if t.index not in skip]
    blobs = {digest: Path(path).read_bytes() for digest, path in files.items()}
    timeout = DEFAULT_CONNECT_TIMEOUT if connect_timeout is None else connect_timeout
    with open_client(workers=workers, scheduler=scheduler, security=security, connect_timeout=timeout) as client:
        # each FMU's bytes as a task of its own (content-addressed key): a worker fetches the
        # result once; unlike scattered data it is recomputed if the worker holding it dies
        remote = {d: client.submit(blob, data, key=f"cstr-fmu-{d}", pure=False) for d, data in blobs.items()}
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
