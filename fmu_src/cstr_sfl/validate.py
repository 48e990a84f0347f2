"""Scalar checks shared by the parameter containers and the FMU wrappers."""

import math

from .errors import ParameterError  # noqa: F401  (re-exported for noise.py)


def finite(name, value):
    """Return ``float(value)``; raise :class:`ParameterError` when it is not finite."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, value, "a finite real number") from None
    if not math.isfinite(x):
        raise ParameterError(name, value, "a finite real number")
    return x


def positive(name, value):
    x = finite(name, value)
    if not x > 0.0:
        raise ParameterError(name, value, "a finite number > 0")
    return x


def nonnegative(name, value):
    x = finite(name, value)
    if not x >= 0.0:
        raise ParameterError(name, value, "a finite number >= 0")
    return x


def limit(name, value):
    """An input limit: any real number or +-inf, never NaN."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, value, "a real number or +-inf") from None
    if math.isnan(x):
        raise ParameterError(name, value, "a real number or +-inf, not NaN")
    return x
