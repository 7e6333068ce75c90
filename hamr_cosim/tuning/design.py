"""Model-based PD gains for the leg loop: the highest loop gain the stated margins allow.

For each DOF the loop model (`loop.LoopModel`) of every leg is evaluated on a dense frequency grid
up to the Nyquist frequency.  Margins are read off that response directly (python-control's
`stability_margins` misreads loops with two lightly damped resonances and a 28-sample delay line):

    gain margin   the smallest 1/|L| at a phase crossover (phase = -180° mod 360°);
    phase margin  the smallest distance of the phase from -180° (mod 360°) at a gain crossover
                  (|L| = 1); a loop that never reaches |L| = 1 has an infinite phase margin;
    sensitivity   the peak of |S| = |1 / (1 + L)| (the inverse of the distance of L from -1, the
                  "modulus margin"): with |L| < 1 at the gait frequency, phase and gain margins
                  alone let the closed loop ring at its crossover; |S| <= 6 dB keeps it damped;
    stability     the Nyquist criterion: L has no poles outside the unit circle (the plant is
                  damped, the rest are delays and FIR filters), so the loop is stable when 1 + L
                  does not wind around 0 as ω runs over the circle; the chosen gains are checked
                  again by the closed loop's poles (`verify`).

Among the gains that are stable on every leg with margins at least the requested ones, the design
takes the one with the largest loop gain at the gait frequency (the error reduction the feedback
buys where the plan lives), found by a grid over Kd and a bisection over Kp for each.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, field

import numpy as np

from hamr_cosim.tuning.loop import DOFS, LoopModel, pd_response


@dataclass
class Margins:
    gain_margin_db: float
    phase_margin_deg: float
    sensitivity_peak_db: float  # max |1 / (1 + L)|: how much the loop amplifies a disturbance at worst
    stable: bool
    crossover_hz: float  # highest gain crossover (nan: none)
    loop_gain_at_hz: dict = field(default_factory=dict)  # |L| at the frequencies asked for

    def meets(self, gain_db: float, phase_deg: float, sensitivity_db: float = np.inf) -> bool:
        return (self.stable and self.gain_margin_db >= gain_db and self.phase_margin_deg >= phase_deg
                and self.sensitivity_peak_db <= sensitivity_db)


def frequency_grid(sample_s: float, points: int = 6000) -> np.ndarray:
    """Hz, log-spaced from 0.1 Hz to just below Nyquist."""
    return np.logspace(-1, np.log10(0.999 / (2 * sample_s)), points)


def margins_of_response(response: np.ndarray, f: np.ndarray, at_hz=()) -> Margins:
    """Margins of a loop from its frequency response L on the grid f (0 < f < Nyquist)."""
    mag = np.abs(response)
    phase = np.unwrap(np.angle(response))
    to_crossing = np.angle(np.exp(1j * (phase + np.pi)))  # phase + 180 deg, wrapped: 0 at a crossing
    crossings = np.flatnonzero(np.sign(to_crossing[:-1]) != np.sign(to_crossing[1:]))
    crossings = [i for i in crossings if abs(to_crossing[i] - to_crossing[i + 1]) < np.pi]  # not a wrap
    gm = min((1.0 / mag[i] for i in crossings), default=np.inf)
    above = mag >= 1.0
    gain_cross = np.flatnonzero(above[:-1] != above[1:])
    pm = min((abs(np.degrees(to_crossing[i])) for i in gain_cross), default=np.inf)
    # Nyquist: winding of 1 + L over the whole circle (the negative half mirrors the positive)
    one_plus = 1.0 + np.concatenate([np.conj(response[::-1]), response])
    # ... closed from just below +Nyquist to just above -Nyquist, where L is nearly real
    turns = np.sum(np.diff(np.unwrap(np.angle(one_plus)))) + np.angle(one_plus[0] / one_plus[-1])
    stable = bool(round(turns / (2 * np.pi)) == 0)
    at = {float(h): float(np.interp(h, f, mag)) for h in at_hz}
    ms = float(20 * np.log10(1.0 / np.min(np.abs(1.0 + response))))
    return Margins(gain_margin_db=float(20 * np.log10(gm)) if np.isfinite(gm) else float("inf"),
                   phase_margin_deg=float(pm), sensitivity_peak_db=ms, stable=stable,
                   crossover_hz=float(f[gain_cross[-1]]) if len(gain_cross) else float("nan"), loop_gain_at_hz=at)


def margins(loop: LoopModel, kp: float, kd: float, at_hz=(), grid: np.ndarray | None = None) -> Margins:
    """The loop's margins at gains (Kp, Kd), from its frequency response (module docstring)."""
    f = frequency_grid(loop.sample_s) if grid is None else grid
    return margins_of_response(pd_response(kp, kd, loop.sample_s, f) * loop.path_response(f), f, at_hz)


def closed_loop_stable(loop: LoopModel, kp: float, kd: float) -> bool:
    """Every pole of the closed loop strictly inside the unit circle."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return bool(np.all(np.abs(loop.closed_loop(kp, kd).poles()) < 1.0 - 1e-9))


@dataclass
class DofDesign:
    dof: str
    kp: float  # V/mm
    kd: float  # V s/mm
    worst: dict  # the worst leg's margins
    per_leg: dict
    loop_gain_at_gait: float
    requirement: dict


def design_dof(loops: list[LoopModel], gait_hz: float, gain_margin_db: float = 6.0, phase_margin_deg: float = 45.0,
               sensitivity_peak_db: float = 6.0, kd_grid: np.ndarray | None = None, kp_max: float = 200.0) -> DofDesign:
    """Gains for one DOF that meet the margins on every leg's loop, with the largest loop gain at
    `gait_hz`.  Raises ValueError when not even the smallest gains meet them."""
    grid = frequency_grid(loops[0].sample_s)
    paths = [loop.path_response(grid) for loop in loops]
    kd_grid = np.concatenate([[0.0], np.logspace(-4, -1, 31)]) if kd_grid is None else kd_grid

    def ok(kp, kd):
        c = pd_response(kp, kd, loops[0].sample_s, grid)
        results = [margins_of_response(c * g, grid, (gait_hz,)) for g in paths]
        return all(r.meets(gain_margin_db, phase_margin_deg, sensitivity_peak_db) for r in results), results

    best = None
    for kd in kd_grid:
        good, _ = ok(1e-3, kd)
        if not good:
            continue
        lo, hi = 1e-3, kp_max
        if ok(hi, kd)[0]:
            lo = hi
        else:
            for _ in range(18):  # bisection in log space
                mid = np.sqrt(lo * hi)
                lo, hi = (mid, hi) if ok(mid, kd)[0] else (lo, mid)
        _, results = ok(lo, kd)
        gain = min(r.loop_gain_at_hz[float(gait_hz)] for r in results)
        if best is None or gain > best[0]:
            best = (gain, lo, kd, results)
    if best is None:
        raise ValueError(f"no gains meet {gain_margin_db} dB, {phase_margin_deg} deg and |S| <= {sensitivity_peak_db} dB "
                         f"on the {loops[0].dof} loop")
    gain, kp, kd, results = best
    worst = min(results, key=lambda r: (r.phase_margin_deg, r.gain_margin_db))
    return DofDesign(dof=loops[0].dof, kp=float(kp), kd=float(kd), worst=asdict(worst),
                     per_leg={f"{loop.leg}/{loop.mode}": asdict(r) for loop, r in zip(loops, results)},
                     loop_gain_at_gait=float(gain),
                     requirement={"gain_margin_db": gain_margin_db, "phase_margin_deg": phase_margin_deg,
                                  "sensitivity_peak_db": sensitivity_peak_db})


def loop_models(model, mu: float, latency_s: float | None = None) -> dict[str, list[LoopModel]]:
    """Per DOF, the loops the gains must hold: every leg, held in the air and standing on the
    ground of friction mu (`plant.actuator_plant`)."""
    from hamr_cosim.tuning.plant import MODES, actuator_plant

    if latency_s is None:
        latency_s = model.description.sidecar.sensors["mocap_latency"].to("s")
    plants = [actuator_plant(model, mode, mu) for mode in MODES]
    return {dof: [LoopModel.of(p, leg, dof, latency_s=latency_s) for p in plants for leg in p.legs] for dof in DOFS}


def design_gains(model, gait_hz: float, mu: float, gain_margin_db: float = 6.0, phase_margin_deg: float = 45.0,
                 sensitivity_peak_db: float = 6.0, latency_s: float | None = None) -> dict[str, DofDesign]:
    """Kp, Kd per DOF (swing, lift) that hold the margins on every leg, in the air and in stance."""
    loops = loop_models(model, mu, latency_s)
    return {dof: design_dof(loops[dof], gait_hz, gain_margin_db, phase_margin_deg, sensitivity_peak_db) for dof in DOFS}
