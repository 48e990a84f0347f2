"""Performance metrics of a closed-loop trace (arrays on a common time grid), measured the way
a control engineer reads them: from the moment the setpoint starts its last change (``start``:
t0 for a constant setpoint, the step's time, the start of a smooth transition), against the
setpoint it ends at (not against the trace's own final value, so that an offset cannot look
like a fast settling), with the offset reported on its own. Sums in plain floats
(``math.fsum``: correctly rounded, the same digits on every CPU)."""

import math

import numpy as np

BAND = 0.02  # settling band: 2 % of the step's height
# every dotted key of a case's metrics (what a case file's [[claims]] may name)
CASE_METRICS = tuple(
    f"{m}.{v}"
    for m in ("settling_time", "overshoot", "final", "offset", "max_abs_error_continuous", "max_abs_error_sampled")
    for v in ("w1", "w2", "u")
) + ("iae", "ise", "itae", "peak_abs_u")


def settling_time(t, x, *, target=None, start=None, scale=None):
    """How long after ``start`` the trace ``x`` enters the band ``|x - target| <= 2 % of the
    step`` for good; None when it ends outside the band (it has not settled, e.g. an offset).

    ``target``: the setpoint the trace should settle at (default: its last value); ``start``:
    when the step begins (default: the first time); ``scale``: the step's height (default:
    ``|x(start) - target|``; where that is zero, the peak ``|x - target|`` after ``start``).
    0.0 for a trace that never leaves the band.
    """
    t = [float(v) for v in t]
    x = [float(v) for v in x]
    start = t[0] if start is None else float(start)
    k0 = _index(t, start)
    target = x[-1] if target is None else float(target)
    if scale is None:
        scale = abs(x[k0] - target)
        if scale == 0.0:
            scale = max(abs(v - target) for v in x[k0:])
    if scale == 0.0:
        return 0.0
    band = BAND * scale
    last = None
    for k in range(len(x) - 1, k0 - 1, -1):
        if not abs(x[k] - target) <= band:
            last = k
            break
    if last is None:
        return 0.0
    if last == len(x) - 1:
        return None
    return tidy(t[last + 1] - start)


def tidy(value):
    """A time on the grid ``k*h`` (minus the step's time) as the decimal it stands for: 12
    significant digits (``4.0600000000000005`` is 4.06)."""
    return float(f"{value:.12g}")


def overshoot(x, *, target=None, start_value=None):
    """How far the trace goes beyond ``target`` in the direction of the step from
    ``start_value`` (default: its first value), in percent of the step; 0 when it never
    passes the target. ``target`` defaults to the last value."""
    x = [float(v) for v in x]
    target = x[-1] if target is None else float(target)
    first = x[0] if start_value is None else float(start_value)
    step = target - first
    if step == 0.0:
        return 0.0
    sign = 1.0 if step > 0 else -1.0
    return max(0.0, max((v - target) * sign for v in x)) / abs(step) * 100.0


def _index(t, start):
    """The first sample at or after ``start``."""
    for k, v in enumerate(t):
        if v >= start:
            return k
    return len(t) - 1


def _trapz(y, t):
    return math.fsum((y[k + 1] + y[k]) * (t[k + 1] - t[k]) for k in range(len(t) - 1)) / 2.0


def trace_metrics(t, w1, w2, u, w2d, *, start=None, targets=None):
    """The metrics of one trace, over the window from ``start`` (the setpoint's last change;
    default the first time) to the end.

    ``targets``: ``{"w1", "w2", "u"}`` - where each should settle (the setpoint ``w2d`` at the
    end, the plant's steady w1 and u for it); a missing one is the trace's own last value.
    Returns ``settling_time`` (from ``start``; None: not settled), ``overshoot`` (% of the
    step), ``offset`` (last value minus target) and ``final`` per variable; ``iae``, ``ise``,
    ``itae`` of e2 = w2 - w2d over the window (ITAE weighted by the time since ``start``);
    ``peak_abs_u`` over the whole run.
    """
    t = [float(v) for v in t]
    series = {"w1": [float(v) for v in w1], "w2": [float(v) for v in w2], "u": [float(v) for v in u]}
    w2d = [float(v) for v in w2d]
    start = t[0] if start is None else float(start)
    k0 = _index(t, start)
    targets = dict(targets or {})
    targets.setdefault("w2", w2d[-1])
    out = {"settling_time": {}, "overshoot": {}, "offset": {}, "final": {}}
    for name, x in series.items():
        target = targets.get(name, x[-1])
        window = x[k0:]
        scale = None
        if name == "u":  # u has no step of its own: its peak deviation
            scale = max(abs(v - target) for v in window)
        out["settling_time"][name] = settling_time(t[k0:], window, target=target, start=start, scale=scale)
        out["overshoot"][name] = overshoot(window, target=target)
        out["offset"][name] = x[-1] - target
        out["final"][name] = x[-1]
    tw = t[k0:]
    e2 = [a - b for a, b in zip(series["w2"][k0:], w2d[k0:])]
    out["iae"] = _trapz([abs(e) for e in e2], tw)
    out["ise"] = _trapz([e * e for e in e2], tw)
    out["itae"] = _trapz([(s - start) * abs(e) for s, e in zip(tw, e2)], tw)
    out["peak_abs_u"] = max(abs(v) for v in series["u"])
    return out


def max_abs_errors(result, reference):
    """``{variable: max |result - reference|}`` for w1, w2 and u (same time grid)."""
    return {k: float(np.max(np.abs(np.asarray(result[k]) - np.asarray(reference[k])))) for k in ("w1", "w2", "u")}
