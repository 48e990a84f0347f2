"""The committed artifacts are what HEAD computes, and every table is numbers.

The cheap ones are recomputed here from scratch (every shipped case, the ``step_size``
study) and compared byte for byte with what is committed: the case traces, the study's
table, summary and section, and report.md. Every CSV the project writes (the committed
ones and the fresh ones) must parse: each column is numbers throughout, or one of the
known text columns (issue 14)."""

import csv
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
COMMITTED = ROOT / "artifacts"
CHEAP_STUDY = "step_size"
TEXT_COLUMNS = {
    "status",
    "error",
    "experiment.method",
    "controller.law",
    "plant.model_form",
    "controller.model_form",
    "reference.kind",
}
BOOLEAN_COLUMNS = {"stable"}


def cstr(*args, artifacts):
    proc = subprocess.run(
        [sys.executable, "-m", "cstr_cosim", "--artifacts", str(artifacts), *args],
        capture_output=True,
        text=True,
        timeout=1800,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    return proc


@pytest.fixture(scope="module")
def rebuilt(tmp_path_factory):
    """A fresh artifacts folder: the committed studies copied (the report includes their
    sections), the cheap study rerun serially, then every shipped case."""
    artifacts = tmp_path_factory.mktemp("rebuilt")
    shutil.copytree(COMMITTED / "studies", artifacts / "studies")
    shutil.rmtree(artifacts / "studies" / CHEAP_STUDY)
    cstr("sweep", CHEAP_STUDY, "--workers", "0", artifacts=artifacts)
    cstr("run", artifacts=artifacts)
    return artifacts


@pytest.mark.slow
@pytest.mark.parametrize("case", ["case1", "case2"])
def test_committed_case_traces_are_what_head_computes(rebuilt, case):
    assert (rebuilt / "results" / f"{case}.csv").read_bytes() == (COMMITTED / "reference" / f"{case}.csv").read_bytes()


# Every number is computed in plain floats (the FMUs, both references, the metrics, the study
# statistics): the committed artifacts are byte-identical on any x86-64 Linux machine with the
# versions of .ci/constraints.txt (matplotlib, pillow for the figures; numpy, fmpy, pythonfmu).
CONSTRAINTS = ROOT / ".ci" / "constraints.txt"
ARTIFACT_PACKAGES = ("numpy", "scipy", "matplotlib", "pillow", "fmpy", "pythonfmu")


def pinned_versions_differ():
    """``[(package, pinned, installed)]`` for the packages the artifacts depend on whose
    installed version is not the one in .ci/constraints.txt."""
    from importlib import metadata

    pins = {}
    for line in CONSTRAINTS.read_text().splitlines():
        name, sep, version = line.split("#")[0].strip().partition("==")
        if sep:
            pins[name.lower()] = version
    out = []
    for name in ARTIFACT_PACKAGES:
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            installed = None
        if pins.get(name) != installed:
            out.append((name, pins.get(name), installed))
    return out


@pytest.fixture
def pinned():
    differ = pinned_versions_differ()
    if differ:
        pytest.skip(
            "not the versions the artifacts were made with (install with -c .ci/constraints.txt): "
            + ", ".join(f"{n} {i} (pinned {p})" for n, p, i in differ)
        )


def test_the_constraints_pin_every_package_the_artifacts_depend_on():
    text = CONSTRAINTS.read_text().lower()
    for name in ARTIFACT_PACKAGES:
        assert f"\n{name}==" in text, name


@pytest.mark.parametrize("name", ["results.csv", "summary.json", "section.md"])
def test_committed_cheap_study_is_what_head_computes(rebuilt, pinned, name):
    got = (rebuilt / "studies" / CHEAP_STUDY / name).read_bytes()
    want = (COMMITTED / "studies" / CHEAP_STUDY / name).read_bytes()
    assert got == want, f"studies/{CHEAP_STUDY}/{name} differs from a rerun: regenerate it (cstr-cosim all)"


def test_committed_figures_are_what_head_draws(rebuilt, pinned):
    fresh = sorted((rebuilt / "figures").glob("*.png"))
    assert len(fresh) >= 12
    differ = [p.name for p in fresh if p.read_bytes() != (COMMITTED / "figures" / p.name).read_bytes()]
    assert differ == [], f"figures drawn differently from the committed ones: {differ}"


def test_committed_report_is_what_head_computes(rebuilt, pinned):
    got = (rebuilt / "report.md").read_text().splitlines()
    want = (COMMITTED / "report.md").read_text().splitlines()
    diff = [(i, w, g) for i, (w, g) in enumerate(zip(want, got)) if w != g]
    assert len(got) == len(want) and not diff, f"report.md differs from a rerun, first: {diff[:1]}"


def test_committed_figures_are_there_and_are_pngs(rebuilt):
    for fresh in sorted((rebuilt / "figures").glob("*.png")):
        committed = COMMITTED / "figures" / fresh.name
        assert committed.is_file(), f"figures/{fresh.name} is not committed"
        assert committed.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _csv_files(root):
    return sorted(p for p in Path(root).rglob("*.csv") if "fmus" not in p.parts)


def check_table(path):
    """Every column of ``path`` parses: numbers (with inf/nan as Python writes them), True/
    False in a boolean column, or free text in a known text column. Returns the row count."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    assert body, f"{path}: no rows"
    assert len(set(header)) == len(header), f"{path}: duplicate column names"
    for j, name in enumerate(header):
        cells = [r[j] for r in body]
        assert all(len(r) == len(header) for r in body), f"{path}: ragged rows"
        if name in TEXT_COLUMNS:
            continue
        if name in BOOLEAN_COLUMNS:
            assert set(cells) <= {"True", "False"}, f"{path}: {name}: {set(cells) - {'True', 'False'}}"
            continue
        for i, cell in enumerate(cells):
            if cell == "":
                continue  # a metric of a failed run
            try:
                float(cell)
            except ValueError:
                pytest.fail(f"{path}: row {i + 2}, column {name!r}: {cell!r} is not a number")
            assert "np." not in cell and "(" not in cell
    return len(body)


def test_every_committed_csv_is_numbers():
    files = _csv_files(COMMITTED)
    assert len(files) >= 6
    for path in files:
        check_table(path)


def test_every_freshly_written_csv_is_numbers(rebuilt):
    files = _csv_files(rebuilt)
    assert any(p.parent.name == "results" for p in files) and any(p.name == "results.csv" for p in files)
    for path in files:
        check_table(path)
    # the numeric columns of a study table as float arrays
    with open(rebuilt / "studies" / CHEAP_STUDY / "results.csv", newline="") as f:
        table = list(csv.DictReader(f))
    errors = np.array([float(r["max_abs_error_continuous.w2"] or "nan") for r in table])
    assert np.isfinite(errors).sum() >= 20
    assert all(math.isfinite(float(r["experiment.step_size"])) for r in table)


README = (ROOT / "README.md").read_text()


def _summary(study):
    import json

    return json.loads((COMMITTED / "studies" / study / "summary.json").read_text())["figures"][0]["groups"]


def test_the_readme_numbers_are_the_measured_ones(rebuilt):
    import json

    case1 = json.loads((rebuilt / "results" / "case1.json").read_text())["metrics"]
    assert f"case 1's w2 settles at t = {case1['settling_time']['w2']:.4g}" in README
    assert f"w1 at {case1['settling_time']['w1']:.4g}" in README
    mismatch = _summary("mismatch")
    by_k0 = {k: v["max_abs"] for k, v in mismatch.items()}  # groups by k0's value
    assert f"largest offset of w2 {by_k0['0']:.3g} without integral action" in README
    assert f"{by_k0['-11']:.3g} with it (k0 = -11" in README
    steps = _summary("step_size")
    assert f"fitted {steps['gauss-seidel']['order']:.3f} Gauss-Seidel, {steps['jacobi']['order']:.3f} Jacobi" in README
    firsts = {g.get("first_unstable") for g in steps.values()}
    assert "Jacobi loses stability from h = 0.3125" in README and 0.3125 in firsts
    sat = _summary("saturation_noise")
    iae = {k: v["iae"] for k, v in sat.items()}
    limited, free = iae["1"], iae["inf"]  # groups by u_max
    assert f"raise IAE by {round(100 * (limited['at_min_x'] / free['at_min_x'] - 1))} %" in README
    assert max(v["max"] / v["min"] - 1 for v in iae.values()) < 0.03 and "changes IAE by < 3 %" in README
    setpoint = _summary("setpoint")
    exact = setpoint["exact"]["settling_time.w2"]
    assert f"settling at t = {exact['min']:.3g}-{exact['max']:.3g} for every w2d" in README
