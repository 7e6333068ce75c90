"""The scenario file's schema (pydantic, strict: no unknown keys, no silent type coercion).

This checks the document's shape and the values that need no FMU; `hamr_cosim.scenario.loader`
adds the cross-key checks and `hamr_cosim.cosim.system` the checks against the FMUs' model
descriptions (variables, units, causality, unconnected inputs, algebraic loops).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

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


class Master(_Strict):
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


class Surface(_Strict):
    mu: float = Field(ge=0, le=10, description="Coulomb friction coefficient of the ground.")
    name: str | None = Field(None, description="A label (the planner's too).")
    role: str = "mechanics"
    parameter: str = "mu"


class Plan(_Strict):
    source: Literal["heuristic", "file", "planned", "none"] = "none"
    file: str | None = Field(None, description="Plan CSV (source = 'file').")
    frequency_hz: float | None = Field(None, ge=MIN_FREQUENCY_HZ, le=MAX_FREQUENCY_HZ,
                                       description="Gait frequency; also defines a cycle.")
    options: dict[str, bool | int | float | str] = Field(
        default_factory=dict, description="Keyword arguments of the heuristic gait generator."
    )
    role: str = "controller"
    parameter: str = "plan_file"
    # source = "planned": the planner's problem (hamr_cosim.planner.spec.PlanSpec), planned at run
    # time or taken from the plan cache
    behaviour: Literal["gait", "jump"] | None = None
    knots: int | None = None
    goal_mm: float | None = None
    apex_mm: float | None = None
    duration_s: float | None = None
    symmetry: str | None = None
    clearance_mm: float | None = None
    clearance_load_mN: float | None = None
    friction_margin: float | None = None
    lift_mm: float | None = None
    weights: dict[str, float] | None = None
    solver: dict[str, float | int] | None = None

    @model_validator(mode="after")
    def _planner_problem(self) -> "Plan":
        planner_keys = {k: getattr(self, k) for k in PLANNER_KEYS if getattr(self, k) is not None}
        if self.source == "planned":
            from hamr_cosim.planner.spec import PlanSpec

            try:
                PlanSpec.model_validate({**planner_keys, "frequency_hz": self.frequency_hz})
            except ValidationError as err:
                first = err.errors()[0]
                where = ".".join(str(x) for x in first["loc"])
                raise ValueError(f"planned plan: {where}: {first['msg'].removeprefix('Value error, ')}") from None
        elif planner_keys:
            raise ValueError(f"{', '.join(planner_keys)} describe a plan to optimise: set source = \"planned\"")
        return self

    def planner_table(self) -> dict:
        """The [plan] table as the planner reads it."""
        table = {k: getattr(self, k) for k in PLANNER_KEYS if getattr(self, k) is not None}
        if self.frequency_hz is not None:
            table["frequency_hz"] = self.frequency_hz
        return table


PLANNER_KEYS = ("behaviour", "knots", "goal_mm", "apex_mm", "duration_s", "symmetry", "clearance_mm",
                "clearance_load_mN", "friction_margin", "lift_mm", "weights", "solver")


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
    master: Master = Field(default_factory=Master)
    fmus: dict[str, RoleSpec] = Field(min_length=1)
    connections: list[Connection] = Field(default_factory=list)
    surface: Surface | None = None
    plan: Plan = Field(default_factory=Plan)
    gains: Gains | None = None
    output: Output = Field(default_factory=Output)
    metrics: MetricSignals = Field(default_factory=MetricSignals)
