"""Scenario files for planning: the `[surface]` and `[plan]` tables, validated strictly.

    name = "gait-10hz-cardstock"
    [surface]
    name = "cardstock"        # optional label
    mu = 0.51
    [plan]
    behaviour = "gait"        # or "jump"
    frequency_hz = 10
    knots = 30
    [plan.weights]
    Q11 = 20.0
    c1 = 20.0
    alpha = 100.0

Other top-level tables (`fmus`, `connections`, `output`, `duration_cycles`, `controller`, …) belong
to the co-simulation master and are ignored here; the master reuses `PlanSpec` for `[plan]`.
A bad file raises `ScenarioError` with one message naming the file, the key and the fix.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

# Bounds that keep a plan meaningful: h = 1/(f·knots) between 0.1 ms and 50 ms (the model's fastest
# modes are ~1 kHz flexure modes, the slowest gait the paper plans is 2 Hz).
MIN_STEP_MS, MAX_STEP_MS = 0.1, 50.0
# Swing clearance of the gaits: well above the closed loop's leg-z tracking error (0.2-0.6 mm RMS
# measured with the first gains), well below the lift range (leg z -1.9 ... +3.3 mm)
DEFAULT_GAIT_CLEARANCE_MM = 0.5
# Each foot's mean height over a gait cycle: without it the optimiser finds shuffles with every foot
# loaded all cycle (30 Hz on Teflon, the front pair at 30 Hz on card-stock); the trots it finds
# otherwise lift their feet 0.29-0.69 mm on average
DEFAULT_GAIT_LIFT_MM = 0.2


class ScenarioError(ValueError):
    """A scenario file is malformed; the message names the file, the key and the fix."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class SurfaceSpec(_Strict):
    mu: float = Field(gt=0.0, le=5.0, description="Coulomb friction coefficient (Teflon 0.29, card-stock 0.51, sandpaper 1.02)")
    name: str | None = None


class Weights(_Strict):
    Q11: float = Field(20.0, gt=0.0, description="terminal weight on the chassis x goal (paper: 10..50)")
    c1: float = Field(20.0, ge=0.0, description="velocity-difference weight (paper: 10..50)")
    alpha: float = Field(100.0, gt=0.0, description="exact penalty on the complementarity slacks (paper: ~1e2)")
    apex: float = Field(10.0, gt=0.0, description="jump: terminal weight on the COM height and vertical velocity")
    swing_input: float = Field(1.0, ge=0.0, description="jump: R, input cost on the swing actuators (normalised drive)")
    slide: float = Field(0.0, ge=0.0, description="cost per mm the feet slide over a cycle (0: the paper's cost only)")


class SolverSpec(_Strict):
    max_iter: int = Field(1500, ge=1, le=100000)
    tol: float = Field(1e-8, gt=0.0, lt=1e-2)


class PlanSpec(_Strict):
    behaviour: Literal["gait", "jump"]
    frequency_hz: float | None = Field(None, gt=0.0, description="gait stride frequency")
    knots: int = Field(30, ge=4, le=400, description="gait: intervals per cycle; jump: intervals over the horizon")
    goal_mm: float = Field(10.0, description="gait: chassis advance per cycle of the goal state x_g")
    apex_mm: float = Field(24.0, gt=0.0, description="jump: COM apex height of the goal state")
    duration_s: float = Field(0.09, gt=0.0, le=1.0, description="jump: horizon (initial; h is a decision variable)")
    symmetry: Literal["trot", "none"] | None = Field(
        None, description="gait: 'trot' plans half a cycle, the other half its mirror image (default); 'none' the whole cycle")
    clearance_mm: float | None = Field(
        None, ge=0.0, le=5.0, description="swing clearance d: an unloaded foot is at least this high (gait default 0.5; 0: off)")
    clearance_load_mN: float = Field(
        1.0, gt=0.0, le=14.0, description="a foot carrying at least this normal force may stay on the ground")
    friction_margin: float = Field(1.0, gt=0.0, le=1.0, description="the plan uses friction up to this fraction of mu")
    lift_mm: float | None = Field(
        None, ge=0.0, le=5.0, description="each foot's height averaged over the cycle at least this (gait default 0.2; 0: off)")
    weights: Weights = Field(default_factory=Weights)
    solver: SolverSpec = Field(default_factory=SolverSpec)

    @model_validator(mode="after")
    def _behaviour_fields(self) -> "PlanSpec":
        if self.behaviour == "gait":
            if self.frequency_hz is None:
                raise ValueError("plan.frequency_hz: a gait needs a stride frequency (the paper's are 2, 10, 30 Hz)")
            step_ms = 1e3 / (self.frequency_hz * self.knots)
            if not MIN_STEP_MS <= step_ms <= MAX_STEP_MS:
                raise ValueError(
                    f"plan.frequency_hz: {self.frequency_hz} Hz with {self.knots} knots gives a time step of "
                    f"{step_ms:.3g} ms, outside {MIN_STEP_MS}..{MAX_STEP_MS} ms; choose a frequency between "
                    f"{1e3 / (MAX_STEP_MS * self.knots):.3g} and {1e3 / (MIN_STEP_MS * self.knots):.3g} Hz or change plan.knots"
                )
            if self.gait_symmetry == "trot" and self.knots % 2:
                raise ValueError(f"plan.knots: the trot symmetry plans half a cycle, so knots must be even (got "
                                 f"{self.knots}); use {self.knots + 1}, or set plan.symmetry = \"none\"")
        else:
            if self.frequency_hz is not None:
                raise ValueError("plan.frequency_hz: a jump has no stride frequency; remove the key (set plan.duration_s instead)")
            if self.symmetry == "trot":
                raise ValueError("plan.symmetry: the trot symmetry is a gait's; remove the key for a jump")
        return self

    @property
    def gait_symmetry(self) -> str:
        """The layout's symmetry: a gait's default is the trot's glide reflection."""
        if self.behaviour != "gait":
            return "none"
        return self.symmetry or "trot"

    @property
    def mean_lift_mm(self) -> float:
        """The lift requirement: 0.2 mm for gaits unless set (a foot in the air a quarter of the
        cycle at the clearance height meets it twice over), off for the jump."""
        if self.lift_mm is not None:
            return self.lift_mm
        return DEFAULT_GAIT_LIFT_MM if self.behaviour == "gait" else 0.0

    @property
    def swing_clearance_mm(self) -> float:
        """d of the clearance condition: 0.5 mm for gaits unless set, off for the jump unless set."""
        if self.clearance_mm is not None:
            return self.clearance_mm
        return DEFAULT_GAIT_CLEARANCE_MM if self.behaviour == "gait" else 0.0


class PlanScenario(BaseModel):
    """The planning part of a scenario file (everything else in the file is the master's)."""

    model_config = ConfigDict(extra="ignore")
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    surface: SurfaceSpec
    plan: PlanSpec
    path: Path | None = None


def _describe(err: ValidationError, path: Path) -> str:
    first = err.errors()[0]
    key = ".".join(str(p) for p in first["loc"])
    message = first["msg"]
    if first["type"] == "extra_forbidden":
        section = key.rsplit(".", 1)[0] if "." in key else ""
        model = {"surface": SurfaceSpec, "plan": PlanSpec, "plan.weights": Weights, "plan.solver": SolverSpec}.get(section)
        known = ", ".join(model.model_fields) if model else ""
        fix = f"remove it or use one of: {known}" if known else "remove it"
        return f"{path}: unknown key '{key}'; {fix}"
    if first["type"] == "missing":
        return f"{path}: key '{key}' is missing; add it (see scenarios/README.md)"
    if message.startswith("Value error, "):
        message = message[len("Value error, "):]
        return f"{path}: {message}"
    return f"{path}: key '{key}': {message}; fix the value (see scenarios/README.md)"


# [plan] keys of the co-simulation master (how the controller gets its plan), not the planner's
MASTER_PLAN_KEYS = ("source", "file", "options", "role", "parameter")
MASTER_SURFACE_KEYS = ("role", "parameter")  # which FMU parameter the master sets from mu


def parse_scenario(data: dict, path: Path | str = "<scenario>") -> PlanScenario:
    path = Path(path)
    tables = {k: data[k] for k in ("name", "surface", "plan") if k in data}
    if isinstance(tables.get("plan"), dict):
        tables["plan"] = {k: v for k, v in tables["plan"].items() if k not in MASTER_PLAN_KEYS}
    if isinstance(tables.get("surface"), dict):
        tables["surface"] = {k: v for k, v in tables["surface"].items() if k not in MASTER_SURFACE_KEYS}
    try:
        scenario = PlanScenario.model_validate(tables)
    except ValidationError as err:
        raise ScenarioError(_describe(err, path)) from None
    scenario.path = path
    return scenario


def load_scenario(path: Path | str) -> PlanScenario:
    from hamr_cosim.scenario import ScenarioError as CosimScenarioError
    from hamr_cosim.scenario.loader import read_scenario_document

    path = Path(path)
    try:
        data = read_scenario_document(path)  # the same reading as the master's, `extends` included
    except CosimScenarioError as err:
        raise ScenarioError(str(err)) from None
    return parse_scenario(data, path)
