"""controller: the leg-tracking PD controller of paper eq. 22 playing back a plan (C, controller.c)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hamr_cosim.fmu import FmuSpec, Variable, vector
from hamr_cosim.fmu.ports import ACTUATORS, LEGS
from hamr_cosim.model import load_description, load_model

HERE = Path(__file__).resolve().parent
DRIVE_RANGE = load_description().drive_range


def feedback_directions() -> list[float]:
    """sign(d leg position / d voltage) per actuator at q = 0: swing -> leg x, lift -> leg z.

    Through the model: the voltage moves the tip against its spring (dFs/dV = -2 orientation C0)
    and H (eq. 19) maps tip motion to leg motion."""
    model = load_model()
    d = model.description
    H = np.asarray(model.kinematics.functions["H"](np.zeros(d.n_q))).reshape(4, 3, 2)
    dforce_dv = -2 * d.actuator_orientation * d.actuator_force_per_volt
    out = []
    for k in range(8):
        leg, lift = divmod(k, 2)
        out.append(float(np.sign(H[leg][2 if lift else 0, lift] * dforce_dv[k])))
    return out


def default_plan_csv() -> bytes:
    """Packed default plan: the heuristic open-loop trot at 10 Hz (the paper's manual baseline)."""
    import tempfile

    from hamr_cosim.gaits.heuristic import heuristic_trot

    with tempfile.TemporaryDirectory() as tmp:
        return heuristic_trot(10.0).write_csv(Path(tmp) / "default.plan.csv").read_bytes()


def fmu_spec() -> FmuSpec:
    variables = [
        *vector("leg_est_x", 4, "input", "mm", 0.0, "estimated leg x", LEGS),
        *vector("leg_est_z", 4, "input", "mm", 0.0, "estimated leg z", LEGS),
        *vector("u_sig", 8, "output", "V", description="drive signal, clamped to drive_min..drive_max",
                labels=ACTUATORS),
        *vector("u_ff", 8, "output", "V", description="feed-forward voltage of the plan (ramped)", labels=ACTUATORS),
        *vector("leg_des_x", 4, "output", "mm", description="desired leg x of the plan (ramped)", labels=LEGS),
        *vector("leg_des_z", 4, "output", "mm", description="desired leg z of the plan (ramped)", labels=LEGS),
        Variable("Kf_swing", "parameter", "1", 1.0, "feed-forward gain, swing (eq. 22)"),
        Variable("Kf_lift", "parameter", "1", 1.0, "feed-forward gain, lift"),
        Variable("Kp_swing", "parameter", "V/mm", 0.0, "proportional gain on the leg x error"),
        Variable("Kp_lift", "parameter", "V/mm", 0.0, "proportional gain on the leg z error"),
        Variable("Kd_swing", "parameter", "V.s/mm", 0.0, "derivative gain on the leg x error"),
        Variable("Kd_lift", "parameter", "V.s/mm", 0.0, "derivative gain on the leg z error"),
        Variable("ramp_time", "parameter", "s", 0.0, "initial ramp of the drive from neutral"),
        Variable("drive_min", "parameter", "V", DRIVE_RANGE[0], "lowest drive signal (the actuators' ground voltage)"),
        Variable("drive_max", "parameter", "V", DRIVE_RANGE[1],
                 "highest drive signal (the bias voltage); neutral, where the piezo force is zero, is mid-range"),
        *vector("direction", 8, "parameter", "1", feedback_directions(),
                "sign of d(leg)/d(voltage): makes positive gains stabilising", ACTUATORS),
        Variable("plan_file", "parameter", start="", type="String",
                 description="plan playback file (*.plan.csv); empty: the packed heuristic 10 Hz trot"),
    ]
    return FmuSpec(
        name="controller",
        description="HAMR-VI leg controller (paper eq. 22) playing back a plan: u = Vn + Kf(u0 - Vn) + Kp e + Kd de/dt",
        variables=variables,
        c_sources=[HERE / "controller.c"],
        resources={"default.plan.csv": default_plan_csv()},
        discrete=True,
        # the estimate of t_k sets the drive of t_k, as in one xPC tick (controller.c)
        feedthrough={"u_sig": ["leg_est_x", "leg_est_z"]},
    )
