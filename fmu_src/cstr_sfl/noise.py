"""Seeded Gaussian measurement noise (stdlib ``random``), reproducible and restartable."""

import math
import random

from . import validate

SEED_RANGE = (0, 2**31 - 1)  # the Sensor FMU's seed (an FMI Integer, >= 0), and the case files'


class MeasurementNoise:
    """Independent N(0, std^2) samples for w1 and w2, one pair per communication step.

    The generator's state is plain data (``state()`` / ``restore()``), so an FMU can save it
    in its FMU state and a rerun with the same seed gives the same samples.
    """

    def __init__(self, std=0.0, seed=0):
        self.std = validate.nonnegative("noise_std", std)
        if not isinstance(seed, int) or isinstance(seed, bool) or not SEED_RANGE[0] <= seed <= SEED_RANGE[1]:
            raise validate.ParameterError("seed", seed, f"an integer {SEED_RANGE[0]} .. {SEED_RANGE[1]}")
        self._rng = random.Random(seed)

    def sample(self):
        if self.std == 0.0:
            return 0.0, 0.0
        g = self._rng.gauss
        return self.std * g(0.0, 1.0), self.std * g(0.0, 1.0)

    def state(self):
        version, internal, gauss_next = self._rng.getstate()
        return [version, list(internal), gauss_next]

    def restore(self, state):
        """Continue from ``state`` (of :meth:`state`); ParameterError when it is no state of
        this generator (the generator is then unchanged)."""
        valid = "a generator state [3, [625 integers], null or a finite number]"
        try:
            version, internal, gauss_next = state
            ok = (
                version == 3
                and type(version) is int
                and isinstance(internal, (list, tuple))
                and all(type(x) is int for x in internal)
                and (gauss_next is None or (type(gauss_next) is float and math.isfinite(gauss_next)))
            )
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise validate.ParameterError("rng_state", _short(state), valid)
        try:
            self._rng.setstate((version, tuple(internal), gauss_next))
        except (ValueError, OverflowError, TypeError) as exc:
            raise validate.ParameterError("rng_state", _short(state), valid, str(exc)) from None


def _short(value):
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
