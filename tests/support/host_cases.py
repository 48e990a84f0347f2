"""Paper case 2 as other tools get it, and our own master's traces of it (the references).

`case2_ssp(fmu_dir, dest)` writes our closed loop (`cstr_cosim.fmu_build.closed_loop`) with
case 2's parameters bound in the SSD as one parameter set named ``case2`` on every component
(ecos applies a set by name: `--parameterSet case2`). `our_trace(ssp, method)` is
`cosim.simulate` on that file. `host_env(...)` is the whole environment of a native host run:
nothing but what the host program itself needs, as under `env -i`; with
`CSTR_TEST_PRELOAD=1` it adds the libpython preload that native hosts need until the FMUs'
guard loads libpython itself.
"""

import os
import sys
import sysconfig
from pathlib import Path

import cosim
from cosim.ssp import save_ssp
from cstr_cosim.cases import load_case
from cstr_cosim.fmu_build.closed_loop import closed_loop_system

PARAMETER_SET = "case2"
COLUMNS = ("reactor.w1", "reactor.w2", "controller.u")
PRELOAD = os.environ.get("CSTR_TEST_PRELOAD") == "1"


def case2_parameters():
    """``{"component.variable": value}`` of paper case 2, as `cstr-cosim run case2` sets them."""
    case = load_case("case2")
    return case.fmu_parameters(case.plant, case.controller)


def case2_ssp(fmu_dir, dest, version="1.0"):
    """Our closed loop on the FMUs in `fmu_dir` with case 2 bound in its SSD, as SSP `version`;
    returns `dest`."""
    system = closed_loop_system(fmu_dir)
    params = case2_parameters()
    for comp in system.components:
        comp.parameters = {k.split(".", 1)[1]: v for k, v in params.items() if k.startswith(comp.name + ".")}
    assert all(c.parameters for c in system.components)
    return save_ssp(system, dest, parameter_set=PARAMETER_SET, version=version)


def our_trace(ssp, method, record=COLUMNS):
    """Our master's complete run of `ssp` (its own bindings and default experiment)."""
    res = cosim.simulate(ssp, method=method, record=list(record))
    assert res.status == "complete", res.message
    return res


def libpython():
    """The shared libpython of the running interpreter and its prefix (for PYTHONHOME)."""
    lib = Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("LDLIBRARY")
    return lib, sys.base_prefix


def host_env(**needed):
    """The complete environment of a native host: `needed` (e.g. LD_LIBRARY_PATH, TMPDIR), plus
    LD_PRELOAD/PYTHONHOME only with CSTR_TEST_PRELOAD=1."""
    env = {k: str(v) for k, v in needed.items()}
    if PRELOAD:
        lib, home = libpython()
        env.update(LD_PRELOAD=str(lib), PYTHONHOME=home)
    return env
