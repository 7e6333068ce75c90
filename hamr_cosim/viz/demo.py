"""A demonstration trial without FMUs: a trot-like motion made from the model (for the README's
screenshot and for trying the viewer before the real FMUs are built).

NOT a simulation: the actuator deflections follow a prescribed diagonal trot, the legs, feet and
links follow from the model's loop closure, the chassis glides forward at a constant speed, and
the feet whose lift actuator is down carry the weight. Every column has its PORTS.md name and
unit, so the recording has exactly the layout of a real trial.

    .venv/bin/python -m hamr_cosim.viz.demo OUT_DIR   # writes OUT_DIR/results.parquet and trial.rrd
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from hamr_cosim.cosim.results import ResultsWriter
from hamr_cosim.units import parse

LEGS_PHASE = (0.0, math.pi, math.pi, 0.0)  # FL, RL, FR, RR: diagonal pairs in antiphase
WEIGHT_N = 1.475e-3 * 9.81


def demo_results(out: Path, duration: float = 0.3, h: float = 0.0004, frequency: float = 10.0) -> Path:
    from hamr_cosim.viz.robot3d import RobotKinematics

    kin = RobotKinematics()
    leg_map = kin.model.kinematics.functions["leg_position"]
    t = np.arange(round(duration / h) + 1) * h
    w = 2 * math.pi * frequency
    n = len(t)
    defl = np.zeros((n, 8))
    for leg, ph in enumerate(LEGS_PHASE):
        defl[:, 2 * leg] = 0.18 * np.sin(w * t + ph)  # swing
        defl[:, 2 * leg + 1] = 0.12 * np.cos(w * t + ph)  # lift
    ramp = np.clip(t / 0.05, 0, 1)[:, None]
    defl *= ramp
    tip_velocity = np.gradient(defl, t, axis=0) * 1e-3  # mm/s -> m/s
    pose = np.column_stack([40.0 * t, 0.0 * t, 11.7 + 0.08 * np.sin(2 * w * t), 0.01 * np.sin(w * t),
                            0.015 * np.sin(2 * w * t), 0.0 * t])
    Q = np.stack([kin.configuration(defl[i], pose[i]) for i in range(n)])
    legs = np.stack([np.asarray(leg_map(q)) for q in Q])
    feet = kin.feet(Q)
    stance = defl[:, 1::2] < 0.0  # lift down
    count = np.maximum(stance.sum(axis=1, keepdims=True), 1)
    fn = WEIGHT_N / count * stance
    fx = -0.3 * fn * np.sign(np.gradient(legs[:, 0, :], t, axis=0))
    low, high = kin.model.description.drive_range
    neutral = kin.model.description.neutral_voltage
    u_sig = np.clip(neutral + (high - neutral) * defl / 0.3, low, high)
    lag = round(0.002 / h)
    delay = round(0.011 / h)
    cols = {}

    def ahead(v):  # the plan leads the motion by `lag`; held at the last sample at the end
        v = np.asarray(v)
        return np.concatenate([v[lag:], np.repeat(v[-1:], lag, axis=0)])

    def delayed(v):  # held at the first sample until the delay has passed
        v = np.asarray(v)
        return np.concatenate([np.repeat(v[:1], delay, axis=0), v[:-delay]])

    def put(name, unit, values):
        values = np.atleast_2d(values.T).T
        if values.shape[1] == 1 and not name.endswith("]"):
            cols[name] = (unit, values[:, 0])
        else:
            for i in range(values.shape[1]):
                cols[f"{name}[{i + 1}]"] = (unit, values[:, i])

    for k, a in enumerate(("x", "y", "z", "roll", "pitch", "yaw")):
        put(f"mechanics.chassis_{a}", "rad" if k >= 3 else "mm", pose[:, k])
        put(f"mocap.mocap_chassis_{a}", "rad" if k >= 3 else "mm", delayed(pose[:, k]))
    put("mechanics.tip_deflection", "mm", defl)
    put("mechanics.tip_velocity", "m/s", tip_velocity)
    put("mechanics.leg_x", "mm", legs[:, 0, :])
    put("mechanics.leg_z", "mm", legs[:, 2, :])
    for k, a in enumerate("xyz"):
        put(f"mechanics.foot_{a}", "mm", feet[:, :, k])
    put("mechanics.contact_fn", "N", fn)
    put("mechanics.contact_fx", "N", fx)
    put("mechanics.contact_fy", "N", 0 * fn)
    put("mechanics.com_z", "mm", pose[:, 2] - 0.4)
    put("controller.u_sig", "V", u_sig)
    put("controller.u_ff", "V", ahead(u_sig))
    put("controller.leg_des_x", "mm", ahead(legs[:, 0, :]))
    put("controller.leg_des_z", "mm", ahead(legs[:, 2, :]))
    put("piezo_drive.u_act", "V", np.concatenate([u_sig[:1], u_sig[:-1]]) - 0.5)
    put("piezo_drive.i_shunt", "uA", np.gradient(u_sig, t, axis=0) * 2e-3)
    put("encoder.i_m", "uA", tip_velocity / np.tile(kin.model.description.encoder_gains, 4) * 1e6 * 0.95)
    put("encoder.leg_est_x", "mm", legs[:, 0, :] + 0.03 * np.sin(3 * w * t)[:, None])
    put("encoder.leg_est_z", "mm", legs[:, 2, :] - 0.03 * np.sin(3 * w * t)[:, None])
    put("mocap.mocap_leg_x", "mm", delayed(legs[:, 0, :]))
    put("mocap.mocap_leg_z", "mm", delayed(legs[:, 2, :]))
    names = list(cols)
    out.mkdir(parents=True, exist_ok=True)
    writer = ResultsWriter(out / "results.parquet", names, {c: {"unit": cols[c][0], "si_factor": parse(cols[c][0]).factor} for c in names},
                           buffer_rows=2500)
    values = np.column_stack([cols[c][1] for c in names])
    for i in range(n):
        writer.append(t[i], values[i])
    writer.close()
    return out / "results.parquet"


def demo_recording(out: Path, duration: float = 0.3) -> Path:
    from hamr_cosim.cosim.results import read_results
    from hamr_cosim.viz.recorder import TrialContext, record_results

    results = demo_results(out, duration)
    ctx = TrialContext.for_scenario(None, results)
    ctx.mu, ctx.frequency_hz = 0.51, 10.0
    res = read_results(results)
    x = res["mechanics.chassis_x"]
    per_cycle = [float(x[min(round((k + 1) * 0.1 / 0.0004), len(x) - 1)] - x[round(k * 0.1 / 0.0004)])
                 for k in range(int(duration * 10 + 1e-9))]
    metrics = {"demo": "synthetic trial from the model (hamr_cosim.viz.demo), not a simulation",
               "forward_distance_mm": float(x[-1] - x[0]), "per_cycle_mm": per_cycle,
               "mean_velocity_mm_per_cycle": float(np.mean(per_cycle))}
    record_results(results, out / "trial.rrd", name="demo_trot", context=ctx, metrics=metrics)
    return out / "trial.rrd"


if __name__ == "__main__":  # pragma: no cover
    print(demo_recording(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/demo")))
