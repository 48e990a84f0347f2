"""Open a real FMU with fmpy's FMU2Slave, capturing its log messages."""

import contextlib
import shutil

from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    calloc,
    free,
)


class Slave:
    """An instantiated FMU2Slave with ``vr`` (name -> value reference) and ``log`` (messages)."""

    def __init__(self, path, instance_name="instance", unzip_dir=None):
        self.md = read_model_description(path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.log = []
        self._own_dir = unzip_dir is None
        self.dir = unzip_dir or extract(path)
        self.fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=self.dir,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=instance_name,
        )

        def logger(env, name, status, category, message):
            self.log.append((status, category.decode(), message.decode()))

        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu.instantiate(loggingOn=True, callbacks=self._callbacks)

    def set(self, **values):
        for name, value in values.items():
            if self.md_var(name).type == "Integer":
                self.fmu.setInteger([self.vr[name]], [int(value)])
            else:
                self.fmu.setReal([self.vr[name]], [float(value)])

    def get(self, *names):
        return self.fmu.getReal([self.vr[n] for n in names])

    def md_var(self, name):
        return next(v for v in self.md.modelVariables if v.name == name)

    def init(self, start_time=0.0, tolerance=None, **values):
        self.fmu.setupExperiment(startTime=start_time, tolerance=tolerance)
        self.fmu.enterInitializationMode()
        self.set(**values)
        self.fmu.exitInitializationMode()
        return self

    def close(self):
        with contextlib.suppress(Exception):
            self.fmu.terminate()
        with contextlib.suppress(Exception):
            self.fmu.freeInstance()
        if self._own_dir:
            shutil.rmtree(self.dir, ignore_errors=True)


@contextlib.contextmanager
def open_slave(path, instance_name="instance", unzip_dir=None):
    s = Slave(path, instance_name, unzip_dir)
    try:
        yield s
    finally:
        s.close()
