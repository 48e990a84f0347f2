"""Adaptive Dormand-Prince 5(4) integration over one communication step, pure Python.

Used inside the Reactor FMU's ``do_step``: it integrates exactly over ``[t, t + h]``
for any h, never steps past ``t + h`` and lands on it exactly.
"""
import math

# Dormand & Prince (1980) coefficients, 5th-order solution with FSAL.
_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0)
_B = _A[6] + (0.0,)
# difference between the 5th- and the embedded 4th-order weights
_E = (71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40)


class IntegrationError(ArithmeticError):
    """The integration could not meet its tolerance (blow-up, stiffness, non-finite state)."""


def integrate(f, t0, y0, t1, rtol=1e-10, atol=1e-12, h_try=None, max_steps=100000,
              y_max=1e12):
    """Integrate ``y' = f(t, y)`` from ``t0`` to exactly ``t1``.

    Parameters
    ----------
    f : callable
        ``f(t, y) -> sequence of float``.
    t0, t1 : float
        Interval, ``t1 > t0``.
    y0 : sequence of float
        State at t0.
    rtol, atol : float
        Error tolerances (mixed, RMS norm per step).
    h_try : float, optional
        First trial step; default ``t1 - t0``.
    max_steps : int
        Steps (accepted + rejected) before giving up.
    y_max : float
        A state component larger than this in magnitude is a blow-up.

    Returns
    -------
    y1 : list of float
        State at t1.
    h_next : float
        A step size suggestion for the next call.
    n_accepted, n_rejected : int

    Raises
    ------
    IntegrationError
        With a message naming the time and the state.
    """
    n = len(y0)
    t = t0
    y = list(y0)
    span = t1 - t0
    h = span if (h_try is None or not h_try > 0.0) else min(h_try, span)
    k1 = list(f(t, y))
    accepted = rejected = 0
    h_next = h
    while True:
        if accepted + rejected >= max_steps:
            raise IntegrationError(f"more than {max_steps} steps at t = {t!r}, state {y!r}")
        remaining = t1 - t
        last = h >= remaining * (1.0 - 1e-12)
        if last:
            h = remaining
        ks = [k1]
        for i in range(1, 7):
            a = _A[i]
            yi = [y[j] + h * sum(a[s] * ks[s][j] for s in range(i)) for j in range(n)]
            ks.append(list(f(t + _C[i] * h, yi)))
        y_new = yi  # stage 7 is evaluated at the 5th-order solution (FSAL)
        err = 0.0
        for j in range(n):
            ej = h * sum(_E[s] * ks[s][j] for s in range(7))
            sc = atol + rtol * max(abs(y[j]), abs(y_new[j]))
            err += (ej / sc) ** 2
        err = math.sqrt(err / n)
        if not math.isfinite(err):
            rejected += 1
            h *= 0.2
            if h < 1e-14 * max(1.0, abs(t)):
                raise IntegrationError(f"state blew up: non-finite derivative at t = {t!r}, state {y!r}")
            continue
        if err <= 1.0:
            accepted += 1
            if any(not abs(v) <= y_max for v in y_new):
                raise IntegrationError(
                    f"state blew up at t = {t + h!r}: {y_new!r} (|w| > {y_max:g})")
            factor = 5.0 if err == 0.0 else min(5.0, max(0.2, 0.9 * err ** -0.2))
            if last:
                return y_new, (h_next if h < h_next else h) * factor, accepted, rejected
            t = t + h
            y = y_new
            k1 = ks[6]
            h = h * factor
            h_next = h
        else:
            rejected += 1
            h *= max(0.2, 0.9 * err ** -0.2)
            if h < 1e-14 * max(1.0, abs(t)):
                raise IntegrationError(f"step size underflow (state blew up?) at t = {t!r}, state {y!r}")
