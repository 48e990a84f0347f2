"""SUNDIALS CVODE as fmpy bundles it (``fmpy.sundials``: BDF with a dense Newton solver, root
finding) on an ODE given by an object with ``nx``, ``nz``, ``rhs(t, y, ydot)`` and
``roots(t, y, gout)`` (pointers to doubles; 0 = done, > 0 recoverable, < 0 stop),
``get_x(pointer, nx)``, ``get_nominals(pointer, nx)`` and ``fail(t, detail)`` (raises): one
Model Exchange FMU (:mod:`cosim.model_exchange`) or the ME components of a system
(:mod:`cosim.me_system`). The absolute tolerance is ``atol`` times each state's nominal, the
largest internal step the run / 50 (fmpy's)."""

from ctypes import byref, c_double, c_int, c_void_p, cast

CV_ROOT_RETURN = 2  # CVode's flag: a root of the event indicators was found
ME_RTOL = 1e-8  # the Model Exchange defaults (docs/master.md: why)
ME_ATOL = 1e-10  # times each state's nominal


def make_solver(ode, t0, t1, rtol, atol):
    """The solver of ``ode`` from ``t0`` (its states read now), with :meth:`advance`,
    :meth:`stop_at` and :meth:`restart`; ``px`` points at its states."""
    from fmpy.sundials import CVodeSVtolerances

    solver = _solver_class(ode, atol)(
        nx=ode.nx,
        nz=ode.nz,
        get_x=ode.get_x,
        set_x=None,
        get_dx=None,
        get_z=None,
        get_nominals=ode.get_nominals,
        set_time=None,
        input=None,
        startTime=t0,
        maxStep=(t1 - t0) / 50.0,
        relativeTolerance=rtol,
    )
    _quiet(solver)
    solver.t = t0
    if ode.nx:
        solver.npabstol *= atol / rtol  # fmpy's abstol is rtol * nominal; ours atol * nominal
        CVodeSVtolerances(solver.cvode_mem, rtol, solver.abstol)
    return solver


def _quiet(solver):
    """Only fmpy's handler of CVODE's errors (it keeps the last one for the message the run
    fails with), not SUNDIALS' default one too, which prints "[ERROR][rank 0]..." on stderr."""
    from fmpy.sundials.libraries import sundials_core
    from fmpy.sundials.sundials_context import SUNContext_PushErrHandler

    clear = sundials_core.SUNContext_ClearErrHandlers
    clear.argtypes, clear.restype = [c_void_p], c_int
    clear(solver.sunctx)
    SUNContext_PushErrHandler(solver.sunctx, solver.ehfun_, None)


def _data_addresses(nv_data):
    """``data(v)``: the address of an N_Vector's doubles, kept per vector (CVODE calls back with
    a few vectors, and ``nv_data`` costs two ctypes casts a call)."""
    addresses = {}

    def data(v):
        content = v.contents.content
        a = addresses.get(content)
        if a is None:
            a = addresses[content] = cast(nv_data(v), c_void_p).value
        return a

    return data


def _solver_class(ode, atol):
    """fmpy's CVodeSolver calling ``ode``'s callbacks, with advance, stop_at and restart."""
    from fmpy.sundials import CV_NORMAL, CVode, CVodeReInit, CVodeSolver
    from fmpy.sundials.cvode import sundials_cvode
    from fmpy.sundials.nvector_serial import NV_DATA_S

    set_stop = sundials_cvode.CVodeSetStopTime
    set_stop.argtypes, set_stop.restype = [c_void_p, c_double], c_int
    nx = ode.nx
    data = _data_addresses(NV_DATA_S)

    tret = c_double(0.0)
    ptret = byref(tret)

    class Solver(CVodeSolver):
        t = None  # the time of the states at px

        def advance(self, t_next):
            """CVode to ``t_next`` or the first root before it: ``(t, root found)``, the states
            at ``px``; ``t_next`` within rounding of the time reached needs no step."""
            if self.t is not None and abs(t_next - self.t) <= 1e-12 * max(1.0, abs(t_next)):
                self.t = t_next
                return t_next, False
            flag = CVode(self.cvode_mem, t_next, self.x, ptret, CV_NORMAL)
            if flag < 0:
                code, module, function, message = self.error_info or (flag, "CVODE", "CVode", "failed")
                ode.fail(t_next, f"CVode error (code {code}) in {module}, {function}: {message}")
            self.t = tret.value
            return tret.value, flag == CV_ROOT_RETURN

        def stop_at(self, t_event):
            """No step beyond the time event ``t_event``."""
            set_stop(self.cvode_mem, t_event)

        def restart(self, t, nominals_changed=False):
            """Restarted at ``t`` (an event, new inputs): the states (nominals) read again."""
            if nx:
                ode.get_x(self.px, nx)
                if nominals_changed:
                    ode.get_nominals(self.pabstol, nx)
                    self.npabstol *= atol
            CVodeReInit(self.cvode_mem, t, self.x)
            self.t = t

        def f(self, t, y, ydot, user_data):
            return ode.rhs(t, data(y), data(ydot))

        def g(self, t, y, gout, user_data):
            return ode.roots(t, data(y), gout)

    return Solver


__all__ = ["CV_ROOT_RETURN", "ME_ATOL", "ME_RTOL", "make_solver"]
