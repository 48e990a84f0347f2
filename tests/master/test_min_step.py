"""A variable step that cannot meet its tolerance is not silent. The loop
here genuinely cannot: the Sensor draws new noise at every step, so one step of H and two
steps of H/2 end at different measurements however small H gets, and the step sits at
min_step. It says so once (at_min_step="warn", the default, and goes on) or stops
(at_min_step="stop"); long runs show where they are (t, steps/s) on a terminal (issue 27 item 11)."""

import os
import pty
import re
import subprocess
import sys
import time
import warnings

import pytest
from fmpy.util import read_csv

import cosim
import cosim.simulation
from cosim import console
from cosim.ssp import save_ssp
from cstr_cosim.fmu_build.closed_loop import wiring

from support.cli_output import without_progress

TIGHT = dict(stop_time=0.05, variable_step=True, rtol=1e-3, atol=1e-3, min_step=1e-4)
PINNED = (
    r"variable step pinned at min_step = 0.0001: 100 steps in a row from t = \S+ to \S+ over the tolerance; "
    r"the error of (controller\.u|sensor\.w[12]_meas|reactor\.w[12]) dominates, \S+ times its tolerance"
)


def noisy_loop(fmus, std):
    system = wiring(
        {
            role: fmus[name]
            for role, name in (("reactor", "Reactor"), ("controller", "Controller"), ("sensor", "Sensor"))
        },
        "noisy",
        1.0,
        1e-3,
    )
    for c in system.components:
        if c.name == "sensor":
            c.parameters["noise_std"] = std
    return system


@pytest.mark.slow
def test_a_step_pinned_at_min_step_is_said_once_with_the_variable_and_the_run_goes_on(fmus):
    with pytest.warns(cosim.MinStepWarning) as said:
        res = cosim.simulate(noisy_loop(fmus, 1e-3), **TIGHT)
    pinned = [w for w in said if issubclass(w.category, cosim.MinStepWarning)]
    assert len(pinned) == 1, [str(w.message) for w in pinned]
    text = str(pinned[0].message)
    assert re.match(PINNED, text) and "going on" in text and "at_min_step='stop'" in text, text
    assert res.status == "complete" and res["time"][-1] == 0.05
    assert res.stats["steps"] == 500 and res.stats["over_tolerance_at_min_step"] >= 400
    assert res.settings["at_min_step"] == "warn"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the same loop without noise meets it
        quiet = cosim.simulate(noisy_loop(fmus, 0.0), **TIGHT)
    assert quiet.stats["steps"] < 50 and "over_tolerance_at_min_step" not in quiet.stats


def test_at_min_step_stop_stops_with_a_min_step_error_and_the_rows_so_far(fmus):
    with pytest.raises(cosim.MinStepError) as caught:
        cosim.simulate(noisy_loop(fmus, 1e-3), at_min_step="stop", **TIGHT)
    exc = caught.value
    assert isinstance(exc, cosim.CosimError)
    assert re.match(PINNED, str(exc)) and "stopped" in str(exc), str(exc)
    assert f"{exc.component}.{exc.variable}" in str(exc).split("the error of ")[1]
    assert abs(exc.time - 0.01) < 1e-12  # 100 steps of 1e-4
    assert len(exc.result.values) == 101 and exc.result.status == "incomplete"


def test_at_min_step_is_checked_by_name(fmus):
    with pytest.raises(cosim.SystemDescriptionError, match=r"at_min_step.*'warn', 'stop'"):
        cosim.simulate(noisy_loop(fmus, 1e-3), at_min_step="go", **TIGHT)


@pytest.mark.slow
def test_progress_comes_every_progress_steps_steps_with_the_steps(fmus, monkeypatch):
    monkeypatch.setattr(cosim.simulation, "PROGRESS_STEPS", 3)  # 1 % of this run is 5 steps
    calls = []
    with pytest.warns(cosim.MinStepWarning):
        cosim.simulate(noisy_loop(fmus, 1e-3), progress=lambda t, stop, steps: calls.append(steps), **TIGHT)
    gaps = [b - a for a, b in zip([0] + calls, calls)]
    assert calls[-1] == 500 and max(gaps) <= 3, gaps
    plain = []
    with pytest.warns(cosim.MinStepWarning):  # a progress(t, stop) without steps still works
        cosim.simulate(noisy_loop(fmus, 1e-3), progress=lambda t, stop: plain.append(t), **TIGHT)
    assert plain[-1] == 0.05


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True, cwd=cwd)


def _options():
    return ["--stop-time", "0.05", "--variable-step", "--rtol", "1e-3", "--atol", "1e-3", "--min-step", "1e-4"]


@pytest.fixture
def noisy_ssp(fmus, tmp_path):
    return save_ssp(noisy_loop(fmus, 1e-3), tmp_path / "Noisy.ssp")


@pytest.mark.slow
def test_cli_says_the_pinned_step_once_without_verbose_and_stops_with_at_min_step_stop(noisy_ssp, tmp_path):
    proc = _cli("simulate", str(noisy_ssp), *_options(), "--output-file", "out.csv", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = without_progress(proc.stderr)  # progress lines come only on a slow machine
    assert len(lines) == 1 and re.match("cosim: warning: " + PINNED, lines[0]), proc.stderr
    assert len(read_csv(tmp_path / "out.csv")) == 501
    proc = _cli("-q", "simulate", str(noisy_ssp), *_options(), cwd=tmp_path)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    proc = _cli(
        "simulate", str(noisy_ssp), *_options(), "--at-min-step", "stop", "--output-file", "stop.csv", cwd=tmp_path
    )
    assert proc.returncode == 1, proc.stderr
    lines = without_progress(proc.stderr)  # progress lines come only on a slow machine
    assert len(lines) == 1 and re.match("cosim: failed: " + PINNED, lines[0]) and "stopped" in lines[0], proc.stderr
    assert len(read_csv(tmp_path / "stop.incomplete.csv")) == 101 and not (tmp_path / "stop.csv").exists()
    proc = _cli("simulate", str(noisy_ssp), *_options(), "--at-min-step", "never", cwd=tmp_path)
    assert proc.returncode == 2 and "--at-min-step" in proc.stderr and "'warn', 'stop'" in proc.stderr


def _on_a_terminal(args, cwd):
    """``python -m cosim ARGS`` on a pseudo-terminal: its exit status and all it wrote."""
    pid, fd = pty.fork()
    if pid == 0:  # pragma: no cover - the child
        os.chdir(cwd)
        os.execv(sys.executable, [sys.executable, "-m", "cosim", *args])
    out = b""
    while True:
        try:
            chunk = os.read(fd, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
    os.close(fd)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status), out.decode()


@pytest.mark.slow
def test_on_a_terminal_the_bar_shows_t_and_steps_per_second_and_the_warning_once(noisy_ssp, tmp_path):
    code, out = _on_a_terminal(["-v", "simulate", str(noisy_ssp), *_options()], tmp_path)
    assert code == 0, out
    bars = [b.strip() for b in re.split(r"[\r\n]+", out) if "cosim [" in b]
    assert bars and all(
        re.fullmatch(r"cosim \[#*\s*\] +\d+%  t = \S+/0\.05(  [\d,.]+ steps/s)?(  ~\S+ \S+ left)?", b) for b in bars
    ), bars
    assert re.fullmatch(r"cosim \[#{25}\] 100%  t = 0\.05/0\.05  [\d,.]+ steps/s", bars[-1]), bars[-1]
    assert out.count("cosim: warning: variable step pinned") == 1, out
    code, out = _on_a_terminal(["-q", "simulate", str(noisy_ssp), *_options()], tmp_path)
    assert code == 0 and "cosim [" not in out and "warning" not in out, out


class _Terminal:
    def __init__(self):
        self.text = ""

    def write(self, s):
        self.text += s

    def flush(self):
        pass

    def isatty(self):
        return True


def test_the_bar_moves_while_the_percentage_stands_still(monkeypatch):
    tty = _Terminal()
    monkeypatch.setattr(sys, "stderr", tty)
    clock = [50.0]
    monkeypatch.setattr(time, "monotonic", lambda: clock[0])
    show = console.Progress("crawl")
    for i in range(21):  # 1/8 s and 125 steps per call, t stuck below 1 %
        show(i * 1e-5, 10.0, steps=125 * i)
        clock[0] += 0.125
    draws = tty.text.split("\r")[1:]
    assert len(draws) == 6, draws  # the first call, then every 0.5 s
    # 2e-4 of 10 in 2.5 s: 1.25e5 s (35 h) to go at that pace
    assert draws[-1].strip() == "crawl [                         ]   0%  t = 0.0002/10  1,000 steps/s  ~35 h left"
