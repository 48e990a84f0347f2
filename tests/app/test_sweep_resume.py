"""A sweep stopped before its end (Ctrl-C, SIGTERM, a failure) leaves its
finished rows in ARTIFACTS/studies/<study>/results.partial.csv with results.partial.key (what
settings they are of); a rerun of the same study with the same settings keeps those rows and
runs only the rest, saying so in one line; other settings (or --no-resume): the file is not
resumed but replaced, and said. The interrupt is sent after a progress line, and the test
reads how many rows the file holds then: nothing depends on how far the sweep got (issue 27, item 13)."""

import csv
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HANG = 600

STUDY = """description = "resume test: 12 short runs"
base = "case1"

[overrides]
"experiment.stop_time" = {stop}
"experiment.step_size" = 0.01
"reference.w1d" = false

[axes]
"reference.w2d" = {{ linspace = [0.25, 3.0, 12] }}

[[figures]]
kind = "lines"
x = "reference.w2d"
y = ["peak_abs_u"]
title = "resume test"
file = "resume.png"
"""


def cli(artifacts, *args):
    return [sys.executable, "-m", "cstr_cosim", "--artifacts", str(artifacts), *args]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    art = tmp_path_factory.mktemp("sweep_resume") / "artifacts"
    subprocess.run(cli(art, "build"), check=True, capture_output=True, timeout=HANG, cwd=ROOT)
    return art


def rows_of(path):
    with open(path, newline="") as f:
        return list(csv.reader(f))


def interrupted_sweep(artifacts, study):
    """Ctrl-C at the first progress line (a few runs done, most to come: each run takes about
    a second): the partial table and its key stay."""
    proc = subprocess.Popen(
        cli(artifacts, "-v", "sweep", str(study), "--workers", "0"),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    seen = []
    try:
        for line in proc.stdout:
            seen.append(line)
            if line.startswith("resume: ") and "/12 runs" in line:
                proc.send_signal(signal.SIGINT)
                break
        out, _ = proc.communicate(timeout=HANG)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, "".join(seen) + out
    assert "(a rerun with the same settings resumes from them)" in out, out
    folder = artifacts / "studies" / "resume"
    partial = rows_of(folder / "results.partial.csv")
    assert (folder / "results.partial.key").is_file() and not (folder / "results.csv").exists()
    return partial


@pytest.mark.slow
def test_a_rerun_resumes_an_interrupted_sweep_of_the_same_settings(built, tmp_path):
    artifacts = tmp_path / "artifacts"
    shutil.copytree(built, artifacts)
    study = tmp_path / "resume.toml"
    study.write_text(STUDY.format(stop=8.0))
    partial = interrupted_sweep(artifacts, study)
    done = len(partial) - 1
    assert 1 <= done < 12, partial
    proc = subprocess.run(
        cli(artifacts, "sweep", str(study), "--workers", "0"), cwd=ROOT, capture_output=True, text=True, timeout=HANG
    )
    assert proc.returncode == 0, proc.stderr
    folder = artifacts / "studies" / "resume"
    said = [line for line in proc.stdout.splitlines() if "results.partial.csv" in line]
    assert said == [f"sweep resume: resuming from {folder / 'results.partial.csv'}: {done} of 12 runs already done"], (
        proc.stdout
    )
    table = rows_of(folder / "results.csv")
    assert [r[0] for r in table[1:]] == [str(i) for i in range(12)]
    kept = {r[0]: r for r in partial[1:]}
    assert all(table[1 + int(i)] == r for i, r in kept.items())  # the kept rows, as they were
    assert not (folder / "results.partial.csv").exists() and not (folder / "results.partial.key").exists()
    # the same table as a sweep from scratch (--no-resume: every run again)
    fresh = subprocess.run(
        cli(artifacts, "sweep", str(study), "--workers", "0", "--no-resume"),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=HANG,
    )
    assert fresh.returncode == 0, fresh.stderr
    assert rows_of(folder / "results.csv") == table


@pytest.mark.slow
def test_other_settings_do_not_resume_and_say_so(built, tmp_path):
    artifacts = tmp_path / "artifacts"
    shutil.copytree(built, artifacts)
    study = tmp_path / "resume.toml"
    study.write_text(STUDY.format(stop=8.0))
    interrupted_sweep(artifacts, study)
    study.write_text(STUDY.format(stop=7.0))  # another stop time: other rows
    proc = subprocess.run(
        cli(artifacts, "sweep", str(study), "--workers", "0"), cwd=ROOT, capture_output=True, text=True, timeout=HANG
    )
    assert proc.returncode == 0, proc.stderr
    folder = artifacts / "studies" / "resume"
    said = [line for line in proc.stdout.splitlines() if "results.partial.csv" in line]
    assert said == [
        f"sweep resume: {folder / 'results.partial.csv'} is from other settings (the study, "
        "its cases or the FMUs changed): not resumed, replaced"
    ], proc.stdout
    assert len(rows_of(folder / "results.csv")) == 13
