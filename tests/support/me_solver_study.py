"""Which solver integrates a Model Exchange FMU's ODE, at which default tolerances (issue 29).

For the Reference FMUs Dahlquist and VanDerPol (FMI 2.0 and 3.0, as ME), the FMU's ODE
(fmi2GetDerivatives / fmi3GetContinuousStateDerivatives through fmpy's FMU2Model / FMU3Model)
is integrated by SUNDIALS CVODE as fmpy bundles it (``fmpy.sundials``: BDF, dense Newton) and by
scipy's ``solve_ivp`` (LSODA, BDF, Radau, DOP853) at a few rtol/atol, and compared with the
exact answer at the points of the output grid (the DefaultExperiment's stepSize):

* Dahlquist: x = exp(-k t), k the FMU's parameter (start 1);
* VanDerPol: x0' = x1, x1' = mu (1 - x0^2) x1 - x0 (mu = 1, x(0) = (2, 0), the equations of
  the FMU's documentation), solved by ``solve_ivp`` Radau at rtol = atol = 1e-12 in Python.

Printed: the maximum absolute error over the grid and all states, the wall time of the
integration (best of three) and, for comparison, ``fmpy.simulate_fmu(fmi_type="ModelExchange")``
at its defaults. Run::

    CSTR_SHARED_DIR=/work/shared python -m tests.support.me_solver_study
"""

import math
import os
import shutil
import time
from ctypes import POINTER, c_double
from pathlib import Path

import fmpy
import numpy as np
from fmpy.fmi2 import FMU2Model
from fmpy.fmi3 import FMU3Model
from scipy.integrate import solve_ivp

CASES = ("Dahlquist", "VanDerPol")
SCIPY = ("LSODA", "BDF", "Radau", "DOP853")
TOLERANCES = ((1e-6, 1e-8), (1e-8, 1e-10), (1e-10, 1e-12))


def reference_fmu(version, name):
    shared = Path(os.environ.get("CSTR_SHARED_DIR", "/work/shared"))
    return shared / "fmus" / f"reference-fmi{version}" / f"{name}.fmu"


def vdp(t, x, mu=1.0):
    return [x[1], mu * (1.0 - x[0] ** 2) * x[1] - x[0]]


def exact(name, grid):
    """The exact answer on the grid: rows of the states."""
    if name == "Dahlquist":
        return np.exp(-grid)[:, None]
    sol = solve_ivp(vdp, (grid[0], grid[-1]), [2.0, 0.0], method="Radau", rtol=1e-12, atol=1e-12, t_eval=grid)
    return sol.y.T


class Ode:
    """An ME FMU's ODE through fmpy's low-level classes: initialized, in continuous-time mode."""

    def __init__(self, path):
        self.md = fmpy.read_model_description(path)
        self.dir = fmpy.extract(path)
        self.v3 = self.md.fmiVersion.startswith("3")
        cls = FMU3Model if self.v3 else FMU2Model
        self.fmu = cls(
            guid=self.md.guid,
            unzipDirectory=self.dir,
            modelIdentifier=self.md.modelExchange.modelIdentifier,
            instanceName="study",
        )
        self.nx = self.md.numberOfContinuousStates
        self.x = np.zeros(self.nx)
        self.dx = np.zeros(self.nx)
        self.px = self.x.ctypes.data_as(POINTER(c_double))
        self.pdx = self.dx.ctypes.data_as(POINTER(c_double))
        self.get_dx = self.fmu.getContinuousStateDerivatives if self.v3 else self.fmu.getDerivatives

    def start(self, t0, t1):
        fmu = self.fmu
        fmu.instantiate()
        if self.v3:
            fmu.enterInitializationMode(startTime=t0, stopTime=t1)
            fmu.exitInitializationMode()
            fmu.updateDiscreteStates()
        else:
            fmu.setupExperiment(startTime=t0, stopTime=t1)
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            fmu.newDiscreteStates()
        fmu.enterContinuousTimeMode()
        fmu.getContinuousStates(self.px, self.nx)
        return self.x.copy()

    def rhs(self, t, x):
        self.x[:] = x
        self.fmu.setTime(t)
        self.fmu.setContinuousStates(self.px, self.nx)
        self.get_dx(self.pdx, self.nx)
        return self.dx.copy()

    def stop(self):
        self.fmu.terminate()
        free = self.fmu.fmi3FreeInstance if self.v3 else self.fmu.fmi2FreeInstance
        free(self.fmu.component)  # not fmpy's freeInstance: it unloads the library too

    def close(self):
        self.fmu.freeLibrary()
        shutil.rmtree(self.dir, ignore_errors=True)


def run_scipy(ode, grid, method, rtol, atol):
    x0 = ode.start(grid[0], grid[-1])
    sol = solve_ivp(ode.rhs, (grid[0], grid[-1]), x0, method=method, rtol=rtol, atol=atol, t_eval=grid)
    ode.stop()
    return sol.y.T


def run_cvode(ode, grid, rtol, atol):
    """CVODE (BDF, dense Newton) as fmpy.sundials builds it, with atol set after construction,
    max step the span / 50 as fmpy's, the output grid reached by CV_NORMAL."""
    from fmpy.sundials import CVodeSolver, CVodeSVtolerances

    ode.start(grid[0], grid[-1])
    fmu = ode.fmu
    solver = CVodeSolver(
        nx=ode.nx,
        nz=0,
        get_x=fmu.getContinuousStates,
        set_x=fmu.setContinuousStates,
        get_dx=ode.get_dx,
        get_z=None,
        get_nominals=fmu.getNominalsOfContinuousStates,
        set_time=fmu.setTime,
        input=None,
        startTime=grid[0],
        maxStep=(grid[-1] - grid[0]) / 50.0,
        relativeTolerance=rtol,
    )
    solver.npabstol[:] = atol
    CVodeSVtolerances(solver.cvode_mem, rtol, solver.abstol)
    rows = [ode.x.copy()]
    t = grid[0]
    for t_next in grid[1:]:
        _, _, t = solver.step(t, t_next)
        fmu.getContinuousStates(ode.px, ode.nx)
        rows.append(ode.x.copy())
    del solver
    ode.stop()
    return np.array(rows)


def run_fmpy(path, names):
    result = fmpy.simulate_fmu(str(path), fmi_type="ModelExchange")
    return result["time"], np.column_stack([result[n] for n in names])


def timed(fn, *args):
    best, out = math.inf, None
    for _ in range(3):
        t = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t)
    return out, best


def study_case(version, name):
    path = reference_fmu(version, name)
    ode = Ode(path)
    ex = ode.md.defaultExperiment
    t0, t1, h = float(ex.startTime), float(ex.stopTime), float(ex.stepSize)
    grid = np.linspace(t0, t1, int(round((t1 - t0) / h)) + 1)
    names = [v.name for v in ode.md.modelVariables if v.causality == "output"]
    ref = exact(name, grid)
    lines = []
    (ft, fx), dt = timed(run_fmpy, path, names)
    lines.append(("fmpy.simulate_fmu ME defaults", np.max(np.abs(fx - exact(name, np.asarray(ft)))), dt))
    for rtol, atol in TOLERANCES:
        out, dt = timed(run_cvode, ode, grid, rtol, atol)
        lines.append((f"CVODE rtol {rtol:.0e} atol {atol:.0e}", np.max(np.abs(out - ref)), dt))
        for method in SCIPY:
            out, dt = timed(run_scipy, ode, grid, method, rtol, atol)
            lines.append((f"{method} rtol {rtol:.0e} atol {atol:.0e}", np.max(np.abs(out - ref)), dt))
    ode.close()
    return lines


def main():
    for version in ("2", "3"):
        for name in CASES:
            print(f"== FMI {version}.0 {name} (ME)")
            for label, err, dt in study_case(version, name):
                print(f"  {label:40s} max error {err:9.2e}  time {dt * 1e3:8.1f} ms")


if __name__ == "__main__":
    main()
