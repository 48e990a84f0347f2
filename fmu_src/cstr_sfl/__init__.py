"""CSTR model and exact state-feedback-linearization controller (single source of truth).

This package holds the physics and the control law as plain Python floats and
only the standard library, so that the FMUs can bundle it unchanged.  The
reference solutions in :mod:`cstr_sfl.references` use numpy and scipy and are
never bundled into an FMU.
"""

from .errors import GainError, ParameterError, SetpointError
from .parameters import ControllerParameters, PlantParameters
from .plant import ModelForm
from .plant import a_coefficient, plant_rhs, steady_state
from .control_law import (
    exact_control,
    exact_fv,
    linear_gains,
    linear_control,
    paper_control,
    saturate,
)
from .stability import check_hurwitz, closed_loop_poles
from .trajectories import ConstantReference, QuinticReference, StepReference, make_reference

__all__ = [
    "GainError",
    "ParameterError",
    "SetpointError",
    "ControllerParameters",
    "ModelForm",
    "PlantParameters",
    "a_coefficient",
    "plant_rhs",
    "steady_state",
    "exact_control",
    "exact_fv",
    "linear_gains",
    "linear_control",
    "paper_control",
    "saturate",
    "check_hurwitz",
    "closed_loop_poles",
    "ConstantReference",
    "QuinticReference",
    "StepReference",
    "make_reference",
]
