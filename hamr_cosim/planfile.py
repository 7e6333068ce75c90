"""The plan playback file (`*.plan.csv`, format: fmus/PORTS.md): the one reader and writer.

The controller FMU plays these files (its C parser, fmus/models/controller.c, reads the same
layout); the heuristic gaits, the planner and the gain verification write them.  One row per
sample: time (s), the 8 feed-forward voltages (V, actuators in leg order, swing then lift), the
desired leg x and z (mm, body frame) of the 4 legs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

PLAN_CSV_HEADER = "# hamr-cosim plan v1"


def plan_columns(leg_names) -> list[str]:
    """The header row: time, then u_<leg>_swing, u_<leg>_lift per leg, then x_<leg>, z_<leg> per leg."""
    columns = ["time_s", *[f"u_{leg}_{kind}" for leg in leg_names for kind in ("swing", "lift")]]
    for leg in leg_names:
        columns += [f"x_{leg}", f"z_{leg}"]
    return columns


def write_plan_csv(path: Path | str, times_s, u, leg_x, leg_z, periodic: bool, period_s: float | None) -> Path:
    """Write a plan playback file: one row per knot, time s, voltages V, leg x/z mm."""
    times_s = np.asarray(times_s, float).ravel()
    u, leg_x, leg_z = (np.asarray(a, float) for a in (u, leg_x, leg_z))
    n = len(times_s)
    if u.shape != (n, 8) or leg_x.shape != (n, 4) or leg_z.shape != (n, 4):
        raise ValueError(f"plan arrays must be times (N,), u (N, 8), leg_x and leg_z (N, 4); got {n}, {u.shape}, "
                         f"{leg_x.shape}, {leg_z.shape}")
    if n == 0 or abs(times_s[0]) > 1e-12 or np.any(np.diff(times_s) <= 0):
        raise ValueError("plan times must start at 0 s and increase")
    if periodic and (period_s is None or period_s <= times_s[-1]):
        raise ValueError(f"a periodic plan covers [0, period): period_s must exceed the last time {times_s[-1]}")
    from hamr_cosim.model import load_description

    description = load_description()
    low, high = description.drive_range
    if np.any(u < low - 1e-9) or np.any(u > high + 1e-9):
        raise ValueError(f"plan voltages must lie within the drive range {low:g}..{high:g} V")
    path = Path(path)
    lines = [PLAN_CSV_HEADER, f"# periodic = {int(bool(periodic))}"]
    if period_s is not None:
        lines.append(f"# period_s = {period_s:.12g}")
    lines.append(",".join(plan_columns(description.leg_names)))
    for k in range(n):
        row = [times_s[k], *np.clip(u[k], low, high)]
        for leg in range(4):
            row += [leg_x[k, leg], leg_z[k, leg]]
        lines.append(",".join(f"{v:.10g}" for v in row))
    from hamr_cosim.atomic import write_atomic

    return write_atomic(path, "\n".join(lines) + "\n")  # atomic: plans in the shared cache are read by concurrent trials


def read_plan_csv(path: Path | str) -> dict:
    """Read a plan playback file back: {'periodic', 'period_s', 'times_s', 'u', 'leg_x', 'leg_z', 'columns'}."""
    meta, rows, header = {}, [], None
    for line in Path(path).read_text().splitlines():
        if line.startswith("#"):
            if "=" in line:
                key, value = (s.strip() for s in line[1:].split("=", 1))
                meta[key] = value
            continue
        if header is None:
            header = line.split(",")
            continue
        rows.append([float(v) for v in line.split(",")])
    data = np.asarray(rows)
    return {
        "periodic": meta.get("periodic", "0") == "1",
        "period_s": float(meta["period_s"]) if "period_s" in meta else None,
        "times_s": data[:, 0],
        "u": data[:, 1:9],
        "leg_x": data[:, 9::2][:, :4],
        "leg_z": data[:, 10::2][:, :4],
        "columns": header,
    }


__all__ = ["PLAN_CSV_HEADER", "plan_columns", "read_plan_csv", "write_plan_csv"]
