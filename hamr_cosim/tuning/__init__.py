"""Model-based gains for the leg controller (eq. 22) with python-control.

    from hamr_cosim.tuning import tune
    result = tune(gait_hz=10.0, mu=0.51, out_dir="runs/tune")   # gains, margins, plots
    result.designs["swing"].kp, result.designs["lift"].kd

`plant` linearises the legs (held, and standing on the FMU's contact), `loop` builds the sampled
loop of the co-simulation (circuit hold, encoder and estimator, the controller's PD law and the
exchange's timing), `design` picks the gains for the stated margins, `verify` checks them in
co-simulation on a held robot, `report` writes the plots.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from hamr_cosim.tuning.design import DofDesign, design_gains


@dataclass
class TuneResult:
    designs: dict[str, DofDesign]
    gait_hz: float
    mu: float
    lines: list[str]
    files: dict[str, Path] = field(default_factory=dict)
    verification: dict = field(default_factory=dict)


def tune(gait_hz: float = 10.0, mu: float = 0.51, out_dir: Path | str | None = None, verify: bool = False,
         gain_margin_db: float = 6.0, phase_margin_deg: float = 45.0, sensitivity_peak_db: float = 6.0,
         model=None) -> TuneResult:
    """Design Kp, Kd per DOF; with out_dir write gains.json and the plots; with verify also run
    the held-robot step and sine trials through the real FMUs (needs them built)."""
    from hamr_cosim.tuning.report import summary_lines, write_design, write_verification
    from hamr_cosim.tuning.verify import verify_gains

    if model is None:
        from hamr_cosim.model import load_model

        model = load_model()
    designs = design_gains(model, gait_hz, mu, gain_margin_db, phase_margin_deg, sensitivity_peak_db)
    result = TuneResult(designs, gait_hz, mu, summary_lines(designs, gait_hz, mu))
    if out_dir is not None:
        out_dir = Path(out_dir)
        result.files = write_design(model, designs, gait_hz, mu, out_dir)
        if verify:
            result.verification = {dof: verify_gains(model, d.kp, d.kd, dof, out_dir / f"rig_{dof}")
                                   for dof, d in designs.items()}
            result.files["verification"] = write_verification(result.verification, out_dir)
            for dof, v in result.verification.items():
                dev = v.deviations()
                result.lines.append(
                    f"  co-simulation, held robot, {dof}: bandwidth {v.measured_bandwidth_hz:.0f} Hz (model "
                    f"{v.predicted_bandwidth_hz:.0f}, {dev['bandwidth']:+.0%}), step overshoot {v.measured_step.overshoot:.2f} "
                    f"(model {v.predicted_step.overshoot:.2f}, {dev['overshoot']:+.0%}), static {v.measured_step.final:.3f} "
                    f"(model {v.predicted_step.final:.3f})")
    return result


__all__ = ["TuneResult", "tune", "design_gains"]
