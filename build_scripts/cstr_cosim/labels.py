"""Readable labels for the columns of a study table and the values in them.

A study is a user data file: any ``table.key`` may turn up as an axis, a group or a metric.
The application's own columns have hand-written labels here; anything else gets a readable
fallback built from the key itself (never an error). The raw key stays findable through
:func:`ref` (``"settling time of w2 (`settling_time.w2`)"``).
"""

import math
import re
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

DIMLESS = "dimensionless"


@dataclass(frozen=True)
class Quantity:
    name: str  # "settling time of w2"
    unit: str = DIMLESS  # "" for categories and counts
    symbol: str = ""  # what "= value" is written after, e.g. "h", "u_max"
    values: dict = field(default_factory=dict)  # special value texts {value: text}
    notes: tuple = ()  # ((predicate, text), ...): "(integral action)" etc.


def _nonzero(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v != 0


def _zero(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v == 0


_VARS = {"w1": "w1", "w2": "w2", "u": "u"}

QUANTITIES = {
    # parameters (dotted keys of the case tables)
    "controller.u_max": Quantity("input limit u_max", symbol="u_max", values={math.inf: "none (unlimited)"}),
    "controller.u_min": Quantity("lower input limit u_min", symbol="u_min", values={-math.inf: "none (unlimited)"}),
    "controller.k0": Quantity(
        "integral gain k0", symbol="k0", notes=((_nonzero, "integral action"), (_zero, "no integral action"))
    ),
    "controller.k1": Quantity("feedback gain k1", symbol="k1"),
    "controller.k2": Quantity("feedback gain k2", symbol="k2"),
    "controller.law": Quantity(
        "control law",
        unit="",
        symbol="law",
        values={
            "exact": "exact law (feedback linearization)",
            "linear": "linear law (Jacobian, pole placement)",
            "paper": "paper's printed law",
        },
    ),
    "controller.Da1": Quantity("Da1 of the controller's model", symbol="Da1"),
    "controller.Da2": Quantity("Da2 of the controller's model", symbol="Da2"),
    "plant.Da1": Quantity("plant Damköhler number Da1", symbol="Da1"),
    "plant.Da2": Quantity("plant Damköhler number Da2", symbol="Da2"),
    "plant.model_form": Quantity("plant model form", unit="", symbol="model form"),
    "sensor.noise_std": Quantity("noise std of w1, w2 measurements", symbol="σ"),
    "sensor.seed": Quantity("noise seed", unit="", symbol="seed"),
    "reference.w2d": Quantity("setpoint w2d", symbol="w2d"),
    "reference.w1d": Quantity("setpoint w1d", symbol="w1d"),
    "experiment.step_size": Quantity("communication step h", symbol="h"),
    "experiment.stop_time": Quantity("stop time", symbol="t_end"),
    "experiment.method": Quantity(
        "coupling scheme",
        unit="",
        symbol="scheme",
        values={
            "gauss-seidel": "Gauss-Seidel (sequential)",
            "jacobi": "Jacobi (parallel)",
            "model-exchange": "Model Exchange (one ODE, h: output interval)",
        },
    ),
    # metrics (columns of studies.METRIC_COLUMNS, CONT_COLUMNS)
    "iae": Quantity("IAE of w2 from the step, ∫|w2 - w2d| dt"),
    "ise": Quantity("ISE of w2 from the step, ∫(w2 - w2d)² dt"),
    "itae": Quantity("ITAE of w2 from the step, ∫(t - t_step)·|w2 - w2d| dt"),
    "peak_abs_u": Quantity("peak |u|"),
    "offset_w2": Quantity("steady-state offset of w2, w2 - w2d at the end"),
    "growth": Quantity("error growth of w2, late / early max |w2 - w2d|", unit="ratio"),
    "stable": Quantity("stable", unit=""),
}
for _v in _VARS:
    QUANTITIES[f"settling_time.{_v}"] = Quantity(f"settling time of {_v} from the step")
    QUANTITIES[f"offset.{_v}"] = Quantity(f"steady-state offset of {_v} from its setpoint at the end")
    QUANTITIES[f"overshoot.{_v}"] = Quantity(f"overshoot of {_v}", unit="% of the step")
    QUANTITIES[f"final.{_v}"] = Quantity(f"final {_v}")
    QUANTITIES[f"max_abs_error_continuous.{_v}"] = Quantity(f"max error of {_v} vs. the continuous-time loop")

_TABLES = {
    "controller": "controller",
    "plant": "plant",
    "sensor": "sensor",
    "reference": "reference",
    "experiment": "experiment",
}


def _words(s):
    return re.sub(r"[_\s]+", " ", str(s)).strip() or str(s)


def quantity(key):
    """The :class:`Quantity` of a column; a readable fallback for keys not known here."""
    if key is None:
        return Quantity("all runs", unit="", symbol="")
    key = str(key)
    if not key.strip():
        return Quantity("(unnamed column)", unit="", symbol="(unnamed)")
    if key in QUANTITIES:
        return QUANTITIES[key]
    head, dot, tail = key.partition(".")
    if dot and head in _TABLES:  # a parameter of a case table
        return Quantity(f"{_TABLES[head]} {_words(tail)}", unit="", symbol=tail)
    if dot:  # a metric of a variable: "metric.var"
        return Quantity(f"{_words(head)} of {_words(tail)}", unit="", symbol=key)
    return Quantity(_words(key), unit="", symbol=key)


def name(key):
    return quantity(key).name


def axis_label(key):
    """``"settling time of w2 (2 % band) (dimensionless)"``: the quantity and its unit."""
    q = quantity(key)
    return f"{q.name} ({q.unit})" if q.unit else q.name


def ref(key):
    """For report text: the readable name with the raw column name, ``name (`key`)``."""
    return f"{name(key)} (`{key}`)"


def is_number(v):
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def number(v):
    """A number as short text: ``4``, ``0.001``, ``-6``, ``∞``, ``-∞``, ``nan``."""
    v = float(v)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "∞" if v > 0 else "-∞"
    if v == int(v) and abs(v) < 1e15:
        return str(int(v))
    return f"{v:.4g}"


def value(key, v):
    """A value of column ``key`` as text (special texts first, e.g. u_max = inf is "none
    (unlimited)"), with its note, e.g. ``"-6 (integral action)"``."""
    q = quantity(key)
    special = None
    try:
        special = q.values.get(v)
    except TypeError:  # unhashable user value
        pass
    if special is None and is_number(v) and math.isinf(float(v)):
        special = q.values.get(float(v))
    if special is not None:
        text = special
    elif v is None:
        text = "-"
    elif isinstance(v, (bool, np.bool_)):
        text = "yes" if v else "no"
    elif is_number(v):
        text = number(v)
    else:
        text = str(v)
    for pred, note in q.notes:
        try:
            if pred(v):
                text += f" ({note})"
                break
        except Exception:  # a note never breaks a label
            pass
    return text


def group(key, v):
    """A legend entry for the runs with ``key = v``: ``"k0 = -6 (integral action)"``,
    ``"u_max = none (unlimited)"``; a named category stands alone (``"Jacobi (parallel)"``)."""
    if key is None:
        return "all runs"
    q = quantity(key)
    text = value(key, v)
    if isinstance(v, str) and q.values.get(v) is not None:
        return text
    return f"{q.symbol or name(key)} = {text}"


def legend_title(key):
    return None if key is None else name(key)


def sort_key(v):
    """The order of a column's values: None, booleans, numbers (NaN first), then texts."""
    if v is None:
        return (0, 0.0, "")
    if isinstance(v, (bool, np.bool_)):
        return (1, float(v), "")
    if is_number(v):
        f = float(v)
        return (2, -math.inf if math.isnan(f) else f, "")
    return (3, 0.0, str(v))


def grouped(rows, key):
    """``{value: rows}`` of the rows by their value of the column ``key`` (all in one group for
    None; an unhashable value by its text), in the order of :func:`sort_key`."""
    out = defaultdict(list)
    for r in rows:
        v = r.get(key) if key is not None else None
        try:
            hash(v)
        except TypeError:
            v = str(v)
        out[v].append(r)
    return dict(sorted(out.items(), key=lambda kv: sort_key(kv[0])))


def fmt(x):
    """A value of a study row as the report and the figures' notes write it (4 digits)."""
    if x is None:
        return "-"
    if isinstance(x, float):
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return f"{x:.4g}"
    return str(x)


def as_float(v):
    """``v`` as a float (NaN if it is not a number)."""
    if isinstance(v, (bool, np.bool_)):
        return float(v)
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan
