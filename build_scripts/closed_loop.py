"""The closed-loop system of the project as data: reactor + controller (+ reference)."""
from pathlib import Path

from cosim.ssp import save_ssp
from cosim.system import Component, Connection, System

from .build import DEFAULT_DEST

DEFAULT_SSP = Path("artifacts") / "ssp" / "CSTRClosedLoop.ssp"   # relative to the working folder


def closed_loop_system(fmu_dir=DEFAULT_DEST, *, controller="Controller", reference=False,
                       name="CSTRClosedLoop", stop_time=10.0, step_size=1e-3):
    """Reactor and controller (``Controller`` or ``LinearController``) in a loop, optionally
    fed by the Reference FMU; defaults are paper case 1."""
    fmu_dir = Path(fmu_dir)
    comps = [Component("reactor", fmu_dir / "Reactor.fmu"),
             Component("controller", fmu_dir / f"{controller}.fmu")]
    conns = [Connection("reactor.w1", "controller.w1"), Connection("reactor.w2", "controller.w2"),
             Connection("controller.u", "reactor.u")]
    if reference:
        comps.append(Component("reference", fmu_dir / "Reference.fmu"))
        conns += [Connection(f"reference.{n}", f"controller.{n}") for n in ("w2d", "w2d_der", "w2d_der2")]
    return System(comps, conns, name=name, start_time=0.0, stop_time=stop_time, step_size=step_size)


def build_closed_loop_ssp(fmu_dir=DEFAULT_DEST, dest=DEFAULT_SSP, **kwargs):
    """Write the closed loop as a self-contained ``.ssp``; returns its path."""
    return save_ssp(closed_loop_system(fmu_dir, **kwargs), dest)
