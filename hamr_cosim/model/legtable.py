"""The leg velocity look-up table H(x, z) of paper eq. 19 for the shunt encoder.

For each leg, a grid of leg positions (x, z) in the body frame (21 x 21 over the sidecar's
[encoder] workspace); at each point the inverse kinematics, posed as an NLP (IPOPT: the closest
consistent configuration to the target leg position, within the joint limits), gives q, and H(q)
maps the (swing, lift) actuator tip velocities to leg velocity.  Written as the CSV of
fmus/PORTS.md that the encoder FMU reads.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from hamr_cosim.model import HamrModel

_IPOPT = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-12}


@dataclass
class LegTable:
    x: np.ndarray  # (nx,) mm
    z: np.ndarray  # (nz,) mm
    H: np.ndarray  # (4 legs, nz, nx, 2 rows x/z, 2 columns swing/lift)
    ik_error: np.ndarray  # (4, nz, nx) mm, distance of the reached leg position from the grid point


def leg_table(model: HamrModel, samples: int | None = None) -> LegTable:
    d, kin = model.description, model.kinematics
    enc = d.sidecar.encoder
    n = int(samples or enc["table_samples"].value)
    xs = np.linspace(*enc["table_leg_x"].value, n)
    zs = np.linspace(*enc["table_leg_z"].value, n)
    H_fn = kin.functions["H"]
    table = np.zeros((4, n, n, 2, 2))
    errors = np.zeros((4, n, n))
    for k, leg in enumerate(d.leg_names):
        idx = [d.index[c] for c in d.leg_coordinates(leg)]
        q_leg = ca.SX.sym("q_leg", len(idx))
        q_full = ca.SX.zeros(d.n_q)
        q_full[idx] = q_leg
        target = ca.SX.sym("target", 2)
        leg_xz = ca.substitute(kin.leg_position[[0, 2], k], kin.q, q_full)
        constraints = ca.substitute(kin.constraints[kin.constraint_rows(leg)], kin.q, q_full)
        solver = ca.nlpsol(f"ik_{leg}", "ipopt", {"x": q_leg, "p": target, "f": ca.sumsqr(leg_xz - target),
                                                  "g": constraints}, _IPOPT)
        lower = [d.joints[d.coordinates[i]].lower for i in idx]
        upper = [d.joints[d.coordinates[i]].upper for i in idx]
        reach = ca.Function("reach", [q_leg], [leg_xz])
        guess = np.zeros(len(idx))
        for iz, z in enumerate(zs):
            row_start = guess.copy()
            for ix, x in enumerate(xs):
                sol = solver(x0=guess, p=[x, z], lbx=lower, ubx=upper, lbg=0, ubg=0)
                guess = np.asarray(sol["x"]).ravel()
                if ix == 0:
                    row_start = guess.copy()
                q = np.zeros(d.n_q)
                q[idx] = guess
                table[k, iz, ix] = np.asarray(H_fn(q)).reshape(4, 3, 2)[k][[0, 2], :]
                errors[k, iz, ix] = float(np.linalg.norm(np.asarray(reach(guess)).ravel() - [x, z]))
            guess = row_start  # continue the next row from this row's first point
    return LegTable(xs, zs, table, errors)


def write_leg_table(table: LegTable, path: Path | str) -> Path:
    path = Path(path)
    lines = ["# hamr-cosim leg table v1 (paper eq. 19): leg velocity per actuator tip velocity",
             "leg,x_mm,z_mm,H_x_swing,H_x_lift,H_z_swing,H_z_lift"]
    for k in range(table.H.shape[0]):
        for iz, z in enumerate(table.z):
            for ix, x in enumerate(table.x):
                h = table.H[k, iz, ix]
                lines.append(f"{k + 1},{x:.10g},{z:.10g},{h[0, 0]:.12g},{h[0, 1]:.12g},{h[1, 0]:.12g},{h[1, 1]:.12g}")
    path.write_text("\n".join(lines) + "\n")
    return path
