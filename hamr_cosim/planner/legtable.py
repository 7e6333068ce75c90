"""The encoder's leg velocity table H(x, z) (paper eq. 19), from the model's inverse kinematics.

For each leg and each grid point (leg x, leg z) the inverse kinematics is posed as a small NLP:
find the leg's 8 coordinates (2 actuator deflections, 6 flexure angles) that close the leg's three
loops (6 rows of c(q) = 0) and put the foot at the target leg x and z (y follows), minimising the
flexure bending (which makes the solution unique where the square system has several).  H is then
the model's eq. 19 map at that configuration: leg velocity per actuator tip velocity.

Grid: sidecar [encoder] table_samples per direction (21), over table_leg_x × table_leg_z; x varies
fastest.  File format: fmus/PORTS.md (`*.legtable.csv`).
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from hamr_cosim.paths import SCENARIO_DIR

LEGTABLE_HEADER = "# hamr-cosim leg table v1"
COMMITTED_LEG_TABLE = SCENARIO_DIR / "plans" / "hamr_vi.legtable.csv"  # the table the shipped scenarios use


def leg_table(model) -> dict:
    """{'x': (n,), 'z': (n,), 'H': (4 legs, n_z, n_x, 2 rows (x, z), 2 cols (swing, lift)), 'residual': max IK error}."""
    d = model.description
    kin = model.kinematics
    enc = d.sidecar.encoder
    n = int(enc["table_samples"].value)
    xs = np.linspace(*enc["table_leg_x"].value, n)
    zs = np.linspace(*enc["table_leg_z"].value, n)
    h_fn = kin.functions["H"]
    out = np.zeros((len(d.leg_names), n, n, 2, 2))
    worst = 0.0
    for leg_i, leg in enumerate(d.leg_names):
        ind, dep = kin.leg_indices(leg)
        coords = sorted(ind + dep)
        x_leg = ca.SX.sym("x", len(coords))
        target = ca.SX.sym("target", 2)
        q = ca.SX.zeros(d.n_q)
        q[coords] = x_leg
        c = ca.substitute(kin.constraints[kin.constraint_rows(leg)], kin.q, q)
        leg_pos = ca.substitute(kin.leg_position[:, leg_i], kin.q, q)
        flexures = [coords.index(i) for i in dep]
        nlp = {"x": x_leg, "p": target, "f": ca.sumsqr(x_leg[flexures]),
               "g": ca.vertcat(c, leg_pos[0] - target[0], leg_pos[2] - target[1])}
        solver = ca.nlpsol("leg_ik", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                                                    "ipopt.tol": 1e-12})
        lbx = np.array([d.joints[d.coordinates[i]].lower for i in coords])
        ubx = np.array([d.joints[d.coordinates[i]].upper for i in coords])
        guess = np.zeros(len(coords))
        for iz, z in enumerate(zs):
            row_guess = guess
            for ix, x in enumerate(xs):
                sol = solver(x0=row_guess, p=[x, z], lbx=lbx, ubx=ubx, lbg=0, ubg=0)
                if not solver.stats()["success"]:
                    raise RuntimeError(f"leg table: inverse kinematics of {leg} at x = {x:.3g} mm, z = {z:.3g} mm failed "
                                       f"({solver.stats()['return_status']}); shrink [encoder] table_leg_x/table_leg_z")
                xq = np.asarray(sol["x"]).ravel()
                worst = max(worst, float(np.abs(np.asarray(sol["g"])).max()))
                row_guess = xq
                if ix == 0:
                    guess = xq
                qv = np.zeros(d.n_q)
                qv[coords] = xq
                H = np.asarray(h_fn(qv))[3 * leg_i: 3 * leg_i + 3]
                out[leg_i, iz, ix] = H[[0, 2]]
    return {"x": xs, "z": zs, "H": out, "residual": worst}


def write_leg_table(path: Path | str, table: dict) -> Path:
    from hamr_cosim.atomic import write_atomic

    path = Path(path)
    lines = [LEGTABLE_HEADER, "leg,x_mm,z_mm,H_x_swing,H_x_lift,H_z_swing,H_z_lift"]
    for leg_i in range(table["H"].shape[0]):
        for iz, z in enumerate(table["z"]):
            for ix, x in enumerate(table["x"]):
                H = table["H"][leg_i, iz, ix]
                lines.append(",".join([str(leg_i + 1)] + [f"{v:.10g}" for v in (x, z, H[0, 0], H[0, 1], H[1, 0], H[1, 1])]))
    return write_atomic(path, "\n".join(lines) + "\n")


def read_leg_table(path: Path | str) -> np.ndarray:
    """Rows (leg, x, z, Hxs, Hxl, Hzs, Hzl) as an array."""
    return np.loadtxt(path, delimiter=",", comments="#", skiprows=2)
