"""The gain design as files: gains and margins (JSON, text), Bode and step-response plots (PNG),
and, when the design was checked in co-simulation, the measured against the predicted responses."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from hamr_cosim.tuning.design import DofDesign, frequency_grid, loop_models
from hamr_cosim.tuning.loop import DOFS, SAMPLE_S, pd_response


def summary_lines(designs: dict[str, DofDesign], gait_hz: float, mu: float) -> list[str]:
    lines = [f"leg loop gains for {gait_hz:g} Hz gaits on mu = {mu:g} (margins on every leg, held and standing):"]
    for dof, d in designs.items():
        w = d.worst
        lines.append(f"  {dof:5s}  Kp = {d.kp:.3g} V/mm  Kd = {d.kd:.3g} V s/mm   gain margin {w['gain_margin_db']:.1f} dB, "
                     f"phase margin {w['phase_margin_deg']:.1f} deg, |S| peak {w['sensitivity_peak_db']:.1f} dB, "
                     f"|L({gait_hz:g} Hz)| = {d.loop_gain_at_gait:.3f}")
    req = next(iter(designs.values())).requirement
    lines.append(f"  required: gain margin >= {req['gain_margin_db']:g} dB, phase margin >= {req['phase_margin_deg']:g} deg, "
                 f"|S| <= {req['sensitivity_peak_db']:g} dB")
    return lines


def write_design(model, designs: dict[str, DofDesign], gait_hz: float, mu: float, out_dir: Path) -> dict[str, Path]:
    """gains.json, bode.png, step.png in out_dir; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    files = {"gains": out_dir / "gains.json", "bode": out_dir / "bode.png", "step": out_dir / "step.png"}
    doc = {"gait_hz": gait_hz, "mu": mu, "sample_s": SAMPLE_S,
           "gains": {dof: {"Kp_V_per_mm": d.kp, "Kd_V_s_per_mm": d.kd} for dof, d in designs.items()},
           "designs": {dof: {k: v for k, v in vars(d).items()} for dof, d in designs.items()}}
    files["gains"].write_text(json.dumps(doc, indent=1, default=float))

    loops = loop_models(model, mu)
    f = frequency_grid(SAMPLE_S, 2000)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for col, dof in enumerate(DOFS):
        d = designs[dof]
        c = pd_response(d.kp, d.kd, SAMPLE_S, f)
        for loop in loops[dof]:
            if model.description.mirror(loop.leg)[1] < 0:
                continue  # the right legs (y mirrored) mirror the left ones
            L = c * loop.path_response(f)
            label = f"{loop.leg} {loop.mode}"
            axes[0, col].semilogx(f, 20 * np.log10(np.abs(L)), label=label)
            phase = np.degrees(np.angle(L))  # wrapped to (-360, 0]: the mocap window's delay winds it
            axes[1, col].semilogx(f, np.where(phase > 0, phase - 360.0, phase), ".", ms=1.5, label=label)
        axes[0, col].axhline(0.0, color="k", lw=0.5)
        axes[0, col].set_title(f"{dof}: L = C(z) G(z), Kp {d.kp:.3g} V/mm, Kd {d.kd:.3g} V s/mm")
        axes[0, col].set_ylabel("|L| (dB)")
        axes[1, col].axhline(-180.0, color="k", lw=0.5)
        axes[1, col].set_ylabel("phase (deg, wrapped)")
        axes[1, col].set_ylim(-360, 0)
        axes[1, col].set_xlabel("frequency (Hz)")
        axes[0, col].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(files["bode"], dpi=110)
    plt.close(fig)

    import control

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    t = np.arange(0, 0.06, SAMPLE_S)
    for col, dof in enumerate(DOFS):
        d = designs[dof]
        for loop in loops[dof]:
            if loop.leg != model.description.leg_names[0]:
                continue  # one leg's steps: the others' differ by mirroring only
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                y = np.asarray(control.forced_response(loop.closed_loop(d.kp, d.kd), t, np.ones(len(t))).outputs).ravel()
            axes[col].step(t * 1e3, y, where="post", label=f"FL {loop.mode}")
        axes[col].set_title(f"{dof}: leg position per mm of desired step (feedback only)")
        axes[col].set_xlabel("time (ms)")
        axes[col].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(files["step"], dpi=110)
    plt.close(fig)
    return files


def write_verification(results: dict, out_dir: Path) -> Path:
    """verification.png: measured (co-simulation) against predicted sine gains and steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = out_dir / "verification.png"
    fig, axes = plt.subplots(1, len(results), figsize=(5.5 * len(results), 4), squeeze=False)
    for ax, (dof, v) in zip(axes[0], results.items()):
        ax.loglog(v.frequencies_hz, v.predicted_gain, "o-", label="linear loop model")
        ax.loglog(v.frequencies_hz, v.measured_gain, "s--", label="co-simulation (held robot)")
        dev = v.deviations()
        ax.set_title(f"{dof}: bandwidth {v.measured_bandwidth_hz:.0f} vs {v.predicted_bandwidth_hz:.0f} Hz "
                     f"({dev['bandwidth']:+.0%}),\novershoot {v.measured_step.overshoot:.2f} vs "
                     f"{v.predicted_step.overshoot:.2f} ({dev['overshoot']:+.0%})", fontsize=9)
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel("|leg / desired|")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
