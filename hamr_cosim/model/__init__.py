"""The HAMR-VI symbolic model, generated from mechanical/hamr_vi/{hamr_vi.urdf, hamr_vi.toml}.

    from hamr_cosim.model import load_model
    model = load_model()
    model.kinematics.functions["c"](q)        # loop constraints
    model.variational.del_residual(...)       # DEL residual of eq. 9
    model.statics.standing_equilibrium.com    # standing COM

Everything is built lazily from the description; `load_model()` caches one model per sidecar file.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache
from pathlib import Path

from hamr_cosim.model.configuration import Statics
from hamr_cosim.model.description import DEFAULT_SIDECAR, RobotDescription, load_description
from hamr_cosim.model.dynamics import Dynamics
from hamr_cosim.model.kinematics import Kinematics
from hamr_cosim.model.variational import Variational, VariationalStepper


@dataclass
class HamrModel:
    description: RobotDescription

    @cached_property
    def kinematics(self) -> Kinematics:
        return Kinematics(self.description)

    @cached_property
    def dynamics(self) -> Dynamics:
        return Dynamics(self.kinematics)

    @cached_property
    def variational(self) -> Variational:
        return Variational(self.dynamics)

    @cached_property
    def statics(self) -> Statics:
        return Statics(self.dynamics)

    def stepper(self, h: float, fixed_base: bool = False, conservative: bool = False) -> VariationalStepper:
        return VariationalStepper(self.variational, h, fixed_base=fixed_base, conservative=conservative)


@lru_cache(maxsize=4)
def load_model(sidecar: Path | str = DEFAULT_SIDECAR) -> HamrModel:
    return HamrModel(load_description(Path(sidecar).resolve()))


__all__ = ["HamrModel", "load_model", "load_description", "RobotDescription"]
