"""The encoder's leg velocity table H(x, z) (paper eq. 19), from the model's inverse leg map.

At each grid point (leg x, leg z) the legs are put there by `Statics.configuration_from_legs`
(the loops closed and the leg map at the target; y follows), by continuation along the grid
from q = 0, and H is the model's eq. 19 map at that configuration: leg velocity per actuator
tip velocity.  All four legs share the grid (their own body-frame leg coordinates), so one solve
places all of them.

Grid: sidecar [encoder] table_samples per direction (21), over table_leg_x x table_leg_z; x varies
fastest.  File format: fmus/PORTS.md (`*.legtable.csv`); the encoder FMU packs the table.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hamr_cosim.model.configuration import ConfigurationError
from hamr_cosim.paths import SCENARIO_DIR

LEGTABLE_HEADER = "# hamr-cosim leg table v1"
# The robot's table as committed (`hamr-cosim legtable` writes it): the encoder FMU packs these
# bytes, so that a rebuild gives the same FMU; `packed_leg_table` checks them against the model.
LEG_TABLE_FILE = SCENARIO_DIR / "plans" / "hamr_vi.legtable.csv"
STALE_TOLERANCE = 1e-8  # mm/mm, about the rounding of the file's 10 significant digits on H ~ 14


def leg_table(model) -> dict:
    """{'x': (n,), 'z': (n,), 'H': (4 legs, n_z, n_x, 2 rows (x, z), 2 cols (swing, lift)), 'residual': max IK error}."""
    d = model.description
    kin, statics = model.kinematics, model.statics
    enc = d.sidecar.encoder
    n = int(enc["table_samples"].value)
    xs = np.linspace(*enc["table_leg_x"].value, n)
    zs = np.linspace(*enc["table_leg_z"].value, n)
    n_legs = len(d.leg_names)
    h_fn, c_fn, leg_fn = kin.functions["H"], kin.functions["c"], kin.functions["leg_position"]
    out = np.zeros((n_legs, n, n, 2, 2))
    worst = 0.0
    row_start = np.zeros(d.n_q)
    for iz, z in enumerate(zs):
        guess = row_start
        for ix, x in enumerate(xs):
            try:
                q = statics.configuration_from_legs(np.full(n_legs, x), np.full(n_legs, z), guess=guess)
            except ConfigurationError as err:
                raise ConfigurationError(f"leg table at x = {x:.3g} mm, z = {z:.3g} mm: {err}; "
                                         "shrink [encoder] table_leg_x/table_leg_z") from None
            legs = np.asarray(leg_fn(q))
            worst = max(worst, float(np.abs(np.asarray(c_fn(q))).max()),
                        float(np.abs(legs[0] - x).max()), float(np.abs(legs[2] - z).max()))
            guess = q
            if ix == 0:
                row_start = q
            H = np.asarray(h_fn(q)).reshape(n_legs, 3, 2)
            out[:, iz, ix] = H[:, [0, 2]]
    return {"x": xs, "z": zs, "H": out, "residual": worst}


def leg_table_rows(table: dict) -> np.ndarray:
    """The file's rows (leg 1-4, x, z, Hxs, Hxl, Hzs, Hzl) of a `leg_table`, legs then z then x."""
    rows = []
    for leg_i in range(table["H"].shape[0]):
        for z in table["z"]:
            for x in table["x"]:
                rows.append([leg_i + 1, x, z])
    rows = np.asarray(rows, float)
    H = table["H"].reshape(-1, 4)  # (leg, z, x) order, then Hxs, Hxl, Hzs, Hzl
    return np.hstack([rows, H])


def write_leg_table(path: Path | str, table: dict) -> Path:
    from hamr_cosim.atomic import write_atomic

    path = Path(path)
    lines = [LEGTABLE_HEADER, "leg,x_mm,z_mm,H_x_swing,H_x_lift,H_z_swing,H_z_lift"]
    for row in leg_table_rows(table):
        lines.append(",".join([str(int(row[0]))] + [f"{v:.10g}" for v in row[1:]]))
    return write_atomic(path, "\n".join(lines) + "\n")


def packed_leg_table(model, path: Path | str = LEG_TABLE_FILE) -> bytes:
    """The bytes of the committed table, after checking them against the model's own table (a
    table left stale by a change of the robot would feed the encoder wrong transmissions)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: the encoder's leg table is missing; write it with `hamr-cosim legtable --out {path}`")
    computed = leg_table_rows(leg_table(model))
    committed = read_leg_table(path)
    deviation = np.inf if committed.shape != computed.shape else float(np.abs(committed - computed).max())
    if not deviation <= STALE_TOLERANCE:
        raise ValueError(f"{path}: the leg table is stale (it differs from the model's by {deviation:.3g}, more than "
                         f"{STALE_TOLERANCE:g}); write it again with `hamr-cosim legtable --out {path}`")
    return path.read_bytes()


def read_leg_table(path: Path | str) -> np.ndarray:
    """Rows (leg, x, z, Hxs, Hxl, Hzs, Hzl) as an array."""
    return np.loadtxt(path, delimiter=",", comments="#", skiprows=2)
