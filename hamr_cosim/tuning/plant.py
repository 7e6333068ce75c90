"""The legs a controller drives, linearised about the neutral drive: with the robot held on a
test mount (legs in the air), and standing on the mechanics FMU's compliant ground.

On c(q) = 0 the coordinates move on a manifold parametrised by the actuator tip deflections (and,
for the free robot, the chassis pose): about an equilibrium q*, δq = T δξ with T a basis of the
loop constraints' null space (T = [I; -(∂c/∂q_d)⁻¹ ∂c/∂q_i] per leg).  The linearised equations

    M_r δξ̈ + D_r δξ̇ + K_r δξ = B_r δu,    M_r = Tᵀ M T,   D_r = Tᵀ D T,   B_r = Tᵀ ∂F/∂u,
    K_r = Tᵀ (∇²V + Σ λ_j ∇²c_j - ∂F/∂q + K_contact) T

come from the model's own energies and forces (`model.dynamics`), the equilibrium's loop forces λ
included; the leg positions (the paper's leg x, z, body frame) are y = J_leg T δξ.

    held     the chassis is fixed (the FMU's `hold_chassis`), the feet in the air; each leg is a
             2-DOF system of its own: the lightly damped swing and lift modes near 85 and 112 Hz.
    stance   the robot stands on its four feet (the standing equilibrium) on the FMU's contact
             (`mechanical/sfb_mechanics.py`): per foot a normal spring k with Hunt-Crossley
             damping k δ₀ c, and the regularised friction's slope about zero slip, a tangential
             damper μ f_n / v_ε.  The feet's loads couple the legs through the chassis.

Model units inside (mm, g, ms, N, V); `state_space` turns a plant into a python-control system in
seconds: inputs the 8 actuator voltage deviations, outputs leg x[4], leg z[4] (mm) and their rates
(mm/s).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.linalg import null_space

MODES = ("held", "stance")


@dataclass
class ActuatorPlant:
    """Linearised legs: M, D, K (n x n on the reduced coordinates ξ), B (n x 8, N/V), C (8 x n:
    leg x of the 4 legs, then leg z, mm)."""

    mode: str
    legs: tuple
    M: np.ndarray
    D: np.ndarray
    K: np.ndarray
    B: np.ndarray
    C: np.ndarray

    def modes_hz(self) -> np.ndarray:
        """Damped natural frequencies (Hz) of the oscillatory modes, lowest first."""
        poles = np.linalg.eigvals(self._a_ms()) * 1e3
        return np.sort(np.abs(poles[poles.imag > 1e-6]) / (2 * np.pi))

    def _a_ms(self) -> np.ndarray:
        n = len(self.M)
        minv = np.linalg.inv(self.M)
        return np.block([[np.zeros((n, n)), np.eye(n)], [-minv @ self.K, -minv @ self.D]])

    def state_space(self):
        """python-control StateSpace in seconds (module docstring)."""
        import control

        n = len(self.M)
        minv = np.linalg.inv(self.M)
        a = self._a_ms() * 1e3  # per s
        b = np.vstack([np.zeros((n, self.B.shape[1])), minv @ self.B]) * 1e3
        c = np.block([[self.C, np.zeros_like(self.C)], [np.zeros_like(self.C), self.C * 1e3]])  # mm; mm/ms -> mm/s
        legs = self.legs
        outputs = [f"x_{leg}" for leg in legs] + [f"z_{leg}" for leg in legs]
        outputs += [f"v{name}" for name in outputs]
        return control.ss(a, b, c, np.zeros((c.shape[0], b.shape[1])), outputs=outputs,
                          inputs=[f"u{k}" for k in range(b.shape[1])], name=f"legs_{self.mode}")

    def channel(self, leg: str, dof: str):
        """(input index, output index of the position, of the rate) of one DOF of one leg."""
        k = self.legs.index(leg)
        lift = {"swing": 0, "lift": 1}[dof]
        position = k + 4 * lift
        return 2 * k + lift, position, 8 + position

    def dc_gain_mm_per_v(self, leg: str, dof: str) -> float:
        """Static leg x (swing) or z (lift) per volt of the same leg's actuator."""
        j, i, _ = self.channel(leg, dof)
        return float((self.C @ np.linalg.solve(self.K, self.B))[i, j])


def _parts(model):
    kin, dyn = model.kinematics, model.dynamics
    q, qd, u = kin.q, kin.qd, dyn.u
    lam = ca.SX.sym("lam", kin.n_constraints)
    gamma = ca.SX.sym("gamma", 4)
    force = dyn.external_force
    legs = ca.vertcat(kin.leg_position[0, :].T, kin.leg_position[2, :].T)  # x of the 4 legs, then z
    # the constraint and contact forces' geometric stiffness: d/dq of Cᵀλ + Nᵀγ at fixed λ, γ
    reactions = ca.dot(lam, kin.constraints) + ca.dot(gamma, kin.contact_distance)
    return ca.Function("linearisation", [q, qd, u, lam, gamma], [
        dyn.mass_matrix, ca.gradient(dyn.potential_energy, q), ca.hessian(dyn.potential_energy, q)[0],
        ca.hessian(reactions, q)[0], force, ca.jacobian(force, q), ca.jacobian(force, qd),
        ca.jacobian(force, u), ca.jacobian(kin.constraints, q), ca.jacobian(legs, q),
        ca.jacobian(kin.contact_distance, q), kin.tangential_jacobian,
    ])


def contact_parameters(model, mu: float) -> dict:
    """The mechanics FMU's contact parameters from the sidecar in model units (mm, ms, N)."""
    c = model.description.sidecar.contact
    return {"mu": mu, "stiffness": c.stiffness.to("N/mm"), "damping": c.damping.to("s/m"),
            "friction_velocity": c.friction_velocity.to("m/s")}  # s/m = ms/mm, m/s = mm/ms


def actuator_plant(model, mode: str = "held", mu: float | None = None) -> ActuatorPlant:
    """The legs linearised in `mode` ("held" or "stance"); stance needs the surface's mu."""
    if mode not in MODES:
        raise ValueError(f"mode {mode!r} is not one of {MODES}")
    d, kin = model.description, model.kinematics
    n = d.n_q
    u0 = np.full(8, d.neutral_voltage)
    if mode == "held":
        q0 = model.statics.quasi_static_configuration(u0)
        free = np.arange(6, n)
    else:
        if mu is None:
            raise ValueError("a stance plant needs the surface's friction coefficient mu")
        q0 = model.statics.standing_equilibrium.q
        free = np.arange(n)
    parts = _parts(model)
    zero_v = np.zeros(n)
    none = (np.zeros(kin.n_constraints), np.zeros(4))
    M, grad_v, _, _, f0, _, _, _, Cq, _, N, Dt = (np.asarray(a) for a in parts(q0, zero_v, u0, *none))
    # the model's sign convention (variational.py): M q̈ + ∇V = F + Cᵀλ + Nᵀγ, γ >= 0 pushing up
    residual = grad_v.ravel() - f0.ravel()
    if mode == "stance":
        sol, *_ = np.linalg.lstsq(np.hstack([Cq.T, N.T]), residual, rcond=None)
        lam0, gamma0 = sol[: kin.n_constraints], sol[kin.n_constraints:]
    else:
        lam0, gamma0 = np.linalg.lstsq(Cq[:, free].T, residual[free], rcond=None)[0], np.zeros(4)
    M, _, hess_v, hess_r, _, dF_dq, dF_dqd, dF_du, Cq, J_legs, N, Dt = (
        np.asarray(a) for a in parts(q0, zero_v, u0, lam0, gamma0))
    stiffness = hess_v - dF_dq - hess_r
    damping = -dF_dqd
    if mode == "stance":
        cp = contact_parameters(model, mu)
        c_n = gamma0 * cp["damping"]  # Hunt-Crossley: d f_n / d(penetration rate) = k delta0 c = f_n0 c
        c_t = mu * gamma0 / cp["friction_velocity"]  # regularised friction about zero slip
        stiffness = stiffness + cp["stiffness"] * N.T @ N
        damping = damping + N.T @ np.diag(c_n) @ N + Dt.T @ np.diag(np.repeat(c_t, 2)) @ Dt
    sub = np.ix_(free, free)
    T = null_space(Cq[:, free])
    return ActuatorPlant(mode=mode, legs=tuple(d.leg_names), M=T.T @ M[sub] @ T, D=T.T @ damping[sub] @ T,
                         K=T.T @ stiffness[sub] @ T, B=T.T @ dF_du[free], C=J_legs[:, free] @ T)
