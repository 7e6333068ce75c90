"""Ports and parameters shared by several FMUs (the contract of fmus/PORTS.md), with start
values from the robot's parameter file."""

from __future__ import annotations

from hamr_cosim.fmu import Variable, vector
from hamr_cosim.model.description import load_description

# the element labels of every 4-vector (legs) and 8-vector (actuators), from the robot description
LEGS = load_description().leg_names
ACTUATORS = load_description().actuator_names


def sidecar_value(table: dict, key: str, unit: str) -> float:
    """A sidecar quantity converted to the FMU's declared unit."""
    return table[key].to(unit)


def circuit_parameters() -> list[Variable]:
    """C, R, zeta, Rs, X_swing, X_lift with start values from mechanical/hamr_vi/hamr_vi.toml."""
    sidecar = load_description().sidecar
    c, e = sidecar.circuit, sidecar.encoder
    return [
        Variable("C", "parameter", "nF", sidecar_value(c, "capacitance", "nF"), "actuator capacitance (lumped)"),
        Variable("R", "parameter", "MOhm", sidecar_value(c, "resistance", "MOhm"), "actuator parallel loss resistance"),
        Variable("zeta", "parameter", "1", c["blocking_factor"].value, "blocking factor: the capacitor is zeta*C (eq. 18)"),
        Variable("Rs", "parameter", "Ohm", sidecar_value(c, "shunt_resistance", "Ohm"), "shunt resistor"),
        Variable("X_swing", "parameter", "m/s/A", sidecar_value(e, "swing_gain", "m/s/A"),
                 "tip velocity per mechanical current, swing actuators"),
        Variable("X_lift", "parameter", "m/s/A", sidecar_value(e, "lift_gain", "m/s/A"),
                 "tip velocity per mechanical current, lift actuators"),
    ]


def drive_ports() -> list[Variable]:
    neutral_voltage = load_description().neutral_voltage
    return [
        *vector("u_sig", 8, "input", "V", neutral_voltage, "drive signal before the shunt", ACTUATORS),
        *vector("tip_velocity", 8, "input", "m/s", 0.0, "actuator tip velocity", ACTUATORS),
        *vector("u_act", 8, "output", "V", description="actuator voltage after the shunt", labels=ACTUATORS),
        *vector("i_shunt", 8, "output", "uA", description="current through the shunt", labels=ACTUATORS),
        # what a voltmeter before the shunt reads: the encoder's u_sig must be the drive the circuit
        # really applied (a 0.1 V shunt drop on a 112 V signal leaves no room for mismatch)
        *vector("u_drive", 8, "output", "V", description="voltage before the shunt, as applied", labels=ACTUATORS),
    ]


def mechanical_current(tip_velocity, x_swing, x_lift):
    """i_m = v / X (A from m/s), X alternating swing/lift in the actuator order."""
    import casadi as ca

    gains = ca.vertcat(*[x_swing if k % 2 == 0 else x_lift for k in range(8)])
    return tip_velocity / gains
