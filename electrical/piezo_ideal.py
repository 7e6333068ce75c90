"""piezo_ideal: an ideal drive, u_act = u_sig (no shunt drop, no amplifier limits).

The reported current is what the actuator draws, i = zeta C du/dt + u/R + i_m, with du/dt the
backward difference of the drive over the last communication step.  Swapping piezo_lumped for
this model isolates what the circuit dynamics do to a trial.
"""

from __future__ import annotations

import casadi as ca

from hamr_cosim.fmu import FmuSpec, ports
from hamr_cosim.fmu.build import CASADI_MODEL_SOURCE


def equations():
    x = ca.SX.sym("x", 16)  # drive at the last step (V), its slope (V/s)
    u = ca.SX.sym("u", 16)  # u_sig[8] (V), tip_velocity[8] (m/s)
    p = ca.SX.sym("p", 6)  # C (nF), R (MOhm), zeta, Rs (Ohm), X_swing, X_lift ((m/s)/A)
    dt = ca.SX.sym("dt")
    u_sig, v = u[:8], u[8:]
    cap, res, zeta = p[0] * 1e-9, p[1] * 1e6, p[2]
    x_next = ca.vertcat(u_sig, (u_sig - x[:8]) / dt)
    current = zeta * cap * x[8:] + u_sig / res + ports.mechanical_current(v, p[4], p[5])
    return [
        ca.Function("disc_x0", [u, p], [ca.vertcat(u_sig, ca.DM.zeros(8))]),
        ca.Function("disc_step", [x, u, p, dt], [x_next]),
        ca.Function("disc_out", [x, u, p], [ca.vertcat(u_sig, current * 1e6, u_sig)]),
    ]


def fmu_spec() -> FmuSpec:
    return FmuSpec(
        name="piezo_ideal",
        description="HAMR-VI ideal piezo drive: u_act = u_sig; current drawn by zeta*C || R || i_m",
        variables=[*ports.drive_ports(), *ports.circuit_parameters()],
        c_sources=[CASADI_MODEL_SOURCE],
        input_hold=True,
        casadi_functions=equations(),
        discrete_states=16,
    )
