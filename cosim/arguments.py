"""The checks of the public API's arguments, in one place: the fields of the settings records
of :mod:`cosim.settings` (:func:`cosim.settings.check_run`, :func:`cosim.simulate` and
:class:`cosim.Simulation`), :func:`cosim.load_system` and
:func:`cosim.save_ssp` (:func:`check_path`), the CSV output file of the Python API and of the
command line (:func:`check_output_path`), and the checks of single values they and the
constructors of :class:`cosim.System`, :class:`cosim.Component` and :class:`cosim.Connection`
(:func:`cosim.system.check_fields`) are made of. It imports nothing of the master but its
errors: every other module may use it.

A wrong argument is a :class:`SystemDescriptionError` naming the argument, what was given
and what would be valid, on one line, raised before any FMU is instantiated (and before the
first step: an output file that cannot be written is refused up front, not after the run).
"""

import math
import numbers
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

from .errors import SystemDescriptionError


def show(value, limit=60):
    """``repr(value)`` on one line, at most ``limit`` characters, with its type when that
    is not plain from the repr."""
    text = " ".join(repr(value).split())
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    if not isinstance(value, (str, bool, int, float, type(None))):
        text += f" (a {type(value).__name__})"
    return text


def refuse(name, value, valid, problem=None):
    """Raise the :class:`SystemDescriptionError` of a bad argument: ``name``: what was given
    ``must be valid``, or ``name: problem (valid)``."""
    if problem is None:
        raise SystemDescriptionError(name, f"{show(value)} must be {valid}")
    raise SystemDescriptionError(name, problem, valid)


def is_real(value):
    """A real number (int, float, numpy scalar), not a bool."""
    return (
        isinstance(value, numbers.Real)
        and not isinstance(value, bool)
        and not (hasattr(value, "dtype") and getattr(value, "dtype").kind == "b")
    )


def real(name, value, *, positive=False, optional=True, finite=True):
    """``value`` as a finite float (> 0 with ``positive``), or None when optional; with
    ``finite=False`` only its type is checked (the range is the system check's)."""
    if value is None and optional:
        return None
    valid = "a finite number > 0" if positive else "a finite number"
    if not is_real(value):
        refuse(name, value, valid if finite else "a number")
    x = float(value)
    if finite and (not math.isfinite(x) or (positive and not x > 0)):
        refuse(name, value, valid)
    return x


def integer(name, value, *, minimum):
    """``value`` as an int >= ``minimum`` (a bool or a float is refused)."""
    valid = f"an integer >= {minimum}"
    if not isinstance(value, numbers.Integral) or isinstance(value, bool):
        refuse(name, value, valid)
    if int(value) < minimum:
        refuse(name, value, valid)
    return int(value)


def boolean(name, value):
    if isinstance(value, bool) or (
        hasattr(value, "dtype") and getattr(value, "dtype").kind == "b" and getattr(value, "shape", None) == ()
    ):
        return bool(value)
    refuse(name, value, "True or False")


def check_path(name, value, *, optional=False):
    """A str or os.PathLike (a file name); None when optional."""
    if value is None and optional:
        return None
    if not isinstance(value, (str, os.PathLike)) or (isinstance(value, str) and not value):
        refuse(name, value, "the path of a file (str or pathlib.Path)")
    return value


def check_output_path(path, what=None):
    """Refuse, before any run, an output file that cannot be written: a folder, an existing
    entry that is not a regular file, a missing folder to write it in, a parent that is not a
    folder, a folder one cannot write in (the CSV is written to a temporary file there and
    renamed over it; so is ``NAME.incomplete.csv``). ``what`` names it in the error (default
    ``output_file <path>``)."""
    what = what or f"output_file {path}"
    p = Path(path)
    if p.is_dir():
        raise SystemDescriptionError(what, "is a folder", "the path of a CSV file")
    if p.exists() and not p.is_file():
        raise SystemDescriptionError(what, "exists and is not a regular file", "the path of a CSV file")
    parent = p.parent
    if not parent.exists():
        raise SystemDescriptionError(what, f"the folder {parent} does not exist")
    if not parent.is_dir():
        raise SystemDescriptionError(what, f"{parent} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{p.name}.probe", dir=parent)
    except OSError as exc:
        raise SystemDescriptionError(what, f"cannot write in the folder {parent}: {exc.strerror or exc}") from None
    os.close(fd)
    os.unlink(probe)


def check_parameters(value):
    if value is None:
        return
    valid = 'a mapping {"component.variable": value}, e.g. {"controller.k1": -2.0}'
    if not isinstance(value, Mapping):
        refuse("parameters", value, valid)
    for k, v in value.items():
        if not isinstance(k, str) or not k:
            refuse("parameters", k, valid, f"the key {show(k)} is not a variable name")
        if not (is_real(v) or isinstance(v, (bool, str))):
            refuse(f"parameters[{k!r}]", v, "a number, a bool or a string")


def check_record(value):
    valid = 'a list of "component.variable" names'
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple, set, frozenset)):
        refuse("record", value, valid)
    for v in value:
        if not isinstance(v, str) or not v:
            refuse("record", v, valid, f"the entry {show(v)} is not a variable name")
