"""piezo_lumped: the 8 actuator circuits of paper eq. 18, advanced by their exact discretisation.

Per actuator: the drive u_sig feeds the shunt Rs into the actuator, modelled as the blocked
capacitance zeta*C in parallel with the loss resistance R and the mechanical current source
i_m = v_tip / X:

    zeta C du_act/dt = (u_sig - u_act)/Rs - u_act/R - i_m

which is eq. 18 solved for du_act/dt, so the encoder's eq. 18 is exact for this circuit.  With
Rs = 1 kOhm and zeta C = 14 nF the time constant is 14 us against the 0.4 ms communication step:
stiff.  But the circuit is linear, the 8 actuators are decoupled first-order systems
du/dt = a u + f(t), and within a communication step the inputs are linear in time (held, ramped
from the previous sample, or given slopes), so f is too.  The step is then solved exactly
(variation of constants), not integrated:

    u(h) = e^{ah} u(0) + h phi1(ah) f(0) + h phi2(ah) (f(h) - f(0)),
    phi1(z) = (e^z - 1)/z,   phi2(z) = (e^z - 1 - z)/z^2,

exact to rounding for any step and costing a few exponentials (CVODE needed ~150 us a step).
Equations in SI (s, V, A, F, Ohm).

The Model Exchange variant (`fmu_spec_me`) hands the same ODE, du/dt = a u + f, to the importer's
integrator: the states are the 8 actuator voltages u_act.
"""

from __future__ import annotations

import casadi as ca

from hamr_cosim.fmu import FmuSpec, ports
from hamr_cosim.fmu.build import CASADI_MODEL_SOURCE

# Below this |a h| the phi functions are evaluated by their Taylor series: the closed forms lose
# digits to cancellation there (a step far shorter than the circuit's time constant).
SERIES_BELOW = 1e-3


def phi_functions(z):
    """phi1(z) = (e^z - 1)/z and phi2(z) = (e^z - 1 - z)/z^2, accurate for every z <= 0."""
    small = ca.fabs(z) < SERIES_BELOW
    safe = ca.if_else(small, -1.0, z)  # keeps the unused closed form finite at z = 0
    phi1 = ca.if_else(small, 1 + z / 2 + z**2 / 6 + z**3 / 24, ca.expm1(safe) / safe)
    phi2 = ca.if_else(small, 0.5 + z / 6 + z**2 / 24 + z**3 / 120, (ca.expm1(safe) - safe) / safe**2)
    return phi1, phi2


def _circuit():
    """The symbols and terms of du/dt = a u + f(inputs): states, inputs, parameters, a, f, the
    outputs and the state at rest."""
    x = ca.SX.sym("u_act", 8)
    u = ca.SX.sym("u", 16)  # u_sig[8] (V), tip_velocity[8] (m/s)
    p = ca.SX.sym("p", 6)  # C (nF), R (MOhm), zeta, Rs (Ohm), X_swing, X_lift ((m/s)/A)
    cap, res, zeta, rs = p[0] * 1e-9, p[1] * 1e6, p[2], p[3]
    rate = -(1 / rs + 1 / res) / (zeta * cap)  # a (1/s)

    def forcing(inputs):  # f = (u_sig/Rs - i_m) / (zeta C)  (V/s)
        return (inputs[:8] / rs - ports.mechanical_current(inputs[8:], p[4], p[5])) / (zeta * cap)

    i_shunt = (u[:8] - x) / rs
    y = ca.vertcat(x, i_shunt * 1e6, u[:8])
    x0 = -forcing(u) / rate  # at rest at t0: the steady state of the held inputs
    return x, u, p, rate, forcing, y, x0


def equations():
    """The exact step of a communication step (Co-Simulation)."""
    x, u, p, rate, forcing, y, x0 = _circuit()
    u_end = ca.SX.sym("u_end", 16)  # the inputs at the step's end (u: at its start)
    dt = ca.SX.sym("dt")
    f0, f1 = forcing(u), forcing(u_end)
    phi1, phi2 = phi_functions(rate * dt)
    x_next = ca.exp(rate * dt) * x + dt * phi1 * f0 + dt * phi2 * (f1 - f0)
    return [
        ca.Function("disc_x0", [u, p], [x0]),
        ca.Function("disc_step", [x, u, u_end, p, dt], [x_next]),
        ca.Function("disc_out", [x, u, p], [y]),
    ]


def ode_equations():
    """The ODE itself, for an importer's integrator (Model Exchange)."""
    x, u, p, rate, forcing, y, x0 = _circuit()
    dx = rate * x + forcing(u)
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
        discrete_states=8,
        defines={"HAMR_DISC_STEP_SEES_STEP_END": 1},
    )


def fmu_spec_me() -> FmuSpec:
    """The Model Exchange variant: the 8 actuator voltages are the continuous states."""
    return FmuSpec(
        name="piezo_lumped",
        description="HAMR-VI piezo actuator circuits (Model Exchange): drive through shunt Rs into zeta*C || R || i_m "
                    "(paper eq. 18)",
        variables=[*ports.drive_ports(), *ports.circuit_parameters()],
        c_sources=[CASADI_MODEL_SOURCE],
        casadi_functions=ode_equations(),
        n_states=8,
        model_exchange=True,
        state_outputs=[f"u_act[{k}]" for k in range(1, 9)],
    )
