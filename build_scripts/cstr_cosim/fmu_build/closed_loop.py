"""The closed-loop system of the project as data: reactor + controller (+ reference)."""

from pathlib import Path

from cosim.ssp import save_ssp
from cosim.system import Component, Connection, System

from .build import DEFAULT_DEST

DEFAULT_SSP = Path("artifacts") / "ssp" / "CSTRClosedLoop.ssp"  # relative to the working folder


def wiring(fmus, name, stop_time, step_size, implementation=None):
    """The closed loop as data - the one place it is wired: ``fmus`` is ``{role: FMU file}``
    with the roles ``reactor`` and ``controller`` and, where the loop has them, ``sensor``
    (measurements between plant and controller) and ``reference`` (w2d and its derivatives
    for the controller); ``implementation`` (SSP's: "ModelExchange" ...) that of the reactor
    and the controller (None: co-simulation, the FMUs' default)."""
    comps = [
        Component(role, fmus[role], implementation=implementation if role in ("reactor", "controller") else None)
        for role in ("reactor", "controller", "sensor", "reference")
        if role in fmus
    ]
    if "sensor" in fmus:
        conns = [
            Connection("reactor.w1", "sensor.w1"),
            Connection("reactor.w2", "sensor.w2"),
            Connection("sensor.w1_meas", "controller.w1"),
            Connection("sensor.w2_meas", "controller.w2"),
        ]
    else:
        conns = [Connection("reactor.w1", "controller.w1"), Connection("reactor.w2", "controller.w2")]
    conns.append(Connection("controller.u", "reactor.u"))
    if "reference" in fmus:
        conns += [Connection(f"reference.{n}", f"controller.{n}") for n in ("w2d", "w2d_der", "w2d_der2")]
    return System(comps, conns, name=name, start_time=0.0, stop_time=stop_time, step_size=step_size)


def closed_loop_system(
    fmu_dir=DEFAULT_DEST,
    *,
    controller="Controller",
    reference=False,
    name="CSTRClosedLoop",
    stop_time=10.0,
    step_size=1e-3,
    implementation=None,
):
    """Reactor and controller (``Controller`` or ``LinearController``) in a loop, optionally
    fed by the Reference FMU; defaults are paper case 1. ``implementation="ModelExchange"``:
    reactor and controller as one ODE on the master's solver (FMI 3.0 FMUs), ``step_size``
    then the output interval."""
    fmu_dir = Path(fmu_dir)
    fmus = {"reactor": fmu_dir / "Reactor.fmu", "controller": fmu_dir / f"{controller}.fmu"}
    if reference:
        fmus["reference"] = fmu_dir / "Reference.fmu"
    return wiring(fmus, name, stop_time, step_size, implementation)


def build_closed_loop_ssp(fmu_dir=DEFAULT_DEST, dest=DEFAULT_SSP, version="1.0", **kwargs):
    """Write the closed loop as a self-contained ``.ssp`` (SSP ``version``, "1.0" or "2.0"; the
    keywords those of :func:`closed_loop_system`, ``implementation`` among them); returns its path."""
    return save_ssp(closed_loop_system(fmu_dir, **kwargs), dest, version=version)


def build_closed_loop_me_ssp(fmu_dir, dest):
    """The continuous-time closed loop the paper analyses: the FMI 3.0 Reactor and Controller of
    ``fmu_dir`` as Model Exchange components of an SSP 2.0 file (defaults: paper case 1)."""
    return build_closed_loop_ssp(fmu_dir, dest, version="2.0", name="CSTRClosedLoopME", implementation="ModelExchange")
