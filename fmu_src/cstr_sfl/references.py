"""Exact references the tests and the master are checked against (plain floats, numpy for the
arrays; scipy only in the ``*_solve_ivp`` checks; never bundled).

1. :func:`closed_form` - the analytic closed loop of the exact law (nominal model,
   no integral action, no limits): ``e'' = k2*e' + k1*e`` with w1 and u algebraic.
2. :func:`continuous` - the continuous-time closed loop (DOP853 with its dense output in plain
   floats, rtol 1e-13; :func:`continuous_solve_ivp` is the same with scipy's DOP853 to check it),
   any reference, any plant/controller mismatch, integral action and limits.
3. :func:`sampled` - the zero-order-hold closed loop at communication step h: u and the
   integral state are updated from w(t_k) and u is held over [t_k, t_k + h]; the plant
   is integrated to 1e-12 inside each step.  A correct co-simulation reproduces it.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from .control_law import exact_control, linear_control, linear_gains, paper_control
from .errors import EscapeError, ParameterError
from .plant import plant_rhs
from .trajectories import ConstantReference

LAWS = ("exact", "linear", "paper")


@dataclass
class Trajectory:
    """A closed-loop trajectory sampled at times ``t`` (numpy arrays)."""

    t: np.ndarray
    w1: np.ndarray
    w2: np.ndarray
    u: np.ndarray
    z: np.ndarray | None = field(default=None)
    info: dict = field(default_factory=dict)


def control_function(controller, law="exact"):
    """A scalar function ``u(t, w1, w2, z, ref)`` for the chosen law.

    ``ref`` is the tuple ``(w2d, w2d', w2d'')``.  The controller uses its own
    internal model ``controller.model``, which may differ from the real plant.
    """
    m = controller.model
    Da1, Da2, a = m.Da1, m.Da2, m.a
    k1, k2, k0, lo, hi = controller.k1, controller.k2, controller.k0, controller.u_min, controller.u_max
    design = {}  # w2d -> (w1d, u_ss[, gains]): the setpoint changes far less often

    def at(w2d):
        if w2d not in design:
            if len(design) > 64:
                design.clear()
            design[w2d] = m.setpoint(w2d) + ((linear_gains(w2d, Da1, Da2, a, k1, k2, k0),) if law == "linear" else ())
        return design[w2d]

    if law == "exact":

        def u_of(w1, w2, z, ref):
            return exact_control(w1, w2, ref[0], ref[1], ref[2], z, Da1, Da2, a, k1, k2, k0, lo, hi)
    elif law == "linear":

        def u_of(w1, w2, z, ref):
            w1d, u_ss, K = at(ref[0])
            return linear_control(w1, w2, ref[0], z, K, w1d, u_ss, lo, hi)
    elif law == "paper":

        def u_of(w1, w2, z, ref):
            w1d = at(ref[0])[0]
            return paper_control(w1, w2, w1d, ref[0], ref[1], ref[2], Da1, Da2, k1, k2)
    else:
        raise ParameterError("law", law, "one of " + ", ".join(map(repr, LAWS)))
    return u_of


def _segments(t0, t1, reference):
    edges = [t0] + [b for b in reference.breakpoints if t0 < b < t1] + [t1]
    return list(zip(edges[:-1], edges[1:]))


def _check_times(t_eval):
    t = np.asarray(t_eval, dtype=float)
    if t.ndim != 1 or t.size < 1 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ParameterError("t_eval", "array", "a 1-D, finite, strictly increasing array of times")
    return t


def closed_form(plant, controller, w0, t_eval, reference=None):
    """Analytic closed loop of the exact law (reference 1).

    Valid when the controller's model is the plant, ``k0 = 0`` and u is unbounded.
    e2 solves ``e'' = k2*e' + k1*e`` (distinct, repeated or complex poles) from
    ``e(0) = w2(0) - w2d(0)``, ``e'(0) = Da1*w1(0) - w2(0) - Da2*w2(0)**2 - w2d'(0)``;
    then ``w2 = e + w2d``, ``w1 = (w2' + w2 + Da2*w2**2)/Da1`` and ``u = w1' - a*w1``.
    A step reference restarts e at the step (w stays continuous).
    """
    if (
        controller.model != plant
        or controller.k0 != 0.0
        or np.isfinite(controller.u_min)
        or np.isfinite(controller.u_max)
    ):
        raise ParameterError(
            "controller",
            controller,
            "the nominal exact controller (model == plant, k0 = 0, no limits) "
            "for the closed form; use continuous() otherwise",
        )
    reference = reference or ConstantReference(0.0)
    t = _check_times(t_eval)
    Da1, Da2, a, k1, k2 = plant.Da1, plant.Da2, plant.a, controller.k1, controller.k2
    disc = k2 * k2 + 4.0 * k1
    w1, w2 = float(w0[0]), float(w0[1])
    out = np.empty((t.size, 3))
    for seg_start, seg_end in _segments(t[0], t[-1] + 1.0, reference):
        r, r1, _ = reference(seg_start)
        e0 = w2 - r
        de0 = Da1 * w1 - w2 - Da2 * w2 * w2 - r1
        mask = (t >= seg_start) & (t < seg_end)
        tau = np.append(t[mask], seg_end) - seg_start
        if disc == 0.0:
            lam = k2 / 2.0
            c1, c2 = e0, de0 - lam * e0
            ex = np.exp(lam * tau)
            poly = c1 + c2 * tau
            e, de, dde = poly * ex, (c2 + lam * poly) * ex, (2 * lam * c2 + lam * lam * poly) * ex
        else:
            sq = np.sqrt(complex(disc))
            l1, l2 = (k2 + sq) / 2.0, (k2 - sq) / 2.0
            c1 = (de0 - l2 * e0) / (l1 - l2)
            c2 = e0 - c1
            x1, x2 = c1 * np.exp(l1 * tau), c2 * np.exp(l2 * tau)
            e, de, dde = (x1 + x2).real, (l1 * x1 + l2 * x2).real, (l1 * l1 * x1 + l2 * l2 * x2).real
        ref = np.array(
            [reference(seg_start + s) for s in tau[:-1]] + [reference(np.nextafter(seg_end, -np.inf))]
        ).reshape(-1, 3)
        W2 = e + ref[:, 0]
        dW2 = de + ref[:, 1]
        ddW2 = dde + ref[:, 2]
        W1 = (dW2 + W2 + Da2 * W2**2) / Da1
        dW1 = (ddW2 + dW2 + 2.0 * Da2 * W2 * dW2) / Da1
        out[mask] = np.column_stack([W1, W2, dW1 - a * W1])[:-1]
        w1, w2 = W1[-1], W2[-1]
    return Trajectory(t, out[:, 0], out[:, 1], out[:, 2], np.zeros(t.size), {"reference": "closed form"})


def _closed_loop(plant, u_of, reference, seg_end, last):
    """The closed loop's right-hand side ``f(t, (w1, w2, z)) -> (w1', w2', z')`` on a piece
    of the reference ending at ``seg_end``: inside the piece the reference is the piece's,
    also at its end (unless it is the last piece)."""
    Da1, Da2, a = plant.Da1, plant.Da2, plant.a
    inside = math.nextafter(seg_end, -math.inf)

    def rhs(time, s):
        ref = reference(time if last or time < inside else inside)
        d1, d2 = plant_rhs(s[0], s[1], u_of(s[0], s[1], s[2], ref), Da1, Da2, a)
        return d1, d2, s[1] - ref[0]

    return rhs


def continuous(plant, controller, w0, t_eval, reference=None, *, law="exact", rtol=1e-13, atol=1e-15, z0=0.0):
    """Continuous-time closed loop (reference 2), in plain floats (the same digits on every
    CPU): DOP853 (:func:`cstr_sfl.dop853.integrate_dense`) on ``t_eval`` from its dense
    output, restarted at the reference's breakpoints (inside a piece the reference is taken
    from that piece, also at its end).

    State ``(w1, w2, z)`` with ``z' = w2 - w2d``; the real plant uses ``plant`` and
    the controller its own model ``controller.model``. A state that escapes (``|w| > 1e12``,
    or more than 100000 steps between two output times, the FMU's own bounds) ends it with
    an :class:`~cstr_sfl.errors.EscapeError` naming the time and the state.
    """
    from .dop853 import integrate_dense
    from .rk45 import IntegrationError

    reference = reference or ConstantReference(0.0)
    t = _check_times(t_eval)
    u_of = control_function(controller, law)
    y = (float(w0[0]), float(w0[1]), float(z0))
    states = []
    times = [float(v) for v in t]
    for seg_start, seg_end in _segments(times[0], times[-1], reference):
        last = seg_end == times[-1]
        rhs = _closed_loop(plant, u_of, reference, seg_end, last)

        targets = [v for v in times if seg_start <= v and (v <= seg_end if last else v < seg_end)]
        try:
            ys = integrate_dense(rhs, seg_start, y, targets + ([] if last else [seg_end]), rtol, atol)
        except IntegrationError as exc:
            raise EscapeError(f"the continuous reference ({law} law) ended: {exc}") from None
        states += ys[: len(targets)]
        y = ys[-1]
    states = np.array(states)
    u = np.array([u_of(s[0], s[1], s[2], reference(tt)) for tt, s in zip(times, states)])
    return Trajectory(
        t, states[:, 0], states[:, 1], u, states[:, 2], {"reference": "continuous", "law": law, "rtol": rtol}
    )


def continuous_solve_ivp(plant, controller, w0, t_eval, reference=None, *, law="exact", rtol=1e-13, atol=1e-15, z0=0.0):
    """The same reference with scipy's ``solve_ivp`` (DOP853): to check :func:`continuous`
    against (its last digits depend on the CPU)."""
    from scipy.integrate import solve_ivp

    reference = reference or ConstantReference(0.0)
    t = _check_times(t_eval)
    u_of = control_function(controller, law)
    y = np.array([float(w0[0]), float(w0[1]), float(z0)])
    states = np.empty((t.size, 3))
    for seg_start, seg_end in _segments(t[0], t[-1], reference):
        last = seg_end == t[-1]
        rhs = _closed_loop(plant, u_of, reference, seg_end, last)

        mask = (t >= seg_start) & ((t <= seg_end) if last else (t < seg_end))
        teval = np.append(t[mask], seg_end) if not last else t[mask]
        sol = solve_ivp(rhs, (seg_start, seg_end), y, method="DOP853", t_eval=teval, rtol=rtol, atol=atol)
        if not sol.success:
            raise EscapeError(f"solve_ivp failed on [{seg_start}, {seg_end}]: {sol.message}")
        states[mask] = sol.y.T[: mask.sum()]
        y = sol.y.T[-1]
    u = np.array([u_of(s[0], s[1], s[2], reference(tt)) for tt, s in zip(t, states)])
    return Trajectory(
        t,
        states[:, 0],
        states[:, 1],
        u,
        states[:, 2],
        {"reference": "continuous (solve_ivp)", "law": law, "rtol": rtol},
    )


TAYLOR_ORDER = 8  # terms of the series over one substep
TAYLOR_REACH = 0.02  # substep * (the series' rate): truncation ~ 0.02**9 of the state


def _steps(t0, stop_time, step_size):
    """Communication steps from t0 to stop_time: h each, the last one shorter if need be."""
    n = int(round((stop_time - t0) / step_size))
    if n < 1 or abs(t0 + n * step_size - stop_time) > 1e-9 * max(1.0, abs(stop_time)):
        n = int(np.ceil((stop_time - t0) / step_size - 1e-9))
    return n


def taylor_step(w1, w2, u, Da1, Da2, a, H):
    """The plant over [0, H] with u held, by its Taylor series (exact recurrences, no
    integrator shared with the FMU): w1' = a w1 + u, w2' = Da1 w1 - w2 - Da2 w2^2, in
    substeps short enough that the series converges to machine precision: the series' rate
    r is read from its last two coefficients (root test, against the state's size) and a
    substep is TAYLOR_REACH / r. A state that escapes (|w| > 1e12, or more than 100000
    substeps in one step: the FMU integrator's own bounds) raises
    :class:`~cstr_sfl.errors.EscapeError`."""
    from .bounds import MAX_STEPS, Y_MAX

    K = TAYLOR_ORDER
    done = 0.0
    for _ in range(MAX_STEPS):
        b = [w1]
        c = [w2]
        for k in range(K):
            conv = 0.0
            for j in range(k + 1):
                conv += c[j] * c[k - j]
            b.append((a * b[k] + (u if k == 0 else 0.0)) / (k + 1))
            c.append((Da1 * b[k] - c[k] - Da2 * conv) / (k + 1))
        scale = 1.0 + abs(w1) + abs(w2)
        rate = 1e-300
        for k in (K - 1, K):
            rate = max(rate, (abs(b[k]) / scale) ** (1.0 / k), (abs(c[k]) / scale) ** (1.0 / k))
        hs = TAYLOR_REACH / rate
        last = hs >= H - done
        if last:
            hs = H - done
        x1 = x2 = 0.0
        for k in range(K, -1, -1):  # Horner
            x1 = x1 * hs + b[k]
            x2 = x2 * hs + c[k]
        w1, w2 = x1, x2
        if not (abs(w1) <= Y_MAX and abs(w2) <= Y_MAX):
            raise EscapeError(f"the state blew up: w = ({w1!r}, {w2!r}) (|w| > {Y_MAX:g})")
        if last:
            return w1, w2
        done += hs
    raise EscapeError(
        f"the state escapes: one step from w = ({w1!r}, {w2!r}) with u = {u!r} "
        f"would take more than {MAX_STEPS} substeps"
    )


def sampled(plant, controller, w0, t0, stop_time, step_size, reference=None, *, law="exact", z0=0.0):
    """Zero-order-hold closed loop at communication step h (reference 3).

    At ``t_k = t0 + k*h``: ``u_k = law(w(t_k), z_k, w2d(t_k))``, held over
    ``[t_k, t_k + h]``; ``z_{k+1} = z_k + h*(w2(t_k) - w2d(t_k))`` (the controller's
    forward-Euler integral state); the plant over each step by its Taylor series
    (:func:`taylor_step`, to machine precision; independent of the FMU's integrator).
    The last step ends exactly at ``stop_time``.  u is reported at every t_k, including
    the last, from the state there.
    """
    reference = reference or ConstantReference(0.0)
    if not step_size > 0.0:
        raise ParameterError("step_size", step_size, "a number > 0")
    if not stop_time > t0:
        raise ParameterError("stop_time", stop_time, f"> start time {t0}")
    n = _steps(t0, stop_time, step_size)
    t = [t0 + k * step_size for k in range(n)] + [stop_time]
    u_of = control_function(controller, law)
    Da1, Da2, a = plant.Da1, plant.Da2, plant.a
    W1, W2, Z, U = [0.0] * (n + 1), [0.0] * (n + 1), [0.0] * (n + 1), [0.0] * (n + 1)
    w1, w2, z = float(w0[0]), float(w0[1]), float(z0)
    for k in range(n):
        ref = reference(t[k])
        u = u_of(w1, w2, z, ref)
        W1[k], W2[k], Z[k], U[k] = w1, w2, z, u
        z = z + (t[k + 1] - t[k]) * (w2 - ref[0])
        try:
            w1, w2 = taylor_step(w1, w2, u, Da1, Da2, a, t[k + 1] - t[k])
        except EscapeError as exc:
            raise EscapeError(
                f"the sampled-data reference ({law} law) ended in the step from t = {t[k]!r}: {exc}"
            ) from None
    W1[n], W2[n], Z[n] = w1, w2, z
    U[n] = u_of(w1, w2, z, reference(t[n]))
    return Trajectory(
        np.array(t),
        np.array(W1),
        np.array(W2),
        np.array(U),
        np.array(Z),
        {"reference": "sampled", "law": law, "step_size": step_size},
    )


def sampled_solve_ivp(
    plant, controller, w0, t0, stop_time, step_size, reference=None, *, law="exact", rtol=1e-12, atol=1e-14, z0=0.0
):
    """The same reference with solve_ivp (DOP853, rtol 1e-12) on every step: about 100 us a
    step, kept to check :func:`sampled` against."""
    reference = reference or ConstantReference(0.0)
    n = _steps(t0, stop_time, step_size)
    t = np.array([t0 + k * step_size for k in range(n)] + [stop_time])
    u_of = control_function(controller, law)
    Da1, Da2, a = plant.Da1, plant.Da2, plant.a
    W = np.empty((n + 1, 3))
    U = np.empty(n + 1)
    w1, w2, z = float(w0[0]), float(w0[1]), float(z0)
    for k in range(n):
        ref = reference(t[k])
        u = u_of(w1, w2, z, ref)
        W[k] = (w1, w2, z)
        U[k] = u
        from scipy.integrate import solve_ivp

        sol = solve_ivp(
            lambda _t, y: plant_rhs(y[0], y[1], u, Da1, Da2, a),
            (t[k], t[k + 1]),
            [w1, w2],
            method="DOP853",
            rtol=rtol,
            atol=atol,
        )
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed on step {k}: {sol.message}")
        z = z + (t[k + 1] - t[k]) * (w2 - ref[0])
        w1, w2 = sol.y[0, -1], sol.y[1, -1]
    W[n] = (w1, w2, z)
    U[n] = u_of(w1, w2, z, reference(t[n]))
    return Trajectory(t, W[:, 0], W[:, 1], U, W[:, 2], {"reference": "sampled", "law": law, "step_size": step_size})
