"""The measurement behind cosim.settings.VARIABLE_RTOL / VARIABLE_ATOL (issue 28 item 1): the
Reference FMUs (FMI 2.0 and 3.0: Dahlquist, VanDerPol, BouncingBall) run as co-simulation with
the variable-step algorithm at candidate tolerances (rtol = atol = tol, min_step the FMU's step
as the defaults take it), against the closed form (Dahlquist: x = exp(-t)) or the FMU's own
reference CSV (the fixed-step result at its DefaultExperiment step, interpolated); and Dahlquist
as a co-simulation of two FMUs, the test fixtures Integrator (x += h*u over a step) and Gain
(u = -x), against x = exp(-t), at h = 0.1 and 0.01, with min_step the step (as the defaults take
it) and free (1e-9 of the run). Prints one line per run: accepted steps, rejected steps, the
largest error over the rows, the steps accepted at min_step over the tolerance (pinned).

    python tests/support/variable_step_defaults.py [FOLDER]
    (default: $CSTR_SHARED_DIR/fmus, or ../shared/fmus beside the checkout)
"""

import csv
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

import cosim

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/: conftest, support

TOLERANCES = (0.03, 1e-2, 3e-3, 1e-3, 1e-4)
MODELS = {"Dahlquist": ("x",), "VanDerPol": ("x0", "x1"), "BouncingBall": ("h",)}


def reference(folder, model):
    """``(time, {name: values})`` of the model's reference CSV (the columns of MODELS)."""
    with open(folder / f"{model}_out.csv", newline="") as f:
        rows = list(csv.reader(f))
    head = rows[0]
    column = {n: np.array([float(r[head.index(n)]) for r in rows[1:]]) for n in ("time",) + MODELS[model]}
    return column.pop("time"), column


def error(res, model, ref):
    t = res["time"]
    if model == "Dahlquist":
        return float(np.max(np.abs(res["x"] - np.exp(-t))))
    rt, cols = ref
    return float(max(np.max(np.abs(res[n] - np.interp(t, rt, cols[n]))) for n in MODELS[model]))


def measure(fmu, model, tol):
    system = cosim.load_system(fmu)
    h = system.single.step_size(system.start_time, system.single.stop_time(system.start_time))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cosim.MinStepWarning)
        res = cosim.simulate(system, algorithm=cosim.VariableStep(rtol=tol, atol=tol, min_step=h))
    return res


def loop_fmus(dest):
    """The fixture FMUs Integrator and Gain, built into ``dest`` (as tests/conftest.py builds them)."""
    from conftest import FIXTURES
    from cstr_cosim.fmu_build.build import FmuSpec, build_spec

    return {
        name: build_spec(
            FmuSpec(
                name,
                f"cosim_fixture_{name.lower()}_slave.py",
                f"cosim_fixture_{name.lower()}_lib",
                source_dir=FIXTURES,
                equations=f"<p>test fixture {name}</p>",
            ),
            dest,
        )
        for name in ("Integrator", "Gain")
    }


def coupled(fmus):
    """Dahlquist x' = -x as a loop of two FMUs, against exp(-t)."""
    from cosim import Component, Connection, System

    for h in (0.1, 0.01):
        system = System(
            [Component("integrator", fmus["Integrator"], {"x0": 1.0}), Component("gain", fmus["Gain"], {"k": -1.0})],
            [Connection("integrator.x", "gain.u"), Connection("gain.y", "integrator.u")],
            stop_time=10.0,
            step_size=h,
        )
        fixed = cosim.simulate(system)
        print(
            f"Integrator + Gain loop, h = {h}: fixed step {len(fixed.values) - 1} steps, error "
            f"{np.max(np.abs(fixed['integrator.x'] - np.exp(-fixed['time']))):.3g}"
        )
        for tol in TOLERANCES:
            for lo in (h, None):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", cosim.MinStepWarning)
                    res = cosim.simulate(system, algorithm=cosim.VariableStep(rtol=tol, atol=tol, min_step=lo))
                err = np.max(np.abs(res["integrator.x"] - np.exp(-res["time"])))
                print(
                    f"  tol {tol:g}, min_step {res.settings['min_step']:.3g}: {res.stats['steps']} steps, "
                    f"{res.stats['rejected']} rejected, error {err:.3g}, pinned "
                    f"{res.stats.get('over_tolerance_at_min_step', 0)}"
                )


def main(argv):
    from support.host_venvs import shared_dir

    root = Path(argv[0]) if argv else shared_dir() / "fmus"
    for version in ("reference-fmi2", "reference-fmi3"):
        folder = root / version
        for model in MODELS:
            ref = reference(folder, model)
            fixed = cosim.simulate(folder / f"{model}.fmu")
            print(
                f"{version} {model}: fixed step {len(fixed.values) - 1} steps, error "
                f"{error(fixed.values, model, ref):.3g}"
            )
            for tol in TOLERANCES:
                res = measure(folder / f"{model}.fmu", model, tol)
                print(
                    f"  tol {tol:g}: {res.stats['steps']} steps, {res.stats['rejected']} rejected, "
                    f"error {error(res.values, model, ref):.3g}"
                )
    with tempfile.TemporaryDirectory() as dest:
        coupled(loop_fmus(Path(dest)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
