"""The scenario file's schema (pydantic, strict: no unknown keys, no silent type coercion).

This checks the document's shape and the values that need no FMU; `hamr_cosim.scenario.loader`
adds the cross-key checks and `hamr_cosim.cosim.system` the checks against the FMUs' model
descriptions (variables, units, causality, unconnected inputs, algebraic loops).
"""

from __future__ import annotations

import re

from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from hamr_cosim.scenario.errors import ScenarioError

ROLE_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")  # a role (an FMU in [fmus.<role>]): an identifier

# A value of an FMU variable: its type (Real/Float, Integer/Int*, Boolean, String, an Enumeration's
# item name or value) is checked against the model description in `hamr_cosim.cosim.system`; a
# list sets the elements of a vector or an FMI 3 array.
ScalarValue = bool | int | float | str
ParameterValue = ScalarValue | list[ScalarValue]


# Bounds of the scenario's numbers that no FMU decides (scenarios/README.md, "Bounds").
MAX_DURATION_S = 3600.0  # one trial
MAX_MASTER_STEPS = 10_000_000  # master steps per trial: one results row each (~1 kB of CSV), ~0.1 ms of loop each
TIME_RESOLUTION = 1e-6  # t0 + k*H keeps H to this fraction: math.ulp(start_time + duration) <= TIME_RESOLUTION * H
MIN_FREQUENCY_HZ, MAX_FREQUENCY_HZ = 0.01, 1000.0  # the gait's physically meaningful range
MAX_NAME_LENGTH = 128  # the run's folder and file names (file systems allow 255 bytes)


class _Strict(BaseModel):
    # allow_inf_nan=False: every float of the document, in lists and tables too, is finite (TOML
    # reads `nan` and `inf` as floats; no scenario value means them)
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


class RoleSpec(_Strict):
    """One FMU filling one role (`[fmus.<role>]`)."""

    fmu: str = Field(min_length=1, description="Path of the .fmu (relative: to the scenario's folder, then the project root).")
    interface: Literal["auto", "cs", "me"] = Field(
        "auto", description="Co-Simulation, Model Exchange (integrated by the master with CVODE), or auto (CS if offered)."
    )
    step: float | None = Field(None, gt=0, description="Communication step of this FMU, s (default: master.step).")
    parameters: dict[str, ParameterValue] = Field(
        default_factory=dict, description="Parameter start values of the variable's type, in the unit the FMU declares; "
                                          "a list sets name[1..n]."
    )
    inputs: dict[str, ParameterValue] = Field(
        default_factory=dict, description="Constant values of inputs that no connection feeds, of the input's type."
    )
    tolerance: float = Field(1e-6, gt=0, lt=1, description="Relative tolerance of CVODE (Model Exchange only).")
    direct_feedthrough: Literal["declared", "none"] = Field(
        "declared",
        description="'declared': from the ModelStructure (no dependency list = depends on every input, as FMI "
                    "says); 'none': the outputs are results of the FMU's last step only (outputs computed in doStep).",
    )


class Connection(_Strict):
    """`[[connections]]`: one output feeding one or more inputs. A vector name (`u_sig`) connects
    every element `u_sig[1..n]` in order."""

    source: str = Field(alias="from", min_length=1)
    to: str | list[str]
    delay: bool = Field(False, description="Feed the value of the previous communication point (breaks an algebraic loop).")
    extrapolate: bool = Field(
        False, description="Also hand the input its slope, extrapolated from the source's last two communication points "
                           "(FMI 2 input derivatives), so the FMU ramps it over its step instead of holding it.")

    @model_validator(mode="after")
    def _delay_or_extrapolate(self) -> "Connection":
        if self.delay and self.extrapolate:
            raise ValueError("a connection is either delayed or extrapolated, not both: remove one of the two keys")
        return self

    @property
    def targets(self) -> list[str]:
        return [self.to] if isinstance(self.to, str) else list(self.to)


class MasterSettings(_Strict):
    step: float = Field(0.0004, gt=0, description="Base (macro) step, s; every FMU's step is a whole multiple of it.")
    algorithm: Literal["jacobi"] = Field("jacobi", description="Stepping order (see README: the master).")
    start_time: float = Field(0.0, ge=0, description="Time of the first communication point, s (see the time resolution bound).")
    isolation: Literal["process", "none"] = Field(
        "process", description="'process': the FMUs run in a supervised worker process, so a crash or a hang of one "
                               "ends the trial as failed with its rows kept; 'none': in the master's own process.")
    step_timeout_s: float = Field(
        60.0, gt=0, le=86400, description="Wall-clock seconds one FMU call may take before the trial fails as a hang "
                                          "(isolation = 'process' only).")
    loop: Literal["compiled", "python"] = Field(
        "compiled", description="'compiled': each master step's exchange and doSteps in C where every FMU is FMI 2.0 "
                                "Co-Simulation with Real ports (else, and with 'python', the Python loop: the same "
                                "algorithm, the same results to the bit).")


# Coulomb friction coefficient of the ground.  0 is frictionless ground, Coulomb's law's limit (the
# robot slides; the planner's friction cone closes).  The paper measures 0.29 (Teflon) to 1.02 +-
# 0.20 (1200-grit sandpaper, its roughest), and dry friction between solids stays of order 1, so 5
# leaves room for sweeps and perturbations and still refuses a slipped decimal point (51 for
# 0.51).  One bound for the co-simulation and the planner: both read this table.
MAX_MU = 5.0

# The planner's time step h = 1/(f*knots) between 0.1 ms and 50 ms: the model's fastest modes are
# ~1 kHz flexure modes, the slowest gait the paper plans is 2 Hz.
MIN_STEP_MS, MAX_STEP_MS = 0.1, 50.0
# Swing clearance of the gaits: well above the closed loop's leg-z tracking error (0.2-0.6 mm RMS
# measured with the first gains), well below the lift range (leg z -1.9 ... +3.3 mm)
DEFAULT_GAIT_CLEARANCE_MM = 0.5
# Each foot's mean height over a gait cycle: without it the optimiser finds shuffles with every foot
# loaded all cycle (30 Hz on Teflon, the front pair at 30 Hz on card-stock); the trots it finds
# otherwise lift their feet 0.29-0.69 mm on average
DEFAULT_GAIT_LIFT_MM = 0.2


class Surface(_Strict):
    mu: float = Field(ge=0, le=MAX_MU, description="Coulomb friction coefficient of the ground "
                                                   "(Teflon 0.29, card-stock 0.51, 1200-grit sandpaper 1.02).")
    name: str | None = Field(None, description="A label (the planner's too).")
    role: str = Field("mechanics", description="The FMU whose parameter is set from mu.")
    parameter: str = Field("mu", description="That FMU's friction parameter.")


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
    # opt-in IPOPT choices (unset: the planner's, nlp.py): each changes IPOPT's path on this
    # non-convex problem and so may end in another local optimum (README, planner speed)
    linear_system_scaling: Literal["none", "slack-based"] | None = Field(
        None, description="IPOPT's scaling of the KKT system (the jump: 225 instead of 691 iterations, another jump "
                          "of the same cost; unset: none)")
    mu_strategy: Literal["adaptive", "monotone"] | None = Field(
        None, description="IPOPT's barrier update (10 Hz card-stock: 138 instead of 300 iterations, another gait; "
                          "unset: adaptive)")

    @property
    def ipopt_options(self) -> dict:
        """The opt-in options that are set."""
        return {k: getattr(self, k) for k in ("linear_system_scaling", "mu_strategy") if getattr(self, k) is not None}


class _PlannerKeys(_Strict):
    """The planner's keys of [plan] and their bounds, written once: the scenario's [plan] table
    (`PlanSettings`) and the planner's problem (`PlanSpec`) both are these keys."""

    behaviour: Literal["gait", "jump"] | None = Field(None, description="'gait' (periodic, eq. 16) or 'jump' (eq. 17).")
    frequency_hz: float | None = Field(None, ge=MIN_FREQUENCY_HZ, le=MAX_FREQUENCY_HZ,
                                       description="Gait (stride) frequency, Hz; also defines a cycle.")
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
    warm_start: str | None = Field(
        None, min_length=1, description="A neighbouring scenario file (another surface or cost; the same behaviour, "
                                        "knots, frequency, symmetry and jump horizon) whose plan, committed, cached or "
                                        "made first, is the initial guess instead of the heuristic (opt-in: the optimum "
                                        "reached may be another local one)")


# the keys that describe a plan to optimise (frequency_hz is every gait's: the heuristic's too)
PLANNER_KEYS = tuple(k for k in _PlannerKeys.model_fields if k != "frequency_hz")


class PlanSpec(_PlannerKeys):
    """The planner's problem: a [plan] table with source = "planned".  A problem the planner
    cannot plan raises `ScenarioError` naming the key (the loader adds the file)."""

    behaviour: Literal["gait", "jump"] = Field(description="'gait' (periodic, eq. 16) or 'jump' (eq. 17).")

    @model_validator(mode="after")
    def _behaviour_fields(self) -> "PlanSpec":
        if self.behaviour == "gait":
            if self.frequency_hz is None:
                raise ScenarioError(None, "plan.frequency_hz", "a gait needs a stride frequency.",
                                  "add `frequency_hz = 10` under [plan] (the paper's gaits: 2, 10, 30 Hz).")
            step_ms = 1e3 / (self.frequency_hz * self.knots)
            if not MIN_STEP_MS <= step_ms <= MAX_STEP_MS:
                raise ScenarioError(
                    None, "plan.frequency_hz", f"{self.frequency_hz:g} Hz with {self.knots} knots gives a time step of "
                    f"{step_ms:.3g} ms, outside {MIN_STEP_MS}..{MAX_STEP_MS} ms.",
                    f"choose a frequency between {1e3 / (MAX_STEP_MS * self.knots):.3g} and "
                    f"{1e3 / (MIN_STEP_MS * self.knots):.3g} Hz, or change plan.knots.")
            if self.gait_symmetry == "trot" and self.knots % 2:
                raise ScenarioError(None, "plan.knots", f"the trot symmetry plans half a cycle, so knots must be even (got {self.knots}).",
                                  f'use {self.knots + 1}, or set plan.symmetry = "none".')
        else:
            if self.frequency_hz is not None:
                raise ScenarioError(None, "plan.frequency_hz", "a jump has no stride frequency.",
                                  "remove the key (set plan.duration_s instead).")
            if self.symmetry == "trot":
                raise ScenarioError(None, "plan.symmetry", "the trot symmetry is a gait's.", "remove the key for a jump.")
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


class PlanSettings(_PlannerKeys):
    """`[plan]`: where the controller's plan comes from, and with source = "planned" the planner's
    problem (the keys of `PlanSpec`; checked with the scenario in `hamr_cosim.scenario.loader`)."""

    source: Literal["heuristic", "file", "planned", "none"] = "none"
    file: str | None = Field(None, description="Plan CSV (source = 'file').")
    options: dict[str, bool | int | float | str] = Field(
        default_factory=dict, description="Keyword arguments of the heuristic gait generator."
    )
    role: str = "controller"
    parameter: str = "plan_file"

    @property
    def planner_keys_set(self) -> list[str]:
        """The planner's keys the file gives (in the schema's order)."""
        return [k for k in PLANNER_KEYS if k in self.model_fields_set]

    def problem(self) -> PlanSpec:
        """The planner's problem of this table; a `ScenarioError` naming the key (not the file)
        for one the planner cannot plan."""
        if self.behaviour is None:
            raise ScenarioError(None, "plan.behaviour", "a plan to optimise needs its behaviour.",
                                'add `behaviour = "gait"` (or "jump") under [plan].')
        return PlanSpec(**{k: getattr(self, k) for k in _PlannerKeys.model_fields})


# the [plan] keys a warm start's neighbour must share: they fix the NLP's layout (variables, knots,
# the time step of a gait, the jump's bounds on h), so the neighbour's plan is a point of this NLP
WARM_START_SHARED = ("behaviour", "knots", "frequency_hz", "gait_symmetry", "duration_s")


@dataclass(frozen=True)
class PlanScenario:
    """What the planner plans: the scenario's name (the plan's), its surface and its [plan];
    warm_start: the neighbour whose plan is the initial guess ([plan] warm_start, checked by the
    loader to share `WARM_START_SHARED`)."""

    name: str
    surface: Surface
    plan: PlanSpec
    warm_start: "PlanScenario | None" = None

    def warm_start_mismatch(self, neighbour: "PlanScenario") -> list[str]:
        """The layout keys in which a neighbour differs from this problem (`WARM_START_SHARED`;
        the jump's horizon only for jumps, a gait's frequency only for gaits)."""
        keys = [k for k in WARM_START_SHARED if getattr(self.plan, k) != getattr(neighbour.plan, k)]
        if self.plan.behaviour == "gait":
            keys = [k for k in keys if k != "duration_s"]  # the heuristic jump's horizon: not a gait's
        return keys


class Gains(_Strict):
    role: str = "controller"
    Kf_swing: float | None = None
    Kf_lift: float | None = None
    Kp_swing: float | None = None
    Kp_lift: float | None = None
    Kd_swing: float | None = None
    Kd_lift: float | None = None
    ramp_time: float | None = Field(None, ge=0, description="Voltage ramp at the start, s; at most the trial's duration.")

    def as_parameters(self) -> dict[str, float]:
        return {k: v for k, v in self.model_dump(exclude={"role"}).items() if v is not None}


class Output(_Strict):
    # plain file names in the run folder, none of the run's own files (checked by the loader)
    results: str = Field("results.parquet", pattern=r"\.parquet$", max_length=MAX_NAME_LENGTH,
                         description="Tabular results (Parquet, units in its schema metadata), in the run folder.")
    csv: bool = Field(False, description="Also write the results as CSV beside them (same name, .csv; "
                                         "units in .columns.json), after the trial.")
    mantissa_bits: int = Field(36, ge=10, le=52, description="Bits of float64 mantissa the signals keep in the results "
                                                             "file (52: all; 36: relative error <= 7e-12); time is exact.")
    rrd: str = Field("trial.rrd", pattern=r"\.rrd$", max_length=MAX_NAME_LENGTH, description="Rerun recording, in the run folder.")
    metrics: str = Field("metrics.json", pattern=r"\.json$", max_length=MAX_NAME_LENGTH)
    record: list[str] = Field(default_factory=list, description="Extra 'role.variable' outputs to record.")
    flush_s: float = Field(0.1, gt=0, le=60, description="Hand the results to the OS every this many simulated seconds "
                                                       "(and at least every 0.5 s of wall time).")


class MetricSignals(_Strict):
    """Which recorded signals the metrics read (role.variable; vectors by base name)."""

    skip_cycles: int = Field(2, ge=0, description="Initial (ramp) cycles left out of the steady-state figures.")
    body_x: str = "mechanics.com_x"
    body_y: str = "mechanics.com_y"
    body_z: str = "mechanics.com_z"
    roll: str = "mechanics.chassis_roll"
    pitch: str = "mechanics.chassis_pitch"
    yaw: str = "mechanics.chassis_yaw"
    foot_x: str = "mechanics.foot_x"
    marker_x: str = "mechanics.marker_x"
    leg_planned_x: str = "controller.leg_des_x"
    leg_planned_z: str = "controller.leg_des_z"
    leg_true_x: str = "mechanics.leg_x"
    leg_true_z: str = "mechanics.leg_z"
    leg_est_x: str = "encoder.leg_est_x"
    leg_est_z: str = "encoder.leg_est_z"
    drive_voltage: str = "controller.u_sig"
    drive_current: str = "piezo_drive.i_shunt"


class Scenario(_Strict):
    # the run folder is runs/<name>: no path separators, and no leading dot ('.', '..', hidden)
    name: str = Field(min_length=1, max_length=MAX_NAME_LENGTH, pattern=r"^[A-Za-z0-9_-][A-Za-z0-9_.-]*$")
    description: str = ""
    duration_s: float | None = Field(None, gt=0)  # <= MAX_DURATION_S, checked with the duration in cycles
    duration_cycles: float | None = Field(None, gt=0, le=100000)
    master: MasterSettings = Field(default_factory=MasterSettings)
    fmus: dict[str, RoleSpec] = Field(min_length=1)
    connections: list[Connection] = Field(default_factory=list)
    surface: Surface | None = None
    plan: PlanSettings = Field(default_factory=PlanSettings)
    gains: Gains | None = None
    output: Output = Field(default_factory=Output)
    metrics: MetricSignals = Field(default_factory=MetricSignals)
