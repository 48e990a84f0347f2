"""Mix.fmu (benchmark only): y = a*u1 + b*u2, a direct feedthrough of both inputs. A ring of
these is the algebraic-loop benchmark of `cstr-cosim bench`."""

from .fmi_support import FmiModel


class Mix(FmiModel):
    description = "y = a*u1 + b*u2 (direct feedthrough)"
    output_dependencies = {"y": ("u1", "u2")}
    initial_dependencies = {"y": ("u1", "u2", "a", "b")}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.parameter("a", 0.5, "weight of u1")
        self.parameter("b", 1.0, "weight of u2")
        self.input("u1", 0.0, "first input")
        self.input("u2", 0.0, "second input")
        self.output("y", "a*u1 + b*u2", getter=lambda: self.a * self.u1 + self.b * self.u2)

    def do_step(self, current_time, step_size):
        return True
