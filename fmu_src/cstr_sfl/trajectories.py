"""Reference trajectories for w2: each gives ``(w2d, w2d', w2d'')`` at time t."""

from dataclasses import dataclass

from .errors import ParameterError
from . import validate


@dataclass(frozen=True)
class ConstantReference:
    """``w2d(t) = value``."""

    value: float = 0.0
    kind = "constant"

    def __post_init__(self):
        object.__setattr__(self, "value", validate.finite("w2d", self.value))

    breakpoints = ()

    def __call__(self, t):
        return self.value, 0.0, 0.0


@dataclass(frozen=True)
class StepReference:
    """``w2d = r0`` before ``t_step``, ``r1`` from ``t_step`` on (derivatives zero)."""

    r0: float = 0.0
    r1: float = 1.0
    t_step: float = 1.0
    kind = "step"

    def __post_init__(self):
        for name in ("r0", "r1", "t_step"):
            object.__setattr__(self, name, validate.finite(name, getattr(self, name)))

    @property
    def breakpoints(self):
        return (self.t_step,)

    def __call__(self, t):
        return (self.r1 if t >= self.t_step else self.r0), 0.0, 0.0


@dataclass(frozen=True)
class QuinticReference:
    """A C2 transition from r0 to r1 over ``[t0, t0 + T]``: ``p(s) = 10s^3 - 15s^4 + 6s^5``."""

    r0: float = 0.0
    r1: float = 1.0
    t0: float = 1.0
    T: float = 2.0
    kind = "smooth"
    breakpoints = ()

    def __post_init__(self):
        for name in ("r0", "r1", "t0"):
            object.__setattr__(self, name, validate.finite(name, getattr(self, name)))
        object.__setattr__(self, "T", validate.positive("T", self.T))

    def __call__(self, t):
        s = (t - self.t0) / self.T
        if s <= 0.0:
            return self.r0, 0.0, 0.0
        if s >= 1.0:
            return self.r1, 0.0, 0.0
        d = self.r1 - self.r0
        s2 = s * s
        p = s2 * s * (10.0 + s * (-15.0 + 6.0 * s))
        dp = 30.0 * s2 * (1.0 - s) * (1.0 - s)
        ddp = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s)
        return self.r0 + d * p, d * dp / self.T, d * ddp / (self.T * self.T)


REFERENCE_KINDS = {"constant": ConstantReference, "step": StepReference, "smooth": QuinticReference}
REFERENCE_CODES = {0: "constant", 1: "step", 2: "smooth"}


def make_reference(kind="constant", **params):
    """Build a reference by kind name (``constant``, ``step``, ``smooth``) or code 0/1/2."""
    if kind in REFERENCE_CODES:
        kind = REFERENCE_CODES[kind]
    try:
        cls = REFERENCE_KINDS[kind]
    except (KeyError, TypeError):
        raise ParameterError("reference kind", kind, "one of " + ", ".join(repr(k) for k in REFERENCE_KINDS)) from None
    try:
        return cls(**params)
    except TypeError as exc:
        raise ParameterError(
            f"{kind} reference parameters",
            sorted(params),
            f"a subset of {[f for f in cls.__dataclass_fields__]}",
            str(exc),
        ) from None
