"""The benchmark command runs and reports every figure (targets are checked in the
benchmark itself, never here: timings on these machines are noisy) (issue 7)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_bench_command_writes_every_figure(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "cstr_cosim",
            "--artifacts",
            str(tmp_path),
            "bench",
            "--repeats",
            "1",
            "--sweep-runs",
            "4",
            "--memory-steps",
            "20000",
        ],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "bench" / "bench.json").read_text())
    for key in (
        "master_over_floor",
        "speedup_vs_simulate_ssp",
        "sweep_efficiency_2_workers",
        "instances_128_over_8",
        "run_all_over_cosim",
    ):
        assert isinstance(doc[key], float) and doc[key] > 0, key
    assert isinstance(doc["memory_over_budget"], float) and doc["memory_over_budget"] < 1.0
    assert set(doc["memory"]) == {"memory", "output_file", "output_interval"}
    assert doc["master_step_s"] > 0 and doc["floor_step_s"] > 0
    assert set(doc["fmu_load_instantiate_s"]) == {"reactor", "controller"}
    assert "master / floor" in proc.stdout and "speedup vs simulate_ssp" in proc.stdout
    # the C host (env -i) and the in-process loop reached the same state (the bench checks it)
    assert doc["c_host_step_s"] > 0 and doc["in_process_step_s"] > 0 and doc["c_host_over_in_process"] > 0
    assert "C host / in-process" in proc.stdout
    # variable-step economy: steps, not time (the target itself is the bench's)
    v = doc["variable_step"]
    assert v["variable_steps"] > 0 and v["fixed_steps_for_equal_error"] > 0
    assert doc["variable_over_fixed_steps"] == v["variable_steps"] / v["fixed_steps_for_equal_error"]
    assert "variable / fixed steps" in proc.stdout
    # Model Exchange against fmpy.simulate_fmu on the same FMU and grid (issue 29 item 3)
    me = doc["model_exchange"]
    assert me["rows"] == 1001 and me["ours_s"] > 0 and me["fmpy_s"] > 0
    assert doc["me_over_fmpy"] == me["ours_s"] / me["fmpy_s"] and "Model Exchange / fmpy" in proc.stdout
    assert me["ours_error"] * 10 <= me["fmpy_error"]  # (accuracy is no timing: checked here)
    # isolation's cost (issue 30): the rows equal the in-process run's (the bench checks it)
    assert doc["isolated_step_s"] > 0 and doc["isolated_over_in_process"] > 0
    assert "isolated (a process per FMU)" in proc.stdout
    # workers (issue 30 item 2): the rows on 2 workers equal 1's (the bench checks it)
    w = doc["workers"]
    assert w["fmus"] == 8 and w["steps"] == 4000 and doc["workers_2_speedup"] == w["speedup"] > 0
    assert "stepping on 2 workers / 1" in proc.stdout and "hand-over per FMU step" in proc.stdout
    assert w["split"]["speedup"] > 0 and w["split"]["hand_over_per_step_s"] > 0
    assert "chained into one group, split over 2 workers" in proc.stdout


def test_missed_targets_are_named():
    from cstr_cosim.bench import TARGET_KIND, TARGETS, missed

    good = {k: (v * 0.5 if TARGET_KIND[k] == "max" else v * 2) for k, v in TARGETS.items()}
    assert missed(good) == []
    bad = dict(good, master_over_floor=2.0, speedup_vs_simulate_ssp=1.0)
    assert [line.split(":")[0] for line in missed(bad)] == ["master_over_floor", "speedup_vs_simulate_ssp"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "args,words",
    [
        (["--repeats", "0"], "--repeats"),
        (["--sweep-runs", "0"], "--sweep-runs"),
        (["--memory-steps", "10"], "--memory-steps"),
    ],
)
def test_bench_options_out_of_range_are_one_line_errors(tmp_path, args, words):
    proc = subprocess.run(
        [sys.executable, "-m", "cstr_cosim", "--artifacts", str(tmp_path), "bench", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 2 and words in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "bench").exists()  # refused before any work
