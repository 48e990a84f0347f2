"""The isothermal CSTR (paper, eq. 1), in normalized, dimensionless variables.

    w1' = a*w1 + u
    w2' = Da1*w1 - w2 - Da2*w2**2

``a = 1 - Da1`` in the paper's printed form (the default) and ``a = -(1 + Da1)``
in the first-principles mass-balance form (see :class:`ModelForm`).
"""
from .parameters import ModelForm


def a_coefficient(Da1, model_form=ModelForm.PAPER):
    """The linear coefficient ``a`` of w1 in the first state equation."""
    if ModelForm(model_form) is ModelForm.PAPER:
        return 1.0 - Da1
    return -(1.0 + Da1)


def plant_rhs(w1, w2, u, Da1, Da2, a):
    """Right-hand side ``(w1', w2')`` of the plant, plain floats."""
    return a * w1 + u, Da1 * w1 - w2 - Da2 * w2 * w2


def steady_state(w2d, Da1, Da2, a):
    """The consistent steady state for a setpoint of w2.

    Returns
    -------
    (w1d, u_ss) : tuple of float
        ``w1d = (w2d + Da2*w2d**2)/Da1`` and ``u_ss = -a*w1d``.
    """
    w1d = (w2d + Da2 * w2d * w2d) / Da1
    return w1d, -a * w1d
