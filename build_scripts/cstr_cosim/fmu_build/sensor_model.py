"""Sensor.fmu: measurements w_meas = w + n with seeded Gaussian noise n, drawn once per
communication step (fmu_src/cstr_sfl/noise.py); a direct feedthrough of w."""

from cstr_sfl.noise import SEED_RANGE, MeasurementNoise
from .fmi_support import FmiModel, InputError, require_finite


def _generator_state(name, value):
    if value is not None and not isinstance(value, list):
        raise InputError(f"{name} = {value!r} must be null or a generator state (a list)")


class Sensor(FmiModel):
    description = "Measurement of w1, w2 with additive Gaussian noise N(0, noise_std^2), held over each step"
    experiment = dict(start_time=0.0, stop_time=10.0, step_size=0.001)
    output_dependencies = {"w1_meas": ("w1",), "w2_meas": ("w2",)}
    initial_dependencies = {"w1_meas": ("w1", "noise_std", "seed"), "w2_meas": ("w2", "noise_std", "seed")}
    # the generator's state the current noise sample was drawn from (None: none drawn yet, the
    # noise is 0); the sample itself and the generator are derived from it and the parameters
    extra_state = {"_rng_state": _generator_state}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.parameter("noise_std", 0.0, "standard deviation of the noise (>= 0)", min_=0.0)
        self.parameter(
            "seed",
            0,
            f"seed of the noise generator ({SEED_RANGE[0]} .. {SEED_RANGE[1]})",
            integer=True,
            min_=SEED_RANGE[0],
            max_=SEED_RANGE[1],
        )
        self.input("w1", 0.0, "true w1")
        self.input("w2", 0.0, "true w2")
        self.output("w1_meas", "measured w1", getter=lambda: self.w1 + self._n1)
        self.output("w2_meas", "measured w2", getter=lambda: self.w2 + self._n2)
        self._n1 = self._n2 = 0.0
        self._noise = None
        self._rng_state = None

    def parameters_changed(self, name):
        self._noise = None

    @staticmethod
    def _noise_at(p):
        """The generator of ``p`` (the instance, or a state's view of it) past its current
        sample, and that sample (0, 0 before the first); ValueError names what is refused."""
        noise = MeasurementNoise(p.noise_std, p.seed)
        if p._rng_state is None:
            return noise, (0.0, 0.0)
        noise.restore(p._rng_state)
        return noise, noise.sample()

    def _generator(self):
        if self._noise is None:
            self._noise = self._noise_at(self)[0]
        return self._noise

    def _draw(self):
        noise = self._generator()
        state = noise.state()
        self._n1, self._n2 = noise.sample()
        self._rng_state = state

    def exit_initialization_mode(self):
        try:
            self._draw()
        except ValueError as exc:
            self.error(str(exc))

    def check_state(self, view):
        """The generator past the current sample, and that sample."""
        super().check_state(view)
        return self._noise_at(view)

    def state_restored(self, noise_and_sample):
        self._noise, (self._n1, self._n2) = noise_and_sample

    def _step(self, t, h):
        require_finite("w1", self.w1)
        require_finite("w2", self.w2)
        self._draw()
