"""Controller.fmu: the exact feedback-linearization law (fmu_src/cstr_sfl/control_law.py).

``u`` is a direct feedthrough computed from the current inputs whenever it is read, so
it is right during initialization; the integral state z advances in do_step.
"""
from pythonfmu.default_experiment import DefaultExperiment

from cstr_controller_lib.controller_base import ControllerBase
from cstr_controller_lib.cstr_sfl.control_law import exact_control


class Controller(ControllerBase):
    description = ("Exact state-feedback linearization of the CSTR: "
                   "u = (-f_v + k1*v1 + k2*v2 + k0*z)/Da1, z' = w2 - w2d (errata of the paper fixed)")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=0.001,
                                           tolerance=1e-10)

    def compute_u(self, c):
        return exact_control(self.w1, self.w2, self.w2d, self.w2d_der, self.w2d_der2, self.z,
                             c.Da1, c.Da2, c.a, c.k1, c.k2, c.k0, c.u_min, c.u_max)
