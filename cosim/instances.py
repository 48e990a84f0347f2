"""Making an FMU instance of the right FMI version: :func:`instantiate_fmu` (as fmpy's
``instantiate_fmu``), the one place that chooses between :class:`cosim.fmi2.Instance2` and
:class:`cosim.fmi3.Instance3`; the rest of the master only sees :class:`cosim.fmi.Instance`."""

from .fmi2 import Instance2
from .fmi3 import Instance3
from .fmitypes import is_fmi3
from .settings import CALL_TIMEOUT


def instance_class(model_description):
    """The instance class of an FMU of this model description (FMI 2.0 or 3.0)."""
    return Instance3 if is_fmi3(model_description) else Instance2


def instantiate_fmu(
    resolved_component,
    *,
    logging_on=True,
    extractions=None,
    event_mode=True,
    early_return=False,
    isolation=None,
    call_timeout=CALL_TIMEOUT,
):
    """A new instance of the resolved component (:func:`cosim.system.check`): extracted (once
    per FMU file with ``extractions``, a :class:`cosim.fmi.Extractions`), loaded and
    instantiated (as Model Exchange when the component runs so); ``event_mode``: an FMI 3.0
    co-simulation FMU with hasEventMode gets eventModeUsed, with ``early_return`` one with
    canReturnEarlyAfterIntermediateUpdate earlyReturnAllowed; with ``isolation="process"`` (or
    the component's own) in a worker process of its own (:mod:`cosim.isolation`, each call at
    most ``call_timeout`` seconds); ``close()`` it."""
    md = resolved_component.model_description
    if (isolation or getattr(resolved_component, "isolation", None)) == "process":
        from .isolation import RemoteInstance

        return RemoteInstance(resolved_component, logging_on=logging_on, event_mode=event_mode, timeout=call_timeout)
    if getattr(resolved_component, "implementation", "CoSimulation") == "ModelExchange":
        from .me_system import member_class

        return member_class(md)(resolved_component, logging_on=logging_on, extractions=extractions)
    cls = instance_class(md)
    extra = {"event_mode": event_mode, "early_return": early_return} if cls is Instance3 else {}
    return cls(resolved_component, logging_on=logging_on, extractions=extractions, **extra)


__all__ = ["instance_class", "instantiate_fmu"]
