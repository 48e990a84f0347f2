"""Adaptive Dormand-Prince 5(4) over one communication step, for an autonomous 2-state system.

:func:`compile_integrator` generates the integrator from the right-hand side expressions,
inlined into its seven stages: no function call per stage, since it runs at every step of
every co-simulation (this halves the cost of a Reactor step against calling a field
function). It integrates exactly over ``[t0, t1]`` for any step, never steps past ``t1``
and lands on it.
"""

import math
import re

from .bounds import MAX_STEPS, Y_MAX
from .generated import compile_source

# Dormand & Prince (1980) coefficients, 5th-order solution, FSAL.
TABLEAU = {
    "A21": 1 / 5,
    "A31": 3 / 40,
    "A32": 9 / 40,
    "A41": 44 / 45,
    "A42": -56 / 15,
    "A43": 32 / 9,
    "A51": 19372 / 6561,
    "A52": -25360 / 2187,
    "A53": 64448 / 6561,
    "A54": -212 / 729,
    "A61": 9017 / 3168,
    "A62": -355 / 33,
    "A63": 46732 / 5247,
    "A64": 49 / 176,
    "A65": -5103 / 18656,
    "B1": 35 / 384,
    "B3": 500 / 1113,
    "B4": 125 / 192,
    "B5": -2187 / 6784,
    "B6": 11 / 84,
    # 5th- minus embedded 4th-order weights
    "E1": 71 / 57600,
    "E3": -71 / 16695,
    "E4": 71 / 1920,
    "E5": -17253 / 339200,
    "E6": 22 / 525,
    "E7": -1 / 40,
}


class IntegrationError(ArithmeticError):
    """The integration could not meet its tolerance (blow-up, non-finite state)."""


# "@F(_x, _y)" and "@G(_x, _y)" stand for the two right-hand sides evaluated at states (_x, _y);
# the template's own names start with "_" so that no parameter name can shadow them.
_TEMPLATE = """
def integrate(t0, _a, _b, t1, rtol, atol, h_try, PARAMS, max_steps=MAX_STEPS, y_max=Y_MAX):
    t = t0
    h = t1 - t0 if (h_try is None or not h_try > 0.0) else min(h_try, t1 - t0)
    ka1 = @F(_a, _b); kb1 = @G(_a, _b)
    accepted = rejected = 0
    h_next = h
    while True:
        if accepted + rejected >= max_steps:
            raise IntegrationError(f"more than {max_steps} steps at t = {t!r}, state {(_a, _b)!r}")
        remaining = t1 - t
        last = h >= remaining * (1.0 - 1e-12)
        if last:
            h = remaining
        _x = _a + h * A21 * ka1; _y = _b + h * A21 * kb1
        ka2 = @F(_x, _y); kb2 = @G(_x, _y)
        _x = _a + h * (A31 * ka1 + A32 * ka2); _y = _b + h * (A31 * kb1 + A32 * kb2)
        ka3 = @F(_x, _y); kb3 = @G(_x, _y)
        _x = _a + h * (A41 * ka1 + A42 * ka2 + A43 * ka3); _y = _b + h * (A41 * kb1 + A42 * kb2 + A43 * kb3)
        ka4 = @F(_x, _y); kb4 = @G(_x, _y)
        _x = _a + h * (A51 * ka1 + A52 * ka2 + A53 * ka3 + A54 * ka4)
        _y = _b + h * (A51 * kb1 + A52 * kb2 + A53 * kb3 + A54 * kb4)
        ka5 = @F(_x, _y); kb5 = @G(_x, _y)
        _x = _a + h * (A61 * ka1 + A62 * ka2 + A63 * ka3 + A64 * ka4 + A65 * ka5)
        _y = _b + h * (A61 * kb1 + A62 * kb2 + A63 * kb3 + A64 * kb4 + A65 * kb5)
        ka6 = @F(_x, _y); kb6 = @G(_x, _y)
        _an = _a + h * (B1 * ka1 + B3 * ka3 + B4 * ka4 + B5 * ka5 + B6 * ka6)
        _bn = _b + h * (B1 * kb1 + B3 * kb3 + B4 * kb4 + B5 * kb5 + B6 * kb6)
        ka7 = @F(_an, _bn); kb7 = @G(_an, _bn)
        ea = h * (E1 * ka1 + E3 * ka3 + E4 * ka4 + E5 * ka5 + E6 * ka6 + E7 * ka7)
        eb = h * (E1 * kb1 + E3 * kb3 + E4 * kb4 + E5 * kb5 + E6 * kb6 + E7 * kb7)
        sa = atol + rtol * max(abs(_a), abs(_an))
        sb = atol + rtol * max(abs(_b), abs(_bn))
        err = math.sqrt(((ea / sa) ** 2 + (eb / sb) ** 2) / 2.0)
        if not math.isfinite(err):
            rejected += 1
            h *= 0.2
            if h < 1e-14 * max(1.0, abs(t)):
                raise IntegrationError(f"state blew up: non-finite derivative at t = {t!r}, "
                                       f"state {(_a, _b)!r}")
            continue
        if err <= 1.0:
            accepted += 1
            if not (abs(_an) <= y_max and abs(_bn) <= y_max):
                raise IntegrationError(f"state blew up at t = {t + h!r}: {(_an, _bn)!r} "
                                       f"(|w| > {y_max:g})")
            factor = 5.0 if err == 0.0 else min(5.0, max(0.2, 0.9 * err ** -0.2))
            if last:
                return (_an, _bn), max(h, h_next) * factor, accepted, rejected
            t += h
            _a, _b = _an, _bn
            ka1 = ka7; kb1 = kb7
            h *= factor
            h_next = h
        else:
            rejected += 1
            h *= max(0.2, 0.9 * err ** -0.2)
            if h < 1e-14 * max(1.0, abs(t)):
                raise IntegrationError(f"step size underflow (state blew up?) at t = {t!r}, "
                                       f"state {(_a, _b)!r}")
"""


def compile_integrator(expressions, states, parameters):
    """Generate ``integrate(t0, s1, s2, t1, rtol, atol, h_try, *parameters)``.

    Parameters
    ----------
    expressions : pair of str
        The right-hand sides of ``s1'`` and ``s2'``, Python expressions in the state names
        and the parameter names (an autonomous system).
    states, parameters : sequences of str

    Returns
    -------
    callable
        Returning ``((s1, s2) at t1, h_next, n_accepted, n_rejected)``; it raises
        :class:`IntegrationError` naming the time and the state. ``h_try`` is the first
        trial step (None: ``t1 - t0``); ``h_next`` a suggestion for the next call.
    """
    s1, s2 = states

    def inline(expr, x, y):
        # whole-word substitution of the state names by the stage's states
        return "(" + re.sub(rf"\b{s2}\b", y, re.sub(rf"\b{s1}\b", x, expr)) + ")"

    def render(match):
        which, x, y = match.group(1), match.group(2), match.group(3)
        return inline(expressions[0] if which == "F" else expressions[1], x, y)

    src = re.sub(r"@([FG])\((\w+), (\w+)\)", render, _TEMPLATE).replace("PARAMS", ", ".join(parameters))
    # the coefficients as literals (constants, not global lookups: a third of the cost)
    src = re.sub(r"\b([ABE]\d\d?)\b", lambda m: repr(TABLEAU[m.group(1)]), src)
    ns = {"math": math, "IntegrationError": IntegrationError, "MAX_STEPS": MAX_STEPS, "Y_MAX": Y_MAX}
    exec(compile_source(src, "cstr_sfl.rk45 compiled integrator"), ns)
    return ns["integrate"]
