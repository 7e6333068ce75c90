"""Heuristic open-loop drives for HAMR-VI: the trot and the vertical jump of the parameter sheet §8.

They are written as actuator tip *deflections* (mm) and turned into voltages with the model's
quasi-static gain: with the chassis held, deflection ≈ Fs / K_total, so dq_act/du per actuator is
read off `Statics.quasi_static_configuration` (it includes the sign of each actuator's
orientation, so no sign is hand-tuned here).  Desired leg x/z are the leg positions of the
consistent configuration with those deflections (the model's forward kinematics).

Signs are read off the model (`transmission_signs`), not assumed: positive lift deflection moves
every foot up (leg z ≈ +13.9 × deflection); positive swing deflection moves the front feet backward
(leg x ≈ -14.2 × deflection) but the rear feet forward (the rear legs mirror x).

They are written as plan playback files by hamr_cosim.planfile.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hamr_cosim.planfile import write_plan_csv

# [CG] trot: diagonal pairs FL+RR vs RL+FR, (swing, lift) phase per leg in leg order FL, RL, FR, RR
TROT_PHASES = ((0.0, 0.0), (np.pi, np.pi), (np.pi, np.pi), (0.0, 0.0))
SWING_AMPLITUDE_MM = 0.175  # [CG] SWINGAMP, actuator tip deflection
LIFT_AMPLITUDE_MM = 0.15  # [CG] LIFTAMP
JUMP_LIFT_FORCE_N = 0.35  # [CG] FmaxL of the heuristic jump



@dataclass
class HeuristicTrajectory:
    """A drive sampled at knots.  times_s: (N,), u: (N, 8) V, leg_x / leg_z: (N, 4) mm (body frame)."""

    times_s: np.ndarray
    u: np.ndarray
    leg_x: np.ndarray
    leg_z: np.ndarray
    deflections: np.ndarray  # (N, 8) mm, the actuator tip deflections the drive aims at
    periodic: bool
    period_s: float | None
    meta: dict = field(default_factory=dict)

    def write_csv(self, path: Path | str) -> Path:
        return write_plan_csv(path, self.times_s, self.u, self.leg_x, self.leg_z, self.periodic, self.period_s)


def _model(model):
    if model is None:
        from hamr_cosim.model import load_model

        model = load_model()
    return model


_GAINS: dict[int, np.ndarray] = {}


def _quasi_static_gains(model) -> np.ndarray:
    d = model.description
    u0 = np.full(8, d.neutral_voltage)
    q0 = model.statics.quasi_static_configuration(u0)
    act = model.dynamics.actuator_index
    step = 20.0  # V: large enough to be far from solver noise, small enough to stay linear
    gains = np.zeros(8)
    for i in range(8):
        u = u0.copy()
        u[i] += step
        q = model.statics.quasi_static_configuration(u)
        gains[i] = (q[act[i]] - q0[act[i]]) / step
    return gains


def actuator_gains(model=None) -> np.ndarray:
    """Quasi-static tip deflection per volt (mm/V) of each actuator about the neutral voltage (chassis held)."""
    model = _model(model)
    if id(model) not in _GAINS:  # models are cached singletons (load_model), so id() is a stable key
        _GAINS[id(model)] = _quasi_static_gains(model)
    return _GAINS[id(model)]


def deflections_to_voltages(deflections: np.ndarray, model=None) -> np.ndarray:
    """Voltages (V) whose quasi-static deflections are `deflections` (mm, actuator order), clipped to the drive range."""
    model = _model(model)
    u = model.description.neutral_voltage + np.asarray(deflections, float) / actuator_gains(model)
    return np.clip(u, *model.description.signal_range)


def legs_of_deflections(deflections: np.ndarray, model=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Consistent configurations (chassis at the origin) for rows of deflections; returns (q, leg_x, leg_z)."""
    model = _model(model)
    leg_fn = model.kinematics.functions["leg_position"]
    qs, xs, zs = [], [], []
    guess = None
    for row in np.atleast_2d(deflections):
        q = model.statics.consistent_configuration(row, chassis_pose=np.zeros(6), guess=guess)
        guess = q
        legs = np.asarray(leg_fn(q))
        qs.append(q)
        xs.append(legs[0])
        zs.append(legs[2])
    return np.asarray(qs), np.asarray(xs), np.asarray(zs)


def transmission_signs(model=None) -> np.ndarray:
    """Sign of d(leg x)/d(swing deflection) and d(leg z)/d(lift deflection) per actuator, from the model.

    The legs are mirrored with mirrored axes, so the lift sign is the same for all legs but the
    swing sign is not: mirroring x for the rear legs flips it (positive swing deflection moves a
    front foot backward and a rear foot forward).
    """
    model = _model(model)
    step = 0.05  # mm of tip deflection: a small, well-resolved finite difference
    leg_fn = model.kinematics.functions["leg_position"]
    base = np.asarray(leg_fn(model.statics.consistent_configuration(np.zeros(8))))
    signs = np.zeros(8)
    for i in range(8):
        deflection = np.zeros(8)
        deflection[i] = step
        moved = np.asarray(leg_fn(model.statics.consistent_configuration(deflection)))
        axis = 0 if i % 2 == 0 else 2
        signs[i] = np.sign(moved[axis, i // 2] - base[axis, i // 2])
    return signs


def trot_deflections(times_s: np.ndarray, frequency_hz: float, swing_amplitude_mm: float = SWING_AMPLITUDE_MM,
                     lift_amplitude_mm: float = LIFT_AMPLITUDE_MM, phases=TROT_PHASES, model=None) -> np.ndarray:
    """Sinusoidal trot, designed in foot space and mapped to deflections with the model's signs.

    Foot x ∝ -sin(θ + φ_s) moves backward while cos(θ + φ_s) > 0; foot z ∝ -cos(θ + φ_l) is the
    lift shifted a quarter cycle back, so each foot is down exactly while it moves backward
    (stance, propelling the body forward) and up while it swings forward.
    """
    signs = transmission_signs(model)
    theta = 2 * np.pi * frequency_hz * np.asarray(times_s, float)
    out = np.zeros((len(theta), 8))
    for leg, (phase_swing, phase_lift) in enumerate(phases):
        out[:, 2 * leg] = -signs[2 * leg] * swing_amplitude_mm * np.sin(theta + phase_swing)
        out[:, 2 * leg + 1] = -signs[2 * leg + 1] * lift_amplitude_mm * np.cos(theta + phase_lift)
    return out


def actuator_travel_mm(model=None) -> float:
    """How far an actuator may deflect either way (mm): the tightest limit of its prismatic joint."""
    d = _model(model).description
    return min(min(abs(d.joints[n].lower), abs(d.joints[n].upper)) for n in d.actuator_coordinates)


def heuristic_trot(frequency_hz: float, knots_per_cycle: int = 30, cycles: int = 1, model=None,
                   swing_amplitude_mm: float = SWING_AMPLITUDE_MM, lift_amplitude_mm: float = LIFT_AMPLITUDE_MM,
                   phases=TROT_PHASES) -> HeuristicTrajectory:
    """The heuristic open-loop trot: knots over [0, cycles/f), periodic with period 1/f."""
    if not frequency_hz > 0:
        raise ValueError(f"frequency_hz must be positive, got {frequency_hz}")
    if knots_per_cycle < 4:
        raise ValueError(f"knots_per_cycle must be at least 4, got {knots_per_cycle}")
    model = _model(model)
    travel = actuator_travel_mm(model)
    for name, value in (("swing_amplitude_mm", swing_amplitude_mm), ("lift_amplitude_mm", lift_amplitude_mm)):
        if not 0 <= value <= travel:
            raise ValueError(f"{name} = {value:g} mm is outside the actuators' travel of 0..{travel:g} mm")
    period = 1.0 / frequency_hz
    times = np.arange(knots_per_cycle * cycles) * period / knots_per_cycle
    deflections = trot_deflections(times, frequency_hz, swing_amplitude_mm, lift_amplitude_mm, phases, model)
    u = deflections_to_voltages(deflections, model)
    _, leg_x, leg_z = legs_of_deflections(deflections, model)
    return HeuristicTrajectory(times, u, leg_x, leg_z, deflections, True, period,
                               {"kind": "heuristic trot", "frequency_hz": frequency_hz,
                                "swing_amplitude_mm": swing_amplitude_mm, "lift_amplitude_mm": lift_amplitude_mm})


def jump_deflections(times_s: np.ndarray, lift_deflection_up: float, lift_deflection_down: float,
                     t_up_s: float = 0.020, t_hold_s: float = 0.035, t_down_s: float = 0.045) -> np.ndarray:
    """[CT] heuristic jump: lifts pulled up over t_up, held to t_hold, driven down until t_down, then held."""
    t = np.asarray(times_s, float)
    smooth = lambda x: 0.5 - 0.5 * np.cos(np.pi * np.clip(x, 0.0, 1.0))  # noqa: E731 - C1 ramp 0 -> 1
    up = smooth(t / t_up_s)
    down = smooth((t - t_hold_s) / (t_down_s - t_hold_s))
    lift = lift_deflection_up * up * (1 - down) + lift_deflection_down * down
    out = np.zeros((len(t), 8))
    out[:, 1::2] = lift[:, None]
    return out


def heuristic_jump(duration_s: float = 0.08, knots: int = 40, model=None, lift_force_fraction: float = 0.8,
                   t_up_s: float = 0.020, t_hold_s: float = 0.035, t_down_s: float = 0.045) -> HeuristicTrajectory:
    """Heuristic vertical jump: swing neutral; lifts pulled up to lift_force_fraction·FmaxL (building
    spring energy), held, then driven down to the full FmaxL the other way (push into the ground)."""
    if not 0 < t_up_s < t_hold_s < t_down_s:
        raise ValueError("need 0 < t_up_s < t_hold_s < t_down_s")
    model = _model(model)
    d = model.description
    c0_lift = d.actuator_force_per_volt[1]
    k_gain = abs(actuator_gains(model)[1])
    # deflection per newton of piezo force: gain (mm/V) / (2 C0) (Fs changes by 2 C0 per volt)
    deflection_per_newton = k_gain / (2 * c0_lift)
    up = lift_force_fraction * JUMP_LIFT_FORCE_N * deflection_per_newton
    down = -JUMP_LIFT_FORCE_N * deflection_per_newton
    times = np.linspace(0.0, duration_s, knots)
    # "up" means the foot up, whatever the sign of the lift deflection that does it
    deflections = jump_deflections(times, up, down, t_up_s, t_hold_s, t_down_s) * transmission_signs(model)
    deflections[:, 0::2] = 0.0
    u = deflections_to_voltages(deflections, model)
    _, leg_x, leg_z = legs_of_deflections(deflections, model)
    return HeuristicTrajectory(times, u, leg_x, leg_z, deflections, False, None,
                               {"kind": "heuristic jump", "lift_up_mm": up, "lift_down_mm": down})
