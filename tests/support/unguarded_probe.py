"""One probe of tests/guard/test_unguarded.py, run in a process of its own: opens FMUs with fmpy's
FMU2Slave, or FMU3Slave for FMI 3.0 FMUs behind the FMI 2.0 names the probes use (:class:`As2`)
(``--library`` loads that file instead of binaries/<platform>/<id>.so), runs the named probe and
prints JSON ``{"status": ..., "log": [[status, category, message], ...]}``.

A process of its own because after fmi2Fatal pythonfmu 0.7.0's instance holds dangling Python
pointers: no call, not even fmi2FreeInstance, may reach it again, so the process ends with
os._exit once the answer is printed."""

import argparse
import json
import os
import sys

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    calloc,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    free,
)
from fmpy.fmi3 import FMU3Slave
from state_envelope import envelope, payload  # run as a script, beside it

LOG = []
_keep = []


class As2:
    """An fmpy FMU3Slave under the FMI 2.0 names the probes call: setupExperiment's tolerance
    and start time go to fmi3EnterInitializationMode, Real is Float64, Integer Int32."""

    def __init__(self, fmu):
        self.fmu, self.experiment = fmu, {}

    def setupExperiment(self, tolerance=None, startTime=0.0):
        self.experiment = {"tolerance": tolerance, "startTime": startTime}

    def enterInitializationMode(self):
        self.fmu.enterInitializationMode(**self.experiment)

    def __getattr__(self, name):
        fmu = self.fmu
        return {
            "exitInitializationMode": fmu.exitInitializationMode,
            "setReal": fmu.setFloat64,
            "getReal": fmu.getFloat64,
            "setInteger": fmu.setInt32,
            "doStep": lambda t, h: fmu.doStep(t, h),
            "getFMUstate": fmu.getFMUState,
            "setFMUstate": fmu.setFMUState,
            "serializeFMUstate": fmu.serializeFMUState,
            "deSerializeFMUstate": fmu.deserializeFMUState,
        }[name]


def open_fmu(path, library=None, name="instance"):
    md = read_model_description(path)
    folder = extract(path)
    if md.fmiVersion.startswith("3"):
        # fmpy's FMU3Slave ignores libraryPath and loads binaries/<platform>/<modelIdentifier>.so:
        # another library of that folder is reached through its name
        ident = md.coSimulation.modelIdentifier
        if library:
            assert os.path.dirname(library) == "binaries/x86_64-linux" and library.endswith(".so"), library
            ident = os.path.basename(library)[:-3]
        fmu = FMU3Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=ident, instanceName=name)

        def logger3(env, status, category, message):
            LOG.append([status, (category or b"").decode(), (message or b"").decode()])

        fmu.instantiate(loggingOn=True, logMessage=logger3)
        wrapped = As2(fmu)
        wrapped.vr = {v.name: v.valueReference for v in md.modelVariables}
        return wrapped
    fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=folder,
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=name,
        libraryPath=library and os.path.join(folder, library),
    )

    def logger(env, inst, status, category, message):
        LOG.append([status, (category or b"").decode(), (message or b"").decode()])

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    _keep.append(cb)
    fmu.instantiate(loggingOn=True, callbacks=cb)
    fmu.vr = {v.name: v.valueReference for v in md.modelVariables}
    return fmu


def init(fmu, **values):
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    for name, value in values.items():
        (fmu.setInteger if isinstance(value, int) else fmu.setReal)([fmu.vr[name]], [value])
    fmu.exitInitializationMode()
    return fmu


def serialized(fmu):
    return bytes(fmu.serializeFMUstate(fmu.getFMUstate()))


def probe_bad_gain(a, b):
    fmu = a("Controller")
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([fmu.vr["k1"]], [1.0])
    fmu.exitInitializationMode()


def probe_fixed_parameter_in_step_mode(a, b):
    fmu = init(a("Reactor"))
    fmu.setReal([fmu.vr["Da1"]], [2.0])


def probe_set_an_output(a, b):
    fmu = init(a("Reactor"))
    fmu.setReal([fmu.vr["w1"]], [0.5])


def probe_integer_out_of_range(a, b):
    fmu = a("Sensor")
    fmu.setInteger([fmu.vr["seed"]], [-1])


def probe_real_out_of_range(a, b):
    fmu = a("Reference")
    fmu.setReal([fmu.vr["duration"]], [-1.0])


def probe_bad_experiment(a, b):
    fmu = a("Reactor")
    fmu.setupExperiment(tolerance=2.0, startTime=0.0)
    fmu.enterInitializationMode()  # where FMI 3.0 passes the experiment


def probe_step_before_initialization(a, b):
    a("Reactor").doStep(0.0, 0.01)


def probe_another_fmus_state(a, b):
    reactor, controller = init(a("Reactor")), init(b("Controller"))
    reactor.setFMUstate(controller.getFMUstate())


def probe_another_fmus_serialized_state(a, b):
    reactor, controller = init(a("Reactor")), init(b("Controller"))
    reactor.deSerializeFMUstate(serialized(controller))


def probe_truncated_state(a, b):
    reactor = init(a("Reactor"))
    data = serialized(reactor)
    reactor.deSerializeFMUstate(data[: len(data) // 2])


def crafted(data, edit):
    """The serialized state ``data`` with its JSON edited by ``edit(state)``, in the guard's
    envelope when there is one (tests/support/state_envelope.py), the length and CRC-32 recomputed."""
    guarded = data[:1] != b"{"
    state = json.loads(payload(data) if guarded else data)
    edit(state)
    text = json.dumps(state).encode()
    return envelope(data, text) if guarded else text


def probe_incomplete_state(a, b):
    """A state that is well formed but lacks w2."""
    reactor = init(a("Reactor"))
    reactor.setFMUstate(reactor.deSerializeFMUstate(crafted(serialized(reactor), lambda s: s.pop("w2"))))


def probe_crafted_state(a, b):
    """A well-formed state with a value every other path refuses (issue 27, item 2)."""
    reactor = init(a("Reactor"))
    reactor.setFMUstate(reactor.deSerializeFMUstate(crafted(serialized(reactor), lambda s: s.update(Da1=-1.0))))


def probe_restart_from_a_state(a, b):
    """A's state (Da1 = 2, Da2 = 0.5, after 5 steps) set into B right after instantiation:
    B continues as A (issue 27, item 1)."""
    fmu = init(a("Reactor"), Da1=2.0, Da2=0.5)
    for n in range(5):
        fmu.setReal([fmu.vr["u"]], [0.5])
        fmu.doStep(n * 0.05, 0.05)
    data = serialized(fmu)
    rows = {}
    for name, inst in (("continued", fmu), ("restored", b("Reactor"))):
        if inst is not fmu:
            inst.setFMUstate(inst.deSerializeFMUstate(data))
        rows[name] = []
        for n in range(5, 10):
            inst.doStep(n * 0.05, 0.05)
            rows[name].append(inst.getReal([inst.vr["w1"], inst.vr["w2"]]))
    return rows


def probe_nan_read(a, b):
    fmu = init(a("Controller"))
    fmu.setReal([fmu.vr["w2"]], [float("inf")])
    fmu.getReal([fmu.vr["u"]])


def probe_run(a, b):
    """A good run: rows, a state round trip, a blow-up as fmi2Discard and the restore after it."""
    fmu = init(a("Reactor"), Da1=2.0)
    rows = []
    for n in range(20):
        fmu.setReal([fmu.vr["u"]], [0.5])
        fmu.doStep(n * 0.05, 0.05)
        rows.append(fmu.getReal([fmu.vr["w1"], fmu.vr["w2"]]))
    state = fmu.deSerializeFMUstate(serialized(fmu))
    fmu.setReal([fmu.vr["u"]], [float("nan")])
    try:
        fmu.doStep(1.0, 0.05)
        discard = 0
    except FMICallException as exc:
        discard = exc.status
    fmu.setFMUstate(state)
    fmu.setReal([fmu.vr["u"]], [0.5])
    fmu.doStep(1.0, 0.05)
    return {"rows": rows, "discard": discard, "after_restore": fmu.getReal([fmu.vr["w1"]])}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("probe")
    parser.add_argument("fmus", help="folder of the FMUs")
    parser.add_argument("--library", help="the library inside the FMU to load, e.g. binaries/linux64/{id}.pythonfmu.so")
    args = parser.parse_args()

    def opener(instance):
        def open_named(name):
            lib = args.library.format(id=name) if args.library else None
            return open_fmu(os.path.join(args.fmus, f"{name}.fmu"), lib, instance)

        return open_named

    out = {"status": 0}
    try:
        result = globals()[f"probe_{args.probe}"](opener("a"), opener("b"))
        if result is not None:
            out["result"] = result
    except FMICallException as exc:
        out["status"] = exc.status
    out["log"] = LOG
    sys.stdout.write(json.dumps(out) + "\n")
    sys.stdout.flush()
    os._exit(0)  # never touch an instance again after fmi2Fatal (see the docstring)


if __name__ == "__main__":
    main()
