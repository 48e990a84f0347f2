"""A generic FMI 2.0 and FMI 3.0 co-simulation master on fmpy.

>>> import cosim
>>> res = cosim.simulate("artifacts/ssp/CSTRClosedLoop.ssp", stop_time=10.0, step_size=1e-3,
...                      parameters={"controller.k1": -2.0})          # doctest: +SKIP
>>> res.values["reactor.w2"][-1]                                      # doctest: +SKIP
"""

import importlib

from .errors import (
    AlgebraicLoopError,
    ArchiveError,
    CosimError,
    InvalidValueError,
    MinStepError,
    MinStepWarning,
    ProcessEnded,
    Status,
    SystemDescriptionError,
    Terminated,
    ThreadError,
)

# the rest is imported on first use (PEP 562): `import cosim` stays light, so that a command
# line built on it starts (and handles Ctrl-C) before numpy and fmpy are loaded
_LAZY = {
    "simulate": "master",
    "Simulation": "simulation",
    "SimulationState": "simulation",
    "time_grid": "schedule",
    "Result": "results",
    "write_csv": "results",
    "load_system": "ssp",
    "save_ssp": "ssp",
    "System": "system",
    "Component": "system",
    "Connection": "system",
    "Linear": "system",
    "Mapping": "system",
    "Unit": "system",
    "check": "system",
    "RunSettings": "settings",
    "FixedStep": "settings",
    "VariableStep": "settings",
}

__all__ = [
    "simulate",
    "Simulation",
    "SimulationState",
    "time_grid",
    "Result",
    "write_csv",
    "load_system",
    "save_ssp",
    "System",
    "Component",
    "Connection",
    "Linear",
    "Mapping",
    "Unit",
    "check",
    "CosimError",
    "AlgebraicLoopError",
    "ProcessEnded",
    "SystemDescriptionError",
    "Terminated",
    "ArchiveError",
    "InvalidValueError",
    "ThreadError",
    "MinStepError",
    "MinStepWarning",
    "Status",
    "RunSettings",
    "FixedStep",
    "VariableStep",
]


_MODULES = (
    "arguments",
    "cli",
    "console",
    "errors",
    "exchange",
    "files",
    "fmi",
    "fmi2",
    "fmi3",
    "fmitypes",
    "inputs",
    "instances",
    "interrupts",
    "master",
    "recording",
    "results",
    "schedule",
    "settings",
    "simulation",
    "single_fmu",
    "ssp",
    "system",
)


def __getattr__(name):
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    elif name in _MODULES:  # cosim.master etc. after a plain `import cosim`
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module 'cosim' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY) | set(_MODULES))
