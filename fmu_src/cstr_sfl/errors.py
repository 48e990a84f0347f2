"""Exception classes: small subclasses of ValueError that name the culprit, and the one
error of a reference computation whose state escapes."""


class ParameterError(ValueError):
    """A parameter is outside its valid range.

    Parameters
    ----------
    name : str
        The parameter at fault, e.g. ``"Da1"``.
    value : object
        The value that was given.
    valid : str
        What would be valid, e.g. ``"a finite number > 0"``.
    """

    def __init__(self, name, value, valid, detail=""):
        self.name = name
        self.value = value
        self.valid = valid
        msg = f"invalid {name} = {value!r}: must be {valid}"
        if detail:
            msg += f" ({detail})"
        super().__init__(msg)


class GainError(ParameterError):
    """The controller gains do not give a Hurwitz closed loop."""


class SetpointError(ParameterError):
    """A setpoint pair (w1d, w2d) that is not a steady state of the plant."""


class EscapeError(ArithmeticError):
    """A reference computation ended because its state escaped (blew up, or needed more
    work than the FMU's integrator would spend); the message names the time and the state."""
