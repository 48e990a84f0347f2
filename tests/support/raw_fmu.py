"""What the raw hosts of the two guards (guard_harness: FMI 2.0, guard3_harness: FMI 3.0) share:
an FMU unzipped into a folder of its own, its model description read (``vars``: name ->
(value reference, type, causality, variability)), its library loaded with the GIL held (PyDLL),
its log captured by the version's logger; an instance's value references by name."""

import ctypes
import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET


class RawFmu:
    prefix = "raw_fmu_"  # the version's: the temporary folder's prefix,
    platform = "linux64"  # the binaries' folder,
    token_attribute = "guid"  # the attribute the instance must be given

    @staticmethod
    def type_of(sv):
        """The variable's type name (FMI 2.0: its child element; FMI 3.0: the element)."""
        return sv[0].tag

    def __init__(self, path):
        self.dir = Path(tempfile.mkdtemp(prefix=self.prefix))
        with zipfile.ZipFile(path) as z:
            z.extractall(self.dir)
        root = ET.parse(self.dir / "modelDescription.xml").getroot()
        self.guid = root.get(self.token_attribute)
        self.id = root.find("CoSimulation").get("modelIdentifier")
        self.vars = {}
        for sv in root.find("ModelVariables"):
            self.vars[sv.get("name")] = (
                int(sv.get("valueReference")),
                self.type_of(sv),
                sv.get("causality", "local"),
                sv.get("variability"),
            )
        self.lib = ctypes.PyDLL(str(self.dir / "binaries" / self.platform / f"{self.id}.so"))
        self.log = []

    def close(self):
        shutil.rmtree(self.dir, ignore_errors=True)


class RawInstance:
    def __init__(self, fmu, c):
        self.fmu, self.c, self.f = fmu, c, fmu.lib

    def vr(self, name):
        return self.fmu.vars[name][0]
