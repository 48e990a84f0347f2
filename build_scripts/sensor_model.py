"""Sensor.fmu: measurements w_meas = w + n with seeded Gaussian noise n, drawn once per
communication step (fmu_src/cstr_sfl/noise.py); a direct feedthrough of w."""
from .cstr_sfl.noise import SEED_RANGE, MeasurementNoise
from .fmi_support import FmiModel, require_finite


class Sensor(FmiModel):
    description = "Measurement of w1, w2 with additive Gaussian noise N(0, noise_std^2), held over each step"
    experiment = dict(start_time=0.0, stop_time=10.0, step_size=0.001)
    output_dependencies = {"w1_meas": ("w1",), "w2_meas": ("w2",)}
    initial_dependencies = {"w1_meas": ("w1", "noise_std", "seed"), "w2_meas": ("w2", "noise_std", "seed")}
    extra_state = ("_n1", "_n2", "_rng_state")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.parameter("noise_std", 0.0, "standard deviation of the noise (>= 0)", min_=0.0)
        self.parameter("seed", 0, f"seed of the noise generator ({SEED_RANGE[0]} .. {SEED_RANGE[1]})",
                       integer=True, min_=SEED_RANGE[0], max_=SEED_RANGE[1])
        self.input("w1", 0.0, "true w1")
        self.input("w2", 0.0, "true w2")
        self.output("w1_meas", "measured w1", getter=lambda: self.w1 + self._n1)
        self.output("w2_meas", "measured w2", getter=lambda: self.w2 + self._n2)
        self._n1 = self._n2 = 0.0
        self._noise = None
        self._rng_state = None

    def parameters_changed(self, name):
        self._noise = None

    def _generator(self):
        if self._noise is None:
            self._noise = MeasurementNoise(self.noise_std, self.seed)
            if self._rng_state is not None:
                self._noise.restore(self._rng_state)
        return self._noise

    def exit_initialization_mode(self):
        try:
            noise = self._generator()
            self._n1, self._n2 = noise.sample()
            self._rng_state = noise.state()
        except ValueError as exc:
            self.error(str(exc))

    def _set_fmu_state(self, state):
        super()._set_fmu_state(state)
        self._noise = None                 # rebuilt from the restored generator state

    def _step(self, t, h):
        require_finite("w1", self.w1)
        require_finite("w2", self.w2)
        noise = self._generator()
        self._n1, self._n2 = noise.sample()
        self._rng_state = noise.state()
