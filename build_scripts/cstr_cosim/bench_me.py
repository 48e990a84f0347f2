"""The bench's Model Exchange row: the master's ME run (:mod:`cosim.model_exchange`, CVODE at its
defaults) of a plain-C van der Pol FMU (``native/vanderpol_me.c``, package data, compiled here
with the system C compiler) against ``fmpy.simulate_fmu(fmi_type="ModelExchange")`` on the same
FMU and the same output grid, interleaved, and both runs' error against a Radau run at 1e-12."""

import statistics
import time
import zipfile
from pathlib import Path

STOP_TIME, INTERVAL = 20.0, 0.02  # fmpy's own grid for this run (auto_interval: 1001 points)
MODEL_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="VanDerPolME" guid="{b3f0c1d2-4e5f-4a6b-9c7d-8e9f0a1b2c3d}"
  description="van der Pol oscillator (cstr-cosim bench, plain C, Model Exchange only)"
  generationTool="cstr-cosim bench" variableNamingConvention="flat" numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="VanDerPolME" completedIntegratorStepNotNeeded="true"/>
  <DefaultExperiment startTime="0" stopTime="20" stepSize="0.02"/>
  <ModelVariables>
    <ScalarVariable name="x0" valueReference="0" causality="output" variability="continuous" initial="exact">
      <Real start="2"/></ScalarVariable>
    <ScalarVariable name="der(x0)" valueReference="1" causality="local" variability="continuous">
      <Real derivative="1"/></ScalarVariable>
    <ScalarVariable name="x1" valueReference="2" causality="output" variability="continuous" initial="exact">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="der(x1)" valueReference="3" causality="local" variability="continuous">
      <Real derivative="3"/></ScalarVariable>
    <ScalarVariable name="mu" valueReference="4" causality="parameter" variability="fixed" initial="exact">
      <Real start="1"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="1" dependencies=""/><Unknown index="3" dependencies=""/></Outputs>
    <Derivatives><Unknown index="2" dependencies="3"/><Unknown index="4" dependencies="1 3"/></Derivatives>
  </ModelStructure>
</fmiModelDescription>
"""


def build_me_fmu(dest):
    """``VanDerPolME.fmu`` in ``dest``; None without a C compiler."""
    import shutil
    import subprocess
    from importlib import resources

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    src, so = dest / "vanderpol_me.c", dest / "VanDerPolME.so"
    src.write_bytes((resources.files(__package__) / "native" / "vanderpol_me.c").read_bytes())
    subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(so), str(src)], check=True, capture_output=True)
    fmu = dest / "VanDerPolME.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", MODEL_DESCRIPTION)
        z.write(so, "binaries/linux64/VanDerPolME.so")
    return fmu


def _error(values):
    """The largest distance of ``values`` (x0, x1 on their grid) from Radau at 1e-12."""
    import numpy as np
    from scipy.integrate import solve_ivp

    t = np.asarray(values["time"], dtype=float)
    sol = solve_ivp(
        lambda _, x: [x[1], (1 - x[0] ** 2) * x[1] - x[0]],
        (0, t[-1]),
        [2.0, 0.0],
        "Radau",
        t_eval=t,
        rtol=1e-12,
        atol=1e-12,
    )
    return float(max(np.max(np.abs(values["x0"] - sol.y[0])), np.max(np.abs(values["x1"] - sol.y[1]))))


def me_against_fmpy(dest, repeats):
    """``{"ours": [s], "fmpy": [s], ...}``: wall times of both ME runs on the same grid (after a
    warm-up of each), interleaved, and their errors; None without a C compiler."""
    import fmpy

    import cosim

    fmu = build_me_fmu(dest)
    if fmu is None:
        return None

    def ours():
        return cosim.simulate(fmu, fmi_type="ModelExchange", stop_time=STOP_TIME, output_interval=INTERVAL)

    def theirs():
        return fmpy.simulate_fmu(str(fmu), fmi_type="ModelExchange", stop_time=STOP_TIME, output_interval=INTERVAL)

    out = {"ours": [], "fmpy": [], "rows": None}
    a, b = ours(), theirs()  # warm-up (loads, imports)
    out["ours_error"], out["fmpy_error"], out["rows"] = _error(a.values), _error(b), len(a)
    for _ in range(max(3, repeats)):
        for key, run in (("ours", ours), ("fmpy", theirs)):
            start = time.perf_counter()
            run()
            out[key].append(time.perf_counter() - start)
    out["ours_s"], out["fmpy_s"] = statistics.median(out["ours"]), statistics.median(out["fmpy"])
    out["ratio"] = out["ours_s"] / out["fmpy_s"]
    return out
