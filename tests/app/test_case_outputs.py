"""A case's outputs are one set (CSVs, JSON, figures replaced together only when
all are complete); a later success removes the case's stale ``.incomplete.csv``; every case
file is validated, with the file and the key named, before anything runs (issue 14)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cstr_cosim.cases import CaseError, load_case

ROOT = Path(__file__).resolve().parents[2]

GOOD = """description = "two runs"
[experiment]
stop_time = 1.0
step_size = 0.01
[controller]
k1 = -2.0
k2 = -3.0
[reference]
w2d = 0.5
[variants.fast]
controller = {{ k1 = -6.0, k2 = -5.0 }}
plant = {{ w0 = [0.1, {w2_0}] }}
"""
# a variant that blows up: the plant runs away from w2 = -5 against limits of +-0.1
FAILING_VARIANT = GOOD.replace("k1 = -6.0, k2 = -5.0", "u_min = -0.1, u_max = 0.1").format(w2_0=-5.0)


def cli(*args, artifacts, cwd=ROOT):
    return subprocess.run(
        [sys.executable, "-m", "cstr_cosim", "--artifacts", str(artifacts), *args],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=cwd,
    )


def _set(artifacts, name):
    files = sorted((artifacts / "results").glob(f"{name}*")) + sorted((artifacts / "figures").glob(f"{name}_*"))
    return {p.relative_to(artifacts).as_posix(): p.read_bytes() for p in files}


@pytest.mark.slow
def test_a_failed_rerun_leaves_the_previous_set_and_a_success_removes_incomplete(tmp_path):
    case = tmp_path / "two.toml"
    artifacts = tmp_path / "artifacts"
    case.write_text(GOOD.format(w2_0=0.1))
    assert cli("run", str(case), artifacts=artifacts).returncode == 0
    before = _set(artifacts, "two")
    assert set(before) == {
        "results/two.csv",
        "results/two__fast.csv",
        "results/two.json",
        "figures/two_states.png",
        "figures/two_input.png",
    }

    case.write_text(FAILING_VARIANT)  # the main run is fine, the variant fails
    proc = cli("run", str(case), artifacts=artifacts)
    assert proc.returncode == 1 and "blew up" in proc.stderr, proc.stderr
    after = _set(artifacts, "two")
    incomplete = after.pop("results/two__fast.incomplete.csv")  # the failing run's rows
    assert incomplete.startswith(b'"time"') or incomplete.startswith(b"time")
    # the main run of the failed set finished: its rows are kept too, apart from the old set
    assert after.pop("results/two.incomplete.csv") == before["results/two.csv"]
    assert after == before  # the old set, byte for byte, nothing mixed in
    assert [p.name for p in artifacts.iterdir() if "staging" in p.name] == []

    case.write_text(GOOD.format(w2_0=0.2))
    assert cli("run", str(case), artifacts=artifacts).returncode == 0
    final = _set(artifacts, "two")
    assert set(final) == set(before)  # the stale incomplete file is gone
    assert final["results/two.csv"] == before["results/two.csv"]  # same main run
    assert final["results/two__fast.csv"] != before["results/two__fast.csv"]  # new w0


@pytest.mark.slow
def test_a_variant_the_case_no_longer_has_is_removed_with_the_new_set(tmp_path):
    case = tmp_path / "two.toml"
    artifacts = tmp_path / "artifacts"
    case.write_text(GOOD.format(w2_0=0.1))
    assert cli("run", str(case), artifacts=artifacts).returncode == 0
    case.write_text(GOOD.format(w2_0=0.1).split("[variants.fast]")[0])
    assert cli("run", str(case), artifacts=artifacts).returncode == 0
    assert not (artifacts / "results" / "two__fast.csv").exists()
    doc = json.loads((artifacts / "results" / "two.json").read_text())
    assert doc["variants"] == {} and doc["source"] == str(case.resolve())


BASE = """[experiment]
stop_time = 1.0
step_size = 0.01
[controller]
k1 = -2.0
k2 = -3.0
"""


@pytest.mark.parametrize(
    "extra,key,words",
    [
        ("[experiment]\noutput_interval = 0.015\n", "experiment.output_interval", "multiple of experiment.step_size"),
        ("[experiment]\noutput_interval = 0.001\n", "experiment.output_interval", "multiple"),
        ('[reference]\nkind = "smooth"\nduration = -1.0\n', "reference.duration", "-1.0"),
        ('[reference]\nkind = "step"\nt_start = inf\n', "reference.t_start", "inf"),
        ('[[claims]]\ntext = "x"\nmetric = "settling.w2"\n', "claims[0].metric", "settling_time.w2"),
        ('[[claims]]\ntext = "x"\nmetric = "iae"\nmin = 2.0\nmax = 1.0\n', "claims[0]", "min"),
        ('[variants."a b"]\ncontroller = { k0 = -1.0 }\n', "variants.a b", "variant name"),
        ("[variants.v]\nplant = { w0 = [1.0] }\n", "variants.v.plant.w0", "two finite numbers"),
        ("[variants.v]\nlabel = 3\n", "variants.v.label", "expected a str"),
        ('[variants.main]\nlabel = "x"\n', "variants.main", "variant name"),
    ],
)
def test_case_files_are_checked_completely_when_loaded(tmp_path, extra, key, words):
    path = tmp_path / "bad.toml"
    text = BASE + extra
    if extra.startswith("[experiment]"):  # merge into the one experiment table
        text = BASE.replace("step_size = 0.01\n", "step_size = 0.01\n" + extra.split("\n", 1)[1])
    path.write_text(text)
    with pytest.raises(CaseError) as info:
        load_case(path)
    assert info.value.key == key and str(path) in str(info.value) and words in str(info.value)


def test_run_checks_every_case_file_before_it_writes_anything(tmp_path):
    good, bad = tmp_path / "good.toml", tmp_path / "bad.toml"
    good.write_text(BASE)
    bad.write_text(BASE.replace("step_size = 0.01\n", "step_size = 0.01\noutput_interval = 0.015\n"))
    artifacts = tmp_path / "artifacts"
    proc = cli("run", str(good), str(bad), artifacts=artifacts)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and str(bad) in proc.stderr and "experiment.output_interval" in proc.stderr
    assert not artifacts.exists()


def test_a_case_file_that_is_not_utf8_is_one_line_naming_the_file(tmp_path):
    bad = tmp_path / "latin.toml"
    bad.write_bytes(b'description = "caf\xe9"\n' + BASE.encode())
    with pytest.raises(CaseError) as info:
        load_case(bad)
    assert str(bad) in str(info.value) and "UTF-8" in str(info.value)
    proc = cli("run", str(bad), artifacts=tmp_path / "artifacts")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "UTF-8" in proc.stderr


TINY_STUDY = """description = "tiny study"
base = "{base}"
[overrides]
"experiment.stop_time" = 0.5
[axes]
"controller.k1" = [-2.0, -3.0]
"""


@pytest.mark.slow
def test_all_regenerates_every_study_then_every_case(tmp_path, monkeypatch):
    from cstr_cosim import cases, cli, studies

    case = tmp_path / "tiny.toml"
    case.write_text(BASE)
    study = tmp_path / "tinystudy.toml"
    study.write_text(TINY_STUDY.format(base=case))
    monkeypatch.setattr(studies, "list_studies", lambda: {"tinystudy": study})
    monkeypatch.setattr(cases, "list_cases", lambda: {"tiny": case})
    artifacts = tmp_path / "artifacts"
    assert cli.main(["all", "--workers", "0", "--artifacts", str(artifacts), "-q"]) == 0
    assert (artifacts / "studies" / "tinystudy" / "results.csv").read_text().count("\n") == 3
    assert (artifacts / "results" / "tiny.json").is_file()
    report = (artifacts / "report.md").read_text()
    assert "### tiny" in report and "### Study `tinystudy`" in report
    assert report.index("## Cases") < report.index("## Studies")


def test_a_top_level_label_must_be_text(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("label = 1.5\n" + BASE)
    with pytest.raises(CaseError) as info:
        load_case(path)
    assert info.value.key == "label" and "expected a str" in str(info.value)


@pytest.mark.slow
def test_a_sections_defaults_are_written_once_and_agree_with_the_fmus(tmp_path, fmus):
    """Issue 28 item 4: a case's defaults are one table per section. A loaded case holds the
    filled ones; a left-out key of IMPLIED is not passed to the FMUs, so the FMU's own start
    value must be what the references and the metrics (Case.reference_trajectory) assume."""
    from cosim.files import model_description
    from cstr_cosim.cases import FILLED, IMPLIED

    path = tmp_path / "bare.toml"
    path.write_text("[experiment]\nstop_time = 1.0\nstep_size = 0.01\n[controller]\nk1 = -2.0\nk2 = -3.0\n")
    case = load_case(path)
    for section, defaults in FILLED.items():
        assert {k: getattr(case, section)[k] for k in defaults} == defaults, section
    starts = {}
    for role, name in (("reference", "Reference"), ("sensor", "Sensor"), ("controller", "Controller")):
        starts[role] = {v.name: v.start for v in model_description(fmus[name]).modelVariables}
    fmu_side = {("reference", k) for k in ("w2d_start", "w2d_end", "t_start", "duration")} | {
        ("sensor", "noise_std"),
        ("sensor", "seed"),
        ("controller", "k0"),
    }
    for section, key in sorted(fmu_side):
        assert float(starts[section][key]) == IMPLIED[section][key], (section, key)
    step = load_case(_with(path, tmp_path, '[reference]\nkind = "step"\n')).reference_trajectory()
    assert (step.r0, step.r1, step.t_step) == tuple(
        IMPLIED["reference"][k] for k in ("w2d_start", "w2d_end", "t_start")
    )


def _with(path, tmp_path, extra):
    out = tmp_path / f"with_{len(list(tmp_path.iterdir()))}.toml"
    out.write_text(path.read_text() + extra)
    return out
