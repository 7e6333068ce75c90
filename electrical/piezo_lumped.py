"""piezo_lumped: the 8 actuator circuits of paper eq. 18, integrated with CVODE.

Per actuator: the drive u_sig feeds the shunt Rs into the actuator, modelled as the blocked
capacitance zeta*C in parallel with the loss resistance R and the mechanical current source
i_m = v_tip / X:

    zeta C du_act/dt = (u_sig - u_act)/Rs - u_act/R - i_m

which is eq. 18 solved for du_act/dt, so the encoder's eq. 18 is exact for this circuit.  With
Rs = 1 kOhm and zeta C = 14 nF the time constant is 14 us against the 0.4 ms communication step:
stiff, hence BDF with the exact Jacobian.  Equations in SI (s, V, A, F, Ohm).
"""

from __future__ import annotations

import casadi as ca

from hamr_cosim.fmu import FmuSpec, ports
from hamr_cosim.fmu.build import CASADI_MODEL_SOURCE


def equations():
    x = ca.SX.sym("u_act", 8)
    u = ca.SX.sym("u", 16)  # u_sig[8] (V), tip_velocity[8] (m/s)
    p = ca.SX.sym("p", 6)  # C (nF), R (MOhm), zeta, Rs (Ohm), X_swing, X_lift ((m/s)/A)
    u_sig, v = u[:8], u[8:]
    cap, res, zeta, rs = p[0] * 1e-9, p[1] * 1e6, p[2], p[3]
    i_m = ports.mechanical_current(v, p[4], p[5])
    i_shunt = (u_sig - x) / rs
    dx = (i_shunt - x / res - i_m) / (zeta * cap)
    x0 = (u_sig / rs - i_m) / (1 / rs + 1 / res)  # at rest at t0: the steady state of the held inputs
    y = ca.vertcat(x, i_shunt * 1e6, u_sig)
    return [
        ca.Function("ode_x0", [u, p], [x0]),
        ca.Function("ode_rhs", [x, u, p], [dx]),
        ca.Function("ode_jac", [x, u, p], [ca.densify(ca.jacobian(dx, x))]),
        ca.Function("ode_out", [x, u, p], [y]),
    ]


def fmu_spec() -> FmuSpec:
    return FmuSpec(
        name="piezo_lumped",
        description="HAMR-VI piezo actuator circuits: drive through shunt Rs into zeta*C || R || i_m (paper eq. 18)",
        variables=[*ports.drive_ports(), *ports.circuit_parameters()],
        c_sources=[CASADI_MODEL_SOURCE],
        input_hold=True,
        casadi_functions=equations(),
        n_states=8,
        uses_cvode=True,
        rel_tol=1e-10,
        abs_tol=1e-9,
    )
