"""A plan as data and files: `NAME.plan.json` (everything) beside `NAME.plan.csv` (the controller's
playback file, fmus/PORTS.md, written by hamr_cosim.planfile.write_plan_csv)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hamr_cosim.atomic import write_atomic
from hamr_cosim.planfile import write_plan_csv

PLAN_JSON_VERSION = 1


@dataclass
class Plan:
    name: str
    behaviour: str  # "gait" | "jump"
    periodic: bool
    period_s: float | None
    mu: float
    h_ms: float
    times_s: list  # knot times of q
    q: list  # (M, 38) knot configurations (mm, rad); periodic: q_0 … q_{N+1} (q_N, q_{N+1} shifted copies)
    u: list  # (N, 8) V, u_k on [t_k, t_{k+1})
    knots: list  # DEL knot indices k; the contact forces of knot k act at q_{k+1}
    lam: list  # (K, 24) N
    gamma: list  # (K, 4) N normal foot forces
    friction: list  # (K, 8) N world x/y per foot (b)
    beta: list  # (K, 16) N
    psi: list  # (K, 4) mm/ms
    eta: list  # (K, 16) mm/ms
    s: list  # (K,) slacks (mN·mm)
    leg_x: list  # (M, 4) mm desired leg positions (body frame)
    leg_z: list  # (M, 4)
    com: list  # (M, 3) mm
    metrics: dict
    residuals: dict
    solver: dict  # status, success, objective, iterations, solve_time_s, build_time_s, n_variables, n_constraints
    metadata: dict = field(default_factory=dict)  # hashes, versions, scenario
    version: int = PLAN_JSON_VERSION

    def array(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name), float)

    # ----- files -----
    def playback_rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(times_s, u, leg_x, leg_z) for the playback CSV, which the controller interpolates
        linearly.  The plan's input u_k acts on [t_k, t_k+1) (the midpoint rule's discrete force),
        so its voltages are placed at the interval midpoints t_k + h/2, and the knots get the mean
        of the two intervals they join: the drive is smooth and each interval's mean is u_k to
        second order (u_k held as steps rings the legs' 85-400 Hz modes; u_k at t_k would play
        the drive half a knot early).  The leg positions are the knots' (halfway at the
        midpoints).  Periodic plans: rows over [0, period); aperiodic: to the last knot, the first
        interval's drive from the start, the last one's held at the end."""
        u = self.array("u")
        n = len(u)
        legs_x, legs_z = self.array("leg_x"), self.array("leg_z")
        t = self.array("times_s")
        h = t[1] - t[0]
        if self.periodic:
            u_knot = 0.5 * (np.roll(u, 1, axis=0) + u)  # knot k joins intervals k-1 and k
            knots = np.arange(n)
        else:
            u_knot = np.vstack([u[:1], 0.5 * (u[:-1] + u[1:]), u[-1:]])
            knots = np.arange(n + 1)
        rows_t, rows_u, rows_x, rows_z = [], [], [], []
        for k in knots:
            rows_t.append(t[k])
            rows_u.append(u_knot[k])
            rows_x.append(legs_x[k])
            rows_z.append(legs_z[k])
            if k < n:  # the interval's midpoint
                rows_t.append(t[k] + 0.5 * h)
                rows_u.append(u[k])
                rows_x.append(0.5 * (legs_x[k] + legs_x[k + 1]))
                rows_z.append(0.5 * (legs_z[k] + legs_z[k + 1]))
        return np.asarray(rows_t), np.asarray(rows_u), np.asarray(rows_x), np.asarray(rows_z)

    def write(self, json_path: Path | str) -> tuple[Path, Path]:
        json_path = Path(json_path)
        if not json_path.name.endswith(".plan.json"):
            raise ValueError(f"{json_path}: plan files are named NAME.plan.json")
        # atomic (the plan cache is shared by concurrent trials: a reader never sees half a plan)
        write_atomic(json_path, json.dumps(asdict(self), indent=1))
        csv_path = json_path.with_name(json_path.name[: -len(".plan.json")] + ".plan.csv")
        times, u, leg_x, leg_z = self.playback_rows()
        write_plan_csv(csv_path, times, u, leg_x, leg_z, self.periodic, self.period_s)
        return json_path, csv_path

    @classmethod
    def read(cls, json_path: Path | str) -> "Plan":
        data = json.loads(Path(json_path).read_text())
        if data.get("version") != PLAN_JSON_VERSION:
            raise ValueError(f"{json_path}: plan file version {data.get('version')} is not {PLAN_JSON_VERSION}; re-plan it")
        return cls(**data)

    def solution_view(self):
        """The arrays as a `Solution`-like object for `checks.residuals`."""
        from types import SimpleNamespace

        return SimpleNamespace(q=self.array("q"), u=self.array("u"), lam=self.array("lam"), gamma=self.array("gamma"),
                               b=self.array("friction"), beta=self.array("beta"), psi=self.array("psi"),
                               eta=self.array("eta"), s=self.array("s"), h=self.h_ms, knots=list(self.knots), mu=self.mu)
