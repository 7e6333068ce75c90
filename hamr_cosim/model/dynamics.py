"""Lagrangian mechanics of HAMR-VI (paper eqs. 1-4) on top of the symbolic kinematics.

L(q, qd) = T - V with T the kinetic energy of every rigid link (chassis and the 32 leg links) and
V = gravity + flexure springs (0.5 k theta^2) + actuator parallel springs (0.5 K q_act^2).  The
actuator spring is the conservative -K q term of eq. 3; it is kept in V so that the variational
integrator treats it exactly like the flexure springs.  The non-conservative forces are the
flexure and actuator dampers F_b and the piezoelectric force source B^T Fs(u).
"""

from __future__ import annotations

from functools import cached_property

import casadi as ca
import numpy as np

from hamr_cosim.model.kinematics import Kinematics


class Dynamics:
    def __init__(self, kinematics: Kinematics):
        self.kin = k = kinematics
        self.description = d = k.description
        self.q, self.qd = k.q, k.qd
        self.u = ca.SX.sym("u", len(d.actuator_coordinates))

        self.actuator_index = [d.index[n] for n in d.actuator_coordinates]
        self.flexure_index = [d.index[n] for n in d.flexure_coordinates]
        self.flexure_stiffness = np.array([d.flexure(n).stiffness.value for n in d.flexure_coordinates])
        self.flexure_damping = np.array([d.flexure(n).damping.value for n in d.flexure_coordinates])
        # B: actuator deflections = B q (a constant selector: the actuators are prismatic joints)
        self.B = np.zeros((len(self.actuator_index), d.n_q))
        self.B[np.arange(len(self.actuator_index)), self.actuator_index] = 1.0

    # ----- energies -----
    @cached_property
    def kinetic_energy(self) -> ca.SX:
        """T = sum over links of 1/2 m |v_com|^2 + 1/2 w^T I w, written in the chassis frame.

        A link's world velocity is R (V + W x c + c'), with V, W the chassis' linear and angular
        velocity in its own frame and c(theta) the link COM in the chassis frame; R is orthogonal,
        so |v| needs neither R nor the chassis pose.  The same T as the world-frame sum, but the
        expression shares V and W across the 33 links instead of rotating every link: the DEL
        Hessians the planner and the mechanics FMU differentiate are ~2.6x smaller.
        """
        kin = self.kin
        r_base = kin.base_rotation
        v_chassis = r_base.T @ self.qd[0:3]
        w_chassis = r_base.T @ kin.base_angular_velocity
        joints, joint_rates = self.q[6:], self.qd[6:]
        total = ca.SX(0)
        for name, link in self.description.links.items():
            r, p = kin.relative_pose[name]
            c = p + r @ ca.DM(link.com)
            v = v_chassis + ca.cross(w_chassis, c) + ca.jtimes(c, joints, joint_rates)
            omega_body = r.T @ (w_chassis + kin.relative_angular_velocity[name])
            total += 0.5 * link.mass * ca.dot(v, v) + 0.5 * ca.dot(omega_body, ca.DM(link.inertia) @ omega_body)
        return total

    @cached_property
    def gravity_potential(self) -> ca.SX:
        return -self.description.total_mass * ca.dot(ca.DM(self.description.gravity), self.kin.com)

    @cached_property
    def spring_potential(self) -> ca.SX:
        theta = self.q[self.flexure_index]
        q_act = self.q[self.actuator_index]
        return 0.5 * ca.dot(ca.DM(self.flexure_stiffness), theta**2) + 0.5 * ca.dot(
            ca.DM(self.description.actuator_stiffness), q_act**2
        )

    @cached_property
    def potential_energy(self) -> ca.SX:
        return self.gravity_potential + self.spring_potential

    @cached_property
    def lagrangian(self) -> ca.SX:
        return self.kinetic_energy - self.potential_energy

    @cached_property
    def mass_matrix(self) -> ca.SX:
        return ca.hessian(self.kinetic_energy, self.qd)[0]

    # ----- generalized forces -----
    @cached_property
    def damping_force(self) -> ca.SX:
        """F_b(q, qd): flexure dampers and the actuator joint dampers."""
        f = ca.SX.zeros(self.description.n_q)
        f[self.flexure_index] = -ca.DM(self.flexure_damping) * self.qd[self.flexure_index]
        f[self.actuator_index] = -self.description.sidecar.actuator.damping.value * self.qd[self.actuator_index]
        return f

    @cached_property
    def piezo_force(self) -> ca.SX:
        """Fs(u) of eq. 3 per actuator (N): orientation * C0 * (Vb - 2 u), affine in the signal voltage."""
        d = self.description
        vb = d.sidecar.actuator.bias_voltage.value
        return ca.DM(d.actuator_orientation * d.actuator_force_per_volt) * (vb - 2 * self.u)

    @cached_property
    def actuator_force(self) -> ca.SX:
        """Generalized force of the piezo source, B^T Fs(u) (the -K q part of eq. 3 is in V)."""
        return ca.DM(self.B.T) @ self.piezo_force

    @cached_property
    def eq3_actuator_force(self) -> ca.SX:
        """F_act(u, q) = B^T (Fs(u) - K q) exactly as eq. 3 writes it (for checks and reports)."""
        k = ca.DM(self.description.actuator_stiffness)
        return ca.DM(self.B.T) @ (self.piezo_force - k * (ca.DM(self.B) @ self.q))

    @cached_property
    def external_force(self) -> ca.SX:
        """F_ext = F_b + B^T Fs: every non-conservative generalized force."""
        return self.damping_force + self.actuator_force

    @cached_property
    def functions(self) -> dict[str, ca.Function]:
        q, qd, u = self.q, self.qd, self.u
        return {
            "T": ca.Function("T", [q, qd], [self.kinetic_energy], ["q", "qd"], ["T"]),
            "V": ca.Function("V", [q], [self.potential_energy], ["q"], ["V"]),
            "L": ca.Function("L", [q, qd], [self.lagrangian], ["q", "qd"], ["L"]),
            "M": ca.Function("M", [q], [self.mass_matrix], ["q"], ["M"]),
            "F_b": ca.Function("F_b", [q, qd], [self.damping_force], ["q", "qd"], ["F_b"]),
            "Fs": ca.Function("Fs", [u], [self.piezo_force], ["u"], ["Fs"]),
            "F_ext": ca.Function("F_ext", [q, qd, u], [self.external_force], ["q", "qd", "u"], ["F_ext"]),
        }
