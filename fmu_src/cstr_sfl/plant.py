"""The isothermal CSTR (paper, eq. 1), in normalized, dimensionless variables.

    w1' = a*w1 + u
    w2' = Da1*w1 - w2 - Da2*w2**2

``a = 1 - Da1`` in the paper's printed form (the default) and ``a = -(1 + Da1)`` in the
first-principles mass-balance form (see :class:`ModelForm`).

The right-hand side is written once, as the expressions in :data:`EQUATIONS`; the vector
field, :func:`plant_rhs` and the Reactor FMU's integrator (with the field inlined into its
stages, see :func:`cstr_sfl.rk45.compile_integrator`) are all compiled from them.
"""

from enum import IntEnum

from .errors import ParameterError
from .generated import compile_source


class ModelForm(IntEnum):
    """Which linear coefficient ``a`` the first state equation uses.

    PAPER (0)
        ``a = 1 - Da1`` as printed in the paper (eq. 1); the paper's case studies
        and its claim that u returns to zero depend on it.
    MASS_BALANCE (1)
        ``a = -(1 + Da1)``, what a first-principles mass balance of species P gives
        (outflow and consumption both remove P); the printed sign is very likely a typo.
    """

    PAPER = 0
    MASS_BALANCE = 1

    @classmethod
    def parse(cls, value, name="model_form"):
        """Accept a ModelForm, its integer code or its name (``"paper"``, ``"mass_balance"``)."""
        if isinstance(value, str):
            try:
                return cls[value.strip().upper()]
            except KeyError:
                pass
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            if float(value) in (0.0, 1.0):
                return cls(int(value))
        valid = "one of " + ", ".join(f"{m.value} ({m.name.lower()!r})" for m in cls)
        raise ParameterError(name, value, valid)


#: The plant's right-hand side (w1', w2') in the states w1, w2 and the parameters below.
EQUATIONS = ("a * w1 + u", "Da1 * w1 - w2 - Da2 * w2 * w2")
STATES = ("w1", "w2")
PARAMETERS = ("u", "Da1", "Da2", "a")

_field_src = (
    f"def plant_field({', '.join(PARAMETERS)}):\n"
    f"    def f(t, {', '.join(STATES)}):\n"
    f"        return {EQUATIONS[0]}, {EQUATIONS[1]}\n"
    f"    return f\n"
)
_ns: dict[str, object] = {}
exec(compile_source(_field_src, "cstr_sfl.plant.EQUATIONS"), _ns)
plant_field = _ns["plant_field"]
plant_field.__doc__ = (
    "The plant's vector field for a held input u: ``plant_field(u, Da1, Da2, a)(t, w1, w2) -> (w1', w2')``."
)


def a_coefficient(Da1, model_form=ModelForm.PAPER):
    """The linear coefficient ``a`` of w1 in the first state equation."""
    if ModelForm(model_form) is ModelForm.PAPER:
        return 1.0 - Da1
    return -(1.0 + Da1)


def plant_rhs(w1, w2, u, Da1, Da2, a):
    """Right-hand side ``(w1', w2')`` of the plant, plain floats."""
    return plant_field(u, Da1, Da2, a)(0.0, w1, w2)


def steady_state(w2d, Da1, Da2, a):
    """The consistent steady state for a setpoint of w2.

    Returns
    -------
    (w1d, u_ss) : tuple of float
        ``w1d = (w2d + Da2*w2d**2)/Da1`` and ``u_ss = -a*w1d``.
    """
    w1d = (w2d + Da2 * w2d * w2d) / Da1
    return w1d, -a * w1d


_integrator = None


def reactor_integrator():
    """The Dormand-Prince 5(4) integrator of the plant with :data:`EQUATIONS` inlined:
    ``integrate(t0, w1, w2, t1, rtol, atol, h_try, u, Da1, Da2, a)``."""
    global _integrator
    if _integrator is None:
        from .rk45 import compile_integrator

        _integrator = compile_integrator(EQUATIONS, STATES, PARAMETERS)
    return _integrator
