"""FMI 3.0 early return in the fixed-step loop (issue 29 item 5): one communication step of every
instance when some were instantiated with earlyReturnAllowed (they declare
canReturnEarlyAfterIntermediateUpdate; ``RunSettings.early_return``).

Every instance steps from the same communication point with the inputs set there (the master's
exchange happens between steps), so the order of the doSteps within a step is free: those that
may return early step first. When one returns early at lastSuccessfulTime t_e, every instance is
brought to t_e - the others step only that far, and those that may return early and went further
are rolled back to the step's start (their FMU states, taken there) and stepped to t_e again -
the events are handled there, the outputs at t_e reach the inputs (the run's exchange), and the
step goes on from t_e to the communication point it was for. The rows stay on the grid
t = t0 + n*h: what happened at t_e is in the rows through its effect on the next point.
"""

from .errors import Status, Terminated

FAILED = int(Status.WARNING)  # a status above it is a failure
MAX_ROUNDS = 100  # rollbacks within one sub-step before the step is refused


def _step(inst, t, h):
    """One doStep of an instance from ``t``: the raw call and its out-arguments, as the generated
    loop makes and reads them (cosim.exchange._step_lines)."""
    st = inst.raw_do_step(inst.handle, t, h, 1, *inst.raw_do_step_args)
    flag = inst.terminate_flag
    if st > FAILED or (flag is not None and flag.value):
        inst.step_failed(st, t, h)


def _events(insts, t, h):
    for inst in insts:
        flag = getattr(inst, "event_flag", None)
        if flag is not None and flag.value:
            inst.handle_event(t, h)


class EarlyReturnStep:
    """``step(t, hk)``: every instance from ``t`` to ``t + hk``, early returns synchronized (see
    the module's docstring); ``count`` early returns so far."""

    def __init__(self, instances, exchange):
        insts = list(instances.values())
        self.early = [i for i in insts if getattr(i, "early_flag", None) is not None]
        self.rest = [i for i in insts if getattr(i, "early_flag", None) is None]
        self.exchange = exchange
        self.count = 0

    def step(self, t, hk):
        start, h, end = t, hk, t + hk
        while True:
            te = self._sub_step(start, h)
            if te is None:
                return
            self.count += 1
            self.exchange(te)  # everyone is at t_e: its outputs reach the inputs
            start, h = te, end - te

    def _sub_step(self, start, h):
        """Every instance from ``start`` by ``h`` or to the earliest early return (returned;
        None when they all reached start + h - an FMU's own clock may return early at the end
        or a rounding past it, which is the end)."""
        te = self._early_ones(start, h)
        if te is not None and not te < start + h:
            te = None
        sub = h if te is None else te - start
        for inst in self.rest:
            _step(inst, start, sub)
        try:
            _events(self.early + self.rest, start, sub)
        except Terminated as exc:  # every component has made this step (the last row's rule)
            exc.all_stepped = True
            raise
        return te

    def _early_ones(self, start, h):
        """The instances that may return early, stepped from ``start`` by ``h`` or all to the
        earliest time one of them returned at; that time (None: they all reached start + h)."""
        rollback = len(self.early) > 1
        states = [inst.get_state(start) for inst in self.early] if rollback else []
        try:
            sub, target = h, None
            for _ in range(MAX_ROUNDS):
                te = self._try(start, sub)
                if te is None or te == start + sub:  # all of them at start + sub
                    return target
                if not rollback or all(i.early_flag.value and i.last_time.value == te for i in self.early):
                    return te
                for inst, s in zip(self.early, states):  # some went further: all again, to te
                    inst.set_state(s, start)
                sub, target = te - start, te
            inst = self.early[0]
            inst.fail("fmi3DoStep", Status.ERROR, start, f"early returns did not settle in {MAX_ROUNDS} rollbacks")
        finally:
            for inst, s in zip(self.early, states):
                inst.free_state(s, start)

    def _try(self, start, sub):
        """Each of them stepped by ``sub``: the earliest early return (None: none)."""
        te = None
        for inst in self.early:
            _step(inst, start, sub)
            if inst.early_flag.value:
                t = inst.last_time.value
                if not t > start:
                    inst.fail("fmi3DoStep", Status.ERROR, start, f"returned early at {t!r}, not after the step's start")
                te = t if te is None else min(te, t)
        return te


__all__ = ["EarlyReturnStep"]
