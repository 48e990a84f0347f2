"""Lean imports, memory bounded by what is recorded (figures of speed are in the
bench, never here) (issue 13)."""

import subprocess
import sys

import numpy as np
import pytest
from fmpy.util import read_csv

import cosim
from cosim import Component, Connection, System

LEAN = """
import sys
import cosim, cstr_cosim.studies as S, cstr_cosim.study_tasks as T
heavy = [m for m in ("matplotlib", "scipy.integrate") if m in sys.modules]
study = S.load_study("mismatch")
tasks, files = T.prepare(study, sys.argv[1])
row = T.run_task(tasks[0], files)
heavy += [m + " (after a task)" for m in ("matplotlib", "scipy.integrate") if m in sys.modules]
print(row["status"], heavy)
"""


def test_import_and_a_sweep_task_load_neither_matplotlib_nor_scipy_integrate(fmus):
    proc = subprocess.run(
        [sys.executable, "-c", LEAN, str(fmus["Reactor"].parent)], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "ok []", proc.stdout


def test_streamed_csv_equals_the_result_and_fmpy_reads_it(fixture_fmus, tmp_path):
    system = System(
        [
            Component("integrator", fixture_fmus["Integrator"], {"x0": 1.0}),
            Component("gain", fixture_fmus["Gain"], {"k": -0.5}),
        ],
        [Connection("integrator.x", "gain.u"), Connection("gain.y", "integrator.u")],
        stop_time=10.0,
        step_size=1e-3,
    )
    out = tmp_path / "r.csv"
    res = cosim.simulate(system, output_file=out, output_interval=0.01)
    back = read_csv(out)
    assert len(back) == len(res) == 1001
    for name in res.columns:
        np.testing.assert_array_equal(back[name], res[name])
    assert [p.name for p in tmp_path.iterdir()] == ["r.csv"]  # no temporary left


def test_time_grid_is_t0_plus_k_h_without_a_list(fixture_fmus):
    system = System([Component("gain", fixture_fmus["Gain"])], stop_time=1.0, step_size=0.1)
    res = cosim.simulate(system, record=["gain.y"])
    assert list(res["time"]) == [0.1 * k for k in range(10)] + [1.0]


@pytest.mark.slow
def test_gauss_seidel_ring_converges_fast_and_right(fmus, tmp_path):
    """A ring of 8 feedthrough FMUs (y = 0.5*u1 + u2) driven by a smooth reference: Gauss-Seidel
    sweeps from a warm start need at most 5 per step, and y0 = r/(1 - 0.5^8) exactly."""
    from cstr_cosim.bench import ring_sweeps
    from cstr_cosim.fmu_build.build import BENCH_FMUS, build_spec
    from cstr_sfl import make_reference

    mix = build_spec(BENCH_FMUS["Mix"], tmp_path)
    per_step, most = ring_sweeps(fmus["Reactor"].parent, mix)  # the bench's ring: 1000 steps
    assert per_step <= 5.0 and most <= 6
    comps = [Component(f"m{i}", mix) for i in range(8)]
    comps.append(
        Component("reference", fmus["Reference"], {"kind": 2, "w2d_end": 1.0, "t_start": 0.0, "duration": 0.2})
    )
    conns = [Connection(f"m{i}.y", f"m{(i + 1) % 8}.u1") for i in range(8)] + [Connection("reference.w2d", "m0.u2")]
    res = cosim.simulate(System(comps, conns, stop_time=0.2, step_size=1e-3))
    ref = make_reference("smooth", r0=0.0, r1=1.0, t0=0.0, T=0.2)
    want = np.array([ref(t)[0] for t in res["time"]]) / (1 - 0.5**8)
    np.testing.assert_allclose(res["m0.y"], want, rtol=1e-11, atol=1e-14)
