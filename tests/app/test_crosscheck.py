"""``cstr-cosim crosscheck DIR``: the tree it writes passes fmpy's cross-check validator, our
references are right (fmpy re-simulates them; exact answers for the Reactor and the
Controller), the importer's passed/failed/rejected decisions are right, bad DIRs are one
line and exit status 2."""

import shutil
import zipfile
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cstr_cosim import crosscheck as xc
from cstr_cosim.cli import main

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi2"
pytestmark = pytest.mark.filterwarnings("ignore:Please import:DeprecationWarning")  # fmpy's scipy import
VERSION = __import__("cosim.console", fromlist=["package_version"]).package_version("cstr_cosim")
OURS = ("Reactor", "Controller", "Reference")
EXPECTED = {
    ("cstr-cosim", "Reactor"): "passed",
    ("cstr-cosim", "Controller"): "passed",  # their _in.csv applied
    ("cstr-cosim", "Reference"): "passed",
    ("Reference-FMUs", "BouncingBall"): "passed",
    ("Reference-FMUs", "Dahlquist"): "passed",
    ("Reference-FMUs", "Feedthrough"): "passed",
    ("Reference-FMUs", "Resource"): "passed",
    ("Reference-FMUs", "Stair"): "passed",  # its row at t = 9 (issue 19 item 6)
    ("Reference-FMUs", "VanDerPol"): "passed",
}


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    return tmp_path_factory.mktemp("artifacts")


@pytest.fixture(scope="module")
def tree(tmp_path_factory, artifacts):
    """The command run as a user runs it; ``(DIR, completed process)``."""
    root = tmp_path_factory.mktemp("xc") / "tree"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "cstr_cosim",
            "crosscheck",
            str(root),
            "--artifacts",
            str(artifacts),
            "--reference-fmus",
            str(FIXTURES),
            "-q",
        ],
        capture_output=True,
        text=True,
    )
    return root, proc


def ours(root, name):
    return xc.fmu_dir(root, "cstr-cosim", VERSION) / name


def outcome_files(result):
    return sorted(p.name for p in result.iterdir() if p.name in ("passed", "failed", "rejected"))


@pytest.mark.slow
def test_command_exits_0_and_fmpy_validator_finds_no_problem(tree):
    from fmpy.cross_check.validate_vendor_repo import validate_repo

    root, proc = tree
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert "fmpy validate_vendor_repo: 9 FMUs, 9 results, 0 problems" in proc.stdout
    fmus, results, problems = validate_repo(str(root))
    assert (fmus, results, problems) == (9, 9, [])
    for name in OURS:
        files = sorted(p.name for p in ours(root, name).iterdir())
        want = [f"{name}.fmu", f"{name}_ref.csv", f"{name}_ref.opt", "README.md"]
        if name != "Reference":
            want.append(f"{name}_in.csv")
        assert files == sorted(want)


def test_validator_reports_a_broken_tree(tree, tmp_path):
    """The validator check above can fail: a reference column that is not a variable of the
    FMU, an .opt without RelTol, a 'passed' result whose run misses the stop time (the passed
    results of the Reactor and the Controller are checked against those broken files too)."""
    from fmpy.cross_check.validate_vendor_repo import validate_repo

    root = tmp_path / "broken"
    shutil.copytree(tree[0], root)
    ref = ours(root, "Reactor") / "Reactor_ref.csv"
    ref.write_text(ref.read_text().replace('"w2"', '"w3"', 1))
    opt = ours(root, "Controller") / "Controller_ref.opt"
    opt.write_text("".join(line for line in opt.read_text().splitlines(True) if not line.startswith("RelTol")))
    stair = xc.result_dir(root, VERSION, "Reference-FMUs", xc.REFERENCE_FMUS_VERSION) / "Stair"
    out = stair / "Stair_out.csv"  # drop its row at t = 9: it ends at 8.8
    out.write_text("".join(out.read_text().splitlines(True)[:-1]))
    _, _, problems = validate_repo(str(root))
    text = "\n".join(problems)
    assert len(problems) == 5, text
    assert "Variable 'w3' does not exist in the FMU" in text
    assert 'Reactor_out.csv. Variable "w3" is missing' in text
    assert text.count("Missing element 'RelTol'") == 2
    assert "The result ends at 8.8 s before the stop time (9 s)" in text


def test_references_follow_the_rules(tree):
    from fmpy import read_model_description
    from fmpy.util import read_ref_opt_file

    root, _ = tree
    for name in OURS:
        folder = ours(root, name)
        md = read_model_description(str(folder / f"{name}.fmu"))
        outputs = [v.name for v in md.modelVariables if v.causality == "output"]
        inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        opt_lines = (folder / f"{name}_ref.opt").read_text().splitlines()
        assert opt_lines == ["StartTime, 0.0", "StopTime, 10.0", "StepSize, 0.02", "RelTol, 1e-10"]
        assert read_ref_opt_file(str(folder / f"{name}_ref.opt"))["StopTime"] == 10.0
        lines = (folder / f"{name}_ref.csv").read_text().splitlines()
        assert lines[0] == ",".join(f'"{n}"' for n in ["time"] + outputs)
        assert lines[1].startswith("0.0,") and lines[-1].startswith("10.0,") and len(lines) == 502
        if inputs:
            assert (folder / f"{name}_in.csv").read_text().splitlines()[0] == ",".join(
                f'"{n}"' for n in ["time"] + inputs
            )
        assert "\n#" not in (folder / f"{name}_ref.csv").read_text()


def _read(path):
    return xc.read_xc_csv(path)


def _resimulate(folder, name):
    """The model run by fmpy.simulate_fmu, another importer, from the files alone."""
    from fmpy import simulate_fmu
    from fmpy.util import read_ref_opt_file

    opt = read_ref_opt_file(str(folder / f"{name}_ref.opt"))
    ref = _read(folder / f"{name}_ref.csv")
    inputs = folder / f"{name}_in.csv"
    return simulate_fmu(
        str(folder / f"{name}.fmu"),
        start_time=opt["StartTime"],
        stop_time=opt["StopTime"],
        output_interval=opt["StepSize"],
        input=_read(inputs) if inputs.exists() else None,
        output=list(ref.dtype.names[1:]),
    ), ref


@pytest.mark.parametrize("name", OURS)
def test_fmpy_resimulation_matches_our_reference(tree, name):
    """Tolerance 1e-12 absolute (measured: 0.0 for all three, the Reference's _ref.csv from
    our master, the others from fmpy with the default tolerance of the FMU)."""
    res, ref = _resimulate(ours(tree[0], name), name)
    assert len(res) == len(ref)
    assert np.array_equal(res["time"], ref["time"])
    for n in ref.dtype.names[1:]:
        assert np.max(np.abs(res[n] - ref[n])) <= 1e-12, n


def _held_inputs(table, times):
    """Each input at each time as fmpy applies it: linear interpolation, the value after a
    step at a repeated time, the last value beyond the table."""
    t = table["time"]
    out = {}
    for n in table.dtype.names[1:]:
        col = []
        for s in times:
            i = np.searchsorted(t, s, side="right") - 1  # last row with t <= s
            if i >= len(t) - 1:
                col.append(table[n][-1])
            elif np.isclose(t[i], s):
                col.append(table[n][i])  # after a step: its last row
            else:
                col.append(table[n][i] + (table[n][i + 1] - table[n][i]) * (s - t[i]) / (t[i + 1] - t[i]))
        out[n] = np.array(col)
    return out


def test_reactor_reference_is_the_exact_solution(tree):
    """u is held over each step, so w1 (a = 0 at Da1 = 1: w1' = u) is exactly the sum of
    u*h, and w2 the solution of w2' = w1 - w2 - w2^2 step by step (solve_ivp, rtol 1e-12).
    Measured: 0.0 in w1 and 2.9e-12 in w2; asserted 1e-13 and 1e-10."""
    from scipy.integrate import solve_ivp

    folder = ours(tree[0], "Reactor")
    ref = _read(folder / "Reactor_ref.csv")
    t = ref["time"]
    u = _held_inputs(_read(folder / "Reactor_in.csv"), t[:-1])["u"]
    w1, w2 = [0.1], [0.1]
    for k in range(len(t) - 1):
        h = t[k + 1] - t[k]
        sol = solve_ivp(
            lambda s, y: [u[k], y[0] - y[1] - y[1] ** 2],
            (t[k], t[k + 1]),
            [w1[-1], w2[-1]],
            method="DOP853",
            rtol=1e-12,
            atol=1e-14,
        )
        w1.append(w1[-1] + u[k] * h)
        w2.append(sol.y[1, -1])
    assert np.max(np.abs(ref["w1"] - np.array(w1))) <= 1e-13
    assert np.max(np.abs(ref["w2"] - np.array(w2))) <= 1e-10
    # the inputs act: w1 peaks at t = 4 (1.35 + 0.005: the ramp is held over each step), ends
    # at 0.6 + 0.01 (the held ramp down adds h/2 per unit of its fall)
    assert abs(ref["w1"].max() - 1.355) < 1e-12 and abs(ref["w1"][-1] - 0.61) < 1e-12


def test_controller_reference_is_the_law_one_step_behind(tree):
    """fmpy records a direct-feedthrough output at t_n+1 from the inputs it set at t_n (the
    row at t0 from the inputs at t0): the reference is the exact law on those inputs, to
    1e-12 (measured 4.4e-16; the same law on the inputs at t_n+1 is off by 0.75 after
    the steps of w2d_der and w2d_der2)."""
    from cstr_sfl.control_law import coordinates, exact_control

    folder = ours(tree[0], "Controller")
    ref = _read(folder / "Controller_ref.csv")
    t = ref["time"]
    at = np.concatenate(([t[0]], t[:-1]))
    x = _held_inputs(_read(folder / "Controller_in.csv"), at)
    Da1 = Da2 = 1.0
    u = [
        exact_control(
            x["w1"][k], x["w2"][k], x["w2d"][k], x["w2d_der"][k], x["w2d_der2"][k], 0.0, Da1, Da2, 1.0 - Da1, -2.0, -3.0
        )
        for k in range(len(t))
    ]
    v2 = [coordinates(x["w1"][k], x["w2"][k], x["w2d"][k], x["w2d_der"][k], Da1, Da2)[1] for k in range(len(t))]
    assert np.max(np.abs(ref["u"] - np.array(u))) <= 1e-12
    assert np.max(np.abs(ref["e2"] - (x["w2"] - x["w2d"]))) <= 1e-12
    assert np.max(np.abs(ref["v2"] - np.array(v2))) <= 1e-12
    assert len(set(np.round(ref["u"], 6))) > 100  # the law is exercised


def test_import_decisions(tree):
    root, proc = tree
    found = {}
    for exporter, version in (("cstr-cosim", VERSION), ("Reference-FMUs", xc.REFERENCE_FMUS_VERSION)):
        for result in sorted(xc.result_dir(root, VERSION, exporter, version).iterdir()):
            files = outcome_files(result)
            assert len(files) == 1, result
            found[(exporter, result.name)] = files[0]
            readme = (result / "README.md").read_text()
            assert f"Outcome: **{files[0]}**" in readme
            assert f"python -m cosim simulate {result.name}.fmu" in readme
    assert found == EXPECTED
    reactor = xc.result_dir(root, VERSION, "cstr-cosim", VERSION) / "Reactor" / "README.md"
    assert "--input-file Reactor_in.csv" in reactor.read_text()
    stair = xc.result_dir(root, VERSION, "Reference-FMUs", xc.REFERENCE_FMUS_VERSION) / "Stair"
    assert "rows up to t = 9.0 kept" in (stair / "README.md").read_text()  # it ends the run itself
    passed = xc.result_dir(root, VERSION, "Reference-FMUs", xc.REFERENCE_FMUS_VERSION) / "Dahlquist"
    out, ref = (
        _read(passed / "Dahlquist_out.csv"),
        _read(xc.fmu_dir(root, "Reference-FMUs", xc.REFERENCE_FMUS_VERSION) / "Dahlquist" / "Dahlquist_ref.csv"),
    )
    assert np.array_equal(out["time"], ref["time"]) and np.max(np.abs(out["x"] - ref["x"])) == 0.0
    for line in ("Stair          passed", "Reactor        passed", "Dahlquist      passed"):
        assert line in proc.stdout


def _source(tmp_path, edit=None, inputs=False):
    """A Reference FMUs folder holding Dahlquist, its oracle edited by ``edit(rows)``."""
    src = tmp_path / "src"
    src.mkdir()
    shutil.copy(FIXTURES / "Dahlquist.fmu", src)
    shutil.copy(FIXTURES / "LICENSE.txt", src)
    lines = (FIXTURES / "Dahlquist_out.csv").read_text().splitlines()
    if edit is not None:
        lines = [lines[0]] + [edit(*map(float, line.split(","))) for line in lines[1:]]
    (src / "Dahlquist_out.csv").write_text("\n".join(lines) + "\n")
    if inputs:
        (src / "Dahlquist_in.csv").write_text('"time","k"\n0,1\n10,1\n')
    return src


@pytest.mark.slow
@pytest.mark.parametrize(
    "edit, inputs, want, why",
    [
        (None, False, "passed", "fmpy.cross_check.validate_result finds no problem"),
        (
            lambda t, x: f"{t!r},{x + 0.5!r}",
            False,
            "failed",
            'More than 10% of the samples outside epsilon band for variable "x"',
        ),
        (lambda t, x: f"{t!r},{x * 1.02!r}", False, "passed", "finds no problem"),  # inside the band
        (None, True, "rejected", "Dahlquist.k is a fixed parameter, not an input"),
    ],
    ids=["oracle", "offset-oracle", "2%-oracle", "with-inputs"],
)
def test_importer_decides_against_the_oracle(tmp_path, artifacts, edit, inputs, want, why):
    """A wrong oracle fails, one within fmpy's epsilon band passes (the rule is fmpy's, not
    ours), a table that sets a fixed parameter is rejected by name; the validator agrees with
    every tree."""
    src = _source(tmp_path, edit, inputs)
    outcomes, (_, _, problems) = xc.run(tmp_path / "tree", artifacts, src, log=lambda *a: None)
    got = {m: (o, r) for e, m, o, r in outcomes if e == "Reference-FMUs"}
    assert got["Dahlquist"][0] == want, got
    assert why in got["Dahlquist"][1]
    assert problems == []


def test_rerun_replaces_our_folders_only(tree, tmp_path, artifacts):
    root = tmp_path / "again"
    shutil.copytree(tree[0], root)
    stale = ours(root, "Reactor") / "stale.txt"
    stale.write_text("from an older run")
    keep = root / "results" / "2.0" / "cs" / "linux64" / "OtherTool"
    keep.mkdir(parents=True)
    outcomes, (_, _, problems) = xc.run(root, artifacts, None, log=lambda *a: None)
    assert not stale.exists() and keep.is_dir() and problems == []
    assert [p.name for p in root.iterdir() if p.name.startswith(".staging")] == []


def test_a_failure_keeps_the_models_done(tmp_path, artifacts, monkeypatch):
    real = xc.export_model

    def failing(name, *a):
        if name == "Reference":
            raise xc.CrosscheckFailure("Reference: the reference run did not complete")
        return real(name, *a)

    monkeypatch.setattr(xc, "export_model", failing)
    root = tmp_path / "tree"
    with pytest.raises(xc.CrosscheckFailure):
        xc.run(root, artifacts, None, log=lambda *a: None)
    for name in ("Reactor", "Controller"):
        assert (ours(root, name) / f"{name}_ref.csv").stat().st_size > 10000
    assert not ours(root, "Reference").exists()
    assert [p.name for p in root.iterdir() if p.name.startswith(".staging")] == []


def _bad(tmp_path, kind):
    if kind == "file":
        (tmp_path / "f").write_text("x")
        return [str(tmp_path / "f")], f"{tmp_path / 'f'}: is a file, not a folder"
    if kind == "under-file":
        (tmp_path / "f").write_text("x")
        return [str(tmp_path / "f" / "sub")], f"{tmp_path / 'f'} is a file, not a folder"
    if kind == "foreign":
        (tmp_path / "d").mkdir()
        (tmp_path / "d" / "notes.txt").write_text("mine")
        return [str(tmp_path / "d")], f"{tmp_path / 'd'}: holds files this command did not write (notes.txt"
    if kind == "unwritable":
        return ["/proc/cstr-crosscheck"], "crosscheck DIR /proc/cstr-crosscheck: cannot write there"
    if kind == "reference-file":
        (tmp_path / "f").write_text("x")
        return [
            str(tmp_path / "new"),
            "--reference-fmus",
            str(tmp_path / "f"),
        ], f"--reference-fmus {tmp_path / 'f'}: is a file, not a folder"
    if kind == "reference-empty":
        (tmp_path / "e").mkdir()
        return [
            str(tmp_path / "new"),
            "--reference-fmus",
            str(tmp_path / "e"),
        ], "holds no <Model>.fmu with its <Model>_out.csv"
    if kind == "reference-bad-oracle":
        src = _source(tmp_path, lambda t, x: f"{t!r},high")
        return [
            str(tmp_path / "new"),
            "--reference-fmus",
            str(src),
        ], "Dahlquist_out.csv or Dahlquist.fmu is not usable (x = 'high' is not a number"
    if kind == "reference-inputs-not-utf8":  # issue 27 item 8
        src = _source(tmp_path, inputs=True)
        (src / "Dahlquist_in.csv").write_bytes(b'"time","k\xff"\n0,1\n10,1\n')
        return [
            str(tmp_path / "new"),
            "--reference-fmus",
            str(src),
        ], "Dahlquist_in.csv is not usable ('utf-8' codec can't decode byte 0xff"
    if kind == "reference-clash":  # issue 27 item 8: a name both file and folder
        src = _source(tmp_path)
        with zipfile.ZipFile(src / "Dahlquist.fmu", "a") as z:
            z.writestr("resources/a", b"1")
            z.writestr("resources/a/b", b"2")
        return [
            str(tmp_path / "new"),
            "--reference-fmus",
            str(src),
        ], "Dahlquist.fmu: entry 'resources/a': is both a file and a folder"


@pytest.mark.slow
@pytest.mark.parametrize(
    "kind",
    [
        "file",
        "under-file",
        "foreign",
        "unwritable",
        "reference-file",
        "reference-empty",
        "reference-bad-oracle",
        "reference-inputs-not-utf8",
        "reference-clash",
    ],
)
def test_bad_dir_is_one_line_and_exit_2(tmp_path, artifacts, capsys, kind):
    argv, message = _bad(tmp_path, kind)
    status = main(["crosscheck", *argv, "--artifacts", str(artifacts), "-q"])
    err = capsys.readouterr().err
    assert status == 2
    assert err.count("\n") == 1 and err.startswith("cstr-cosim: error: ") and message in err, err
    assert "valid:" in err
    assert not (tmp_path / "new").exists()  # nothing written
