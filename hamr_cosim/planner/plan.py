"""A plan as data and files: `NAME.plan.json` (everything) beside `NAME.plan.csv` (the controller's
playback file, fmus/PORTS.md, written by hamr_cosim.gaits.heuristic.write_plan_csv)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hamr_cosim.gaits.heuristic import write_plan_csv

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
        """(times_s, u, leg_x, leg_z) for the playback CSV: periodic plans one row per knot over
        [0, period); aperiodic plans one row per knot to the end (the last input held)."""
        u = self.array("u")
        n = len(u)
        rows = n if self.periodic else n + 1
        u_rows = u if self.periodic else np.vstack([u, u[-1]])
        return self.array("times_s")[:rows], u_rows, self.array("leg_x")[:rows], self.array("leg_z")[:rows]

    def write(self, json_path: Path | str) -> tuple[Path, Path]:
        json_path = Path(json_path)
        if not json_path.name.endswith(".plan.json"):
            raise ValueError(f"{json_path}: plan files are named NAME.plan.json")
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(asdict(self), indent=1))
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
