"""Open-loop replay of a plan in the mechanics FMU: does the compliant-contact simulation follow
the rigid-contact plan when it gets the plan's own inputs from the plan's own state?

The mechanics FMU starts at the plan's first knot (`start_q`, `start_v` parameters) and is driven
by the plan's voltages as the plan's dynamics use them: u_k held over [t_k, t_k+1) (the midpoint
rule's discrete force takes u_k constant on the interval).  Nothing closes the loop, so errors
grow with time (the gaits are not open-loop stable); over the first cycle they say how far the
two contact models and the two time steps (the plan's h against the FMU's 0.2 ms) part.

    replay = replay_plan(plan, "fmus/build/sfb_mechanics.fmu", cycles=1)
    replay.summary()   # {"chassis_mm": ..., "yaw_deg": ..., "advance_ratio": ..., ...}
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import read_model_description

from hamr_cosim.cosim.running_fmu import open_fmu

POSE = ("chassis_x", "chassis_y", "chassis_z", "chassis_roll", "chassis_pitch", "chassis_yaw")


@dataclass
class Replay:
    """FMU samples at the plan's knots: times (s), pose (M, 6: mm, rad), com (M, 3), feet (M, 3, 4
    world x/y/z), contact_fn (M, 4, N), and the plan's own values at the same knots."""

    times_s: np.ndarray
    pose: np.ndarray
    com: np.ndarray
    feet_z: np.ndarray
    contact_fn: np.ndarray
    plan_pose: np.ndarray
    plan_com: np.ndarray
    plan_feet_z: np.ndarray
    plan_contact_fn: np.ndarray
    cycles: float
    notes: list = field(default_factory=list)

    def summary(self) -> dict:
        """Largest deviations from the plan over the replay: chassis position (mm), roll/pitch/yaw
        (deg), COM advance (FMU / plan), foot height (mm) and normal force (mN)."""
        dpos = np.linalg.norm(self.pose[:, :3] - self.plan_pose[:, :3], axis=1)
        dang = np.degrees(np.abs(self.pose[:, 3:] - self.plan_pose[:, 3:]))
        plan_adv = self.plan_com[-1, 0] - self.plan_com[0, 0]
        adv = self.com[-1, 0] - self.com[0, 0]
        return {
            "cycles": self.cycles,
            "chassis_mm": float(dpos.max()),
            "chassis_end_mm": float(dpos[-1]),
            "roll_deg": float(dang[:, 0].max()),
            "pitch_deg": float(dang[:, 1].max()),
            "yaw_deg": float(dang[:, 2].max()),
            "advance_mm": float(adv),
            "plan_advance_mm": float(plan_adv),
            "advance_ratio": float(adv / plan_adv) if abs(plan_adv) > 1e-9 else float("nan"),
            "foot_height_mm": float(np.abs(self.feet_z - self.plan_feet_z).max()),
            "contact_fn_rms_mN": float(np.sqrt(np.mean((self.contact_fn - self.plan_contact_fn) ** 2)) * 1e3),
        }


def plan_start_state(plan) -> tuple[np.ndarray, np.ndarray]:
    """(q, v) at the plan's first knot, model units: v by central difference over the knots
    around it (periodic plans wrap: q_-1 = q_N-1 shifted back by the advance); aperiodic plans
    start at rest."""
    q = plan.array("q")
    if not plan.periodic:
        return q[0], np.zeros(q.shape[1])
    n = len(plan.u)
    q_before = q[n - 1].copy()
    q_before[0] -= q[n, 0] - q[0, 0]
    return q[0], (q[1] - q_before) / (2 * plan.h_ms)


def plan_normal_force(plan, k: int) -> np.ndarray:
    """The plan's normal foot forces (N) at configuration q_k (the contact of DEL knot j acts at
    q_j+1; periodic plans wrap, q_N = q_0 shifted)."""
    gamma = plan.array("gamma")
    index = {knot: i for i, knot in enumerate(plan.knots)}
    if plan.periodic:
        n = len(plan.u)
        j = k % n
        knot = {0: n - 1, 1: n}.get(j, j - 1)
    else:
        knot = k - 1
    return gamma[index[knot]] if knot in index else np.zeros(gamma.shape[1])


def plan_input(plan, t_s: float, mode: str = "hold") -> np.ndarray:
    """The plan's drive at time t: "hold" u_k over [t_k, t_k+1), as the plan's dynamics take it;
    "midpoint" linear through u_k at the interval midpoints t_k + h/2 (smooth, with the interval
    means of u_k to second order)."""
    u = plan.array("u")
    n, h = len(u), plan.h_ms * 1e-3
    if mode == "hold":
        k = int(np.floor(t_s / h + 1e-9))
        return u[k % n] if plan.periodic else u[min(k, n - 1)]
    s = t_s / h - 0.5
    k = int(np.floor(s))
    w = s - k
    pick = (lambda j: u[j % n]) if plan.periodic else (lambda j: u[min(max(j, 0), n - 1)])
    return (1 - w) * pick(k) + w * pick(k + 1)


def replay_plan(plan, mechanics_fmu: Path | str, cycles: float = 1.0, step_s: float = 4e-4,
                parameters: dict | None = None, input_mode: str = "hold") -> Replay:
    """Drive the mechanics FMU open loop with the plan's inputs from the plan's first knot.
    `parameters`: extra FMU parameters by name (mu defaults to the plan's surface)."""
    from hamr_cosim.model import load_model

    model = load_model()
    kin = model.kinematics.functions
    mechanics_fmu = Path(mechanics_fmu)
    md = read_model_description(str(mechanics_fmu))
    variables = {v.name: v for v in md.modelVariables}
    q0, v0 = plan_start_state(plan)
    values = {"mu": plan.mu, **(parameters or {})}
    values.update({f"start_q[{k + 1}]": float(x) for k, x in enumerate(q0)})
    values.update({f"start_v[{k + 1}]": float(x) for k, x in enumerate(v0)})
    start = [(variables[name].valueReference, variables[name].type, value) for name, value in values.items()]

    u = plan.array("u")
    n_u = len(u)
    h_s = plan.h_ms * 1e-3
    period = n_u * h_s if plan.periodic else None
    duration = cycles * period if plan.periodic else min(cycles, 1.0) * n_u * h_s
    n_steps = int(round(duration / step_s))
    u_vr = [variables[f"u_act[{k + 1}]"].valueReference for k in range(8)]
    out_names = [*POSE, "com_x", "com_y", "com_z", *[f"foot_z[{k + 1}]" for k in range(4)],
                 *[f"contact_fn[{k + 1}]" for k in range(4)]]
    out_vr = [variables[name].valueReference for name in out_names]

    samples = []
    with tempfile.TemporaryDirectory(prefix="hamr_replay_") as tmp:
        fmu = open_fmu(mechanics_fmu, md, "cs", "mechanics", Path(tmp))
        try:
            fmu.instantiate(0.0, start, [])
            samples.append(fmu.get_real(out_vr))
            for i in range(n_steps):
                t = i * step_s
                # the drive over [t, t + step]: its value at the step's middle
                fmu.set_real(u_vr, list(plan_input(plan, t + 0.5 * step_s if input_mode != "hold" else t, input_mode)))
                fmu.step(t, step_s)
                samples.append(fmu.get_real(out_vr))
        finally:
            fmu.close()
    samples = np.asarray(samples)
    t_fmu = np.arange(len(samples)) * step_s

    # the plan at its knots over the replay (periodic plans repeat, advancing by dx per cycle)
    q_plan = plan.array("q")
    knots_per_cycle = n_u if plan.periodic else len(q_plan) - 1
    n_knots = int(round(duration / h_s))
    qs = []
    for k in range(n_knots + 1):
        cycle, j = divmod(k, knots_per_cycle) if plan.periodic else (0, min(k, len(q_plan) - 1))
        q = q_plan[j].copy()
        if plan.periodic:
            q[0] += cycle * (q_plan[n_u, 0] - q_plan[0, 0])
        qs.append(q)
    qs = np.asarray(qs)
    t_knots = np.arange(n_knots + 1) * h_s
    fn_plan = np.asarray([plan_normal_force(plan, k) for k in range(len(qs))])
    sampled = np.asarray([[np.interp(t, t_fmu, samples[:, c]) for c in range(samples.shape[1])] for t in t_knots])
    plan_com = np.asarray([np.asarray(kin["com"](q)).ravel() for q in qs])
    plan_feet = np.asarray([np.asarray(kin["feet"](q))[2] for q in qs])
    return Replay(times_s=t_knots, pose=sampled[:, :6], com=sampled[:, 6:9], feet_z=sampled[:, 9:13],
                  contact_fn=sampled[:, 13:17], plan_pose=qs[:, :6], plan_com=plan_com, plan_feet_z=plan_feet,
                  plan_contact_fn=fn_plan, cycles=cycles)
