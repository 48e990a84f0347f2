"""Run an .ssp in libcosim (libcosimpy) and print its trace as CSV on stdout.

    python run_libcosim.py SYSTEM.ssp STOP_TIME COMPONENT.VARIABLE ...

Runs in the libcosim host venv (tests/support/host_venvs.py), not in ours: it imports nothing of this
project. The step is the one the SSP's ``com.opensimulationplatform`` annotation gives (no
step passed to libcosim). One row per communication point after the first step (libcosim initializes
inside its first step, so the values at the start time are not observable), values in repr.
libcosim's own log (level WARNING and above) goes to stderr.
"""

import sys

from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver


def main(ssp, stop_time, names):
    log_output_level(CosimLogLevel.WARNING)
    execution = CosimExecution.from_ssp_file(ssp)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    columns = []
    for name in names:
        comp, var = name.split(".", 1)
        index = execution.slave_index_from_instance_name(comp)
        refs = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
        columns.append((index, refs[var]))

    def row():
        t = execution.status().current_time * 1e-9
        values = [observer.last_real_values(i, [r])[0] for i, r in columns]
        print(",".join(repr(float(x)) for x in [t, *values]))

    print(",".join(["time", *names]))
    stop_ns = round(float(stop_time) * 1e9)
    while execution.status().current_time < stop_ns:
        execution.step(1)
        row()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3:])
