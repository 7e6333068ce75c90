"""The paper's trial metrics, on plain arrays (time in s, positions in mm, SI electrics).

Used by the co-simulation master on its results and by the report. Each function states the
figure it computes; none differentiates a noisy signal where an integral of it is available.
"""

from __future__ import annotations

import numpy as np


def per_cycle_displacement(t: np.ndarray, x_mm: np.ndarray, frequency_hz: float, t0: float | None = None) -> np.ndarray:
    """Forward displacement of each whole gait cycle [t0 + kT, t0 + (k+1)T], mm (linear
    interpolation between samples)."""
    t, x = np.asarray(t, float), np.asarray(x_mm, float)
    period = 1.0 / frequency_hz
    t0 = t[0] if t0 is None else t0
    n = int(np.floor((t[-1] - t0) / period + 1e-9))
    if n < 1:
        return np.zeros(0)
    edges = t0 + period * np.arange(n + 1)
    return np.diff(np.interp(edges, t, x))


def _cycle_edges(t: np.ndarray, frequency_hz: float, t0: float | None = None) -> np.ndarray:
    period = 1.0 / frequency_hz
    t0 = t[0] if t0 is None else t0
    n = int(np.floor((t[-1] - t0) / period + 1e-9))
    return t0 + period * np.arange(n + 1) if n >= 1 else np.zeros(0)


def per_cycle_mean_yaw(t, yaw_rad, frequency_hz: float, t0: float | None = None) -> np.ndarray:
    """Mean yaw (rad, unwrapped) of each whole cycle: the heading with the gait's own in-cycle
    yaw oscillation averaged out (time-weighted, trapezoid rule)."""
    t, yaw = np.asarray(t, float), np.unwrap(np.asarray(yaw_rad, float))
    edges = _cycle_edges(t, frequency_hz, t0)
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        grid = np.concatenate([[a], t[(t > a) & (t < b)], [b]])
        values = np.interp(grid, t, yaw)
        out.append(np.trapezoid(values, grid) / (b - a))
    return np.asarray(out)


def per_cycle_heading_displacement(t, x_mm, y_mm, yaw_rad, frequency_hz: float, t0: float | None = None) -> np.ndarray:
    """Displacement of each whole cycle along the robot's own heading, mm: the cycle's (dx, dy)
    projected on the direction of its mean yaw.  Equals the world-x figure for a robot walking
    straight along x; for a turning robot it is the progress the gait itself makes."""
    t = np.asarray(t, float)
    edges = _cycle_edges(t, frequency_hz, t0)
    if len(edges) < 2:
        return np.zeros(0)
    dx = np.diff(np.interp(edges, t, np.asarray(x_mm, float)))
    dy = np.diff(np.interp(edges, t, np.asarray(y_mm, float)))
    heading = per_cycle_mean_yaw(t, yaw_rad, frequency_hz, t0)
    return dx * np.cos(heading) + dy * np.sin(heading)


def yaw_drift_deg(t, yaw_rad, frequency_hz: float, skip_cycles: int = 0) -> float:
    """How far the robot turned over the steady cycles, degrees: the mean yaw of the last cycle
    minus that of the first steady cycle (the in-cycle oscillation averaged out).  NaN with fewer
    than one steady cycle."""
    yaw = per_cycle_mean_yaw(t, yaw_rad, frequency_hz)[skip_cycles:]
    return float(np.degrees(yaw[-1] - yaw[0])) if len(yaw) else float("nan")


def max_tilt_deg(roll_rad, pitch_rad) -> float:
    """Largest chassis roll or pitch, degrees: a robot past 45 deg (the planner's bound) has
    tumbled, whatever its other figures say."""
    return float(np.degrees(max(np.abs(np.asarray(roll_rad, float)).max(), np.abs(np.asarray(pitch_rad, float)).max())))


def mean_velocity_mm_per_cycle(t, x_mm, frequency_hz: float, skip_cycles: int = 0) -> float:
    """Mean forward velocity per cycle (mm/cycle) over the steady cycles: the first `skip_cycles`
    (the initial voltage ramp) are left out. NaN if no steady cycle was simulated."""
    d = per_cycle_displacement(t, x_mm, frequency_hz)[skip_cycles:]
    return float(d.mean()) if len(d) else float("nan")


def normalised_slip(t, foot_x_mm, body_x_mm, t0: float | None = None, tf: float | None = None) -> float:
    """Normalised average slip s̄ of the paper's eq. 23:

        s̄ = 1 / (4 ∫ v_x dt) · Σ_i ∫_ξ |v_ix| dt,   ξ = {t : v_ix < 0},

    the distance each foot travels backwards in the world frame, averaged over the legs, divided by
    the body's forward distance. Computed from positions (the integrals of the velocities): the
    backward travel of a foot is the sum of its negative increments. foot_x_mm: (n, legs)."""
    t = np.asarray(t, float)
    feet = np.asarray(foot_x_mm, float)
    body = np.asarray(body_x_mm, float)
    if feet.ndim == 1:
        feet = feet[:, None]
    keep = np.ones(len(t), bool)
    if t0 is not None:
        keep &= t >= t0 - 1e-12
    if tf is not None:
        keep &= t <= tf + 1e-12
    feet, body = feet[keep], body[keep]
    if len(body) < 2:
        return float("nan")  # no interval to measure
    forward = body[-1] - body[0]
    if forward <= 0:
        return float("nan")  # undefined when the body does not advance
    backward = -np.minimum(np.diff(feet, axis=0), 0.0).sum(axis=0)
    return float(backward.mean() / forward)


def jump_metrics(t, z_mm) -> dict:
    """Jump apex (highest z, mm), height (apex above the starting height, mm) and apex time (s)."""
    t, z = np.asarray(t, float), np.asarray(z_mm, float)
    k = int(np.argmax(z))
    return {"apex_mm": float(z[k]), "height_mm": float(z[k] - z[0]), "apex_time_s": float(t[k])}


def rms_error(a, b) -> float:
    """RMS over time of the Euclidean distance between two leg trajectories (n, dims) or (n,)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = a - b
    if d.ndim == 1:
        d = d[:, None]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def tracking_errors(planned=None, true=None, estimated=None) -> dict:
    """RMS leg tracking errors (mm) between the planned, true and estimated leg positions.
    Each argument: (n, legs, 2) arrays of leg (x, z), or None when not recorded. Per pair the
    RMS over time and legs of the per-leg (x, z) distance, and per leg."""
    out = {}
    pairs = {"planned_vs_true": (planned, true), "planned_vs_estimated": (planned, estimated),
             "true_vs_estimated": (true, estimated)}
    for name, (a, b) in pairs.items():
        if a is None or b is None:
            continue
        a, b = np.asarray(a, float), np.asarray(b, float)
        per_leg = [rms_error(a[:, i, :], b[:, i, :]) for i in range(a.shape[1])]
        out[name] = {"rms_mm": float(np.sqrt(np.mean(np.square(per_leg)))), "per_leg_mm": per_leg}
    return out


def drive_energy(t, u_V, i_A, t0: float | None = None) -> float:
    """Energy drawn from the drive, J: ∫ Σ_k u_k(t) i_k(t) dt (trapezoid rule), u in V, i in A,
    from t0 (default: the first sample) to the end."""
    t = np.asarray(t, float)
    u, i = np.asarray(u_V, float), np.asarray(i_A, float)
    p = (u * i).reshape(len(t), -1).sum(axis=1)
    if t0 is not None:
        keep = t >= t0 - 1e-12
        t, p = t[keep], p[keep]
    return float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(t))) if len(t) > 1 else 0.0


def average_input_power(t, u_V, i_A, t0: float | None = None) -> float:
    """The paper's "average input power", W: the drive energy from t0 to the end over that time
    (mean of Σ u·i; the charge the actuators' capacitance takes and returns each cycle cancels,
    what stays is dissipated in the circuit and the mechanics or delivered as work)."""
    t = np.asarray(t, float)
    start = t[0] if t0 is None else max(t0, t[0])
    span = t[-1] - start
    return drive_energy(t, u_V, i_A, start) / span if span > 0 else float("nan")
