"""The tasks of a study: one co-simulation each with its case, FMUs named by content and
cached locally on a worker (:func:`fmu_path`), run by :func:`run_task` into a row of the table
(a failed run is a row, never an exception)."""

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.errors import CosimError, ProcessEnded, Status
from cosim import files as cosim_files
from cstr_sfl import ParameterError

from .case_run import Placement, reference_dict, run_metrics, run_trace, simulate_run
from .cases import CaseError
from .fmu_sets import case_fmus
from .metrics import max_abs_errors
from .row_status import RowStatus
from .studies import plain_value


# A task carries its case (built and validated here, on the client) and names its FMUs by
# content (SHA-256); the FMU bytes are one task each (keyed by the digest), fetched once per worker and
# cached in the worker's own local directory. No task reads a path of the client.

MODEL_FAILURES = (CosimError, ParameterError, CaseError)  # the run's own outcome
STATUS_OK, STATUS_FAILED, STATUS_INFRA = RowStatus.OK, RowStatus.FAILED, RowStatus.INFRA  # their old names


@dataclass(frozen=True)
class FmuFile:
    """An FMU by content: its file name and the SHA-256 of its bytes."""

    name: str
    digest: str


@dataclass
class Task:
    """One co-simulation of a study, self-contained."""

    index: int
    values: dict  # the run's values {dotted key: value}
    case: object  # the Case with the study's overrides and the values applied
    fmus: dict  # {role: FmuFile}
    continuous: bool = False
    placement: Placement = Placement()  # where the run's FMUs run (isolated, on workers)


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
                    raise CaseError(
                        study.path,
                        f"fmus.{role}",
                        f"FMU file {str(path)!r} does not exist",
                        "build the FMUs with `cstr-cosim build` or name an existing file",
                    )
                digests[path] = hashlib.sha256(path.read_bytes()).hexdigest()
                files[digests[path]] = path
            refs[role] = FmuFile(path.name, digests[path])
        out.append(Task(i, dict(run), case, refs, study.continuous_reference, study.placement))
    return out, files


_CACHE: dict[object, Path] = {}


def _cache_root():
    """The worker's own local directory (Dask), else a private folder of this process."""
    try:
        from distributed import get_worker

        return Path(get_worker().local_directory) / "cstr-cosim-fmus"
    except (ImportError, ValueError):
        if "private" not in _CACHE:
            _CACHE["private"] = Path(cosim_files.temporary_folder("cstr_cosim_fmus_"))  # removed at exit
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
    for k, v in task.values.items():  # the value actually used
        table, name = k.split(".", 1)
        row[k] = getattr(case, table).get(name, plain_value(v))
    try:
        fmus = {role: fmu_path(ref, blobs[ref.digest]) for role, ref in task.fmus.items()}
    except Exception as exc:
        return _failed(row, RowStatus.INFRA, f"FMU not available on this worker: {_reason(exc)}")
    try:
        res = simulate_run(case, fmus, placement=task.placement)
        m, w2d = run_metrics(case, res)
        t = res["time"]
        ref = case.reference_trajectory()
        e2 = np.abs(res["reactor.w2"] - w2d)
        k = max(1, len(t) // 5)
        growth = float(e2[-k:].max() / max(e2[:k].max(), 1e-300))
        flat = {f"{a}.{b}": v for a in ("settling_time", "overshoot", "final") for b, v in m[a].items()}
        flat.update(
            iae=m["iae"],
            ise=m["ise"],
            itae=m["itae"],
            peak_abs_u=m["peak_abs_u"],
            offset_w2=m["offset"]["w2"],
            growth=growth,
            stable=bool(np.all(np.isfinite(e2)) and growth < 1.0),
        )
        if task.continuous:
            from cstr_sfl import references as R

            cont = R.continuous(
                case.plant_parameters(),
                case.controller_parameters(),
                case.plant["w0"],
                t,
                ref,
                law=case.controller["law"],
            )
            errors = max_abs_errors(run_trace(res), reference_dict(cont))
            flat.update({f"max_abs_error_continuous.{k}": v for k, v in errors.items()})
        row.update({key: (float(v) if isinstance(v, np.floating) else v) for key, v in flat.items()})
        row["status"], row["error"] = RowStatus.OK, ""
    except MODEL_FAILURES as exc:
        _failed(row, failure_status(exc), _reason(exc))
    except Exception as exc:  # anything else is not the model's doing
        _failed(row, RowStatus.INFRA, f"{type(exc).__name__}: {_reason(exc)}")
    return row


# an FMU that cannot be loaded or instantiated, or that crashed (fmi2Fatal), is infrastructure
INFRA_FUNCTIONS = ("load", "fmi2Instantiate", "extract")


def failure_status(exc):
    """The row status of a run that raised ``exc`` (one of MODEL_FAILURES): an isolated FMU whose
    process died or hung failed its run (the worker lives on: ``cstr-cosim sweep --isolate``);
    other fatal errors and failures to load or instantiate are the infrastructure's."""
    infra = (
        isinstance(exc, CosimError)
        and not isinstance(exc, ProcessEnded)
        and (exc.function in INFRA_FUNCTIONS or exc.status == Status.FATAL)
    )
    return RowStatus.INFRA if infra else RowStatus.FAILED


def lost_row(task, exc):
    """The row of a task whose result never came back (its worker died, the scheduler went)."""
    row = {"run": task.index}
    row.update({k: plain_value(v) for k, v in task.values.items()})
    name = type(exc).__name__
    text = _reason(exc)
    if name == "KilledWorker":
        text = "its worker process died on every attempt (KilledWorker)"
    return _failed(row, RowStatus.INFRA, f"{name}: {text}" if name not in text else text)
