"""Performance metrics of a closed-loop trace (numpy arrays on a common time grid)."""
import numpy as np

BAND = 0.02   # settling band: 2 %
# every dotted key of a case's metrics (what a case file's [[claims]] may name)
CASE_METRICS = tuple(f"{m}.{v}" for m in ("settling_time", "overshoot", "final", "max_abs_error_continuous",
                                            "max_abs_error_sampled") for v in ("w1", "w2", "u")) + \
    ("iae", "ise", "itae", "peak_abs_u")


def settling_time(t, x, *, reference_scale=None):
    """The time after which ``|x - x_final|`` stays within 2 % of a scale.

    The scale is ``|x(0) - x_final|`` (the step), or ``reference_scale`` when given (for u:
    the peak ``|u - u_final|``). ``x_final`` is the last sample. Returns 0.0 for a trace that
    never leaves the band.
    """
    x = np.asarray(x, dtype=float)
    final = x[-1]
    scale = abs(x[0] - final) if reference_scale is None else reference_scale
    if scale == 0.0:
        return 0.0
    outside = np.nonzero(np.abs(x - final) > BAND * scale)[0]
    if outside.size == 0:
        return float(t[0])
    last = outside[-1]
    return float(t[min(last + 1, len(t) - 1)])


def overshoot(x):
    """Overshoot in percent of the step ``x_final - x(0)`` (0 when the trace never passes
    its final value)."""
    x = np.asarray(x, dtype=float)
    step = x[-1] - x[0]
    if step == 0.0:
        return 0.0
    beyond = (x - x[-1]) * np.sign(step)
    return float(max(0.0, beyond.max()) / abs(step) * 100.0)


def _trapz(y, t):
    return float(np.sum((y[1:] + y[:-1]) * np.diff(t)) / 2.0)


def trace_metrics(t, w1, w2, u, w2d):
    """The metrics of the case-studies issue for one trace.

    Returns a dict with ``settling_time``, ``overshoot`` and ``final`` (per variable),
    ``iae``, ``ise``, ``itae`` (of e2 = w2 - w2d) and ``peak_abs_u``.
    """
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float)
    e2 = np.asarray(w2, dtype=float) - np.asarray(w2d, dtype=float)
    u_peak = float(np.max(np.abs(u - u[-1])))
    out = {
        "settling_time": {"w1": settling_time(t, w1), "w2": settling_time(t, w2),
                          "u": settling_time(t, u, reference_scale=u_peak)},
        "overshoot": {"w1": overshoot(w1), "w2": overshoot(w2), "u": overshoot(u)},
        "iae": _trapz(np.abs(e2), t),
        "ise": _trapz(e2 * e2, t),
        "itae": _trapz(t * np.abs(e2), t),
        "peak_abs_u": float(np.max(np.abs(u))),
        "final": {"w1": float(w1[-1]), "w2": float(w2[-1]), "u": float(u[-1])},
    }
    return out


def max_abs_errors(result, reference):
    """``{variable: max |result - reference|}`` for w1, w2 and u (same time grid)."""
    return {k: float(np.max(np.abs(np.asarray(result[k]) - np.asarray(reference[k]))))
            for k in ("w1", "w2", "u")}
