"""The generic master's command line, ``python -m cosim`` (issue 11)."""

import os
import re
import signal
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

from cosim import Component, Connection, System, save_ssp


def cosim_cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "cosim", *map(str, args)], capture_output=True, text=True, timeout=300, cwd=cwd
    )


@pytest.fixture(scope="module")
def loop_ssp(fixture_fmus, tmp_path_factory):
    system = System(
        [
            Component("integrator", fixture_fmus["Integrator"], {"x0": 1.0}),
            Component("gain", fixture_fmus["Gain"], {"k": -1.0}),
        ],
        [Connection("integrator.x", "gain.u"), Connection("gain.y", "integrator.u")],
        stop_time=1.0,
        step_size=0.1,
    )
    return save_ssp(system, tmp_path_factory.mktemp("cli") / "loop.ssp")


def test_simulate_writes_the_csv(loop_ssp, tmp_path):
    out = tmp_path / "r.csv"
    proc = cosim_cli(
        "simulate",
        loop_ssp,
        "--stop-time",
        2,
        "--step-size",
        0.5,
        "--start-values",
        "integrator.x0=2",
        "gain.k=-0.5",
        "--output-file",
        out,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("complete: simulated 0.0 to 2.0 in 4 steps")
    res = read_csv(out)
    np.testing.assert_allclose(res["integrator.x"], 2.0 * 0.75 ** np.arange(5), rtol=1e-15)  # x += h*(-0.5 x)


def test_info_and_validate(loop_ssp):
    proc = cosim_cli("info", loop_ssp)
    assert proc.returncode == 0, proc.stderr
    for words in ("components:", "integrator", "gain.y -> integrator.u (Real)", "schedule", "algebraic loops: none"):
        assert words in proc.stdout, words
    proc = cosim_cli("validate", loop_ssp)
    assert proc.returncode == 0 and "valid: 2 components, 2 connections" in proc.stdout


@pytest.mark.slow
@pytest.mark.parametrize(
    "args,code,words",
    [
        (["simulate", "/nonexistent.ssp"], 2, "does not exist"),
        (["simulate", "LOOP", "--start-values", "gain.nope=1"], 2, "no variable 'nope'"),
        (["simulate", "LOOP", "--method", "newton"], 2, "invalid choice"),
        (["simulate", "LOOP", "--start-values", "novalue"], 2, "comp.var=VALUE"),
    ],
)
def test_errors_are_one_line_with_exit_codes(loop_ssp, args, code, words):
    proc = cosim_cli(*[loop_ssp if a == "LOOP" else a for a in args])
    assert proc.returncode == code, proc.stderr
    assert words in proc.stderr and "Traceback" not in proc.stderr


def test_failing_fmu_exits_1(stair_fmu, tmp_path):
    proc = cosim_cli(
        "simulate", stair_fmu, "--stop-time", 1, "--step-size", 0.1, "--start-values", "discard_after=0.3", "t_end=5"
    )
    assert proc.returncode == 1 and "Stair: fmi2DoStep failed with status 2" in proc.stderr
    proc = cosim_cli(
        "simulate",
        stair_fmu,
        "--stop-time",
        3,
        "--step-size",
        0.5,
        "--record",
        "counter",
        "--output-file",
        tmp_path / "s.csv",
    )
    assert proc.returncode == 0 and proc.stdout.startswith("terminated: Stair terminated")
    lines = (tmp_path / "s.csv").read_text().splitlines()  # a single FMU: its outputs, plain names
    assert lines[0] == '"time","counter","y"' and lines[-1] == "1.0,2,2.0"


# --- issue 19 item 10: the generic CLI speaks CLI ---------------------------------------------

REF = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi2"
API_WORDS = ("step_size", "stop_time", "start_time", "output_interval", "parameter '", "recorded variable")


@pytest.fixture(scope="module")
def open_ended_ssp(fixture_fmus, tmp_path_factory):
    """A system without stop time and step size."""
    system = System([Component("integrator", fixture_fmus["Integrator"])])
    return save_ssp(system, tmp_path_factory.mktemp("cli") / "open.ssp")


@pytest.mark.slow
@pytest.mark.parametrize(
    "args,words",
    [
        (["LOOP", "--step-size", "0"], "--step-size 0.0 must be finite and > 0"),
        (["LOOP", "--stop-time", "-1"], "--stop-time -1.0 must be finite and after the start time 0.0"),
        (["LOOP", "--output-interval", "0.25"], "--output-interval: 0.25 is not a multiple of the step size 0.1"),
        (["LOOP", "--variable-step", "--rtol", "-1"], "--rtol: -1.0 must be a finite number > 0"),
        (["LOOP", "--record", "gain.nope"], "--record gain.nope: gain has no variable 'nope'"),
        (["LOOP", "--start-values", "gain.nope=1"], "--start-values gain.nope: gain has no variable 'nope'"),
        (["LOOP", "--stop-time", "1e9", "--step-size", "1e-6"], "(a larger --step-size or --output-interval)"),
        (["OPEN"], "no stop time: give --stop-time or a DefaultExperiment stopTime"),
        (["OPEN", "--stop-time", "1"], "no step size: give --step-size"),
    ],
)
def test_errors_name_the_options(loop_ssp, open_ended_ssp, args, words):
    proc = cosim_cli("simulate", *[{"LOOP": loop_ssp, "OPEN": open_ended_ssp}.get(a, a) for a in args])
    assert proc.returncode == 2, proc.stderr
    assert words in proc.stderr, proc.stderr
    assert len(proc.stderr.splitlines()) == 1 and "Traceback" not in proc.stderr
    assert not any(w in proc.stderr for w in API_WORDS), proc.stderr


def test_cli_words_keeps_what_is_no_option():
    from cosim.cli import cli_words

    text = "parameter gain.k of component 'gain': gain.k (causality local) cannot be set (settable: parameters, inputs)"
    assert cli_words(text) == text  # an SSD's binding, and the word "parameters"
    assert cli_words("experiment: step size 0.5 must be", None) == "experiment: step size 0.5 must be"


@pytest.mark.slow
@pytest.mark.parametrize("command", ["simulate", "info", "validate"])
def test_a_folder_given_as_a_file_says_so(command, tmp_path):
    proc = cosim_cli(command, tmp_path)
    assert proc.returncode == 2
    assert proc.stderr == (
        f"cosim: error: SYSTEM {tmp_path}: is a folder, not a file (an .ssp archive, an .ssd file or an .fmu)\n"
    )
    with zipfile.ZipFile(REF / "Dahlquist.fmu") as z:
        z.extractall(tmp_path / "Dahlquist")
    proc = cosim_cli(command, tmp_path / "Dahlquist")
    assert proc.returncode == 2 and "is a folder, not a file (an extracted FMU)" in proc.stderr, proc.stderr


def test_info_shows_parameters_and_no_python_reprs(loop_ssp):
    proc = cosim_cli("info", loop_ssp)
    assert proc.returncode == 0, proc.stderr
    assert "experiment: start 0.0, stop 1.0, step 0.1" in proc.stdout
    lines = proc.stdout.splitlines()
    params = lines[lines.index("parameters:") + 1 : lines.index("connections:")]
    assert re.fullmatch(r"  parameter +value +from +unit", params[0])
    assert any(re.fullmatch(r"  integrator\.x0 +1\.0 +system +1", p) for p in params), params
    assert any(re.fullmatch(r"  gain\.k +-1\.0 +system +1", p) for p in params), params
    assert (
        "schedule (Gauss-Seidel):\n  get integrator.x\n  set gain.u <- integrator.x\n  get gain.y\n"
        "  set integrator.u <- gain.y\n" in proc.stdout
    )
    for repr_like in ("None", "'", "{", "[", "(component"):
        assert repr_like not in proc.stdout, repr_like


def annotated_ssp(src, dest, times):
    """A copy of the .ssp ``src`` whose first component has ``times`` identical annotations
    that the reader ignores (a warning each)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == "SystemStructure.ssd":
                data = (
                    data.decode()
                    .replace(
                        "<ssd:Annotations>",
                        "<ssd:Annotations>" + '<ssc:Annotation type="com.example.tool"/>' * times,
                        1,
                    )
                    .encode()
                )
            zout.writestr(info, data)
    return dest


@pytest.mark.slow
def test_repeated_warnings_are_one_line_with_a_count(loop_ssp, tmp_path):
    ssp = annotated_ssp(loop_ssp, tmp_path / "noisy.ssp", 65)
    for command in ("info", "validate"):
        proc = cosim_cli(command, ssp)
        assert proc.returncode == 0, proc.stderr
        warned = [line for line in proc.stdout.splitlines() if line.startswith("warning:")]
        assert len(warned) == 1 and warned[0].endswith(
            "annotation 'com.example.tool' ignored (e.g. a step "
            "size hint: every component runs at the master's step) (65 times)"
        ), warned
    assert "valid: 2 components, 2 connections, 65 warnings" in proc.stdout
    proc = cosim_cli("simulate", ssp, "--verbose")
    assert proc.returncode == 0, proc.stderr
    warned = [line for line in proc.stderr.splitlines() if "warning" in line]
    assert len(warned) == 1 and warned[0].startswith("cosim: warning: ") and warned[0].endswith("(65 times)"), warned


@pytest.mark.slow
@pytest.mark.parametrize(
    "where,words",
    [
        ("DIR", "is a folder"),
        ("DIR/missing/r.csv", "the folder DIR/missing does not exist"),
        ("DIR/file.txt/r.csv", "DIR/file.txt is not a folder"),
        pytest.param(
            "/proc/r.csv",
            "cannot write in the folder /proc: No such file or directory",
            marks=pytest.mark.skipif(not Path("/proc/self").exists(), reason="no /proc"),
        ),
        pytest.param(
            "DIR/locked/r.csv",
            "cannot write in the folder DIR/locked: Permission denied",
            marks=pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes anywhere"),
        ),
    ],
)
def test_an_unwritable_output_file_is_refused_before_the_run(loop_ssp, tmp_path, where, words):
    (tmp_path / "file.txt").write_text("")
    (tmp_path / "locked").mkdir(mode=0o500)
    out = where.replace("DIR", str(tmp_path))
    proc = cosim_cli("simulate", loop_ssp, "--output-file", out, "--verbose")
    assert proc.returncode == 2, proc.stderr
    assert (
        proc.stderr
        == f"cosim: error: --output-file {out}: {words.replace('DIR', str(tmp_path))}"
        + (" (the path of a CSV file)" if words == "is a folder" else "")
        + "\n"
    )
    assert proc.stdout == ""  # no run: no status line


@pytest.fixture(scope="module")
def gate_fmu(tmp_path_factory):
    from cstr_cosim.fmu_build.build import FmuSpec, build_spec

    spec = FmuSpec(
        "Gate",
        "cosim_fixture_gate_slave.py",
        "cosim_fixture_gate_lib",
        source_dir=Path(__file__).resolve().parents[1] / "fixtures",
        equations="<p>test fixture Gate</p>",
    )
    return build_spec(spec, tmp_path_factory.mktemp("gate"))


@pytest.mark.slow
def test_ctrl_c_keeps_the_rows_in_incomplete_csv(gate_fmu, tmp_path):
    """SIGINT after the first progress line (10 %); the FMU waits at its gate (t = 0.5) until the
    signal was sent, so the run cannot end first:
    exit 130, the rows up to there in r.incomplete.csv, no r.csv."""
    gate = tmp_path / "gate"
    out = tmp_path / "r.csv"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cosim",
            "simulate",
            str(gate_fmu),
            "--stop-time",
            "1",
            "--step-size",
            "0.001",
            "--output-file",
            str(out),
            "--verbose",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, COSIM_FIXTURE_GATE=str(gate)),
    )
    try:
        first = proc.stderr.readline()  # the first progress line: the run is under way
        assert first.startswith("cosim: t = ") and "%" in first, first
        proc.send_signal(signal.SIGINT)
        gate.touch()  # the FMU goes on; the loop stops at the next point
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert stdout == ""
    incomplete = tmp_path / "r.incomplete.csv"
    assert not out.exists() and incomplete.exists()
    rows = read_csv(incomplete)
    t_last = float(rows["time"][-1])
    assert 0.1 <= t_last <= 0.5 and len(rows) == round(t_last / 0.001) + 1  # after 10 %, at the gate at the latest
    np.testing.assert_allclose(rows["y"], rows["time"], rtol=1e-12, atol=1e-15)
    assert stderr.splitlines()[-1] == (
        f"cosim: interrupted at t = {t_last!r}; the rows up to t = {t_last!r} in {incomplete}"
    )


def test_ctrl_c_in_the_python_api_keeps_the_rows_too(gate_fmu, tmp_path):
    """The same through cosim.simulate: KeyboardInterrupt carries the rows (exc.result) and
    writes <stem>.incomplete.csv."""
    code = f"""
import os, signal, cosim
from cosim import Component, System
def progress(t, stop):
    if t >= 0.1 and not os.path.exists({str(tmp_path / "sent")!r}):
        open({str(tmp_path / "sent")!r}, 'w').close()
        os.kill(os.getpid(), signal.SIGINT)
        open({str(tmp_path / "gate")!r}, 'w').close()
try:
    cosim.simulate(System([Component("g", {str(gate_fmu)!r})], stop_time=1.0, step_size=0.001),
                   output_file={str(tmp_path / "r.csv")!r}, progress=progress)
except KeyboardInterrupt as exc:
    print(exc, exc.result.status, len(exc.result))
"""
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        env=dict(os.environ, COSIM_FIXTURE_GATE=str(tmp_path / "gate")),
    )
    assert proc.returncode == 0, proc.stderr
    words = proc.stdout.split()
    assert words[:4] == ["interrupted", "at", "t", "="] and words[5] == "incomplete"
    assert len(read_csv(tmp_path / "r.incomplete.csv")) == int(words[6]) and not (tmp_path / "r.csv").exists()


def test_info_shows_the_resolved_transforms(fixture_fmus, tmp_path):
    """``cosim info`` prints a connection's ResolvedLinear and ResolvedMapping (issue 28, item 4)."""
    import shutil

    for name in ("Integrator", "Gain", "Types"):
        shutil.copy(fixture_fmus[name], tmp_path / f"{name}.fmu")

    def conn(a, b, inner):
        (ea, ca), (eb, cb) = a.split("."), b.split(".")
        return (
            f'<ssd:Connection startElement="{ea}" startConnector="{ca}" endElement="{eb}" '
            f'endConnector="{cb}">{inner}</ssd:Connection>'
        )

    def comp(name, fmu, *connectors):
        return (
            f'<ssd:Component name="{name}" source="{fmu}.fmu"><ssd:Connectors>'
            + "".join(f'<ssd:Connector name="{n}" kind="{k}"><ssc:{t}/></ssd:Connector>' for n, k, t in connectors)
            + "</ssd:Connectors></ssd:Component>"
        )

    (tmp_path / "s.ssd").write_text(
        '<?xml version="1.0" encoding="UTF-8"?>\n<ssd:SystemStructureDescription '
        'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
        'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" version="1.0" name="s">'
        '<ssd:System name="s"><ssd:Elements>'
        + comp("i", "Integrator", ("x", "output", "Real"))
        + comp("g", "Gain", ("u", "input", "Real"))
        + comp("a", "Types", ("i_out", "output", "Integer"))
        + comp("b", "Types", ("i_in", "input", "Integer"))
        + "</ssd:Elements><ssd:Connections>"
        + conn("i.x", "g.u", '<ssc:LinearTransformation factor="2" offset="1"/>')
        + conn(
            "a.i_out",
            "b.i_in",
            '<ssc:IntegerMappingTransformation><ssc:MapEntry source="5" target="40"/>'
            '<ssc:MapEntry source="6" target="7"/></ssc:IntegerMappingTransformation>',
        )
        + '</ssd:Connections></ssd:System><ssd:DefaultExperiment startTime="0" stopTime="1"/>'
        "</ssd:SystemStructureDescription>\n"
    )
    proc = cosim_cli("info", tmp_path / "s.ssd")
    assert proc.returncode == 0, proc.stderr
    assert "  i.x -> g.u (Real)  [y = 2.0*x + 1.0]\n" in proc.stdout, proc.stdout
    assert "  a.i_out -> b.i_in (Integer)  [mapping 5 -> 40, 6 -> 7]\n" in proc.stdout, proc.stdout
