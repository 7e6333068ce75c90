"""mocap: the motion-capture system (Vicon, paper Sec. IV-A) as a discrete FMU (C, mocap.c)."""

from __future__ import annotations

from pathlib import Path

from hamr_cosim.fmu import FmuSpec, Variable, vector
from hamr_cosim.fmu.ports import LEGS
from hamr_cosim.fmu.spec import sensor_rate
from hamr_cosim.model.description import load_description

HERE = Path(__file__).resolve().parent
POSE = [("chassis_x", "mm"), ("chassis_y", "mm"), ("chassis_z", "mm"),
        ("chassis_roll", "rad"), ("chassis_pitch", "rad"), ("chassis_yaw", "rad")]


def measured(prefix: str, causality: str, text: str) -> list[Variable]:
    start = {"start": 0.0} if causality == "input" else {}
    out = [Variable(f"{prefix}{name}", causality, unit, description=f"{text} {name}", **start) for name, unit in POSE]
    out += vector(f"{prefix}leg_x", 4, causality, "mm", start.get("start"), f"{text} leg x", LEGS)
    out += vector(f"{prefix}leg_z", 4, causality, "mm", start.get("start"), f"{text} leg z", LEGS)
    return out


def fmu_spec() -> FmuSpec:
    sensors = load_description().sidecar.sensors
    rate = sensor_rate("mocap_rate")
    latency = sensors["mocap_latency"].to("s")
    variables = [
        *measured("", "input", "true"),
        *measured("mocap_", "output", "measured (delayed)"),
        Variable("sample_time", "output", "s", description="when the delivered sample was taken (its time stamp)"),
        Variable("rate", "parameter", "Hz", rate, "sample rate"),
        Variable("latency", "parameter", "s", latency, "delay from sampling to delivery"),
        Variable("noise_position", "parameter", "mm", 0.0, "standard deviation of the position noise"),
        Variable("noise_angle", "parameter", "rad", 0.0, "standard deviation of the angle noise"),
        Variable("seed", "parameter", start=1, type="Integer", description="noise generator seed"),
    ]
    return FmuSpec(
        name="mocap",
        description="Motion capture: chassis pose and leg positions sampled at 500 Hz, delivered 11 ms late",
        variables=variables,
        c_sources=[HERE / "mocap.c"],
        discrete=True,
        step_size=1.0 / rate,
    )
