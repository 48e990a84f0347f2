"""Run an .ssp in OMSimulator (its Python API, OMSimulator 3) and write its trace as CSV.

    python run_omsimulator.py [--OPTION=VALUE ...] SYSTEM.ssp STOP_TIME OUT.csv COMPONENT.VARIABLE ...

Runs in the OMSimulator host venv (tests/support/host_venvs.py), not in ours: it imports nothing of
this project. Start time, solver and step are the ones OMSimulator reads from the SSP (its
``org.openmodelica`` annotations); nothing is overridden but the stop time and the result
file: OMSimulator's own CSV of every variable goes to OUT's folder as ``<OUT stem>_res.csv``
(12 digits; writing it reads every variable, as a user's run does). OUT holds one row per
communication point, from the values after initialization, read with getValue, in repr.
OMSimulator's own log goes to stdout and stderr; the fixed step OMSimulator's API set from
the SSP is printed as ``fixed step: ...`` (from its recorded API calls). Leading ``--OPTION=VALUE``
arguments are OMSimulator's own command-line options (``oms_setCommandLineOption``), set first.
"""

import re
import sys
from pathlib import Path

from OMSimulator import SSP, CRef
from OMSimulator.capi import Capi, Status


def main(ssp, stop_time, out, names):
    model = SSP(ssp).instantiate()
    steps = re.findall(r"oms_setFixedStepSize\(\"[^\"]*\", ([^)]*)\)", "\n".join(model.apiCall))
    print(f"fixed step: {', '.join(steps) or 'none'}", flush=True)
    model.setResultFile(str(Path(out).with_name(Path(out).stem + "_res.csv")))
    model.setStopTime(float(stop_time))
    crefs = [CRef(str(model.system.name), *n.split(".", 1)) for n in names]
    model.initialize()
    with open(out, "w") as f:
        f.write(",".join(["time", *names]) + "\n")

        def row():
            values = [model.getTime(), *(model.getValue(c) for c in crefs)]
            f.write(",".join(repr(float(x)) for x in values) + "\n")

        row()
        while model.getTime() < float(stop_time) - 1e-12:
            model.doStep()
            row()
    model.terminate()
    model.delete()


if __name__ == "__main__":
    args = sys.argv[1:]
    while args and args[0].startswith("--"):
        if Capi.setCommandLineOption(args[0]) != Status.ok:
            sys.exit(f"OMSimulator refused the option {args[0]}")
        print(f"option: {args.pop(0)}", flush=True)
    main(args[0], args[1], args[2], args[3:])
