"""What an FMU is made of: its variables and its C sources."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca

from hamr_cosim.units import UnitError, parse

CAUSALITIES = ("input", "output", "parameter", "local")


@dataclass(frozen=True)
class Variable:
    name: str
    causality: str
    unit: str = "1"
    start: float | int | str | None = None
    description: str = ""
    type: str = "Real"  # Real | Integer | String
    variability: str | None = None  # default: continuous / fixed by causality and type
    macro: str | None = None  # C macro of the value reference (the vector's first element)

    def __post_init__(self):
        if self.causality not in CAUSALITIES:
            raise ValueError(f"variable {self.name}: causality {self.causality!r} not in {CAUSALITIES}")
        if self.type == "Real":
            try:
                parse(self.unit)
            except UnitError as err:
                raise ValueError(f"variable {self.name}: {err}") from None
        if self.causality in ("input", "parameter") and self.start is None:
            raise ValueError(f"variable {self.name}: {self.causality}s need a start value")


def vector(name: str, n: int, causality: str, unit: str = "1", start=None, description: str = "",
           labels: list[str] | None = None, **kwargs) -> list[Variable]:
    """name[1] ... name[n] (FMI structured naming), contiguous value references, C macro VR_NAME."""
    starts = start if isinstance(start, (list, tuple)) else [start] * n
    if len(starts) != n:
        raise ValueError(f"vector {name}: {len(starts)} start values for {n} elements")
    out = []
    for k in range(n):
        label = f" ({labels[k]})" if labels else ""
        out.append(Variable(f"{name}[{k + 1}]", causality, unit, starts[k], f"{description}{label}",
                            macro=c_macro(name) if k == 0 else None, **kwargs))
    return out


def sensor_rate(key: str) -> float:
    """A rate of the sidecar's [sensors] table (control_rate, mocap_rate), in Hz."""
    from hamr_cosim.model.description import load_description

    return load_description().sidecar.sensors[key].to("Hz")


def c_macro(name: str) -> str:
    return "VR_" + "".join(ch if ch.isalnum() else "_" for ch in name).upper()


@dataclass
class FmuSpec:
    name: str  # model identifier
    description: str
    variables: list[Variable]
    c_sources: list[Path]  # the model's hooks (define HAMR_MODEL)
    casadi_functions: list[ca.Function] = field(default_factory=list)  # generated into <name>_casadi.c
    resources: dict[str, bytes] = field(default_factory=dict)  # files packed into resources/
    n_states: int = 0  # continuous states (CVODE)
    discrete_states: int = 0  # states of a discrete model advanced per communication step
    uses_cvode: bool = False
    rel_tol: float = 1e-8
    abs_tol: float = 1e-10
    max_internal_step: float = 0.0
    discrete: bool = False  # outputs change only at communication points
    opt_level: str = "-O2"  # large generated models compile much faster at -O1
    defines: dict[str, int | float] = field(default_factory=dict)  # extra C macros for the model's hooks
    # Direct feedthrough of a model written in C (CasADi models have theirs read off their output
    # function): output base name -> the input base names it depends on within a communication
    # point; the model then implements the `outputs` hook, which the wrapper calls when inputs change.
    feedthrough: dict[str, list[str]] = field(default_factory=dict)
    # Offer the `input_hold` parameter (default 1: first-order hold from the previous sample, so a
    # sampled drive becomes continuous, one step late). Outputs then describe the end of the last
    # step and have no direct feedthrough.
    input_hold: bool = False
    # DefaultExperiment stepSize (s): the FMU's own rate. None: the control rate, at which the loop
    # runs the circuits, the mechanics, the encoder and the controller.
    step_size: float | None = None
    # Model Exchange instead of Co-Simulation: the importer integrates the n_states continuous
    # states (ode_x0, ode_rhs, ode_jac, ode_out of hamr_casadi_model.c). Each state is the value
    # of one output (`state_outputs`, in state order; checked against ode_out), and its time
    # derivative the local variable der(<output>).
    model_exchange: bool = False
    state_outputs: list[str] = field(default_factory=list)

    @property
    def default_step_size(self) -> float:
        return self.step_size if self.step_size is not None else 1.0 / sensor_rate("control_rate")

    @property
    def all_variables(self) -> list[Variable]:
        extra = []
        if self.input_hold:
            extra.append(Variable("input_hold", "parameter", start=1, type="Integer",
                                  description="0: inputs held over a step; 1: ramped from the previous "
                                              "sample (a continuous drive, one step late); set derivatives override both"))
        units = {v.name: v.unit for v in self.variables}
        extra += [Variable(derivative_name(name), "local", f"{units[name]}/s", description=f"time derivative of {name}")
                  for name in self.state_outputs]
        return self.variables + extra

    def __post_init__(self):
        names = [v.name for v in self.variables]
        dupes = {n for n in names if names.count(n) > 1}
        if dupes:
            raise ValueError(f"FMU {self.name}: duplicate variables {sorted(dupes)}")
        if self.model_exchange:
            outputs = {v.name for v in self.variables if v.causality == "output"}
            if self.input_hold or not self.n_states or len(self.state_outputs) != self.n_states:
                raise ValueError(f"FMU {self.name}: a Model Exchange FMU has continuous states, one output per state "
                                 "and no input_hold (the importer feeds its inputs continuously)")
            if not set(self.state_outputs) <= outputs:
                raise ValueError(f"FMU {self.name}: state_outputs {sorted(set(self.state_outputs) - outputs)} are not outputs")


def derivative_name(name: str) -> str:
    """FMI's structured name of a variable's time derivative."""
    return f"der({name})"
