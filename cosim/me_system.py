"""Model Exchange components in a system (issue 29 item 1): every component that runs as
Model Exchange (``Component(implementation="ModelExchange")``, the SSD's ``implementation``
attribute, ``simulate(system, fmi_type="ModelExchange")``, or an FMU that has only ME) is
integrated together with the others as one ODE by CVODE (:mod:`cosim.cvode`).

Inside the ODE's right-hand side (and its root function) the connections between ME components
are exchanged at every evaluation: the time and the states set in each, then the plan of those
connections (:func:`cosim.schedule.gauss_seidel_plan` of them, the master's own
:class:`cosim.exchange.Exchange`: unit conversions, linear transformations, direct feedthrough
in dependency order), then the derivatives read. Co-simulation components exchange with the
ME components at the communication points, as with each other: the master's exchange sets the
ME components' inputs from them, and the whole group is one step of the macro-step loop (its
first member's ``doStep``), inputs from outside held over the step (CVODE is restarted at
every communication point where such inputs exist).

Events inside a step as for a single FMU (:mod:`cosim.model_exchange`): state events of any
member's indicators, time events (the earliest nextEventTime), step events; every member in
event mode together, their discrete-state updates iterated (with the exchange between them)
until none asks for more. Rows are recorded at the communication points.

FMU states: the members' own (fmi2GetFMUstate, fmi3GetFMUState) and the group's next time event
(:meth:`Group.snapshot`); after the members' states are set (a restored simulation state, a
rejected variable step) :meth:`Group.restored` makes the next step restart CVODE from them.
Algebraic loops through ME components' direct feedthrough are solved by the plan's fixed-point
iteration at each evaluation.
"""

import ctypes
from dataclasses import replace
from typing import NamedTuple

from . import schedule
from .errors import CosimError, Status, Terminated
from .cvode import ME_ATOL, ME_RTOL
from .exchange import Exchange
from .fmi import MAX_EVENT_ITERATIONS
from .fmi_me import Model2, Model3

DOUBLE = ctypes.sizeof(ctypes.c_double)


class _Member:
    """A Model Exchange instance as the master's macro-step loop sees a co-simulation one:
    ``raw_do_step(handle, t, h, flag)`` advances the group (its first member; the others'
    are no-ops), ``0`` when done; a failure raises."""

    raw_do_step_args = ()
    terminate_flag = None

    def _bind_member(self):
        self.group = None
        self.raw_do_step = self.do_step = self._step

    def _step(self, handle, t, h, flag):
        group = self.group
        if group is not None and group.first is self:
            group.step(t, h)
        return 0

    def step_failed(self, status, time, step):  # pragma: no cover - _step raises instead
        self.fail("doStep (Model Exchange group)", status, time)


class Member2(_Member, Model2):
    def __init__(self, resolved_component, *, logging_on=True, extractions=None):
        super().__init__(resolved_component, logging_on=logging_on, extractions=extractions)
        self._bind_member()


class Member3(_Member, Model3):
    def __init__(self, resolved_component, *, logging_on=True, extractions=None):
        super().__init__(resolved_component, logging_on=logging_on, extractions=extractions)
        self._bind_member()


def member_class(model_description):
    from .fmitypes import is_fmi3

    return Member3 if is_fmi3(model_description) else Member2


class _Part(NamedTuple):
    """One member in the group's ODE: its raw calls and where its states and indicators lie."""

    inst: object
    handle: object
    set_time: object
    set_x: object
    get_dx: object
    get_z: object
    x_offset: int
    nx: int
    z_offset: int
    nz: int


def _address(pointer):
    return ctypes.cast(pointer, ctypes.c_void_p).value or 0


class Group:
    """The ME components of a system as one ODE (see the module's text); ``members``: their
    instances in system order, ``inner``: the exchange of the connections between them,
    ``fed``: whether anything outside the group (co-simulation components, an input table)
    sets their inputs."""

    def __init__(self, members, inner, fed, t0, t1, rtol=ME_RTOL, atol=ME_ATOL):
        self.members, self.inner, self.fed = members, inner, fed
        self.first = members[0]
        self.t0, self.t1, self.rtol, self.atol = t0, t1, rtol, atol
        self.parts, nx, nz = [], 0, 0
        for m in members:
            mx, mz = m.md.numberOfContinuousStates, m.md.numberOfEventIndicators
            self.parts.append(_Part(m, m.handle, *m.raw_rhs(), nx, mx, nz, mz))
            nx, nz = nx + mx, nz + mz
        self.nx, self.nz = nx, nz
        self.step_events = [m for m in members if m.md.modelExchange.needsCompletedIntegratorStep]
        self.solver, self.next_time, self.error = None, None, None
        self.events = 0
        self._moved = False  # the members' states were set from outside: restart the solver

    # -- the ODE: CVODE's callbacks (an error is kept and raised after CVode returns) -----
    def _set_all(self, t, y):
        ya = _address(y)
        for p in self.parts:
            if p.set_time(p.handle, t) > Status.WARNING:
                p.inst.set_time(t)  # raises, naming the call
            if p.nx and p.set_x(p.handle, ya + p.x_offset * DOUBLE, p.nx) > Status.WARNING:
                p.inst.time = t
                p.inst.set_states(ya + p.x_offset * DOUBLE, p.nx)
        self.inner(t)

    def _evaluate(self, t, y, out, indicators):
        """The time and the states ``y`` set everywhere, the exchange, then each member's
        derivatives (or, ``indicators``, event indicators) into ``out``."""
        try:
            self._set_all(t, y)
            oa = _address(out)
            for p in self.parts:
                raw, offset, n = (p.get_z, p.z_offset, p.nz) if indicators else (p.get_dx, p.x_offset, p.nx)
                if n and raw(p.handle, oa + offset * DOUBLE, n) > Status.WARNING:
                    m = p.inst  # the typed call raises, naming the function and the time
                    m.time = t
                    (m.get_event_indicators if indicators else m.get_derivatives)(oa + offset * DOUBLE, n)
            return 0
        except CosimError as exc:
            self.error = exc
            return -1

    def rhs(self, t, y, ydot):
        if not self.nx:
            ctypes.c_double.from_address(_address(ydot)).value = 0.0  # (a dummy state: time events and indicators only)
            return 0
        return self._evaluate(t, y, ydot, False)

    def roots(self, t, y, gout):
        return self._evaluate(t, y, gout, True)

    def get_x(self, pointer, n):
        a = _address(pointer)
        for p in self.parts:
            if p.nx:
                p.inst.get_states(a + p.x_offset * DOUBLE, p.nx)

    def get_nominals(self, pointer, n):
        a = _address(pointer)
        for p in self.parts:
            if p.nx:
                p.inst.get_nominals(a + p.x_offset * DOUBLE, p.nx)

    def fail(self, t, detail):
        if self.error is not None:
            error, self.error = self.error, None
            raise error
        raise CosimError(self.first.name, "CVode", Status.ERROR, t, list(self.first.log), detail)

    # -- the group's life: start, steps, events ------------------------------------------
    def start(self, t0):
        """After initialization: the initial event iteration of every member (exchanging
        between rounds), continuous-time mode, the integrator."""
        from .cvode import make_solver

        self.next_time, _ = self._iterate(t0, "the initial event iteration")
        self.solver = make_solver(self, t0, self.t1, self.rtol, self.atol)

    def _iterate(self, t, where):
        """Event mode's updates of every member until none asks for more; continuous-time mode.
        ``(the earliest next time event or None, whether any nominals changed)``."""
        self.inner(t)
        for _ in range(MAX_EVENT_ITERATIONS):
            updates = [m.update_discrete_states() for m in self.members]
            for m, u in zip(self.members, updates):
                if u.terminate:
                    raise Terminated(m.name, t, t, how=f"terminateSimulation in {where}")
            self.inner(t)
            if not any(u.again for u in updates):
                break
        else:
            m = self.first
            m.fail(
                m.UPDATE,
                Status.ERROR,
                t,
                f"{where}: still asks for new discrete states after {MAX_EVENT_ITERATIONS} rounds",
            )
        for m in self.members:
            m.enter_continuous_time_mode()
        times = [u.next_time for u in updates if u.next_time is not None]
        return (min(times) if times else None), any(u.nominals_changed for u in updates)

    def _event(self, t, where):
        self.events += 1
        for m in self.members:
            m.enter_event_mode()
        self.next_time, nominals_changed = self._iterate(t, f"{where} at t = {t!r}")
        self.solver.restart(t, nominals_changed)  # (the states are read again in any case)

    def snapshot(self):
        """What the members' FMU states do not hold: the next time event. The next step restarts
        CVODE here, as a step after :meth:`restored` does: a run through a saved point and one
        restored to it take the same steps from there."""
        self._moved = True
        return self.next_time

    def restored(self, snapshot):
        """The members' FMU states were set: the next step starts from them (CVODE restarted)."""
        self.next_time = snapshot
        self._moved = True

    def step(self, t, h):
        """From ``t`` (the group's time) to ``t + h``, every event on the way handled."""
        if self.solver is None:
            self.start(t)
        elif self.fed or self._moved:
            self.solver.restart(t, self._moved)  # the inputs from outside changed at t, or the states
            self._moved = False
        end = t + h
        solver = self.solver
        while t < end:
            te = self.next_time
            target = end if te is None or te > end else te
            if te is not None:
                solver.stop_at(te)
            t, root = solver.advance(target)
            self._set_all(t, solver.px)
            step = False
            for m in self.step_events:
                e, x = m.completed_integrator_step()
                step = step or e
                if x:
                    raise Terminated(m.name, t, t, how="terminateSimulation in completedIntegratorStep")
            timed = te is not None and t >= te
            if root or timed or step:
                self._event(t, "a state event" if root else "a time event" if timed else "a step event")
            if target == end and t >= target:
                t = end


def start_groups(instances, resolved, fed_names, t0, t1, loops=(1e-10, 100), tolerances=(ME_RTOL, ME_ATOL)):
    """The :class:`Group` of the ME components of ``resolved`` (None without any), its members
    told; ``fed_names``: the components whose inputs the input table sets; ``loops``: the
    run's (loop_tolerance, max_loop_iterations) for algebraic loops among them; ``tolerances``:
    its solver's (rtol, atol)."""
    names = [n for n, rc in resolved.components.items() if rc.implementation == "ModelExchange"]
    if not names:
        return None
    me = set(names)
    inside = [(a, b) for a, b in resolved.connections if a.component in me and b.component in me]
    sub = replace(resolved, connections=inside)
    inner = Exchange(schedule.gauss_seidel_plan(sub), instances, sub, *loops)
    fed = any(b.component in me and a.component not in me for a, b in resolved.connections) or bool(me & set(fed_names))
    group = Group([instances[n] for n in names], inner, fed, t0, t1, *tolerances)
    for n in names:
        instances[n].group = group
    return group


__all__ = ["Group", "Member2", "Member3", "member_class", "start_groups"]
