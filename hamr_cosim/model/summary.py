"""The model's headline figures (`hamr-cosim model info`), all computed from the model."""

from __future__ import annotations

import numpy as np

from hamr_cosim.model import HamrModel


def transmission_ratios(model: HamrModel) -> dict[str, float]:
    """Small-signal foot motion per actuator deflection at q = 0 (mm/mm), front-left leg (eq. 19's H)."""
    h = np.asarray(model.kinematics.functions["H"](np.zeros(model.description.n_q)))[:3]
    return {"swing_to_leg_x": float(h[0, 0]), "lift_to_leg_z": float(h[2, 1]), "lift_to_leg_y": float(h[1, 1])}


def model_info(model: HamrModel) -> dict:
    d, kin, statics = model.description, model.kinematics, model.statics
    standing = statics.standing_equilibrium
    pinned = statics.equilibrium(feet="stick")
    rank = int(np.linalg.matrix_rank(np.asarray(kin.functions["C"](standing.q)), tol=1e-9))
    stride = statics.stride()
    return {
        "n_q": d.n_q,
        "n_states": 2 * d.n_q,
        "n_constraints": kin.n_constraints,
        "n_inputs": len(d.actuator_coordinates),
        "n_contacts": len(d.leg_names),
        "n_links": len(d.links),
        "mass_g": d.total_mass,
        "com_height_mm": float(standing.com[2]),
        "com_height_feet_pinned_mm": float(pinned.com[2]),
        "chassis_height_mm": float(standing.q[2]),
        "constraint_rank": rank,
        "stride_max_mm": max(stride.values()),
        "transmission_mm_per_mm": transmission_ratios(model),
        "urdf": str(d.urdf_path),
        "sidecar": str(d.sidecar_path),
    }
