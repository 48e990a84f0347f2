"""The CLI reproduces the case studies, writes complete files atomically, and
rejects bad case files with one-line errors and exit status 2 (issue 5)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support.cli_output import without_progress
from fmpy.util import read_csv

from cstr_cosim.cases import CaseError, list_cases, load_case
from cstr_cosim.metrics import overshoot, settling_time
from cstr_sfl import ConstantReference, ControllerParameters, PlantParameters
from cstr_sfl import references as R

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "artifacts" / "reference"


def cli(*args, artifacts, timeout=600):
    return subprocess.run(
        [sys.executable, "-m", "cstr_cosim", "--artifacts", str(artifacts), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    artifacts = tmp_path_factory.mktemp("artifacts")
    proc = cli("run", "case1", "case2", artifacts=artifacts)
    assert proc.returncode == 0, proc.stderr
    return artifacts, proc


@pytest.mark.slow
def test_a_case_run_as_model_exchange_is_the_continuous_time_loop(tmp_path):
    """experiment.method = "model-exchange": reactor and controller of the FMI 3.0 set as one ODE
    (issue 29 item 4); case 2 then within 1e-7 of the closed form at every output time, where
    the co-simulation at the same h is about 1.2 h away."""
    case = tmp_path / "case2_me.toml"
    text = (ROOT / "build_scripts" / "cstr_cosim" / "case_files" / "case2.toml").read_text()
    case.write_text(text.replace("step_size = 0.001", 'step_size = 0.01\nmethod = "model-exchange"'))
    proc = cli("run", str(case), artifacts=tmp_path / "a")
    assert proc.returncode == 0, proc.stderr
    got = read_csv(tmp_path / "a" / "results" / "case2_me.csv")
    doc = json.loads((tmp_path / "a" / "results" / "case2_me.json").read_text())
    assert doc["fmi_version"] == "3.0" and len(got) == 1001
    plant = PlantParameters(1.0, 1.0)
    cf = R.closed_form(plant, ControllerParameters(plant, -7.0, -8.0), (0.1, 0.1), got["time"], ConstantReference(1.0))
    for name in ("w1", "w2"):
        assert np.max(np.abs(got[f"reactor.{name}"] - getattr(cf, name))) < 1e-7
    assert doc["metrics"]["max_abs_error_continuous"]["w2"] < 1e-7


@pytest.mark.slow
def test_cli_build_makes_fmus_and_ssp(tmp_path):
    proc = cli("build", artifacts=tmp_path)
    assert proc.returncode == 0, proc.stderr
    for name in ("Reactor", "Controller", "LinearController", "Reference"):
        assert (tmp_path / "fmus" / f"{name}.fmu").is_file()
    assert (tmp_path / "ssp" / "CSTRClosedLoop.ssp").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("case", ["case1", "case2"])
def test_paper_cases_match_golden_traces(paper_run, case):
    artifacts, _ = paper_run
    got = read_csv(artifacts / "results" / f"{case}.csv")
    want = read_csv(GOLDEN / f"{case}.csv")
    assert got.dtype.names == want.dtype.names == ("time", "reactor.w1", "reactor.w2", "controller.u")
    np.testing.assert_array_equal(got["time"], want["time"])
    for name in got.dtype.names[1:]:
        assert np.max(np.abs(got[name] - want[name])) <= 1e-12, name


@pytest.mark.parametrize("case,gains,w2d", [("case1", (-2.0, -3.0), 0.0), ("case2", (-7.0, -8.0), 1.0)])
def test_paper_cases_are_within_a_bound_linear_in_h_of_the_closed_form(paper_run, case, gains, w2d):
    artifacts, _ = paper_run
    got = read_csv(artifacts / "results" / f"{case}.csv")
    plant = PlantParameters(1.0, 1.0)
    cf = R.closed_form(plant, ControllerParameters(plant, *gains), (0.1, 0.1), got["time"], ConstantReference(w2d))
    h = 1e-3
    # the ZOH error of the loop is c*h (first order, tests/master/test_exact_answers.py fits the order);
    # c measured: 1.16 for w1 in case 2 (at h = 10 ms and 1 ms alike), 0.03 in case 1
    assert np.max(np.abs(got["reactor.w1"] - cf.w1)) <= 1.5 * h
    assert np.max(np.abs(got["reactor.w2"] - cf.w2)) <= 1.5 * h


def test_json_metrics_figures_and_report(paper_run):
    artifacts, proc = paper_run
    doc = json.loads((artifacts / "results" / "case2.json").read_text())
    m = doc["metrics"]
    for key in (
        "settling_time",
        "overshoot",
        "iae",
        "ise",
        "itae",
        "peak_abs_u",
        "final",
        "max_abs_error_continuous",
        "max_abs_error_sampled",
    ):
        assert key in m, key
    for key in ("settling_time", "overshoot", "final", "max_abs_error_continuous", "max_abs_error_sampled"):
        assert set(m[key]) >= {"w1", "w2"}, key
    assert m["max_abs_error_sampled"]["w2"] < 1e-9
    assert doc["experiment"]["step_size"] == 1e-3 and doc["versions"]["fmpy"]
    assert abs(m["final"]["w2"] - 1.0) < 1e-3 and m["peak_abs_u"] == pytest.approx(6.368)
    for kind in ("states", "input"):
        png = artifacts / "figures" / f"case2_{kind}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (artifacts / "report.md").read_text()
    assert "case1" in report and "approximately 6 seconds" in report and "Errata" in report
    assert "case2" in proc.stdout and "settle w2" in proc.stdout  # summary table
    leftovers = [p for p in artifacts.rglob("*") if ".tmp" in p.name]
    assert leftovers == []


def test_metric_definitions():
    t = np.linspace(0, 10, 1001)
    x = 1.0 - np.exp(-t)
    assert settling_time(t, x) == pytest.approx(-np.log(0.02 / (1 - np.exp(-10))), abs=0.011)
    assert overshoot(x) == 0.0
    y = 1.0 - np.exp(-t) * np.cos(3 * t)
    assert overshoot(y) == pytest.approx(100 * np.max(y - y[-1]) / (y[-1] - y[0]), rel=1e-12)
    assert 35 < overshoot(y) < 39  # e^(-pi/3)*100 = 35.1 % at the first peak


def test_list_names_every_shipped_case(tmp_path):
    proc = cli("list", artifacts=tmp_path)
    assert proc.returncode == 0
    for name in ("case1", "case2", "tracking", "general", "mass_balance", "mismatch"):
        assert name in proc.stdout
    assert set(list_cases()) >= {"case1", "case2", "tracking", "general", "mass_balance", "mismatch"}


GOOD = list_cases()["case1"].read_text()


@pytest.mark.slow
@pytest.mark.parametrize(
    "edit,words",
    [
        (lambda s: "bogus = 1\n" + s, ["bogus", "unknown key", "description"]),
        (lambda s: s.replace("k1 = -2.0", 'k1 = "minus two"'), ["controller.k1", "expected a number"]),
        (lambda s: s.replace("Da1 = 1.0", "Da1 = 0.0", 1), ["plant.Da1", "0.0", "> 0"]),
        (lambda s: s.replace("k1 = -2.0", "k1 = 2.0"), ["controller.(k1, k2, k0)", "Hurwitz"]),
        (lambda s: s.replace("w1d = 0.0", "w1d = 0.5"), ["reference.w1d", "0.5", "consistent"]),
        (lambda s: s + '\n[fmus]\nreactor = "missing/Reactor.fmu"\n', ["fmus.reactor", "does not exist"]),
        (lambda s: s.replace('law = "exact"', 'law = "pid"'), ["controller.law", "'pid'", "exact"]),
    ],
)
def test_bad_case_file_gives_one_line_error_and_exit_2(tmp_path, edit, words):
    bad = tmp_path / "bad.toml"
    bad.write_text(edit(GOOD))
    proc = cli("run", str(bad), artifacts=tmp_path / "artifacts")
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert str(bad) in lines[0]
    for w in words:
        assert w in lines[0], (w, lines[0])
    with pytest.raises(CaseError):
        load_case(bad)
    assert not (tmp_path / "artifacts" / "results").exists()  # nothing run, nothing written


BLOWUP = """description = "plant escapes: w2 = -5 with |u| <= 0.1"
[experiment]
stop_time = 2.0
step_size = 0.01
[plant]
w0 = [0.1, -5.0]
[controller]
k1 = -2.0
k2 = -3.0
u_min = -0.1
u_max = 0.1
"""


@pytest.mark.slow
def test_failing_fmu_exits_nonzero_and_keeps_finished_cases(tmp_path):
    case = tmp_path / "blowup.toml"
    case.write_text(BLOWUP)
    artifacts = tmp_path / "artifacts"
    proc = cli("run", "case1", str(case), artifacts=artifacts)
    assert proc.returncode == 1
    errors = without_progress(proc.stderr)  # (progress lines come on a slow machine)
    assert len(errors) == 1 and "blew up" in errors[0], proc.stderr
    assert "reactor" in proc.stderr and "fmi2DoStep" in proc.stderr
    done = read_csv(artifacts / "results" / "case1.csv")
    assert len(done) == 10001
    assert json.loads((artifacts / "results" / "case1.json").read_text())["status"] == "complete"
    assert not (artifacts / "results" / "blowup.csv").exists()
    assert not (artifacts / "results" / "blowup.json").exists()
    partial = read_csv(artifacts / "results" / "blowup.incomplete.csv")
    assert 0 < len(partial) < 201
    assert [p for p in artifacts.rglob("*") if ".tmp" in p.name] == []


@pytest.mark.slow
def test_ctrl_c_exits_nonzero_and_keeps_finished_cases(tmp_path):
    """Ctrl-C inside the last case: the process sends itself SIGINT right after it made the
    last case's staging folder (tests/fixtures/signal_at), wherever the helper is with the
    figures of the cases before - never a signal after a watched folder appeared, which a
    loaded machine could miss (the run over) or reach late."""
    artifacts = tmp_path / "artifacts"
    env = dict(
        os.environ,
        COSIM_TEST_SIGNAL_AT="mkdir:.mismatch.staging.",
        PYTHONPATH=os.pathsep.join(
            [str(ROOT / "tests" / "fixtures" / "signal_at")] + [p for p in [os.environ.get("PYTHONPATH")] if p]
        ),
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "cstr_cosim", "--artifacts", str(artifacts), "run", "case1", "case2", "mismatch"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 130, err
    assert "interrupted" in err and len(without_progress(err)) == 1, err
    assert not (artifacts / "results" / "mismatch.json").exists()
    assert not list((artifacts / "figures").glob("mismatch_*")) if (artifacts / "figures").exists() else True
    for case in ("case1", "case2"):  # each finished case: its whole set or nothing
        files = [
            artifacts / "results" / f"{case}.csv",
            artifacts / "results" / f"{case}.json",
            artifacts / "figures" / f"{case}_states.png",
            artifacts / "figures" / f"{case}_input.png",
        ]
        assert len({f.exists() for f in files}) == 1, case
        if files[0].exists():
            assert len(read_csv(files[0])) == 10001
            json.loads(files[1].read_text())
            assert files[2].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p for p in artifacts.rglob("*") if ".tmp" in p.name or "staging" in p.name] == []
