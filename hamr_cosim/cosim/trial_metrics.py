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


MM, VOLT, AMP, RAD = 1e-3, 1.0, 1.0, 1.0


class TrialMetrics:
    """The metrics of one trial, fed its rows block by block (`add`, a `Results` of each block's
    rows, in time order), so a long trial needs no more memory than a short one."""

    def __init__(self, sc: LoadedScenario):
        self.sc, self.cfg = sc, sc.spec.metrics
        self.f = sc.spec.plan.frequency_hz
        self.t_first = self.t_last = None
        self.rows = 0
        self.t_steady = None
        self.have: dict[str, bool] = {}
        self.x_first = self.x_last = None
        self.xy_edges = m.CycleSamples(self.f) if self.f else None
        self.yaw_means = m.CycleMeans(self.f, unwrap=True) if self.f else None
        self.x_edges = m.CycleSamples(self.f) if self.f else None
        self.slips = {}
        self.tilt = 0.0
        self.z_sum, self.z_n = 0.0, 0
        self.jump = m.Jump()
        self.tracking = m.Tracking()
        self.energy = self.steady_energy = None

    def signals(self) -> list[str]:
        """The columns (vector bases) the metrics read."""
        c = self.cfg
        return [c.body_x, c.body_y, c.body_z, c.roll, c.pitch, c.yaw, c.foot_x, c.marker_x, c.leg_planned_x,
                c.leg_planned_z, c.leg_true_x, c.leg_true_z, c.leg_est_x, c.leg_est_z, c.drive_voltage, c.drive_current]

    def _seen(self, name: str, value) -> bool:
        self.have[name] = self.have.get(name, True) and value is not None
        return value is not None

    def add(self, res: Results) -> "TrialMetrics":
        t, cfg = res.time, self.cfg
        if not len(t):
            return self
        if self.t_first is None:
            self.t_first = float(t[0])
            self.t_steady = t[0] + (cfg.skip_cycles / self.f if self.f else 0.0)
            self.energy, self.steady_energy = m.Energy(), m.Energy(max(self.t_steady, self.t_first))
        self.t_last = float(t[-1])
        self.rows += len(t)
        body_x = _signal(res, cfg.body_x, MM)
        if self._seen("velocity", body_x):
            x = body_x[:, 0]
            if self.x_first is None:
                self.x_first = float(x[0])
            self.x_last = float(x[-1])
            if self.f:
                self.x_edges.add(t, x)
            for name, signal in (("slip", cfg.foot_x), ("slip_marker", cfg.marker_x)):
                feet = _signal(res, signal, MM)
                if self._seen(name, feet):
                    self.slips.setdefault(name, m.Slip(t0=self.t_steady)).add(t, feet, x)
        body_y, yaw = _signal(res, cfg.body_y, MM), _signal(res, cfg.yaw, RAD)
        if self._seen("heading", None if body_x is None or body_y is None or yaw is None else yaw) and self.f:
            self.xy_edges.add(t, np.column_stack([body_x[:, 0], body_y[:, 0]]))
            self.yaw_means.add(t, yaw[:, 0])
        roll, pitch = _signal(res, cfg.roll, RAD), _signal(res, cfg.pitch, RAD)
        if self._seen("tilt", None if roll is None or pitch is None else roll):
            self.tilt = max(self.tilt, m.max_tilt_deg(roll[:, 0], pitch[:, 0]))
        body_z = _signal(res, cfg.body_z, MM)
        if self._seen("jump", body_z):
            self.z_sum += float(np.sum(body_z[:, 0]))
            self.z_n += len(t)
            self.jump.add(t, body_z[:, 0])

        def legs(xname, zname):
            xs, zs = _signal(res, xname, MM), _signal(res, zname, MM)
            if xs is None or zs is None or xs.shape != zs.shape:
                return None
            return np.stack([xs, zs], axis=2)

        self.tracking.add(legs(cfg.leg_planned_x, cfg.leg_planned_z), legs(cfg.leg_true_x, cfg.leg_true_z),
                          legs(cfg.leg_est_x, cfg.leg_est_z))
        u, i = _signal(res, cfg.drive_voltage, VOLT), _signal(res, cfg.drive_current, AMP)
        if self._seen("drive_energy", None if u is None or i is None or u.shape != i.shape else u):
            self.energy.add(t, u, i)
            self.steady_energy.add(t, u, i)
        return self

    def result(self) -> dict:
        out: dict = {"unavailable": []}
        if self.rows < 2:
            out["unavailable"].append("all (fewer than two samples)")
            return out
        f, cfg, have = self.f, self.cfg, self.have
        span = self.t_last - self.t_first
        if f:
            out["skip_cycles"] = cfg.skip_cycles
        if have["velocity"]:
            out["forward_distance_mm"] = self.x_last - self.x_first
            out["mean_velocity_mm_s"] = (self.x_last - self.x_first) / span
            if f:
                edges = self.x_edges.values()
                cycles = np.diff(edges[:, 0]) if len(edges) else np.zeros(0)
                out["cycles_simulated"] = int(len(cycles))
                out["per_cycle_mm"] = cycles.tolist()
                out["steady_cycles"] = int(max(len(cycles) - cfg.skip_cycles, 0))
                out["mean_velocity_mm_per_cycle"] = m.mean_velocity(cycles, cfg.skip_cycles)
            for name in ("slip", "slip_marker"):
                if have.get(name):
                    out[name] = self.slips[name].result()
                else:
                    out["unavailable"].append(name)
        else:
            out["unavailable"].append("velocity")
        if f and have["heading"]:
            mean_yaw = self.yaw_means.means()
            heading = m.heading_displacement(self.xy_edges.values(), mean_yaw)
            out["per_cycle_heading_mm"] = heading.tolist()
            steady = heading[cfg.skip_cycles:]
            out["heading_velocity_mm_per_cycle"] = float(steady.mean()) if len(steady) else float("nan")
            out["yaw_drift_deg"] = m.yaw_drift(mean_yaw, cfg.skip_cycles)
        elif f:
            out["unavailable"].append("heading")
        if have["tilt"]:
            out["max_tilt_deg"] = self.tilt
            out["upright"] = bool(self.tilt < UPRIGHT_LIMIT_DEG)
        else:
            out["unavailable"].append("tilt")
        if have["jump"]:
            out["body_height_mm"] = self.z_sum / self.z_n
            out["jump"] = self.jump.result()
        else:
            out["unavailable"].append("jump")
        tracking = self.tracking.result()
        if tracking:
            out["tracking"] = tracking
        else:
            out["unavailable"].append("tracking")
        if have["drive_energy"]:
            out["drive_energy_J"] = self.energy.energy
            out["drive_power_W"] = self.energy.energy / span
            out["average_input_power_W"] = m.average_power(self.steady_energy, self.t_first)
        else:
            out["unavailable"].append("drive_energy")
        return out


def trial_metrics(res: Results, sc: LoadedScenario) -> dict:
    """The metrics of a whole results table."""
    return TrialMetrics(sc).add(res).result()


def trial_metrics_of_file(path, sc: LoadedScenario) -> dict:
    """The metrics of a results file, read block by block (the columns they need only)."""
    from hamr_cosim.cosim.results import iter_results

    acc = TrialMetrics(sc)
    for block in iter_results(path, acc.signals()):
        acc.add(block)
    return acc.result()
