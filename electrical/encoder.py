"""encoder: the shunt-resistor piezoelectric encoders and the low-latency leg estimator
(paper eqs. 18-21) as a discrete FMU (C, fmus/models/encoder.c), with the H(x, z) table of
eq. 19 from the model's inverse leg map (hamr_cosim.model.legtable: the committed table, checked
against the model at build time) packed in resources/legtable.csv."""

from __future__ import annotations

from hamr_cosim.fmu import FmuSpec, Variable, ports, vector
from hamr_cosim.model import load_description, load_model
from hamr_cosim.model.legtable import packed_leg_table
from hamr_cosim.paths import FMU_SOURCE_DIR




def fmu_spec() -> FmuSpec:
    neutral = load_description().neutral_voltage
    variables = [
        *vector("u_sig", 8, "input", "V", neutral, "voltage before the shunt", ports.ACTUATORS),
        *vector("u_act", 8, "input", "V", neutral, "voltage after the shunt", ports.ACTUATORS),
        *vector("leg_mocap_x", 4, "input", "mm", 0.0, "delayed motion-capture leg x", ports.LEGS),
        *vector("leg_mocap_z", 4, "input", "mm", 0.0, "delayed motion-capture leg z", ports.LEGS),
        Variable("mocap_sample_time", "input", "s", 0.0, "when the motion-capture sample was taken (its time stamp)"),
        *vector("i_m", 8, "output", "uA", description="mechanical current estimate (eq. 18)", labels=ports.ACTUATORS),
        *vector("tip_velocity_est", 8, "output", "m/s", description="actuator tip velocity estimate X i_m",
                labels=ports.ACTUATORS),
        *vector("leg_est_x", 4, "output", "mm", description="low-latency leg x estimate (eq. 20)", labels=ports.LEGS),
        *vector("leg_est_z", 4, "output", "mm", description="low-latency leg z estimate (eq. 20)", labels=ports.LEGS),
        *ports.circuit_parameters(),
    ]
    return FmuSpec(
        name="encoder",
        description="HAMR-VI shunt encoders (eq. 18) and low-latency leg position estimator (eqs. 19-21)",
        variables=variables,
        c_sources=[FMU_SOURCE_DIR / "models" / "encoder.c"],
        resources={"legtable.csv": packed_leg_table(load_model())},
        discrete=True,
        # the sample of t_k from the inputs at t_k, as in one xPC tick (encoder.c)
        feedthrough={"i_m": ["u_sig", "u_act"], "tip_velocity_est": ["u_sig", "u_act"],
                     "leg_est_x": ["u_sig", "u_act", "leg_mocap_x", "leg_mocap_z", "mocap_sample_time"],
                     "leg_est_z": ["u_sig", "u_act", "leg_mocap_x", "leg_mocap_z", "mocap_sample_time"]},
    )
