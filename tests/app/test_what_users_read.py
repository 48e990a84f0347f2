"""What users read of ``cstr-cosim`` and ``python -m cosim``: --version, --quiet/--verbose,
global options before or after the command, progress lines when stderr is not a terminal,
output to a closed pipe, help texts, one-line errors with their exit status, and Ctrl-C at
any moment (one line, exit 130). The commands are run for real (subprocesses, or main([...])
in this process where a write failure is simulated)."""

import errno
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import pytest
from support.cli_output import without_progress

from cstr_cosim import cli as cstr_cli
from cosim import console

ROOT = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONUNBUFFERED="1")  # every print is a write: pipes break mid-output

TINY = """description = "tiny: case 1 for half a second"
[experiment]
stop_time = 0.5
step_size = 0.01
[plant]
w0 = [0.1, 0.1]
[controller]
k1 = -2.0
k2 = -3.0
"""


def cstr(*args, cwd=ROOT, timeout=300, **kw):
    return subprocess.run(
        [sys.executable, "-m", "cstr_cosim", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=ENV,
        **kw,
    )


def cosim(*args, cwd=ROOT, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "cosim", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=ENV,
    )


def one_line(stderr):
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    return lines[0]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """An artifacts folder with the FMUs and the SSP built (copy it: tests write into theirs)."""
    artifacts = tmp_path_factory.mktemp("built") / "artifacts"
    proc = cstr("--artifacts", artifacts, "build")
    assert proc.returncode == 0, proc.stderr
    return artifacts


@pytest.fixture
def work(built, tmp_path):
    """(tmp folder with tiny.toml, a fresh copy of the built artifacts)"""
    (tmp_path / "tiny.toml").write_text(TINY)
    artifacts = tmp_path / "artifacts"
    shutil.copytree(built, artifacts)
    return tmp_path, artifacts


# --- --version, help ------------------------------------------------------------------------


def test_version():
    want = metadata.version("cstr-cosim")
    proc = cstr("--version")
    assert proc.returncode == 0 and proc.stdout == f"cstr-cosim {want}\n", proc
    proc = cstr("run", "--version")  # global: also after the command
    assert proc.returncode == 0 and proc.stdout == f"cstr-cosim {want}\n", proc
    proc = cosim("--version")
    assert proc.returncode == 0 and proc.stdout == f"python -m cosim {want}\n", proc


def test_version_in_process_and_fallback(capsys, monkeypatch):
    assert cstr_cli.main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("cstr-cosim ")

    def missing(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, "version", missing)
    assert re.fullmatch(r"\d+\.\d+\.\d+\S* \(source tree, not installed\)", console.package_version("cosim"))


@pytest.mark.slow
def test_help_is_complete():
    proc = cstr("--help")
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "list them (and, later" not in out
    for words in (
        "build",
        "run",
        "list",
        "sweep",
        "bench",
        "--artifacts",
        "--quiet",
        "--verbose",
        "--version",
        "exit status",
        "130",
        "interrupted",
        "stdout",
        "stderr",
        "results/<case>.csv",
        "report.md",
        "bench/bench.json",
        "studies/<study>/",
    ):
        assert words in out, words
    for code in ("0", "1", "2", "130"):
        assert re.search(rf"^  {code} ", out, re.M), code
    for command, words in [
        ("run", "summary table"),
        ("build", "closed-loop SSP"),
        ("list", "studies"),
        ("sweep", "--workers"),
        ("bench", "--repeats"),
    ]:
        proc = cstr(command, "--help")
        assert proc.returncode == 0 and words in proc.stdout and "--artifacts" in proc.stdout, command
    proc = cosim("--help")
    assert proc.returncode == 0 and "exit status" in proc.stdout and "--quiet" in proc.stdout
    # both say what is true: every FMU set is FMI 2.0 and FMI 3.0 (not "FMI 2.0" alone)
    for text in (out, proc.stdout, (Path(__file__).parents[2] / "pyproject.toml").read_text()):
        assert "FMI 2.0 and FMI 3.0" in " ".join(text.split())


# --- global options anywhere, --quiet, --verbose ----------------------------------------------


@pytest.mark.slow
def test_global_options_before_or_after_the_command(work):
    tmp, artifacts = work
    other = tmp / "other"
    shutil.copytree(artifacts, other)
    after = cstr("run", "tiny.toml", "--artifacts", artifacts, "--quiet", cwd=tmp)
    before = cstr("--artifacts", other, "--quiet", "run", "tiny.toml", cwd=tmp)
    for proc, where in ((after, artifacts), (before, other)):
        assert proc.returncode == 0, proc.stderr
        assert (where / "results" / "tiny.csv").is_file()
        assert "running" not in proc.stdout and "tiny" in proc.stdout and proc.stderr == ""
    assert not (tmp / "artifacts" / "report.md").exists() or artifacts == tmp / "artifacts"
    assert after.stdout.replace(str(artifacts), "X") == before.stdout.replace(str(other), "X")
    # the command's own value wins over the top-level one
    third = tmp / "third"
    proc = cstr("--artifacts", tmp / "unused", "run", "tiny.toml", "--artifacts", third, "-q", cwd=tmp)
    assert proc.returncode == 0 and (third / "results" / "tiny.csv").is_file() and not (tmp / "unused").exists()


def test_quiet_and_verbose_exclude_each_other():
    for args in (["--quiet", "--verbose", "list"], ["--quiet", "list", "--verbose"], ["list", "-q", "-v"]):
        proc = cstr(*args)
        assert proc.returncode == 2, proc
        line = one_line(proc.stderr)
        assert line.startswith("cstr-cosim: error:") and "--quiet" in line and "--verbose" in line, line


@pytest.mark.slow
def test_run_output_default_quiet_verbose(work):
    tmp, artifacts = work
    plain = cstr("--artifacts", artifacts, "run", "tiny.toml", cwd=tmp)
    assert plain.returncode == 0, plain.stderr
    assert plain.stdout.startswith("running tiny: ") and plain.stderr == ""  # 0.5 s: no progress
    quiet = cstr("--artifacts", artifacts, "run", "tiny.toml", "-q", cwd=tmp)
    assert quiet.returncode == 0 and quiet.stderr == ""
    assert quiet.stdout == plain.stdout.split("\n", 1)[1]  # the same, less "running ..."
    verbose = cstr("--artifacts", artifacts, "run", "tiny.toml", "-v", cwd=tmp)
    assert verbose.returncode == 0 and verbose.stdout == plain.stdout
    lines = verbose.stderr.splitlines()
    assert lines == [f"tiny: t = {k * 0.05:.6g}/0.5 ({k * 10} %)" for k in range(1, 11)], verbose.stderr


@pytest.mark.slow
def test_quiet_build_is_one_line(tmp_path):
    proc = cstr("build", "--artifacts", tmp_path / "a", "-q")
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    assert len(proc.stdout.splitlines()) == 1 and proc.stdout.startswith("built 5 FMI 2.0 FMUs in "), proc.stdout
    assert "5 FMI 3.0 FMUs in " in proc.stdout and "3 closed-loop SSPs in " in proc.stdout, proc.stdout


# --- progress ---------------------------------------------------------------------------------


class Stream:
    def __init__(self, tty):
        self.tty, self.text = tty, ""

    def isatty(self):
        return self.tty

    def write(self, s):
        self.text += s

    def flush(self):
        pass


def test_progress_lines_every_10_percent_never_more_often(monkeypatch):
    stream = Stream(tty=False)
    monkeypatch.setattr(sys, "stderr", stream)
    show = console.Progress("setpoint", "runs", lines_after=0.0)
    for done in range(1, 401):
        show(done, 400)
    assert stream.text.splitlines() == [f"setpoint: {40 * k}/400 runs ({10 * k} %)" for k in range(1, 11)]
    stream.text = ""
    show = console.Progress("case1", "time", lines_after=0.0)
    for i in range(1, 10001):
        show(i * 1e-3, 10.0)
    assert stream.text.splitlines() == [f"case1: t = {k}/10 ({10 * k} %)" for k in range(1, 11)]
    stream.text = ""
    show = console.Progress("few", "runs", lines_after=0.0)
    for done in range(1, 4):
        show(done, 3)
    assert stream.text.splitlines() == ["few: 1/3 runs (33 %)", "few: 2/3 runs (66 %)", "few: 3/3 runs (100 %)"]


def test_progress_lines_come_every_minute_for_a_run_that_crawls(monkeypatch):
    """Issue 27 item 11: not on a terminal (a log, CI) a run that moves slower than 10 % a
    minute still gets a line every LINE_EVERY seconds, with its pace and the time left."""
    stream = Stream(tty=False)
    monkeypatch.setattr(sys, "stderr", stream)
    clock = [100.0]
    monkeypatch.setattr(time, "monotonic", lambda: clock[0])
    show = console.Progress("crawl")
    for i in range(0, 600):  # 1e-4 time units a second: 0.06 a minute of 10
        show(i * 1e-4, 10.0, steps=1000 * i)
        clock[0] += 1.0
    lines = stream.text.splitlines()
    assert len(lines) == 9, lines  # at 60, 120, ... 540 s after the first call
    assert lines[0] == "crawl: t = 0.006/10 (0 %)  1,000 steps/s  ~28 h left", lines[0]
    stream.text = ""
    show = console.Progress("fast", "runs", lines_after=0.0)
    for done in range(1, 11):  # 10 % a second: only the decile lines
        show(done, 10)
        clock[0] += 1.0
    assert stream.text.splitlines() == [f"fast: {k}/10 runs ({10 * k} %)" for k in range(1, 11)]


def test_progress_lines_wait_for_a_slow_run_and_the_bar_is_for_terminals(monkeypatch):
    stream = Stream(tty=False)
    monkeypatch.setattr(sys, "stderr", stream)
    clock = [100.0]
    monkeypatch.setattr(time, "monotonic", lambda: clock[0])
    show = console.Progress("slow", "runs")  # lines once 2 s have gone by
    for done in range(1, 11):
        show(done, 10)
        clock[0] += 0.5
    assert stream.text.splitlines() == [f"slow: {k}/10 runs ({10 * k} %)" for k in range(5, 11)]  # 2 s after the 1st
    tty = Stream(tty=True)
    monkeypatch.setattr(sys, "stderr", tty)
    show = console.Progress("case1")
    for i in range(0, 101):
        show(i / 10, 10)
    assert tty.text.count("\r") == 101 and tty.text.endswith("\n") and "\n" not in tty.text[:-1]
    assert tty.text.rstrip().endswith("] 100%  t = 10/10")


@pytest.mark.slow
def test_sweep_progress_lines_and_quiet(work):
    tmp, artifacts = work
    (tmp / "small.toml").write_text('description = "two runs"\nbase = "tiny.toml"\n[axes]\n"plant.Da1" = [1.0, 1.5]\n')
    proc = cstr("sweep", "small.toml", "--workers", "0", "--artifacts", artifacts, "-v", cwd=tmp)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == ["small: 1/2 runs (50 %)", "small: 2/2 runs (100 %)"], proc.stderr
    assert proc.stdout.startswith("sweep small: 2 runs on serial\n")
    quiet = cstr("sweep", "small.toml", "--workers", "0", "--artifacts", artifacts, "-q", cwd=tmp)
    assert quiet.returncode == 0 and quiet.stderr == ""
    assert quiet.stdout == proc.stdout.split("\n", 1)[1]


# --- a closed pipe ------------------------------------------------------------------------------


def _closed_stdout(argv, cwd=ROOT):
    """Run with stdout a pipe whose reading end is closed at once: every write fails (EPIPE)."""
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=cwd, env=ENV)
    p.stdout.close()
    err = p.stderr.read().decode()
    return p.wait(timeout=300), err


@pytest.mark.slow
def test_broken_pipe_list_and_help_end_quietly():
    for argv in (["-m", "cstr_cosim", "list"], ["-m", "cstr_cosim", "--help"], ["-m", "cosim", "--help"]):
        rc, err = _closed_stdout([sys.executable, *argv])
        assert rc == 0 and err == "", (argv, rc, err)
    proc = subprocess.run(
        f"'{sys.executable}' -m cstr_cosim list | head -1",
        shell=True,
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=ENV,
        timeout=300,
    )
    assert proc.stdout.startswith("cases") and proc.stderr == "", proc.stderr


@pytest.mark.slow
def test_broken_pipe_run_still_completes(work):
    tmp, artifacts = work
    rc, err = _closed_stdout(
        [sys.executable, "-m", "cstr_cosim", "--artifacts", str(artifacts), "run", "tiny.toml"], cwd=tmp
    )
    assert rc == 0 and err == "", err
    assert (artifacts / "results" / "tiny.json").is_file() and (artifacts / "report.md").is_file()
    ssp = artifacts / "ssp" / "CSTRClosedLoop.ssp"
    rc, err = _closed_stdout([sys.executable, "-m", "cosim", "info", str(ssp)])
    assert rc == 0 and err == "", err


# --- one-line errors ----------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("where", ["before", "after"])
def test_artifacts_naming_a_file_is_refused_before_any_work(tmp_path, where):
    afile = tmp_path / "afile"
    afile.write_text("not a folder\n")
    args = ["--artifacts", afile, "run", "case1"] if where == "before" else ["run", "case1", "--artifacts", afile]
    proc = cstr(*args, cwd=tmp_path, timeout=120)  # refused before any work: no build, no run
    assert proc.returncode == 2, proc.stderr
    line = one_line(proc.stderr)
    assert line.startswith("cstr-cosim: error: --artifacts ") and str(afile) in line and "file" in line
    assert proc.stdout == "" and afile.read_text() == "not a folder\n"
    proc = cstr("build", "--artifacts", afile / "sub", cwd=tmp_path)  # a folder under a file
    assert proc.returncode == 2 and str(afile) in one_line(proc.stderr)


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_artifacts_folder(work):
    tmp, artifacts = work
    ro = tmp / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        proc = cstr("run", "tiny.toml", "--artifacts", ro, cwd=tmp)
    finally:
        ro.chmod(0o755)
    assert proc.returncode == 1, proc.stderr
    line = one_line(proc.stderr)
    assert line.startswith(f"cstr-cosim: failed: cannot write {ro}") and "Permission denied" in line


@pytest.mark.slow
def test_a_file_that_cannot_be_written_is_one_line_exit_1(work):
    """As root too: report.md is a folder, so the report cannot replace it."""
    tmp, artifacts = work
    (artifacts / "report.md").mkdir()
    proc = cstr("run", "tiny.toml", "--artifacts", artifacts, cwd=tmp)
    assert proc.returncode == 1, proc.stderr
    line = one_line(proc.stderr)
    assert line.startswith(f"cstr-cosim: failed: cannot write {artifacts / 'report.md'}: "), line
    assert (artifacts / "results" / "tiny.csv").is_file()  # the case itself is complete


@pytest.mark.slow
@pytest.mark.parametrize("named", [True, False])
def test_full_disk_is_one_line_exit_1(work, monkeypatch, capsys, named):
    tmp, artifacts = work
    import cosim.files

    def full(path, data):
        if named:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(cosim.files, "atomic_write_bytes", full)
    rc = cstr_cli.main(["--artifacts", str(artifacts), "-q", "run", str(tmp / "tiny.toml")])
    out, err = capsys.readouterr()
    assert rc == 1, err
    line = one_line(err)
    assert line.startswith(f"cstr-cosim: failed: cannot write {artifacts}") and "No space left on device" in line
    if named:
        assert re.search(r"cannot write \S+/results/tiny\.\w+: ", line) and "staging" not in line, line


def test_non_utf8_case_file(tmp_path, monkeypatch, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"\xff\xfe")
    proc = cstr("run", bad, "--artifacts", tmp_path / "a", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    line = one_line(proc.stderr)
    assert line.startswith("cstr-cosim: error: ") and str(bad) in line and "UTF-8" in line
    assert not (tmp_path / "a").exists()
    # the application's other readers name the file themselves (issue 28 item 4: no walk of
    # the traceback's locals); a reader that lets a bare UnicodeDecodeError through is one line too
    import cstr_cosim.cases
    from cstr_cosim.text_files import read_text

    monkeypatch.setattr(cstr_cosim.cases, "load_case", lambda name: read_text(name))
    assert cstr_cli.main(["--artifacts", str(tmp_path / "a"), "run", str(bad)]) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"cstr-cosim: error: {bad}: is not UTF-8 text (invalid start byte at byte 0)"), line
    monkeypatch.setattr(cstr_cosim.cases, "load_case", lambda name: Path(name).read_bytes().decode())
    assert cstr_cli.main(["--artifacts", str(tmp_path / "a"), "run", str(bad)]) == 2
    line = one_line(capsys.readouterr().err)
    assert line == "cstr-cosim: error: an input file: is not UTF-8 text (invalid start byte at byte 0)", line


def test_a_partial_table_that_is_not_utf8_is_named(tmp_path):
    """A sweep's partial table is read by the application's own reader, which names it."""
    from cstr_cosim.text_files import NotUtf8Error, read_text

    bad = tmp_path / "results.partial.csv"
    bad.write_bytes(b"run,status\n" + b"0,ok\n" * 4000 + b"1,ok\xff\n")  # beyond a read's first chunk
    with pytest.raises(
        NotUtf8Error, match=rf"^{re.escape(str(bad))}: is not UTF-8 text \(invalid start byte at byte 20015\)$"
    ):
        read_text(bad, newline="")
    bad.write_bytes(b'run,error\n0,"a\r\nb"\n')  # read as the csv module needs it: untranslated
    assert read_text(bad, newline="") == 'run,error\n0,"a\r\nb"\n'
    assert read_text(bad) == 'run,error\n0,"a\nb"\n' == bad.read_text()


def test_unexpected_error_is_one_line_and_verbose_shows_the_traceback(monkeypatch, capsys):
    import cstr_cosim.cases

    def boom():
        raise RuntimeError("a bug")

    monkeypatch.setattr(cstr_cosim.cases, "list_cases", boom)
    assert cstr_cli.main(["list"]) == 1
    line = one_line(capsys.readouterr().err)
    assert line == "cstr-cosim: failed: unexpected RuntimeError: a bug (--verbose shows the traceback)"
    assert cstr_cli.main(["list", "--verbose"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().splitlines()[-1] == "cstr-cosim: failed: unexpected RuntimeError: a bug"


@pytest.mark.slow
@pytest.mark.parametrize(
    "args,words",
    [
        (["bench", "--repeats", "0"], "--repeats"),
        (["bench", "--sweep-runs", "0"], "--sweep-runs"),
        (["bench", "--memory-steps", "10"], "--memory-steps"),
        (["sweep", "setpoint", "--workers", "-1"], "below 0"),
        (["run", "nosuchcase"], "nosuchcase"),
        (["run", "case1", "--fmi", "4"], "--fmi: invalid choice: 4 (choose from 2, 3)"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_usage_errors_are_one_line_exit_2(tmp_path, capsys, args, words):
    assert cstr_cli.main(["--artifacts", str(tmp_path / "a"), *args]) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith("cstr-cosim: error: ") and words in line, line
    assert not (tmp_path / "a").exists()


def test_cosim_write_failure_is_one_line(built, tmp_path):
    ssp = built / "ssp" / "CSTRClosedLoop.ssp"
    (tmp_path / "afile").write_text("")
    out = tmp_path / "afile" / "r.csv"
    proc = cosim("simulate", ssp, "--stop-time", "0.1", "--output-file", out)
    assert proc.returncode == 2, proc.stderr  # issue 19 item 10: refused before the run
    line = one_line(proc.stderr)
    assert line == f"cosim: error: --output-file {out}: {tmp_path / 'afile'} is not a folder", line
    assert proc.stdout == ""


@pytest.mark.slow
def test_cosim_global_options_anywhere(built, tmp_path):
    ssp = built / "ssp" / "CSTRClosedLoop.ssp"
    a = cosim("-q", "simulate", ssp, "--stop-time", "0.1")
    b = cosim("simulate", ssp, "--stop-time", "0.1", "--quiet")
    assert a.returncode == b.returncode == 0 and a.stdout == b.stdout and a.stdout.startswith("complete")
    v = cosim("simulate", ssp, "--stop-time", "1", "--step-size", "0.01", "-v")
    assert v.returncode == 0, v.stderr
    assert [line for line in v.stderr.splitlines() if line.startswith("cosim: t = ")] == [
        f"cosim: t = {k / 10:.6g}/1 ({10 * k} %)" for k in range(1, 11)
    ], v.stderr


# --- Ctrl-C at any moment ----------------------------------------------------------------------


def _startup(module):
    """Seconds until the interpreter has imported ``module`` (the part before main runs, where
    a Ctrl-C is the interpreter's, not the program's)."""
    best = []
    for _ in range(2):
        start = time.monotonic()
        subprocess.run([sys.executable, "-c", f"import {module}"], env=ENV, check=True)
        best.append(time.monotonic() - start)
    return max(best) * 1.3


# where the interpreter's own start-up ends and our code begins: a KeyboardInterrupt whose
# traceback has no frame in these files came before any of our code ran
OUR_CODE = ("/console.py", "/cli.py", "/runner.py", "/outputs.py")  # checkout or site-packages


def _interpreter_window(err):
    return "Traceback" in err and "KeyboardInterrupt" in err and not any(f in err for f in OUR_CODE)


@pytest.mark.slow
@pytest.mark.parametrize(
    "module,args",
    [
        ("cstr_cosim", ["run", "tiny.toml"]),
        ("cstr_cosim", ["list"]),
        ("cosim", ["info", "SSP"]),
    ],
)
def test_ctrl_c_early_is_one_line_exit_130(work, module, args):
    tmp, artifacts = work
    ssp = artifacts / "ssp" / "CSTRClosedLoop.ssp"
    argv = [sys.executable, "-m", module, *[str(ssp) if a == "SSP" else a for a in args]]
    if module == "cstr_cosim":
        argv[3:3] = ["--artifacts", str(artifacts)]
    base = _startup(f"{module}.cli")
    for delay in (0.0, 0.02, 0.05, 0.08, 0.11, 0.15, 0.25):
        for attempt in range(20):
            p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp, env=ENV)
            time.sleep(base + delay)
            p.send_signal(signal.SIGINT)
            out, err = p.communicate(timeout=120)
            if not _interpreter_window(err):
                break
            base += 0.02  # a slow start (a loaded machine): Python was still starting up
        assert "Traceback" not in err, (delay, err)
        # -SIGINT: the signal came during the interpreter's last step, after Python had
        # restored the default action (the shell shows 130 too); nothing may be printed then
        assert p.returncode in (130, 0) or (p.returncode == -signal.SIGINT and not err.strip()), (
            delay,
            p.returncode,
            err,
        )
        if p.returncode == 130:
            assert len(without_progress(err)) == 1 and "interrupted" in err, (delay, err)
