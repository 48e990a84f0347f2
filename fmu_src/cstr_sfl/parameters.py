"""Typed parameter containers, with units and descriptions, validated on construction.

All variables of the model are normalized and dimensionless: their unit is "1".
"""

import math
from dataclasses import dataclass, field, fields

from .errors import ParameterError, SetpointError
from .plant import ModelForm, a_coefficient, steady_state
from . import validate


def _meta(unit, description):
    return {"unit": unit, "description": description}


def describe(container):
    """``{name: (value, unit, description)}`` for a parameter container instance."""
    return {
        f.name: (getattr(container, f.name), f.metadata.get("unit", ""), f.metadata.get("description", ""))
        for f in fields(container)
    }


@dataclass(frozen=True)
class PlantParameters:
    """Parameters of the reactor model (paper, eq. 1)."""

    Da1: float = field(default=1.0, metadata=_meta("1", "Damkoehler number of the first reaction, k1*V/F (> 0)"))
    Da2: float = field(default=1.0, metadata=_meta("1", "Damkoehler number of the second reaction, k2*V*C_P0/F (>= 0)"))
    model_form: ModelForm = field(
        default=ModelForm.PAPER, metadata=_meta("", "0 = paper form a = 1 - Da1, 1 = mass-balance form a = -(1 + Da1)")
    )

    def __post_init__(self):
        object.__setattr__(self, "Da1", validate.positive("Da1", self.Da1))
        object.__setattr__(self, "Da2", validate.nonnegative("Da2", self.Da2))
        object.__setattr__(self, "model_form", ModelForm.parse(self.model_form))

    @property
    def a(self):
        """The coefficient ``a`` of w1 in ``w1' = a*w1 + u``."""
        return a_coefficient(self.Da1, self.model_form)

    def setpoint(self, w2d, w1d=None, *, rtol=1e-9):
        """The consistent steady state ``(w1d, u_ss)`` for a setpoint of w2.

        Parameters
        ----------
        w2d : float
            The desired value of w2.
        w1d : float, optional
            A desired value of w1 given by the user; it must equal the consistent
            value ``(w2d + Da2*w2d**2)/Da1`` (relative tolerance ``rtol``), else
            :class:`SetpointError` names the consistent value.
        """
        w2d = validate.finite("w2d", w2d)
        w1_ss, u_ss = steady_state(w2d, self.Da1, self.Da2, self.a)
        if w1d is not None:
            w1d = validate.finite("w1d", w1d)
            if abs(w1d - w1_ss) > rtol * max(1.0, abs(w1_ss)):
                raise SetpointError(
                    "w1d",
                    w1d,
                    f"{w1_ss!r}, the steady state consistent with w2d = {w2d!r}",
                    f"w1d = (w2d + Da2*w2d**2)/Da1 with Da1 = {self.Da1!r}, Da2 = {self.Da2!r}",
                )
        return w1_ss, u_ss


@dataclass(frozen=True)
class ControllerParameters:
    """Parameters of the exact feedback-linearization controller.

    The closed loop of the linearized coordinates is ``v1' = v2``,
    ``v2' = k1*v1 + k2*v2 + k0*z``, ``z' = v1``: its characteristic polynomial
    ``s^2 - k2*s - k1`` (or ``s^3 - k2*s^2 - k1*s - k0`` when ``k0 != 0``) must be Hurwitz.
    """

    model: PlantParameters = field(
        default_factory=PlantParameters,
        metadata=_meta("", "the controller's internal plant model (may differ from the real plant)"),
    )
    k1: float = field(default=-2.0, metadata=_meta("1", "gain on v1 = e2 (< 0)"))
    k2: float = field(default=-3.0, metadata=_meta("1", "gain on v2 = e2' (< 0)"))
    k0: float = field(
        default=0.0, metadata=_meta("1", "integral gain on z = integral of e2 (0 = no integral action, < 0 otherwise)")
    )
    u_min: float = field(default=-math.inf, metadata=_meta("1", "lower input limit"))
    u_max: float = field(default=math.inf, metadata=_meta("1", "upper input limit"))

    def __post_init__(self):
        from .stability import check_hurwitz

        if not isinstance(self.model, PlantParameters):
            raise ParameterError("model", self.model, "a PlantParameters instance")
        for name in ("k1", "k2", "k0"):
            object.__setattr__(self, name, validate.finite(name, getattr(self, name)))
        for name in ("u_min", "u_max"):
            object.__setattr__(self, name, validate.limit(name, getattr(self, name)))
        if not self.u_min < self.u_max:
            raise ParameterError("u_min", self.u_min, f"< u_max = {self.u_max!r}")
        check_hurwitz(self.k1, self.k2, self.k0)
