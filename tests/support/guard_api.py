"""One interface over the raw hosts of the two guards (guard_harness: FMI 2.0, guard3_harness:
FMI 3.0), for the tests that both FMU sets go through alike (the FMU-state tests of
tests/guard/test_guard_rules.py)."""

import math
from ctypes import byref

from support import guard3_harness
from support import guard_harness


# per FMU: an output read, a value set, a configuration that fmi2ExitInitializationMode refuses
PROBES = {
    "Reactor": ("w1", "u", {"Da1": 0.0}, "Da1 = 0.0"),
    "Controller": ("e2", "w1", {"k1": 1.0}, "Hurwitz"),
    "LinearController": ("e2", "w1", {"k1": 1.0}, "Hurwitz"),
    "Reference": ("w2d_der", "w2d_start", {"kind": 2, "duration": 0.0}, "duration"),
    "Sensor": ("w1_meas", "w1", {"noise_std": math.nan}, "noise_std"),
}


class Fmi2:
    number = 2
    fixture = "fmus"
    Fmu = guard_harness.Fmu

    @staticmethod
    def stepping(fmu):
        i = fmu.instance()
        assert i.setup() == 0 and i.f.fmi2EnterInitializationMode(i.c) == 0, fmu.log[-3:]
        assert i.f.fmi2ExitInitializationMode(i.c) == 0, fmu.log[-3:]
        return i

    @staticmethod
    def reals(i, *names):
        return i.get_real(*names)[1]

    @staticmethod
    def set_state(i, s):
        return i.f.fmi2SetFMUstate(i.c, s)

    @staticmethod
    def free_state(i, s):
        return i.f.fmi2FreeFMUstate(i.c, byref(s))

    @staticmethod
    def step(i, t, h):
        return i.f.fmi2DoStep(i.c, t, h, 1)


class Fmi3:
    number = 3
    fixture = "fmus3"
    Fmu = guard3_harness.Fmu

    @staticmethod
    def stepping(fmu):
        i = fmu.instance()
        assert i.enter_init() == 0 and i.exit_init() == 0, fmu.log[-3:]
        return i

    @staticmethod
    def reals(i, *names):
        return i.get_float64(*names)[1]

    @staticmethod
    def set_state(i, s):
        return i.f.fmi3SetFMUState(i.c, s)

    @staticmethod
    def free_state(i, s):
        return i.f.fmi3FreeFMUState(i.c, byref(s))

    @staticmethod
    def step(i, t, h):
        return i.do_step(t, h)[0]


VERSIONS = {2: Fmi2, 3: Fmi3}
