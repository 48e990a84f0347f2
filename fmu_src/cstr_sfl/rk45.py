"""Adaptive Dormand-Prince 5(4) integration of a 2-state system over one communication step.

Used inside the Reactor FMU's ``do_step``: it integrates exactly over ``[t, t + h]`` for any
h, never steps past ``t + h`` and lands on it exactly. The stages are unrolled for two
states (plain floats, no lists): this runs at every step of every co-simulation.
"""
import math

# Dormand & Prince (1980) coefficients, 5th-order solution, FSAL.
A21 = 1 / 5
A31, A32 = 3 / 40, 9 / 40
A41, A42, A43 = 44 / 45, -56 / 15, 32 / 9
A51, A52, A53, A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
A61, A62, A63, A64, A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
B1, B3, B4, B5, B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
C2, C3, C4, C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
# 5th- minus embedded 4th-order weights
E1, E3, E4, E5, E6, E7 = 71 / 57600, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40


class IntegrationError(ArithmeticError):
    """The integration could not meet its tolerance (blow-up, non-finite state)."""


def integrate(f, t0, y0, t1, rtol=1e-10, atol=1e-12, h_try=None, max_steps=100000, y_max=1e12):
    """Integrate ``(a, b)' = f(t, a, b)`` from ``t0`` to exactly ``t1``.

    Parameters
    ----------
    f : callable
        ``f(t, a, b) -> (da, db)``.
    t0, t1 : float
        The interval, ``t1 > t0``.
    y0 : pair of float
        The state at t0.
    rtol, atol : float
        Error tolerances (mixed, RMS norm per step).
    h_try : float, optional
        First trial step (default ``t1 - t0``).
    max_steps : int
        Steps (accepted + rejected) before giving up.
    y_max : float
        A state component larger than this in magnitude is a blow-up.

    Returns
    -------
    (y1, h_next, n_accepted, n_rejected)
        The state at t1 (a tuple), a step suggestion for the next call, step counts.

    Raises
    ------
    IntegrationError
        With a message naming the time and the state.
    """
    t = t0
    a, b = y0
    h = t1 - t0 if (h_try is None or not h_try > 0.0) else min(h_try, t1 - t0)
    ka1, kb1 = f(t, a, b)
    accepted = rejected = 0
    h_next = h
    while True:
        if accepted + rejected >= max_steps:
            raise IntegrationError(f"more than {max_steps} steps at t = {t!r}, state {(a, b)!r}")
        remaining = t1 - t
        last = h >= remaining * (1.0 - 1e-12)
        if last:
            h = remaining
        ka2, kb2 = f(t + C2 * h, a + h * A21 * ka1, b + h * A21 * kb1)
        ka3, kb3 = f(t + C3 * h, a + h * (A31 * ka1 + A32 * ka2), b + h * (A31 * kb1 + A32 * kb2))
        ka4, kb4 = f(t + C4 * h, a + h * (A41 * ka1 + A42 * ka2 + A43 * ka3),
                     b + h * (A41 * kb1 + A42 * kb2 + A43 * kb3))
        ka5, kb5 = f(t + C5 * h, a + h * (A51 * ka1 + A52 * ka2 + A53 * ka3 + A54 * ka4),
                     b + h * (A51 * kb1 + A52 * kb2 + A53 * kb3 + A54 * kb4))
        ka6, kb6 = f(t + h, a + h * (A61 * ka1 + A62 * ka2 + A63 * ka3 + A64 * ka4 + A65 * ka5),
                     b + h * (A61 * kb1 + A62 * kb2 + A63 * kb3 + A64 * kb4 + A65 * kb5))
        an = a + h * (B1 * ka1 + B3 * ka3 + B4 * ka4 + B5 * ka5 + B6 * ka6)
        bn = b + h * (B1 * kb1 + B3 * kb3 + B4 * kb4 + B5 * kb5 + B6 * kb6)
        ka7, kb7 = f(t + h, an, bn)
        ea = h * (E1 * ka1 + E3 * ka3 + E4 * ka4 + E5 * ka5 + E6 * ka6 + E7 * ka7)
        eb = h * (E1 * kb1 + E3 * kb3 + E4 * kb4 + E5 * kb5 + E6 * kb6 + E7 * kb7)
        sa = atol + rtol * max(abs(a), abs(an))
        sb = atol + rtol * max(abs(b), abs(bn))
        err = math.sqrt(((ea / sa) ** 2 + (eb / sb) ** 2) / 2.0)
        if not math.isfinite(err):
            rejected += 1
            h *= 0.2
            if h < 1e-14 * max(1.0, abs(t)):
                raise IntegrationError(f"state blew up: non-finite derivative at t = {t!r}, "
                                       f"state {(a, b)!r}")
            continue
        if err <= 1.0:
            accepted += 1
            if not (abs(an) <= y_max and abs(bn) <= y_max):
                raise IntegrationError(f"state blew up at t = {t + h!r}: {(an, bn)!r} "
                                       f"(|w| > {y_max:g})")
            factor = 5.0 if err == 0.0 else min(5.0, max(0.2, 0.9 * err ** -0.2))
            if last:
                return (an, bn), max(h, h_next) * factor, accepted, rejected
            t += h
            a, b = an, bn
            ka1, kb1 = ka7, kb7
            h *= factor
            h_next = h
        else:
            rejected += 1
            h *= max(0.2, 0.9 * err ** -0.2)
            if h < 1e-14 * max(1.0, abs(t)):
                raise IntegrationError(f"step size underflow (state blew up?) at t = {t!r}, "
                                       f"state {(a, b)!r}")
