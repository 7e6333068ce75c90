"""Signal grouping and naming: the recorded columns (`role.variable`, fmus/PORTS.md names) arranged
by leg and by actuator for the timeline plots.

Every plot is one Rerun entity with one series per line (a 2-D `Scalars` batch), e.g.
`legs/FL/x` holds the planned, true, estimated and mocap leg x of the front-left leg. A series is a
linear combination of recorded columns (a tracking error is true - planned, the true mechanical
current is tip velocity / X), so the whole block of a group is one matrix product of the results
block. A series whose columns were not recorded is left out; a group without series is not logged.
Variables are matched by name whatever role records them (PORTS.md names are unique per output).

Units: each column is converted with its SI factor (results.columns.json) to the plot's display
unit; without that file the PORTS.md units are assumed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hamr_cosim.cosim.system import ELEMENT
from hamr_cosim.model.description import load_description
from hamr_cosim.units import parse

_ROBOT = load_description()
LEGS = _ROBOT.leg_names
ACTUATORS = _ROBOT.actuator_names

# the PORTS.md unit of each variable, assumed when the results carry no units; SI factors of these
# and of the display units come from hamr_cosim.units
PORTS_UNIT = {
    "u_sig": "V", "u_ff": "V", "u_act": "V", "u_drive": "V", "i_shunt": "uA", "i_m": "uA",
    "tip_deflection": "mm", "tip_velocity": "m/s", "tip_velocity_est": "m/s",
    "leg_x": "mm", "leg_z": "mm", "leg_des_x": "mm", "leg_des_z": "mm", "leg_est_x": "mm", "leg_est_z": "mm",
    "mocap_leg_x": "mm", "mocap_leg_z": "mm", "foot_x": "mm", "foot_y": "mm", "foot_z": "mm",
    "contact_fn": "N", "contact_fx": "N", "contact_fy": "N",
    "chassis_x": "mm", "chassis_y": "mm", "chassis_z": "mm", "chassis_roll": "rad", "chassis_pitch": "rad",
    "chassis_yaw": "rad", "mocap_chassis_x": "mm", "mocap_chassis_y": "mm", "mocap_chassis_z": "mm",
    "mocap_chassis_roll": "rad", "mocap_chassis_pitch": "rad", "mocap_chassis_yaw": "rad",
    "com_x": "mm", "com_y": "mm", "com_z": "mm",
}

# Series colours shared by every leg plot, so "planned" is the same colour everywhere.
COLOURS = {
    "planned": (150, 150, 150), "true": (31, 119, 180), "estimated": (255, 127, 14), "mocap": (44, 160, 44),
    "x": (31, 119, 180), "z": (214, 39, 40), "y": (44, 160, 44),
    "u_sig": (31, 119, 180), "u_ff": (150, 150, 150), "u_act": (255, 127, 14), "u_drive": (148, 103, 189),
    "i_shunt": (148, 103, 189), "i_m true": (31, 119, 180), "i_m estimated": (255, 127, 14),
    "normal": (214, 39, 40), "fx": (31, 119, 180), "fy": (44, 160, 44),
    "roll": (31, 119, 180), "pitch": (214, 39, 40), "yaw": (44, 160, 44), "com": (148, 103, 189),
    "FL": (31, 119, 180), "RL": (255, 127, 14), "FR": (44, 160, 44), "RR": (214, 39, 40),
}
DEFAULT_COLOUR = (120, 120, 120)

# (variable base name, element index 0-based or -1 for a scalar, coefficient on the SI value):
# a series is sum(coefficient * column * its SI factor) / the display unit's SI factor
Term = tuple[str, int, float]


@dataclass
class SeriesSpec:
    label: str
    terms: list[Term]
    unit: str  # display unit


@dataclass
class GroupSpec:
    entity: str
    title: str
    unit: str
    series: list[SeriesSpec]


@dataclass
class Group:
    """A group resolved against the recorded columns: values = block[:, cols] @ weights."""

    entity: str
    title: str
    unit: str
    labels: list[str]
    cols: np.ndarray
    weights: np.ndarray  # (len(cols), n_series)

    def values(self, block: np.ndarray) -> np.ndarray:
        return block[:, self.cols] @ self.weights


def _s(label, unit, *terms) -> SeriesSpec:
    return SeriesSpec(label, list(terms), unit)


def group_specs(x_gains: tuple[float, float] | None) -> list[GroupSpec]:
    """Every plot hamr-cosim knows how to fill, by leg, by actuator and for the chassis.
    `x_gains`: the encoder's X (m/s per A) of swing and lift actuators, for the true i_m (the
    robot description's encoder gains; None: not known, no true i_m series)."""
    out: list[GroupSpec] = []
    for leg_i, leg in enumerate(LEGS):
        for axis in ("x", "z"):
            out.append(GroupSpec(f"legs/{leg}/{axis}", f"{leg} leg {axis} [mm]", "mm", [
                _s("planned", "mm", (f"leg_des_{axis}", leg_i, 1.0)),
                _s("true", "mm", (f"leg_{axis}", leg_i, 1.0)),
                _s("estimated", "mm", (f"leg_est_{axis}", leg_i, 1.0)),
                _s("mocap", "mm", (f"mocap_leg_{axis}", leg_i, 1.0)),
            ]))
        out.append(GroupSpec(f"legs/{leg}/tracking_error", f"{leg} tracking error, true - planned [mm]", "mm", [
            _s(axis, "mm", (f"leg_{axis}", leg_i, 1.0), (f"leg_des_{axis}", leg_i, -1.0)) for axis in ("x", "z")]))
        out.append(GroupSpec(f"legs/{leg}/estimation_error", f"{leg} estimation error, estimated - true [mm]", "mm", [
            _s(axis, "mm", (f"leg_est_{axis}", leg_i, 1.0), (f"leg_{axis}", leg_i, -1.0)) for axis in ("x", "z")]))
        out.append(GroupSpec(f"legs/{leg}/contact_force", f"{leg} ground force [mN]", "mN", [
            _s("normal", "mN", ("contact_fn", leg_i, 1.0)),
            _s("fx", "mN", ("contact_fx", leg_i, 1.0)),
            _s("fy", "mN", ("contact_fy", leg_i, 1.0)),
        ]))
        out.append(GroupSpec(f"legs/{leg}/foot", f"{leg} foot, world [mm]", "mm", [
            _s(axis, "mm", (f"foot_{axis}", leg_i, 1.0)) for axis in ("x", "y", "z")]))
    out.append(GroupSpec("legs/all/contact_normal", "normal ground force per foot [mN]", "mN", [
        _s(leg, "mN", ("contact_fn", i, 1.0)) for i, leg in enumerate(LEGS)]))
    out.append(GroupSpec("legs/all/tracking_error_x", "leg x tracking error, true - planned [mm]", "mm", [
        _s(leg, "mm", ("leg_x", i, 1.0), ("leg_des_x", i, -1.0)) for i, leg in enumerate(LEGS)]))
    out.append(GroupSpec("legs/all/tracking_error_z", "leg z tracking error, true - planned [mm]", "mm", [
        _s(leg, "mm", ("leg_z", i, 1.0), ("leg_des_z", i, -1.0)) for i, leg in enumerate(LEGS)]))
    for a_i, act in enumerate(ACTUATORS):
        out.append(GroupSpec(f"actuators/{act}/voltage", f"{act} voltage [V]", "V", [
            _s(v, "V", (v, a_i, 1.0)) for v in ("u_sig", "u_ff", "u_act", "u_drive")]))
        # true mechanical current i_m = tip velocity / X (A per m/s, SI); actuators alternate swing, lift
        true_current = [_s("i_m true", "uA", ("tip_velocity", a_i, 1.0 / x_gains[a_i % 2]))] if x_gains else []
        out.append(GroupSpec(f"actuators/{act}/current", f"{act} current [uA]", "uA", [
            _s("i_shunt", "uA", ("i_shunt", a_i, 1.0)), *true_current, _s("i_m estimated", "uA", ("i_m", a_i, 1.0))]))
        out.append(GroupSpec(f"actuators/{act}/tip_deflection", f"{act} tip deflection [mm]", "mm", [
            _s("true", "mm", ("tip_deflection", a_i, 1.0))]))
    out.append(GroupSpec("chassis/height", "chassis height [mm]", "mm", [
        _s("true", "mm", ("chassis_z", -1, 1.0)), _s("mocap", "mm", ("mocap_chassis_z", -1, 1.0)),
        _s("com", "mm", ("com_z", -1, 1.0))]))
    out.append(GroupSpec("chassis/attitude", "chassis roll / pitch / yaw [deg]", "deg", [
        _s(a, "deg", (f"chassis_{a}", -1, 1.0)) for a in ("roll", "pitch", "yaw")]
        + [_s(f"{a} mocap", "deg", (f"mocap_chassis_{a}", -1, 1.0)) for a in ("roll", "pitch")]))
    out.append(GroupSpec("chassis/position", "chassis x / y [mm]", "mm", [
        _s(a, "mm", (f"chassis_{a}", -1, 1.0)) for a in ("x", "y")]
        + [_s("x mocap", "mm", ("mocap_chassis_x", -1, 1.0)), _s("com x", "mm", ("com_x", -1, 1.0))]))
    return out


@dataclass
class ColumnIndex:
    """Where each recorded variable is: base name -> {element (0-based, -1 scalar): column}, and
    each column's SI factor."""

    where: dict[str, dict[int, int]] = field(default_factory=dict)
    si: dict[int, float] = field(default_factory=dict)

    @classmethod
    def build(cls, columns: list[tuple[str, str]], units: dict[str, dict] | None = None) -> "ColumnIndex":
        idx = cls()
        for j, (role, var) in enumerate(columns):
            m = ELEMENT.match(var)
            base, element = (m.group(1), int(m.group(2)) - 1) if m else (var, -1)
            idx.where.setdefault(base, {})[element] = j
            info = (units or {}).get(f"{role}.{var}")
            if info is not None and info.get("si_factor") is not None:
                idx.si[j] = float(info["si_factor"])
            else:
                idx.si[j] = parse(PORTS_UNIT.get(base, "1")).factor
        return idx

    def column(self, base: str, element: int) -> int | None:
        return self.where.get(base, {}).get(element)

    def has(self, base: str) -> bool:
        return base in self.where


def resolve_groups(specs: list[GroupSpec], index: ColumnIndex) -> list[Group]:
    groups = []
    for spec in specs:
        labels, rows = [], []
        for s in spec.series:
            cols = [index.column(var, el) for var, el, _ in s.terms]
            if any(c is None for c in cols):
                continue
            display = parse(s.unit).factor
            # column value -> SI (its factor) -> display unit; e.g. i_m true: m/s / X = A -> uA
            weights = [(c, coef * index.si[c] / display) for c, (_, _, coef) in zip(cols, s.terms)]
            labels.append(s.label)
            rows.append(weights)
        if not labels:
            continue
        used = sorted({c for w in rows for c, _ in w})
        pos = {c: k for k, c in enumerate(used)}
        weights = np.zeros((len(used), len(labels)))
        for k, w in enumerate(rows):
            for c, coef in w:
                weights[pos[c], k] += coef
        groups.append(Group(spec.entity, spec.title, spec.unit, labels, np.array(used, dtype=int), weights))
    return groups


def series_colours(labels: list[str]) -> list[tuple[int, int, int]]:
    return [COLOURS.get(label, DEFAULT_COLOUR) for label in labels]


def raw_groups(columns: list[tuple[str, str]]) -> dict[str, list[int]]:
    """The master's raw layout: `signals/<role>/<variable>`, one series per vector element."""
    groups: dict[str, list[int]] = {}
    for j, (role, var) in enumerate(columns):
        m = ELEMENT.match(var)
        base = m.group(1) if m else var
        groups.setdefault(f"signals/{role}/{base}", []).append(j)
    return groups
