"""Step one FMU through fmpy by variable name (test helper; the co-simulation master does this
for whole scenarios)."""

from __future__ import annotations

import shutil
import tempfile

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave


class FmuHarness:
    def __init__(self, path, parameters: dict | None = None, start_time: float = 0.0):
        self.md = read_model_description(str(path))
        self._dir = extract(str(path), unzipdir=tempfile.mkdtemp(prefix="hamr_test_fmu_"))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self._dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="test")
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=start_time)
        for name, value in (parameters or {}).items():
            self.set(name, value)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.time = start_time

    def _refs(self, names):
        return [self.vars[n].valueReference for n in names]

    def set(self, name: str, value):
        v = self.vars[name]
        if v.type == "String":
            self.fmu.setString([v.valueReference], [str(value)])
        elif v.type == "Integer":
            self.fmu.setInteger([v.valueReference], [int(value)])
        else:
            self.fmu.setReal([v.valueReference], [float(value)])

    def set_vector(self, name: str, values, derivatives=None):
        names = [f"{name}[{k + 1}]" for k in range(len(values))]
        self.fmu.setReal(self._refs(names), list(map(float, values)))
        if derivatives is not None:
            self.fmu.setRealInputDerivatives(self._refs(names), [1] * len(names), list(map(float, derivatives)))

    def get(self, name: str) -> float:
        return self.fmu.getReal(self._refs([name]))[0]

    def get_vector(self, name: str, n: int) -> np.ndarray:
        return np.array(self.fmu.getReal(self._refs([f"{name}[{k + 1}]" for k in range(n)])))

    def step(self, dt: float):
        self.fmu.doStep(currentCommunicationPoint=self.time, communicationStepSize=dt)
        self.time += dt

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
