"""Where a state counts as escaped: one rule for the FMU's integrator and the references."""

MAX_STEPS = 100000  # integrator steps (or Taylor substeps) over one interval: more is an escaping state
Y_MAX = 1e12  # |state| beyond this: the state blew up
