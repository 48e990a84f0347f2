"""Studies as data, run serially and on dask.distributed with identical tables (issue 6)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from cstr_cosim.cases import CaseError
from cstr_cosim.studies import list_studies, load_study
from cstr_cosim.study_executors import run_dask, run_serial
from cstr_cosim.study_outputs import table_csv, write_outputs

ROOT = Path(__file__).resolve().parents[2]

SMALL = """description = "test study: mismatch and step size, one run fails"
base = "case2"
seed = 7

[overrides]
"experiment.stop_time" = 10.0
"experiment.method" = "jacobi"
"reference.w1d" = false
"controller.k1" = -11.0
"controller.k2" = -6.0

[axes]
"experiment.step_size" = [0.05, 0.5]
"controller.k0" = [0.0, -6.0]

[random]
n = 2
"plant.Da1" = { uniform = [0.8, 1.2], relative = true }

[[figures]]
kind = "histogram"
x = "offset_w2"
group = "controller.k0"
file = "offset.png"

[[figures]]
kind = "loglog"
x = "experiment.step_size"
y = "iae"
group = "controller.k0"
file = "iae.png"
"""


@pytest.fixture(scope="module")
def small_study(tmp_path_factory):
    d = tmp_path_factory.mktemp("study")
    (d / "small.toml").write_text(SMALL)
    return load_study(d / "small.toml")


@pytest.fixture(scope="module")
def fmu_dir(fmus):
    return fmus["Reactor"].parent


@pytest.fixture(scope="module")
def serial_rows(small_study, fmu_dir):
    return run_serial(small_study, fmu_dir)


def test_study_expands_deterministically(small_study):
    assert len(small_study.runs) == 8
    assert load_study(small_study.path).runs == small_study.runs  # same seed, same samples
    factors = {r["plant.Da1"][1] for r in small_study.runs}
    assert len(factors) == 2 and all(0.8 <= f <= 1.2 for f in factors)


@pytest.mark.slow
def test_failed_run_is_a_row_with_its_error(serial_rows):
    failed = [r for r in serial_rows if r["status"] == "failed"]
    ok = [r for r in serial_rows if r["status"] == "ok"]
    assert failed and ok
    assert all(r["experiment.step_size"] == 0.5 for r in failed)  # Jacobi at h = 0.5 diverges
    assert all("reactor" in r["error"] and "fmi2DoStep" in r["error"] for r in failed)
    with_int = [r for r in ok if r["controller.k0"] == -6.0]
    assert all(abs(r["offset_w2"]) < 1e-3 for r in with_int)


def test_row_status_is_an_enum_whose_text_is_the_tables(small_study, serial_rows):
    """Issue 28 item 4: a row's status is a :class:`RowStatus`, and the table and the text made
    from it (``str``, as the report's failure list does) hold its plain value ("ok", "failed"),
    as before it was an enum (``str()`` of a ``(str, Enum)`` member is "RowStatus.OK")."""
    from cstr_cosim.row_status import RowStatus

    assert {type(r["status"]) for r in serial_rows} == {RowStatus}
    assert {str(r["status"]) for r in serial_rows} == {"failed", "ok"}
    lines = table_csv(small_study, serial_rows).splitlines()
    at = lines[0].split(",").index("status")
    assert sorted({line.split(",")[at] for line in lines[1:]}) == ["failed", "ok"]


@pytest.mark.slow
def test_local_cluster_of_two_workers_gives_the_serial_table(small_study, fmu_dir, serial_rows):
    rows = run_dask(small_study, fmu_dir, workers=2)
    assert table_csv(small_study, rows) == table_csv(small_study, serial_rows)
    assert table_csv(small_study, run_serial(small_study, fmu_dir)) == table_csv(small_study, serial_rows)


@pytest.mark.slow
def test_cli_sweep_on_an_existing_scheduler(small_study, serial_rows, tmp_path):
    from dask.distributed import LocalCluster

    with LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", scheduler_port=0, dashboard_address=None
    ) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "cstr_cosim",
                "--artifacts",
                str(tmp_path),
                "sweep",
                str(small_study.path),
                "--scheduler",
                address,
            ],
            capture_output=True,
            text=True,
            timeout=600,
            cwd=ROOT,
        )
    assert proc.returncode == 0, proc.stderr
    assert address in proc.stdout
    out = tmp_path / "studies" / "small"
    assert (out / "results.csv").read_text() == table_csv(small_study, serial_rows)
    for f in ("offset.png", "iae.png", "section.md", "summary.json"):
        assert (out / f).is_file(), f
    report = (tmp_path / "report.md").read_text()
    assert "Study `small`" in report and "studies/small/offset.png" in report


def test_outputs_and_conclusions(small_study, serial_rows, tmp_path):
    doc = write_outputs(small_study, serial_rows, tmp_path)
    assert doc["runs"] == 8 and doc["failed"] == 4  # every run at h = 0.5
    section = (tmp_path / "section.md").read_text()
    assert "largest |offset_w2|" in section and "Failed runs" in section
    assert [p for p in tmp_path.iterdir() if ".tmp" in p.name] == []


def test_shipped_studies_load():
    studies = list_studies()
    assert set(studies) >= {"mismatch", "setpoint", "step_size", "saturation_noise"}
    assert len(load_study("mismatch").runs) >= 400  # 200 plants, with and without k0


@pytest.mark.parametrize(
    "edit,key",
    [
        (lambda s: "bogus = 1\n" + s, "bogus"),
        (lambda s: s.replace('"controller.k0" = [0.0, -6.0]', '"controller.kk" = [0.0]'), "axes.controller.kk"),
        (lambda s: s.replace('base = "case2"', 'base = "nope"'), "base"),
        (lambda s: s.replace('base = "case2"', "base = 1"), "base: 1 is a int"),  # not a TypeError
        (lambda s: s.replace('"controller.k0" = [0.0, -6.0]', '"controller.k0" = [5.0]'), "run 0"),
        (lambda s: s.replace('kind = "loglog"', 'kind = "pie"'), "figures[1].kind"),
    ],
)
def test_bad_study_files(tmp_path, edit, key):
    p = tmp_path / "bad.toml"
    p.write_text(edit(SMALL))
    with pytest.raises(CaseError) as info:
        load_study(p)
    assert key in str(info.value) and str(p) in str(info.value)


def test_an_isolated_fmu_that_crashed_fails_its_row_not_the_infrastructure():
    from cosim.errors import CosimError, ProcessEnded, Status
    from cstr_cosim.row_status import RowStatus
    from cstr_cosim.study_tasks import failure_status

    died = ProcessEnded("reactor", "fmi2DoStep", Status.FATAL, 0.5, [], "its process died (signal SIGSEGV)")
    assert failure_status(died) == RowStatus.FAILED
    assert failure_status(CosimError("reactor", "fmi2DoStep", Status.FATAL, 0.5)) == RowStatus.INFRA
    assert failure_status(CosimError("reactor", "fmi2DoStep", Status.DISCARD, 0.5)) == RowStatus.FAILED


@pytest.mark.slow
def test_isolated_rows_are_the_rows(small_study, fmu_dir, serial_rows):
    """cstr-cosim sweep --isolate: every run's FMUs each in a process of their own, the same table."""
    import copy

    from cstr_cosim.case_run import Placement

    study = copy.copy(small_study)
    study.placement = Placement(isolation="process")
    rows = run_serial(study, fmu_dir)
    assert rows == serial_rows


def test_a_sweeps_dask_workers_leave_room_for_the_run_workers():
    """Issue 30 item 5: Dask workers x run workers within the cores unless --workers asks."""
    from cstr_cosim.study_executors import dask_workers

    assert dask_workers(2, 2, None) == (1, False)
    assert dask_workers(8, 3, None) == (2, False)
    assert dask_workers(2, 1, None) == (2, False)
    assert dask_workers(2, 2, 2) == (2, True)  # asked: so many, said to be over the cores
    assert dask_workers(4, 2, 0) == (0, False)  # serially here: one run at a time


@pytest.mark.slow
def test_run_workers_of_a_sweep_are_applied_and_the_choice_said_once(small_study, fmu_dir, serial_rows, tmp_path):
    import copy

    from cstr_cosim.case_run import Placement
    from cstr_cosim.study_executors import run_workers_used

    assert run_workers_used(small_study, fmu_dir, 2) == 2  # the reactor and the controller, each in a process
    assert run_workers_used(small_study, fmu_dir, 8) == 2
    study = copy.copy(small_study)
    study.placement = Placement(workers=2)
    assert run_serial(study, fmu_dir) == serial_rows
    proc = subprocess.run(
        [sys.executable, "-m", "cstr_cosim", "--artifacts", str(tmp_path), "sweep", str(small_study.path)]
        + ["--workers", "0", "--run-workers", "8"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    said = [line for line in proc.stdout.splitlines() if "run worker" in line]
    assert said == [
        f"sweep small: no Dask worker (serially here) x 2 run workers on {os.cpu_count()} cores"
        + (", over the cores as asked" if os.cpu_count() < 2 else "")
        + " (--run-workers 8: a run of this study steps on at most 2 processes)"
    ]
    bad = subprocess.run(
        [sys.executable, "-m", "cstr_cosim", "sweep", str(small_study.path), "--run-workers", "0"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert bad.returncode == 2 and "--run-workers" in bad.stderr and "Traceback" not in bad.stderr
