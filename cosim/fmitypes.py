"""The FMI variable types the master handles: their storage in a row, ranges, numpy dtypes and
which types connect.

Every exchanged or recorded value has one 8-byte slot in a row of doubles (see
:mod:`cosim.exchange`). Most types are stored as the double of their value (exact: every
Float32 and every integer of up to 32 bits is a double); Int64 and UInt64 (and FMI 3.0
Enumerations, whose values are Int64) are stored as their own 8 bytes (``BIT_TYPES``), so that
every value round-trips exactly; String values live beside the row.

The *row type* of a variable is its FMI type, except that an FMI 3.0 Enumeration is "Int64"
(fmi3GetInt64/fmi3SetInt64 carry it). Result columns get ``DTYPES[row type]``.
"""

import math
import struct

import numpy as np

FLOAT_TYPES = ("Real", "Float64", "Float32")
BIT_TYPES = ("Int64", "UInt64")

RANGES = {  # integer types: (min, max)
    "Integer": (-(2**31), 2**31 - 1),
    "Enumeration": (-(2**31), 2**31 - 1),  # FMI 2.0: 32-bit int
    "Int8": (-(2**7), 2**7 - 1),
    "UInt8": (0, 2**8 - 1),
    "Int16": (-(2**15), 2**15 - 1),
    "UInt16": (0, 2**16 - 1),
    "Int32": (-(2**31), 2**31 - 1),
    "UInt32": (0, 2**32 - 1),
    "Int64": (-(2**63), 2**63 - 1),
    "UInt64": (0, 2**64 - 1),
}
FLOAT32_MAX = float(np.finfo(np.float32).max)

DTYPES = {
    "Real": np.float64,
    "Integer": np.int32,
    "Enumeration": np.int32,
    "Boolean": np.bool_,
    "String": object,
    "Float64": np.float64,
    "Float32": np.float32,
    "Int8": np.int8,
    "UInt8": np.uint8,
    "Int16": np.int16,
    "UInt16": np.uint16,
    "Int32": np.int32,
    "UInt32": np.uint32,
    "Int64": np.int64,
    "UInt64": np.uint64,
}

# FMI 3.0 types the master refuses (by name): no value semantics it could apply
UNSUPPORTED3 = {
    "Binary": "Binary variables (opaque byte strings) are not exchanged",
    "Clock": "clocks need event mode / scheduled execution",
}

# types that connect across the two versions: the key both ends must share
_CONNECT_KEY2 = {"Real": "Float64", "Integer": "Int32"}


def is_fmi3(md):
    return str(getattr(md, "fmiVersion", "")).startswith("3.")


def row_type(md, var):
    """The row type of an FMU variable (see the module's docstring)."""
    if var.type == "Enumeration" and is_fmi3(md):
        return "Int64"
    return var.type


def connect_key(md, var):
    """Two ends connect when their keys are equal: the same type within one version; across
    versions Real <-> Float64, Integer <-> Int32, Boolean <-> Boolean, String <-> String
    (an FMI 2.0 Enumeration connects to FMI 2.0 Enumerations only, an FMI 3.0 one to FMI 3.0
    ones)."""
    if is_fmi3(md):
        return "Enumeration3" if var.type == "Enumeration" else var.type
    return _CONNECT_KEY2.get(var.type, "Enumeration2" if var.type == "Enumeration" else var.type)


# SSP connector types (SSP 1.0 names and SSP 2.0's) that an FMI 2.0 variable of each type takes
SSP_FMI2_TYPES = {
    "Real": "Real",
    "Float64": "Real",
    "Integer": "Integer",
    "Int32": "Integer",
    "Boolean": "Boolean",
    "String": "String",
    "Enumeration": "Enumeration",
}


def declared_types(md, var):
    """The SSP connector types (``ssc:`` names) that fit an FMU variable: for FMI 2.0 the SSP 1.0
    name and its SSP 2.0 equivalent (Real: Float64, Integer: Int32); for FMI 3.0 its own type
    name and the SSP 1.0 name that connects to it (Float64: Real, Int32: Integer)."""
    if is_fmi3(md):
        return [var.type] + [k for k, v in _CONNECT_KEY2.items() if v == var.type]
    return [k for k, v in SSP_FMI2_TYPES.items() if v == var.type]


def declared_type_matches(declared, md, var):
    """Whether a connector type declared in an SSD fits an FMU variable (see declared_types)."""
    return declared in declared_types(md, var)


def type_label(md, var):
    return f"{var.type} (FMI {'3.0' if is_fmi3(md) else '2.0'})"


_PACK = {"Int64": struct.Struct("<q"), "UInt64": struct.Struct("<Q")}
_DOUBLE = struct.Struct("<d")


def to_slot(typ, value):
    """The double a value of row type ``typ`` is stored as in a row slot."""
    if typ in BIT_TYPES:
        return _DOUBLE.unpack(_PACK[typ].pack(int(value)))[0]
    return float(value)


def from_slot(typ, x):
    """The value of row type ``typ`` stored as the double ``x``."""
    if typ in BIT_TYPES:
        return _PACK[typ].unpack(_DOUBLE.pack(x))[0]
    if typ in FLOAT_TYPES:
        return x
    if typ == "Boolean":
        return bool(x)
    return int(x)


def column(typ, data):
    """A result column of row type ``typ`` from a column of slot doubles."""
    if typ in BIT_TYPES:
        return np.ascontiguousarray(data, dtype=np.float64).view(DTYPES[typ])
    return data.astype(DTYPES[typ])


def is_finite_type(typ):
    """Whether values of this row type can be non-finite (checked on the exchange)."""
    return typ in FLOAT_TYPES


def check_float32(x):
    return not (math.isfinite(x) and abs(x) > FLOAT32_MAX)
