"""LinearController.fmu: Jacobian linearization at the setpoint w2d with pole placement at
the same closed-loop poles as the exact law (fmu_src/cstr_sfl/control_law.py)."""
from pythonfmu.default_experiment import DefaultExperiment

from cstr_linear_controller_lib.controller_base import PARAMETERS, ControllerBase
from cstr_linear_controller_lib.cstr_sfl.control_law import linear_control, linear_gains
from cstr_linear_controller_lib.cstr_sfl.plant import steady_state


class LinearController(ControllerBase):
    description = ("Linear state feedback u = u_ss - K1*(w1 - w1d) - K2*(w2 - w2d) - K3*z designed on "
                   "the Jacobian linearization of the CSTR at w2d, poles of s^2 - k2*s - k1 "
                   "(s^3 - k2*s^2 - k1*s - k0 with integral action)")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=0.001,
                                           tolerance=1e-10)

    output_dependencies = dict(ControllerBase.output_dependencies, u=("w1", "w2", "w2d"))
    initial_dependencies = dict(ControllerBase.initial_dependencies,
                                u=("w1", "w2", "w2d") + PARAMETERS + ("z_0",))

    def compute_u(self, c):
        r = self.w2d
        w1d, u_ss = steady_state(r, c.Da1, c.Da2, c.a)
        gains = linear_gains(r, c.Da1, c.Da2, c.a, c.k1, c.k2, c.k0)
        return linear_control(self.w1, self.w2, r, self.z, gains, w1d, u_ss, c.u_min, c.u_max)
