"""The paper's trial metrics, on plain arrays (time in s, positions in mm, SI electrics).

Used by the co-simulation master on its results and by the report. Each function states the
figure it computes; none differentiates a noisy signal where an integral of it is available.

Each figure is an accumulator fed block by block (`add(t, ...)`, blocks in time order), so a
trial's metrics need no more memory for ten minutes than for one second
(`hamr_cosim.cosim.trial_metrics.TrialMetrics`); the functions of whole arrays are the same
accumulators fed one block.
"""

from __future__ import annotations

import numpy as np

CYCLE_TOLERANCE = 1e-9  # of a period: a cycle ending within it of the last sample counts as whole
KEEP_TOLERANCE = 1e-12  # s: a sample this close before a window's start or after its end is in it


class CycleSamples:
    """Signals (n, m) linearly interpolated at the cycle edges t0 + k / frequency_hz (t0: the
    first sample's time by default), for the whole cycles in [t0, last sample]."""

    def __init__(self, frequency_hz: float, t0: float | None = None):
        self.period, self.t0 = 1.0 / frequency_hz, t0
        self._values: list[np.ndarray] = []
        self._prev: tuple[float, np.ndarray] | None = None
        self.t_last: float | None = None

    def add(self, t: np.ndarray, values: np.ndarray) -> "CycleSamples":
        t, values = np.asarray(t, float), np.asarray(values, float).reshape(len(t), -1)
        if not len(t):
            return self
        if self.t0 is None:
            self.t0 = float(t[0])
        if self._prev is None and not self._values:  # edges before the first sample take its value
            k = 0
            while self.edge(k) < t[0]:
                self._values.append(values[0].copy())
                k += 1
        if self._prev is not None:
            t, values = np.concatenate([[self._prev[0]], t]), np.vstack([self._prev[1], values])
        k = len(self._values)
        ks = []
        while self.edge(k) <= t[-1]:
            ks.append(k)
            k += 1
        if ks:
            edges = self.edge(np.array(ks))
            self._values.extend(np.column_stack([np.interp(edges, t, values[:, j]) for j in range(values.shape[1])]))
        self._prev = (float(t[-1]), values[-1].copy())
        self.t_last = float(t[-1])
        return self

    def edge(self, k):
        return self.t0 + self.period * k

    def cycles(self) -> int:
        if self.t_last is None:
            return 0
        return max(int(np.floor((self.t_last - self.t0) / self.period + CYCLE_TOLERANCE)), 0)

    def values(self) -> np.ndarray:
        """(cycles + 1, m) at the edges (none without a whole cycle); an edge within the tolerance
        after the last sample takes its value."""
        n = self.cycles()
        if n < 1:
            return np.zeros((0, 0 if self._prev is None else len(self._prev[1])))
        out = list(self._values[:n + 1])
        while len(out) < n + 1:
            out.append(self._prev[1])
        return np.array(out)


class CycleMeans:
    """Time-weighted mean (trapezoid rule on the linear interpolant) of one signal over each whole
    cycle [t0 + kT, t0 + (k+1)T]."""

    def __init__(self, frequency_hz: float, t0: float | None = None, unwrap: bool = False):
        self.edges = CycleSamples(frequency_hz, t0)
        self.unwrap = unwrap
        self._sums: list[float] = []
        self._prev: tuple[float, float, float] | None = None  # time, raw value, value used

    def add(self, t: np.ndarray, v: np.ndarray) -> "CycleMeans":
        t, raw = np.asarray(t, float), np.asarray(v, float).reshape(-1)
        if not len(t):
            return self
        if self.unwrap:
            if self._prev is None:
                v = np.unwrap(raw)
            else:
                v = np.unwrap(np.concatenate([[self._prev[1]], raw]))[1:] + (self._prev[2] - self._prev[1])
        else:
            v = raw
        self.edges.add(t, v)
        if self._prev is not None:
            ts, vs = np.concatenate([[self._prev[0]], t]), np.concatenate([[self._prev[2]], v])
        else:
            ts, vs = t, v
        lo, hi = ts[0], ts[-1]
        k0 = max(int(np.floor((lo - self.edges.t0) / self.edges.period)) - 1, 0)
        ks = np.arange(k0, int(np.ceil((hi - self.edges.t0) / self.edges.period)) + 2)
        all_edges = self.edges.edge(ks)
        inside = all_edges[(all_edges > lo) & (all_edges <= hi)]
        grid = np.sort(np.concatenate([ts, inside]), kind="stable")
        values = np.interp(grid, ts, vs)
        pieces = np.diff(grid) * (values[1:] + values[:-1]) / 2.0
        cycle = ks[np.searchsorted(all_edges, grid[:-1], side="right") - 1]
        cycle = np.where(grid[:-1] >= self.edges.t0, cycle, -1)
        for c in np.unique(cycle[cycle >= 0]):
            while len(self._sums) <= c:
                self._sums.append(0.0)
            self._sums[c] += float(np.sum(pieces[cycle == c]))
        self._prev = (float(t[-1]), float(raw[-1]), float(v[-1]))
        return self

    def means(self) -> np.ndarray:
        n = self.edges.cycles()
        out = []
        for c in range(n):
            total = self._sums[c] if c < len(self._sums) else 0.0
            a, b = self.edges.edge(c), self.edges.edge(c + 1)
            if b > self._prev[0]:  # a cycle ending just after the last sample: its value held
                total += self._prev[2] * (b - max(a, self._prev[0]))
            out.append(total / (b - a))
        return np.asarray(out)


def per_cycle_displacement(t: np.ndarray, x_mm: np.ndarray, frequency_hz: float, t0: float | None = None) -> np.ndarray:
    """Forward displacement of each whole gait cycle [t0 + kT, t0 + (k+1)T], mm (linear
    interpolation between samples)."""
    v = CycleSamples(frequency_hz, t0).add(t, x_mm).values()
    return np.diff(v[:, 0]) if len(v) else np.zeros(0)


def per_cycle_mean_yaw(t, yaw_rad, frequency_hz: float, t0: float | None = None) -> np.ndarray:
    """Mean yaw (rad, unwrapped) of each whole cycle: the heading with the gait's own in-cycle
    yaw oscillation averaged out (time-weighted, trapezoid rule)."""
    return CycleMeans(frequency_hz, t0, unwrap=True).add(t, yaw_rad).means()


def heading_displacement(edges_xy: np.ndarray, mean_yaw: np.ndarray) -> np.ndarray:
    """Per cycle the (dx, dy) between edges (cycles + 1, 2) projected on the cycle's mean yaw."""
    if len(edges_xy) < 2:
        return np.zeros(0)
    d = np.diff(edges_xy, axis=0)
    return d[:, 0] * np.cos(mean_yaw) + d[:, 1] * np.sin(mean_yaw)


def per_cycle_heading_displacement(t, x_mm, y_mm, yaw_rad, frequency_hz: float, t0: float | None = None) -> np.ndarray:
    """Displacement of each whole cycle along the robot's own heading, mm: the cycle's (dx, dy)
    projected on the direction of its mean yaw.  Equals the world-x figure for a robot walking
    straight along x; for a turning robot it is the progress the gait itself makes."""
    xy = CycleSamples(frequency_hz, t0).add(t, np.column_stack([x_mm, y_mm])).values()
    return heading_displacement(xy, per_cycle_mean_yaw(t, yaw_rad, frequency_hz, t0))


def yaw_drift(mean_yaw: np.ndarray, skip_cycles: int = 0) -> float:
    """Degrees turned between the first steady cycle's mean yaw and the last's (NaN without one)."""
    yaw = mean_yaw[skip_cycles:]
    return float(np.degrees(yaw[-1] - yaw[0])) if len(yaw) else float("nan")


def yaw_drift_deg(t, yaw_rad, frequency_hz: float, skip_cycles: int = 0) -> float:
    """How far the robot turned over the steady cycles, degrees: the mean yaw of the last cycle
    minus that of the first steady cycle (the in-cycle oscillation averaged out).  NaN with fewer
    than one steady cycle."""
    return yaw_drift(per_cycle_mean_yaw(t, yaw_rad, frequency_hz), skip_cycles)


def max_tilt_deg(roll_rad, pitch_rad) -> float:
    """Largest chassis roll or pitch, degrees: a robot past 45 deg (the planner's bound) has
    tumbled, whatever its other figures say."""
    return float(np.degrees(max(np.abs(np.asarray(roll_rad, float)).max(), np.abs(np.asarray(pitch_rad, float)).max())))


def mean_velocity(displacements: np.ndarray, skip_cycles: int = 0) -> float:
    d = displacements[skip_cycles:]
    return float(d.mean()) if len(d) else float("nan")


def mean_velocity_mm_per_cycle(t, x_mm, frequency_hz: float, skip_cycles: int = 0) -> float:
    """Mean forward velocity per cycle (mm/cycle) over the steady cycles: the first `skip_cycles`
    (the initial voltage ramp) are left out. NaN if no steady cycle was simulated."""
    return mean_velocity(per_cycle_displacement(t, x_mm, frequency_hz), skip_cycles)


def _window(t: np.ndarray, t0: float | None, tf: float | None) -> np.ndarray:
    keep = np.ones(len(t), bool)
    if t0 is not None:
        keep &= t >= t0 - KEEP_TOLERANCE
    if tf is not None:
        keep &= t <= tf + KEEP_TOLERANCE
    return keep


class Slip:
    """Normalised average slip s̄ of the paper's eq. 23:

        s̄ = 1 / (4 ∫ v_x dt) · Σ_i ∫_ξ |v_ix| dt,   ξ = {t : v_ix < 0},

    the distance each foot travels backwards in the world frame, averaged over the legs, divided by
    the body's forward distance, over [t0, tf]. Computed from positions (the integrals of the
    velocities): the backward travel of a foot is the sum of its negative increments."""

    def __init__(self, t0: float | None = None, tf: float | None = None):
        self.t0, self.tf = t0, tf
        self.backward = None
        self.first = self.last = None
        self._prev_feet = None
        self.n = 0

    def add(self, t, foot_x_mm, body_x_mm) -> "Slip":
        t = np.asarray(t, float)
        feet = np.asarray(foot_x_mm, float).reshape(len(t), -1)
        keep = _window(t, self.t0, self.tf)
        feet, body = feet[keep], np.asarray(body_x_mm, float).reshape(-1)[keep]
        if not len(body):
            return self
        if self.first is None:
            self.first, self.backward = float(body[0]), np.zeros(feet.shape[1])
        if self._prev_feet is not None:
            feet_d = np.vstack([self._prev_feet, feet])
        else:
            feet_d = feet
        self.backward = self.backward - np.minimum(np.diff(feet_d, axis=0), 0.0).sum(axis=0)
        self._prev_feet, self.last = feet[-1].copy(), float(body[-1])
        self.n += len(body)
        return self

    def result(self) -> float:
        if self.n < 2:
            return float("nan")  # no interval to measure
        forward = self.last - self.first
        if forward <= 0:
            return float("nan")  # undefined when the body does not advance
        return float(self.backward.mean() / forward)


def normalised_slip(t, foot_x_mm, body_x_mm, t0: float | None = None, tf: float | None = None) -> float:
    """Normalised average slip s̄ of eq. 23 (see `Slip`); foot_x_mm: (n, legs)."""
    return Slip(t0, tf).add(t, foot_x_mm, body_x_mm).result()


class Jump:
    """Jump apex (highest z, mm; the first sample at it), height (apex above the starting height, mm)
    and apex time (s)."""

    def __init__(self):
        self.z0 = self.apex = self.apex_time = None

    def add(self, t, z_mm) -> "Jump":
        z = np.asarray(z_mm, float).reshape(-1)
        if not len(z):
            return self
        k = int(np.argmax(z))
        if self.z0 is None:
            self.z0 = float(z[0])
        if self.apex is None or z[k] > self.apex:
            self.apex, self.apex_time = float(z[k]), float(np.asarray(t, float)[k])
        return self

    def result(self) -> dict:
        return {"apex_mm": self.apex, "height_mm": self.apex - self.z0, "apex_time_s": self.apex_time}


def jump_metrics(t, z_mm) -> dict:
    """Jump apex (highest z, mm), height (apex above the starting height, mm) and apex time (s)."""
    return Jump().add(t, z_mm).result()


class MeanSquare:
    """Mean over time of the squared Euclidean distance between two trajectories (n, dims)."""

    def __init__(self):
        self.total, self.n = 0.0, 0

    def add(self, a, b) -> "MeanSquare":
        d = np.asarray(a, float) - np.asarray(b, float)
        if d.ndim == 1:
            d = d[:, None]
        self.total += float(np.sum(np.sum(d * d, axis=1)))
        self.n += len(d)
        return self

    def rms(self) -> float:
        return float(np.sqrt(self.total / self.n)) if self.n else float("nan")


def rms_error(a, b) -> float:
    """RMS over time of the Euclidean distance between two leg trajectories (n, dims) or (n,)."""
    return MeanSquare().add(a, b).rms()


TRACKING_PAIRS = {"planned_vs_true": ("planned", "true"), "planned_vs_estimated": ("planned", "estimated"),
                  "true_vs_estimated": ("true", "estimated")}


class Tracking:
    """RMS leg tracking errors (mm) between the planned, true and estimated leg positions, each
    (n, legs, 2) arrays of leg (x, z) or None when not recorded: per pair the RMS over time and legs
    of the per-leg (x, z) distance, and per leg."""

    def __init__(self):
        self.sums: dict[str, list[MeanSquare]] = {}

    def add(self, planned=None, true=None, estimated=None) -> "Tracking":
        legs = {"planned": planned, "true": true, "estimated": estimated}
        for name, (a, b) in TRACKING_PAIRS.items():
            if legs[a] is None or legs[b] is None:
                continue
            x, y = np.asarray(legs[a], float), np.asarray(legs[b], float)
            sums = self.sums.setdefault(name, [MeanSquare() for _ in range(x.shape[1])])
            for i, s in enumerate(sums):
                s.add(x[:, i, :], y[:, i, :])
        return self

    def result(self) -> dict:
        out = {}
        for name, sums in self.sums.items():
            per_leg = [s.rms() for s in sums]
            out[name] = {"rms_mm": float(np.sqrt(np.mean(np.square(per_leg)))), "per_leg_mm": per_leg}
        return out


def tracking_errors(planned=None, true=None, estimated=None) -> dict:
    """RMS leg tracking errors (mm) between the planned, true and estimated leg positions (see `Tracking`)."""
    return Tracking().add(planned, true, estimated).result()


class Energy:
    """Energy drawn from the drive, J: ∫ Σ_k u_k(t) i_k(t) dt (trapezoid rule), u in V, i in A,
    from t0 (default: the first sample) to the end; `span` is the time it covers."""

    def __init__(self, t0: float | None = None):
        self.t0 = t0
        self.energy = 0.0
        self.first = self._prev = None

    def add(self, t, u_V, i_A) -> "Energy":
        t = np.asarray(t, float)
        p = (np.asarray(u_V, float) * np.asarray(i_A, float)).reshape(len(t), -1).sum(axis=1)
        keep = _window(t, self.t0, None)
        t, p = t[keep], p[keep]
        if not len(t):
            return self
        if self.first is None:
            self.first = float(t[0])
        if self._prev is not None:
            t, p = np.concatenate([[self._prev[0]], t]), np.concatenate([[self._prev[1]], p])
        self.energy += float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(t)))
        self._prev = (float(t[-1]), float(p[-1]))
        return self

    def span(self, start: float) -> float:
        return self._prev[0] - start if self._prev is not None else 0.0


def drive_energy(t, u_V, i_A, t0: float | None = None) -> float:
    """Energy drawn from the drive, J (see `Energy`)."""
    return Energy(t0).add(t, u_V, i_A).energy


def average_power(energy: Energy, t_first: float) -> float:
    """The paper's "average input power", W: the drive energy from max(t0, first sample) to the
    end over that time (mean of Σ u·i; the charge the actuators' capacitance takes and returns each
    cycle cancels, what stays is dissipated in the circuit and the mechanics or delivered as work)."""
    start = t_first if energy.t0 is None else max(energy.t0, t_first)
    span = energy.span(start)
    return energy.energy / span if span > 0 else float("nan")


def average_input_power(t, u_V, i_A, t0: float | None = None) -> float:
    """The paper's "average input power", W (see `average_power`)."""
    t = np.asarray(t, float)
    start = t[0] if t0 is None else max(t0, t[0])
    return average_power(Energy(start).add(t, u_V, i_A), float(t[0]))
