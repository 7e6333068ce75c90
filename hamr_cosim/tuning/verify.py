"""The gain design checked in co-simulation: the robot held on a test mount (the mechanics FMU's
`hold_chassis`, feet in the air), one leg asked to follow a step and sines of its desired leg
position by the feedback alone (the feed-forward stays neutral), through the real FMUs.

The measured step response (final value, overshoot) and the sine responses (gain against
frequency, hence the bandwidth) are set against the linear loop model's (`loop.LoopModel`).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hamr_cosim.planfile import write_plan_csv
from hamr_cosim.paths import SCENARIO_DIR

RIG_BASE = SCENARIO_DIR / "trot_10hz_cardstock_heuristic.toml"  # the FMUs and connections of the trials
HOLD_HEIGHT_MM = 5.0  # feet this far above the ground
SETTLE_S = 0.02  # the held robot settles before the test signal starts


@dataclass
class StepFigures:
    final: float  # fraction of the step
    overshoot: float  # (peak - final) / final
    rise_time_s: float  # 10 -> 90 % of the final value


@dataclass
class Verification:
    leg: str
    dof: str
    kp: float
    kd: float
    step_amplitude_mm: float
    measured_step: StepFigures
    predicted_step: StepFigures
    frequencies_hz: list
    measured_gain: list
    predicted_gain: list
    measured_bandwidth_hz: float
    predicted_bandwidth_hz: float
    notes: list = field(default_factory=list)

    def deviations(self) -> dict:
        """Relative differences measured / predicted - 1 of the bandwidth, the overshoot and the
        step's final value."""
        rel = lambda a, b: float(a / b - 1.0) if b else float("nan")  # noqa: E731
        return {"bandwidth": rel(self.measured_bandwidth_hz, self.predicted_bandwidth_hz),
                "overshoot": rel(self.measured_step.overshoot, self.predicted_step.overshoot),
                "final": rel(self.measured_step.final, self.predicted_step.final)}

    def to_json(self) -> dict:
        return {**asdict(self), "deviations": self.deviations()}


def step_figures(t: np.ndarray, y: np.ndarray, t0: float, amplitude: float) -> StepFigures:
    """Figures of a step response y(t) to a step of `amplitude` at t0 (y relative to before it)."""
    after = t >= t0
    t, y = t[after] - t0, y[after] / amplitude
    tail = t >= 0.8 * t[-1]
    final = float(np.mean(y[tail]))
    peak = float(np.max(y)) if final > 0 else float(np.min(y))
    overshoot = (peak - final) / final if final else float("nan")
    reach = lambda level: float(t[np.argmax(y >= level * final)])  # noqa: E731
    return StepFigures(final=final, overshoot=float(overshoot), rise_time_s=reach(0.9) - reach(0.1))


def sine_gain(t: np.ndarray, y: np.ndarray, frequency_hz: float, t_from: float) -> float:
    """Amplitude of the frequency_hz component of y over t >= t_from (least squares)."""
    keep = t >= t_from
    w = 2 * np.pi * frequency_hz * t[keep]
    basis = np.column_stack([np.sin(w), np.cos(w), np.ones_like(w)])
    coeff, *_ = np.linalg.lstsq(basis, y[keep], rcond=None)
    return float(np.hypot(coeff[0], coeff[1]))


def bandwidth_hz(frequencies: np.ndarray, gains: np.ndarray, dc_gain: float) -> float:
    """The frequency where the gain falls to 1/sqrt(2) of `dc_gain` (log-interpolated), NaN if never."""
    level = dc_gain / np.sqrt(2)
    below = np.flatnonzero(gains < level)
    if not len(below) or below[0] == 0:
        return float("nan")
    i = below[0]
    f0, f1, g0, g1 = np.log(frequencies[i - 1]), np.log(frequencies[i]), gains[i - 1], gains[i]
    return float(np.exp(f0 + (level - g0) * (f1 - f0) / (g1 - g0)))


def _rig(out_dir: Path, name: str, times: np.ndarray, desired: np.ndarray, leg_index: int, dof: str,
         kp: float, kd: float, model) -> Path:
    """Write the plan and the scenario of one rig run; returns the scenario file."""
    neutral = model.description.neutral_voltage
    n = len(times)
    legs = np.zeros((n, 4))
    legs[:, leg_index] = desired
    zeros = np.zeros((n, 4))
    plan = out_dir / f"{name}.plan.csv"
    write_plan_csv(plan, times, np.full((n, 8), neutral), legs if dof == "swing" else zeros,
                   legs if dof == "lift" else zeros, periodic=False, period_s=None)
    gains = {f"Kp_{d}": kp if d == dof else 0.0 for d in ("swing", "lift")}
    gains.update({f"Kd_{d}": kd if d == dof else 0.0 for d in ("swing", "lift")})
    # the held robot starts at rest: its legs in their in-air equilibrium, the chassis where it stands
    q_start = model.statics.quasi_static_configuration(np.full(8, neutral))
    q_start[:6] = model.statics.standing_equilibrium.q[:6]
    scenario = out_dir / f"{name}.toml"
    text = [f'extends = "{RIG_BASE.as_posix()}"', f'name = "{name}"',
            f'description = "held robot, {dof} loop of leg {leg_index + 1}: {name}"', f"duration_s = {times[-1]:.6g}",
            "[plan]", 'source = "file"', f'file = "{plan.as_posix()}"', "[gains]", "Kf_swing = 1.0", "Kf_lift = 1.0",
            *[f"{k} = {v!r}" for k, v in gains.items()], "ramp_time = 0.0",
            "[fmus.mechanics.parameters]", "hold_chassis = 1.0", f"initial_height_offset = {HOLD_HEIGHT_MM}",
            "start_q = [" + ", ".join(repr(float(v)) for v in q_start) + "]",
            "[output]", "flush_s = 10.0", "[metrics]", "skip_cycles = 0"]
    scenario.write_text("\n".join(text) + "\n")
    return scenario


def _leg_signal(run_dir: Path, leg_index: int, dof: str) -> tuple[np.ndarray, np.ndarray]:
    from hamr_cosim.cosim import read_results

    axis = "x" if dof == "swing" else "z"
    res = read_results(run_dir / "results.parquet", columns=[f"mechanics.leg_{axis}"])
    return res.time, res[f"mechanics.leg_{axis}[{leg_index + 1}]"]


def verify_gains(model, kp: float, kd: float, dof: str, out_dir: Path | str, leg: str = "FL",
                 step_mm: float = 0.5, frequencies_hz=(5.0, 20.0, 50.0, 80.0, 100.0, 120.0, 150.0, 200.0, 300.0, 450.0),
                 step_duration_s: float = 0.12, sine_cycles: int = 10) -> Verification:
    """Run the rig through the real FMUs and compare with the loop model (module docstring)."""
    import control

    from hamr_cosim.trial import run_scenario
    from hamr_cosim.tuning.loop import SAMPLE_S, LoopModel
    from hamr_cosim.tuning.plant import actuator_plant

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    k = model.description.leg_names.index(leg)
    notes = []

    def run(name, times, desired):
        scenario = _rig(out_dir, name, times, desired, k, dof, kp, kd, model)
        result = run_scenario(scenario, out_dir / name)
        if result.status != "ok":
            raise RuntimeError(f"rig run {name} {result.status}: {result.failure}")
        t, y = _leg_signal(out_dir / name, k, dof)
        rest = np.mean(y[(t >= SETTLE_S - 0.005) & (t < SETTLE_S)])
        return t, y - rest

    # step
    t_end = np.ceil((SETTLE_S + step_duration_s) / SAMPLE_S) * SAMPLE_S
    times = np.array([0.0, SETTLE_S - 1e-7, SETTLE_S, t_end])
    t, y = run("step", times, np.array([0.0, 0.0, step_mm, step_mm]))
    measured_step = step_figures(t, y, SETTLE_S, step_mm)

    loop = LoopModel.of(actuator_plant(model, "held"), leg, dof)
    closed = loop.closed_loop(kp, kd)
    n = int(round(step_duration_s / SAMPLE_S)) + 1
    tt = np.arange(n) * SAMPLE_S
    # the desired position changes at a sample: the rig's drive follows the sample after (as the model)
    response = np.asarray(control.forced_response(closed, tt, np.ones(n)).outputs).ravel()
    predicted_step = step_figures(tt + SETTLE_S, response, SETTLE_S, 1.0)

    # sines
    measured, predicted = [], []
    amplitude = step_mm
    for f in frequencies_hz:
        duration = np.ceil((SETTLE_S + sine_cycles / f) / SAMPLE_S) * SAMPLE_S  # whole master steps
        times = np.linspace(0.0, duration, max(int(duration / 2e-4), 50))
        desired = amplitude * np.sin(2 * np.pi * f * np.clip(times - SETTLE_S, 0.0, None))
        t, y = run(f"sine_{f:g}hz", times, desired)
        measured.append(sine_gain(t, y, f, SETTLE_S + 0.5 * sine_cycles / f) / amplitude)
        z = np.exp(1j * 2 * np.pi * f * SAMPLE_S)
        predicted.append(float(abs(np.asarray(closed(z)).ravel()[0])))
    f = np.asarray(frequencies_hz, float)
    dc_measured, dc_predicted = measured_step.final, predicted_step.final
    result = Verification(leg=leg, dof=dof, kp=kp, kd=kd, step_amplitude_mm=step_mm, measured_step=measured_step,
                          predicted_step=predicted_step, frequencies_hz=f.tolist(), measured_gain=measured,
                          predicted_gain=predicted,
                          measured_bandwidth_hz=bandwidth_hz(f, np.asarray(measured), dc_measured),
                          predicted_bandwidth_hz=bandwidth_hz(f, np.asarray(predicted), dc_predicted), notes=notes)
    (out_dir / f"verification_{dof}.json").write_text(json.dumps(result.to_json(), indent=1))
    return result
