"""The paper's metrics of one trial, from its results file and the scenario's [metrics] table.

Signals are converted to the units `hamr_cosim.metrics` expects (mm, s, V, A) with the SI
factors recorded beside the results, so an FMU declaring m or A instead of mm or uA gives the
same figures. A metric whose signals were not recorded is listed under "unavailable".
"""

from __future__ import annotations

import numpy as np

from hamr_cosim import metrics as m
from hamr_cosim.cosim.results import Results
from hamr_cosim.scenario.loader import LoadedScenario


# past this chassis roll or pitch the robot has tumbled (the planner keeps |roll|, |pitch| < 45 deg)
UPRIGHT_LIMIT_DEG = 45.0


def _signal(res: Results, name: str, si_to: float) -> np.ndarray | None:
    v = res.vector(name)
    if v is None:
        return None
    return v * (res.si_factor(name) / si_to)


def trial_metrics(res: Results, sc: LoadedScenario) -> dict:
    cfg = sc.spec.metrics
    t = res.time
    out: dict = {"unavailable": []}
    if len(t) < 2:
        out["unavailable"].append("all (fewer than two samples)")
        return out
    f = sc.spec.plan.frequency_hz
    mm, volt, amp, rad = 1e-3, 1.0, 1.0, 1.0
    t_steady = t[0] + (cfg.skip_cycles / f if f else 0.0)
    if f:
        out["skip_cycles"] = cfg.skip_cycles
    body_x = _signal(res, cfg.body_x, mm)
    if body_x is not None:
        x = body_x[:, 0]
        out["forward_distance_mm"] = float(x[-1] - x[0])
        out["mean_velocity_mm_s"] = float((x[-1] - x[0]) / (t[-1] - t[0]))
        if f:
            cycles = m.per_cycle_displacement(t, x, f)
            out["cycles_simulated"] = int(len(cycles))
            out["per_cycle_mm"] = cycles.tolist()
            out["steady_cycles"] = int(max(len(cycles) - cfg.skip_cycles, 0))
            out["mean_velocity_mm_per_cycle"] = m.mean_velocity_mm_per_cycle(t, x, f, cfg.skip_cycles)
        for name, signal in (("slip", cfg.foot_x), ("slip_marker", cfg.marker_x)):
            feet = _signal(res, signal, mm)
            if feet is not None:
                out[name] = m.normalised_slip(t, feet, x, t0=t_steady)
            else:
                out["unavailable"].append(name)
    else:
        out["unavailable"].append("velocity")
    body_y, yaw = _signal(res, cfg.body_y, mm), _signal(res, cfg.yaw, rad)
    if f and body_x is not None and body_y is not None and yaw is not None:
        heading = m.per_cycle_heading_displacement(t, body_x[:, 0], body_y[:, 0], yaw[:, 0], f)
        out["per_cycle_heading_mm"] = heading.tolist()
        steady = heading[cfg.skip_cycles:]
        out["heading_velocity_mm_per_cycle"] = float(steady.mean()) if len(steady) else float("nan")
        out["yaw_drift_deg"] = m.yaw_drift_deg(t, yaw[:, 0], f, cfg.skip_cycles)
    elif f:
        out["unavailable"].append("heading")
    roll, pitch = _signal(res, cfg.roll, rad), _signal(res, cfg.pitch, rad)
    if roll is not None and pitch is not None:
        out["max_tilt_deg"] = m.max_tilt_deg(roll[:, 0], pitch[:, 0])
        out["upright"] = bool(out["max_tilt_deg"] < UPRIGHT_LIMIT_DEG)
    else:
        out["unavailable"].append("tilt")
    body_z = _signal(res, cfg.body_z, mm)
    if body_z is not None:
        out["body_height_mm"] = float(np.mean(body_z[:, 0]))
        out["jump"] = m.jump_metrics(t, body_z[:, 0])
    else:
        out["unavailable"].append("jump")

    def legs(xname, zname):
        xs, zs = _signal(res, xname, mm), _signal(res, zname, mm)
        if xs is None or zs is None or xs.shape != zs.shape:
            return None
        return np.stack([xs, zs], axis=2)

    tracking = m.tracking_errors(legs(cfg.leg_planned_x, cfg.leg_planned_z), legs(cfg.leg_true_x, cfg.leg_true_z),
                                 legs(cfg.leg_est_x, cfg.leg_est_z))
    if tracking:
        out["tracking"] = tracking
    else:
        out["unavailable"].append("tracking")
    u, i = _signal(res, cfg.drive_voltage, volt), _signal(res, cfg.drive_current, amp)
    if u is not None and i is not None and u.shape == i.shape:
        out["drive_energy_J"] = m.drive_energy(t, u, i)
        out["drive_power_W"] = out["drive_energy_J"] / (t[-1] - t[0])
        out["average_input_power_W"] = m.average_input_power(t, u, i, t_steady)
    else:
        out["unavailable"].append("drive_energy")
    return out
