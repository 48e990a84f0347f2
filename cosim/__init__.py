"""A generic FMI 2.0 co-simulation master on fmpy.

>>> import cosim
>>> res = cosim.simulate("artifacts/ssp/CSTRClosedLoop.ssp", stop_time=10.0, step_size=1e-3,
...                      parameters={"controller.k1": -2.0})          # doctest: +SKIP
>>> res.values["reactor.w2"][-1]                                      # doctest: +SKIP
"""
from .errors import AlgebraicLoopError, CosimError, SystemDescriptionError, Terminated
from .master import simulate, time_grid
from .results import Result, write_csv
from .ssp import load_system, save_ssp
from .system import Component, Connection, Linear, Mapping, System, Unit, check

__all__ = ["simulate", "time_grid", "Result", "write_csv", "load_system", "save_ssp", "System",
           "Component", "Connection", "Linear", "Mapping", "Unit", "check", "CosimError",
           "AlgebraicLoopError", "SystemDescriptionError", "Terminated"]
