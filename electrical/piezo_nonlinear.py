"""piezo_nonlinear: amplifier-limited drive into a voltage-dependent actuator capacitance.

    amplifier:  dv_amp/dt = S tanh(2 pi f_b (u_sig - v_amp) / S)     (bandwidth f_b, slew rate S)
    actuator:   zeta C(u) du_act/dt = (v_amp - u_act)/Rs - u_act/R - i_m,
                C(u) = C (1 + k ((u - Vb/2)/(Vb/2))^2)

For small signals the amplifier is first order with bandwidth f_b; for large steps its output
ramps at S.  Same ports as piezo_lumped; integrated with CVODE (BDF, exact Jacobian).
"""

from __future__ import annotations

import casadi as ca

from hamr_cosim.fmu import FmuSpec, Variable, ports
from hamr_cosim.fmu.build import CASADI_MODEL_SOURCE
from hamr_cosim.model.description import load_description


def equations():
    x = ca.SX.sym("x", 16)  # v_amp[8], u_act[8] (V)
    u = ca.SX.sym("u", 16)  # u_sig[8] (V), tip_velocity[8] (m/s)
    p = ca.SX.sym("p", 10)  # C, R, zeta, Rs, X_swing, X_lift, bandwidth (Hz), slew (V/s), k, neutral (V)
    v_amp, u_act = x[:8], x[8:]
    u_sig, v = u[:8], u[8:]
    cap, res, zeta, rs = p[0] * 1e-9, p[1] * 1e6, p[2], p[3]
    bandwidth, slew, k, neutral_voltage = p[6], p[7], p[8], p[9]
    i_m = ports.mechanical_current(v, p[4], p[5])
    cap_u = cap * (1 + k * ((u_act - neutral_voltage) / neutral_voltage) ** 2)
    dv_amp = slew * ca.tanh(2 * ca.pi * bandwidth * (u_sig - v_amp) / slew)
    i_shunt = (v_amp - u_act) / rs
    du_act = (i_shunt - u_act / res - i_m) / (zeta * cap_u)
    dx = ca.vertcat(dv_amp, du_act)
    x0_act = (u_sig / rs - i_m) / (1 / rs + 1 / res)
    return [
        ca.Function("ode_x0", [u, p], [ca.vertcat(u_sig, x0_act)]),
        ca.Function("ode_rhs", [x, u, p], [dx]),
        ca.Function("ode_jac", [x, u, p], [ca.densify(ca.jacobian(dx, x))]),
        ca.Function("ode_out", [x, u, p], [ca.vertcat(u_act, i_shunt * 1e6, v_amp)]),
    ]


def fmu_spec(model_exchange: bool = False) -> FmuSpec:
    description = load_description()
    circuit = description.sidecar.circuit
    extra = [
        Variable("bandwidth", "parameter", "Hz", ports.sidecar_value(circuit, "amplifier_bandwidth", "Hz"),
                 "amplifier small-signal bandwidth"),
        Variable("slew_rate", "parameter", "V/s", ports.sidecar_value(circuit, "amplifier_slew_rate", "V/s"),
                 "amplifier slew-rate limit"),
        Variable("C_voltage_coefficient", "parameter", "1", circuit["capacitance_voltage_coefficient"].value,
                 "relative rise of C at the drive's extremes"),
        Variable("neutral_voltage", "parameter", "V", description.neutral_voltage,
                 "mid-range of the drive (Vb/2), where C(u) is smallest"),
    ]
    kind = " (Model Exchange)" if model_exchange else ""
    return FmuSpec(
        name="piezo_nonlinear",
        description=f"HAMR-VI piezo drive{kind}: bandwidth- and slew-limited amplifier, shunt Rs, voltage-dependent C",
        variables=[*ports.drive_ports(), *ports.circuit_parameters(), *extra],
        c_sources=[CASADI_MODEL_SOURCE],
        input_hold=not model_exchange,  # an importer's integrator is fed continuous inputs
        casadi_functions=equations(),
        n_states=16,
        uses_cvode=not model_exchange,  # in Model Exchange the importer integrates
        rel_tol=1e-9,
        abs_tol=1e-8,
        model_exchange=model_exchange,
        # x = (v_amp, u_act): the amplifier's output is the voltage before the shunt, u_drive
        state_outputs=[f"{name}[{k}]" for name in ("u_drive", "u_act") for k in range(1, 9)] if model_exchange else [],
    )


def fmu_spec_me() -> FmuSpec:
    """The Model Exchange variant: the amplifier outputs and actuator voltages are the states."""
    return fmu_spec(model_exchange=True)
