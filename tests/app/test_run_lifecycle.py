"""``cstr-cosim run`` never hangs on a case that blows up (its
helper's reference computation is stopped, and bounded itself), and no helper process
outlives the command, not even ``kill -9`` of it at any moment. The time limits here are
the tests' own bounds against a hang (minutes), never a measurement (issue 20, items 1 and 2)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cstr_sfl import references as R
from cstr_sfl.errors import EscapeError
from cstr_sfl.parameters import ControllerParameters, PlantParameters
from cstr_sfl.dop853 import integrate_dense
from cstr_sfl.rk45 import IntegrationError
from support.processes import children, wait_gone

ROOT = Path(__file__).resolve().parents[2]

# the issue's case: the linear law far from its design point; the loop escapes at t ~ 8.49
BLOWS_UP = """description = "linear law far from its design point"
[experiment]
stop_time = 15.0
step_size = 0.005
[plant]
w0 = [0.1, 0.1]
[controller]
law = "linear"
k1 = -2.0
k2 = -3.0
[reference]
w2d = 3.0
"""


def cli(artifacts, *args, **kw):
    return [sys.executable, "-m", "cstr_cosim", "--artifacts", str(artifacts), *args]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    art = tmp_path_factory.mktemp("lifecycle") / "artifacts"
    subprocess.run(cli(art, "build"), check=True, capture_output=True, timeout=600, cwd=ROOT)
    return art


# -- the references are bounded ------------------------------------------------------------
def test_integrate_dense_ends_an_escaping_state_naming_time_and_state():
    with pytest.raises(IntegrationError, match=r"state blew up at t = (0\.99|1\.0000).*\|y\| > 1e\+12"):
        integrate_dense(lambda t, y: (y[0] * y[0],), 0.0, (1.0,), [0.5, 2.0], 1e-10, 1e-12)
    with pytest.raises(IntegrationError, match="more than 50 steps before t = 1.0"):
        integrate_dense(lambda t, y: (-1e6 * y[0],), 0.0, (1.0,), [1.0], 1e-10, 1e-12, max_steps=50)


@pytest.mark.parametrize("law", ["linear", "paper"])
def test_both_references_end_an_escaping_state_with_a_clear_reason(law):
    """w2' = -Da2 w2^2 from w2 = -1000 escapes within 1e-3: both references stop there
    (before this fix the sampled one needed ever more substeps and never came back)."""
    plant = PlantParameters(1.0, 1.0)
    ctrl = ControllerParameters(plant, -2.0, -3.0)
    with pytest.raises(EscapeError, match=r"the sampled-data reference \(\w+ law\) ended .*blew up"):
        R.sampled(plant, ctrl, (0.0, -1e3), 0.0, 1.0, 0.01, law=law)
    if law == "linear":
        with pytest.raises(EscapeError, match=r"the continuous reference \(linear law\) ended: state blew up"):
            R.continuous(plant, ctrl, (0.0, -1e3), np.linspace(0.0, 1.0, 101), law=law)


@pytest.mark.slow
def test_the_sampled_reference_of_the_issue_case_ends_where_the_co_simulation_does(tmp_path):
    from cstr_cosim.cases import load_case

    (tmp_path / "blow.toml").write_text(BLOWS_UP)
    case = load_case(tmp_path / "blow.toml")
    pp, cp = case.plant_parameters(), case.controller_parameters()
    with pytest.raises(EscapeError, match=r"in the step from t = 8\.49: the state blew up"):
        R.sampled(pp, cp, case.plant["w0"], 0.0, 15.0, 0.005, case.reference_trajectory(), law="linear")


@pytest.mark.slow
# -- item 1: a case that blows up ends the command -----------------------------------------
def test_run_exits_1_when_a_case_blows_up_and_leaves_no_process(built, tmp_path):
    (tmp_path / "blow.toml").write_text(BLOWS_UP)
    marker = str(built)
    proc = subprocess.run(
        cli(built, "run", "case2", str(tmp_path / "blow.toml")),
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )  # hung for good before the fix
    assert proc.returncode == 1, proc.stderr
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "state blew up" in err[0] and "Traceback" not in proc.stderr, proc.stderr
    results = built / "results"
    assert (results / "blow.incomplete.csv").is_file()
    # the case finished before the failing one keeps its complete set, figures included
    assert {p.name for p in results.glob("case2*")} == {"case2.csv", "case2.json"}
    assert {p.name for p in (built / "figures").glob("case2_*")} == {"case2_states.png", "case2_input.png"}
    assert not list(built.glob(".*.staging.*"))
    assert wait_gone(marker, 30.0) == []


STUCK_REFERENCE = """
import sys, time
from cstr_cosim import runner
from cstr_cosim.cases import load_case
def stuck(case, run_name, law=None):      # a reference that never ends (in the helper)
    time.sleep(3600)
runner.case_references = stuck
try:
    runner.run_cases([load_case(sys.argv[1])], sys.argv[2], log=lambda *a: None)
except Exception as exc:
    print(type(exc).__name__, exc)
    sys.exit(1)
"""


@pytest.mark.slow
def test_a_failed_case_stops_its_reference_instead_of_waiting_for_it(built, tmp_path):
    """Whatever the reference does, the failed case does not wait for it (before the fix the
    command waited in pool.shutdown for the background reference of the failed case)."""
    (tmp_path / "blow.toml").write_text(BLOWS_UP)
    proc = subprocess.run(
        [sys.executable, "-c", STUCK_REFERENCE, str(tmp_path / "blow.toml"), str(built)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert proc.returncode == 1 and proc.stdout.startswith("CosimError") and "blew up" in proc.stdout, (
        proc.stdout,
        proc.stderr,
    )
    assert wait_gone(str(tmp_path / "blow.toml"), 30.0) == []


# -- item 2: kill -9 at any moment ---------------------------------------------------------
def _kill_at(built, moment):
    """Start ``run case1 case2``, ``kill -9`` it at ``moment``; returns the helper's pid."""
    p = subprocess.Popen(
        cli(built, "-v", "run", "case1", "case2"),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=built.parent,
    )
    try:
        helper = None
        end = time.monotonic() + 120
        while helper is None and time.monotonic() < end and p.poll() is None:
            kids = children(p.pid)
            helper = kids[0] if kids else None
            time.sleep(0.005)
        assert helper is not None, "the helper never started"
        if moment != "helper started":
            seen = []
            for line in p.stdout:
                seen.append(line)
                if line.startswith(moment):
                    break
            else:
                pytest.fail(f"no line {moment!r} in {seen}")
        assert p.poll() is None, "the run ended before the kill"
        os.kill(p.pid, signal.SIGKILL)
        p.wait(60)
    finally:
        if p.poll() is None:
            p.kill()
        p.stdout.close()
    return helper


@pytest.mark.slow
@pytest.mark.parametrize("moment", ["helper started", "running case1", "running case2"])
def test_kill_9_of_run_leaves_no_helper_process(built, moment):
    helper = _kill_at(built, moment)
    left = wait_gone(str(built), 60.0)
    for pid in left:  # never left running after the test, whatever it says
        os.kill(pid, signal.SIGKILL)
    assert left == [], f"{len(left)} process(es) outlived kill -9 at {moment!r} (the helper was {helper})"


def _where(tag):
    return tag, os.getpid()


def test_shared_work_is_done_here_unless_the_helper_was_handed_it():
    """The helper is handed one job at a time, the one added last first; take() computes here
    what it has not been handed, wait() leaves it to the helper, and when the helper is gone
    wait() computes here too."""
    from cstr_cosim import helper_pool

    pool = helper_pool.start(1)
    work = helper_pool.SharedWork(pool)
    try:
        jobs = [work.add(_where, n) for n in range(6)]
        last = work.wait(jobs[-1])  # handed first: the helper's
        assert last == (5, last[1]) and last[1] != os.getpid()
        first = work.take(jobs[0])  # the helper takes from the end: still here
        assert first == (0, os.getpid())
        results = [work.take(j) for j in jobs[1:-1]]
        assert [r[0] for r in results] == [1, 2, 3, 4]
        assert work.pending() == 0
    finally:
        work.close()
        helper_pool.stop(pool)
    gone = work.add(_where, "after")  # closed: nothing is handed any more
    assert work.wait(gone) == ("after", os.getpid())
