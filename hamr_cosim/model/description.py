"""The robot description as data: the URDF (tree, inertias, joints) plus the TOML sidecar.

This module only reads and checks the two files; it builds nothing symbolic.  Every number the
symbolic model uses comes out of here, so the model code holds no robot figures of its own.

Units: the schema below names, per sidecar key, the unit the model works in (mm, g, ms, so that
1 g*mm/ms^2 = 1 N; V, nF, MOhm, Hz).  Each sidecar value is read in the unit it declares, checked
to have that dimension and converted (`hamr_cosim.units`, pint), so a sidecar written in other
units (N*m/rad, m, s, kOhm) gives the same model, and a value of the wrong kind is refused by name.
After loading, every `Quantity.value` is in the schema's unit and `Quantity.unit` names it.
The URDF carries no units: its lengths are mm, its masses g (mechanical/hamr_vi/make_urdf.py).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import yourdfpy
from pydantic import AfterValidator, BaseModel, ConfigDict, ValidationError, field_validator
from pydantic_core import PydanticCustomError

from hamr_cosim import units
from hamr_cosim.paths import ROBOT_DIR

DEFAULT_SIDECAR = ROBOT_DIR / "hamr_vi.toml"

CHASSIS_COORDINATES = ("x", "y", "z", "roll", "pitch", "yaw")
AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


class DescriptionError(ValueError):
    """A robot description file is malformed; the message names the file, the key and the fix."""


class Quantity(BaseModel):
    """A physical value with its unit and where it came from."""

    model_config = ConfigDict(extra="forbid")
    value: float | list[float]
    unit: str
    source: str

    @field_validator("source")
    @classmethod
    def _source_not_empty(cls, text: str) -> str:
        if not text.strip():
            raise ValueError("source must name the paper, the parameter sheet or 'estimate: reasoning'")
        return text

    def array(self) -> np.ndarray:
        return np.asarray(self.value, dtype=float)

    def to(self, unit: str) -> float | np.ndarray:
        """The value in `unit` (an FMU's declared unit, say); UnitError if the dimension differs."""
        k = units.factor(self.unit, unit)
        return self.value * k if isinstance(self.value, float) else self.array() * k


def _converter(unit: str):
    def convert(q):
        expected = units.parse(unit)
        try:
            found = units.parse(q.unit)
        except units.UnitError as err:
            raise PydanticCustomError("unit", "{problem}; expected '{unit}' ({dimension}) or another unit of that dimension",
                                      {"problem": str(err), "unit": unit, "dimension": expected.dimension()}) from None
        if found.exponents != expected.exponents:
            raise PydanticCustomError(
                "unit", "unit '{found}' ({found_dimension}) found, expected '{unit}' ({dimension}) or another unit "
                "of that dimension; fix the unit (and the value with it)",
                {"found": q.unit, "found_dimension": found.dimension(), "unit": unit, "dimension": expected.dimension()},
            )
        k = units.factor(q.unit, unit)
        if k == 1.0:  # the model's own unit (today's sidecar): the value exactly as written
            return q.model_copy(update={"unit": unit})
        if isinstance(q, FrictionTable):
            return q.model_copy(update={"teflon": q.teflon * k, "cardstock": q.cardstock * k,
                                        "sandpaper": q.sandpaper * k, "unit": unit})
        value = q.value * k if isinstance(q.value, float) else [v * k for v in q.value]
        return q.model_copy(update={"value": value, "unit": unit})
    return AfterValidator(convert)


def In(unit: str):
    """A Quantity the model reads in `unit`: checked and converted from the sidecar's unit."""
    return Annotated[Quantity, _converter(unit)]


class FrictionTable(BaseModel):
    model_config = ConfigDict(extra="forbid")
    teflon: float
    cardstock: float
    sandpaper: float
    unit: str
    source: str


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _Table(_Strict):
    """A section read by key (`sidecar.circuit["capacitance"]`), as the FMU definitions do."""

    def __getitem__(self, key: str) -> Quantity:
        return getattr(self, key)


class ModelSection(_Strict):
    urdf: str
    base_link: str
    gravity: In("mm/ms^2")


class LegsSection(_Strict):
    order: list[str]
    mirror: dict[str, list[int]]
    foot_link: str
    foot_point: In("mm")
    marker_point: In("mm")
    independent: list[str]
    dependent: list[str]
    coordinate_order: list[str]


class LoopJointSpec(_Strict):
    suffix: str
    link_a: str
    link_b: str
    axis: str
    rows: list[str]
    point: In("mm")


class FlexureSpec(_Strict):
    stiffness: In("N*mm/rad")
    damping: In("N*mm*ms/rad")


class ActuatorKind(_Strict):
    core_thickness: In("mm")
    stiffness: In("N/mm")


class ActuatorSection(_Strict):
    order: list[str]
    orientation: In("1")
    bias_voltage: In("V")
    ground_voltage: In("V")
    signal_min: In("V")
    signal_max: In("V")
    active_length: In("mm")
    width: In("mm")
    pzt_thickness: In("mm")
    f31_blocked: In("N/(mm*V)")
    f31_free: In("N/(mm*V)")
    geometry_factor: In("1")
    damping: In("N*ms/mm")
    swing: ActuatorKind
    lift: ActuatorKind


class ContactSection(_Strict):
    friction_directions: In("1")
    mu: Annotated[FrictionTable, _converter("1")]
    stiffness: In("N/mm")
    damping: In("s/m")  # Hunt-Crossley c; s/m = ms/mm in model units
    smoothing: In("mm")
    friction_velocity: In("m/s")  # m/s = mm/ms


class CircuitSection(_Table):
    capacitance: In("nF")
    resistance: In("MOhm")
    blocking_factor: In("1")
    shunt_resistance: In("MOhm")
    amplifier_bandwidth: In("Hz")
    amplifier_slew_rate: In("V/s")
    capacitance_voltage_coefficient: In("1")


class EncoderSection(_Table):
    swing_gain: In("m/s/A")
    lift_gain: In("m/s/A")
    table_samples: In("1")
    table_leg_x: In("mm")
    table_leg_z: In("mm")


class SensorSection(_Table):
    control_rate: In("Hz")
    mocap_rate: In("Hz")
    mocap_latency: In("ms")


class Sidecar(_Strict):
    model: ModelSection
    legs: LegsSection
    loop_joint: list[LoopJointSpec]
    flexure: dict[str, FlexureSpec]
    actuator: ActuatorSection
    contact: ContactSection
    circuit: CircuitSection
    encoder: EncoderSection
    sensors: SensorSection


@dataclass(frozen=True)
class Joint:
    name: str
    parent: str
    child: str
    kind: str  # "revolute" | "prismatic"
    origin: np.ndarray  # 4x4 transform parent -> joint frame at q = 0
    axis: np.ndarray
    lower: float
    upper: float


@dataclass(frozen=True)
class Link:
    name: str
    mass: float
    com: np.ndarray  # in the link frame
    inertia: np.ndarray  # 3x3 about the COM, link-frame axes


@dataclass(frozen=True)
class LoopJoint:
    """Link a's point must coincide with link b's point in the rows named, taken in link b's frame."""

    name: str
    link_a: str
    link_b: str
    point_chassis: np.ndarray  # coincident point, chassis frame, zero configuration
    rows: tuple[int, ...]


@dataclass(frozen=True)
class RobotDescription:
    urdf_path: Path
    sidecar_path: Path
    sidecar: Sidecar
    links: dict[str, Link]
    joints: dict[str, Joint]
    base_link: str
    coordinates: tuple[str, ...]  # generalized coordinate names, 6 chassis + 8 per leg
    loop_joints: tuple[LoopJoint, ...]
    leg_names: tuple[str, ...]
    raw_sidecar: dict[str, Any] = field(repr=False)

    # ----- coordinate bookkeeping -----
    @cached_property
    def index(self) -> dict[str, int]:
        return {name: i for i, name in enumerate(self.coordinates)}

    @property
    def n_q(self) -> int:
        return len(self.coordinates)

    @cached_property
    def actuator_coordinates(self) -> tuple[str, ...]:
        """Actuator tip deflections in the actuator order (FL_swing, FL_lift, RL_swing, ...)."""
        swing, lift = self.sidecar.legs.independent
        names = []
        for leg in self.leg_names:
            names += [f"{leg}_{swing}", f"{leg}_{lift}"]
        return tuple(names)

    @property
    def actuator_names(self) -> tuple[str, ...]:
        """The actuators in the actuator order, the order of every 8-vector: FL_swing, FL_lift, RL_swing, ..."""
        return tuple(self.sidecar.actuator.order)

    @cached_property
    def dependent_coordinates(self) -> tuple[str, ...]:
        return tuple(f"{leg}_{s}" for leg in self.leg_names for s in self.sidecar.legs.dependent)

    @cached_property
    def flexure_coordinates(self) -> tuple[str, ...]:
        return self.dependent_coordinates

    def mirror(self, leg: str) -> np.ndarray:
        return np.asarray(self.sidecar.legs.mirror[leg], dtype=float)

    # ----- physical parameters -----
    @property
    def gravity(self) -> np.ndarray:
        return self.sidecar.model.gravity.array()

    @cached_property
    def total_mass(self) -> float:
        return float(sum(link.mass for link in self.links.values()))

    def flexure(self, coordinate: str) -> FlexureSpec:
        return self.sidecar.flexure[coordinate.split("_", 1)[1]]

    def actuator_kind(self, index: int) -> ActuatorKind:
        """Swing or lift parameters of actuator `index` in the actuator order."""
        return self.sidecar.actuator.swing if index % 2 == 0 else self.sidecar.actuator.lift

    @cached_property
    def actuator_force_per_volt(self) -> np.ndarray:
        """C0 of Fs = orientation * C0 * (Vb - 2V) per actuator (N/V), from the bender geometry."""
        a = self.sidecar.actuator
        c0 = []
        for i in range(len(a.order)):
            core = self.actuator_kind(i).core_thickness.value
            c0.append(
                0.75 / a.active_length.value * a.f31_blocked.value * a.width.value
                * (a.pzt_thickness.value + core) * a.geometry_factor.value
            )
        return np.asarray(c0)

    @cached_property
    def actuator_stiffness(self) -> np.ndarray:
        return np.asarray([self.actuator_kind(i).stiffness.value for i in range(len(self.actuator_names))])

    @cached_property
    def actuator_orientation(self) -> np.ndarray:
        return self.sidecar.actuator.orientation.array()

    @property
    def drive_range(self) -> tuple[float, float]:
        """(ground, bias) voltage (V): the signal range of the drive, 0..225 V for HAMR-VI."""
        a = self.sidecar.actuator
        return float(a.ground_voltage.value), float(a.bias_voltage.value)

    @property
    def signal_range(self) -> tuple[float, float]:
        """(umin, umax) (V): the bounds the paper puts on the drive signal, 0..225 V (Sec. III),
        within the drive range."""
        a = self.sidecar.actuator
        return float(a.signal_min.value), float(a.signal_max.value)

    @property
    def encoder_gains(self) -> tuple[float, float]:
        """X of the swing and of the lift actuators, tip velocity per mechanical current (m/s/A)."""
        e = self.sidecar.encoder
        return float(e["swing_gain"].to("m/s/A")), float(e["lift_gain"].to("m/s/A"))

    @property
    def neutral_voltage(self) -> float:
        """The mid-range voltage, where the piezo force Fs = orientation C0 (Vb - 2 u) is zero."""
        return 0.5 * sum(self.drive_range)


def _load_sidecar(path: Path) -> tuple[Sidecar, dict]:
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise DescriptionError(f"{path}: file not found; pass the path of the robot's sidecar TOML") from None
    except tomllib.TOMLDecodeError as err:
        raise DescriptionError(f"{path}: not valid TOML ({err}); fix the syntax at that line") from None
    try:
        return Sidecar.model_validate(raw), raw
    except ValidationError as err:
        first = err.errors()[0]
        key = ".".join(str(p) for p in first["loc"])
        if first["type"] == "unit":
            raise DescriptionError(f"{path}: key '{key}': {first['msg']}") from None
        raise DescriptionError(
            f"{path}: key '{key}': {first['msg']}; every physical value is {{value, unit, source}} "
            "and only the keys of mechanical/hamr_vi/hamr_vi.toml are known"
        ) from None


def read_sidecar(path: Path | str = DEFAULT_SIDECAR) -> Sidecar:
    """The sidecar alone, checked, its values in the model's units (DescriptionError if malformed)."""
    return _load_sidecar(Path(path))[0]


def _load_urdf(path: Path) -> tuple[dict[str, Link], dict[str, Joint], str]:
    if not path.is_file():
        raise DescriptionError(f"{path}: URDF not found; the sidecar's [model] urdf names it relative to the sidecar")
    robot = yourdfpy.URDF.load(str(path), build_scene_graph=False, load_meshes=False)
    links = {}
    for name, link in robot.link_map.items():
        if link.inertial is None:
            raise DescriptionError(f"{path}: link '{name}' has no <inertial>; every link needs mass, COM and inertia")
        origin = np.asarray(link.inertial.origin)
        if not np.allclose(origin[:3, :3], np.eye(3)):
            raise DescriptionError(f"{path}: link '{name}': rotated inertial frames are not supported; use rpy='0 0 0'")
        links[name] = Link(name, float(link.inertial.mass), origin[:3, 3].copy(), np.asarray(link.inertial.inertia))
    joints = {}
    for name, joint in robot.joint_map.items():
        if joint.type not in ("revolute", "prismatic"):
            raise DescriptionError(f"{path}: joint '{name}' is '{joint.type}'; only revolute and prismatic are modelled")
        axis = np.asarray(joint.axis, dtype=float)
        joints[name] = Joint(
            name, joint.parent, joint.child, joint.type, np.asarray(joint.origin), axis / np.linalg.norm(axis),
            float(joint.limit.lower), float(joint.limit.upper),
        )
    roots = sorted(set(links) - {j.child for j in joints.values()})
    if len(roots) != 1:
        raise DescriptionError(f"{path}: the URDF must be one tree with one root link, found roots {roots}")
    return links, joints, roots[0]


def load_description(sidecar_path: Path | str = DEFAULT_SIDECAR) -> RobotDescription:
    sidecar_path = Path(sidecar_path)
    sidecar, raw = _load_sidecar(sidecar_path)
    urdf_path = sidecar_path.parent / sidecar.model.urdf
    links, joints, base = _load_urdf(urdf_path)
    if base != sidecar.model.base_link:
        raise DescriptionError(f"{sidecar_path}: key 'model.base_link' is '{sidecar.model.base_link}' but the URDF root is '{base}'")
    legs = tuple(sidecar.legs.order)
    # actuator_kind and every 8-vector take the actuators as (swing, lift) pairs in leg order
    pairs = [f"{leg}_{kind}" for leg in legs for kind in ("swing", "lift")]
    if sidecar.actuator.order != pairs:
        raise DescriptionError(f"{sidecar_path}: key 'actuator.order' is {sidecar.actuator.order}; it must be "
                               f"{pairs}: each leg's swing then lift actuator, legs in the order of legs.order")
    coordinates = list(CHASSIS_COORDINATES)
    for leg in legs:
        coordinates += [f"{leg}_{s}" for s in sidecar.legs.coordinate_order]
    missing = [c for c in coordinates[6:] if c not in joints]
    extra = sorted(set(joints) - set(coordinates))
    if missing or extra:
        raise DescriptionError(
            f"{urdf_path}: joints {missing} are missing and {extra} are unexpected; the URDF joints must be "
            f"'<leg>_<suffix>' for legs {list(legs)} and the suffixes of legs.coordinate_order"
        )
    for suffix in sidecar.legs.dependent:
        if suffix not in sidecar.flexure:
            raise DescriptionError(f"{sidecar_path}: key 'flexure.{suffix}' is missing; every dependent coordinate is a flexure")
    loops = []
    for leg in legs:
        mirror = np.asarray(sidecar.legs.mirror[leg], dtype=float)
        for spec in sidecar.loop_joint:
            link_a = spec.link_a if spec.link_a == base else f"{leg}_{spec.link_a}"
            link_b = spec.link_b if spec.link_b == base else f"{leg}_{spec.link_b}"
            for link in (link_a, link_b):
                if link not in links:
                    raise DescriptionError(f"{sidecar_path}: loop_joint '{spec.suffix}' names link '{link}', not in the URDF")
            loops.append(LoopJoint(
                f"{leg}_{spec.suffix}", link_a, link_b, mirror * spec.point.array(),
                tuple(AXIS_INDEX[r] for r in spec.rows),
            ))
    return RobotDescription(
        urdf_path=urdf_path, sidecar_path=sidecar_path, sidecar=sidecar, links=links, joints=joints,
        base_link=base, coordinates=tuple(coordinates), loop_joints=tuple(loops), leg_names=legs, raw_sidecar=raw,
    )
