"""The robot description files: the URDF and its sidecar, read and checked."""

import importlib.util
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from hamr_cosim.model import load_model
from hamr_cosim.model.description import DescriptionError, load_description, read_sidecar
from hamr_cosim.paths import ROBOT_DIR


def test_committed_urdf_is_what_the_generator_writes(tmp_path):
    out = tmp_path / "hamr_vi.urdf"
    subprocess.run([sys.executable, str(ROBOT_DIR / "make_urdf.py"), str(out)], check=True, capture_output=True)
    assert out.read_text() == (ROBOT_DIR / "hamr_vi.urdf").read_text(), "run mechanical/hamr_vi/make_urdf.py"


def test_description_has_the_papers_dimensions(model):
    d = model.description
    assert d.n_q == 38
    assert len(d.links) == 33  # chassis + 4 legs x 8 bodies
    assert len(d.joints) == 32
    assert len(d.loop_joints) == 12
    assert d.actuator_coordinates[:2] == ("FL_qsact", "FL_qlact")
    assert [c.split("_")[0] for c in d.actuator_coordinates[::2]] == ["FL", "RL", "FR", "RR"]


def test_total_mass_within_5_percent_of_published(model):
    assert model.description.total_mass == pytest.approx(1.5, rel=0.05)
    # and equal to the sum of the published link masses (parameter sheet: 1.475 g)
    assert model.description.total_mass == pytest.approx(1.2066 + 2 * 0.06764 + 2 * 0.06656, abs=2e-4)


def test_every_sidecar_value_has_unit_and_source(model):
    def walk(node, path):
        if isinstance(node, dict):
            if "value" in node:
                assert node.get("unit"), f"{path} has no unit"
                assert node.get("source"), f"{path} has no source"
            for key, child in node.items():
                walk(child, f"{path}.{key}")
        elif isinstance(node, list):
            for i, child in enumerate(node):
                walk(child, f"{path}[{i}]")

    walk(model.description.raw_sidecar, "sidecar")


def test_actuator_force_constant_from_bender_geometry(model):
    c0 = model.description.actuator_force_per_volt
    # parameter sheet: C0 = 1.441e-3 N/V (swing, 0.065 mm core); blocked force 0.381 N for the [UT] lift
    assert c0[0] == pytest.approx(1.441e-3, rel=1e-3)
    assert c0[1] * 225 == pytest.approx(0.381, rel=5e-3)


def test_inertias_are_physical(model):
    for link in model.description.links.values():
        assert link.mass > 0
        eig = np.linalg.eigvalsh(link.inertia)
        assert eig.min() > 0, link.name
        # triangle inequality of principal moments
        assert eig[0] + eig[1] >= eig[2] * (1 - 1e-9), link.name


def _broken_copy(tmp_path, edit):
    for name in ("hamr_vi.toml", "hamr_vi.urdf"):
        shutil.copy(ROBOT_DIR / name, tmp_path / name)
    sidecar = tmp_path / "hamr_vi.toml"
    sidecar.write_text(edit(sidecar.read_text()))
    return sidecar


def test_value_without_source_is_refused_with_file_and_key(tmp_path):
    sidecar = _broken_copy(tmp_path, lambda s: s.replace(', source = "[U] FLqs1" }', " }", 1))
    with pytest.raises(DescriptionError) as err:
        load_description(sidecar)
    assert str(sidecar) in str(err.value)
    assert "flexure.qs1.stiffness.source" in str(err.value)


def test_unknown_key_is_refused(tmp_path):
    sidecar = _broken_copy(tmp_path, lambda s: s.replace("[flexure.qs1]", "[flexure.qs1]\nstifness = 3", 1))
    with pytest.raises(DescriptionError, match="flexure.qs1.stifness"):
        load_description(sidecar)


def test_missing_sidecar_and_missing_urdf(tmp_path):
    with pytest.raises(DescriptionError, match="file not found"):
        load_description(tmp_path / "nope.toml")
    sidecar = _broken_copy(tmp_path, lambda s: s.replace('urdf = "hamr_vi.urdf"', 'urdf = "other.urdf"'))
    with pytest.raises(DescriptionError, match="URDF not found"):
        load_description(sidecar)


def test_bad_toml_syntax(tmp_path):
    sidecar = _broken_copy(tmp_path, lambda s: s + "\n[[[broken\n")
    with pytest.raises(DescriptionError, match="not valid TOML"):
        load_description(sidecar)


# ----- units: the sidecar's are read, checked and converted to the model's -----

# Each unit of today's sidecar, written instead in another unit of the same dimension, with the
# factor worked out by hand: value_other = value * factor.
OTHER_UNITS = {
    "mm": ("m", 1e-3),
    "mm/ms^2": ("m/s^2", 1e3),  # 1 mm/ms^2 = 1e-3 m / 1e-6 s^2
    "N*mm/rad": ("N*m/rad", 1e-3),
    "N*mm*ms/rad": ("N*m*s/rad", 1e-6),
    "N/(mm*V)": ("N/(m*kV)", 1e6),  # per mm -> per m: x1e3; per V -> per kV: x1e3
    "N*ms/mm": ("mN*s/m", 1e3),  # 1 N ms/mm = 1 kg/s = 1e3 mN s/m
    "N/mm": ("N/m", 1e3),
    "V": ("kV", 1e-3),
    "s/m": ("s/mm", 1e-3),
    "m/s": ("mm/s", 1e3),
    "nF": ("F", 1e-9),
    "MOhm": ("kOhm", 1e3),
    "Hz": ("kHz", 1e-3),
    "V/s": ("V/ms", 1e-3),
    "m/s/A": ("mm/s/uA", 1e-3),  # 1 m/s/A = 1e3 mm/s per 1e6 uA
    "ms": ("s", 1e-3),
    "1": ("percent", 1e2),
}


def _rewrite_units(node):
    """The sidecar tree with every {value, unit} (and the friction table) in OTHER_UNITS."""
    if isinstance(node, list):
        return [_rewrite_units(n) for n in node]
    if not isinstance(node, dict):
        return node
    if "unit" in node and node["unit"] in OTHER_UNITS:
        unit, k = OTHER_UNITS[node["unit"]]
        scale = lambda v: [x * k for x in v] if isinstance(v, list) else v * k  # noqa: E731
        numbers = [key for key in node if key not in ("unit", "source")]
        return {**node, **{key: scale(node[key]) for key in numbers}, "unit": unit}
    return {key: _rewrite_units(child) for key, child in node.items()}


def _numbers(node, path=""):
    """(path, number) of every number in a dumped sidecar, and (path, text) of every string."""
    if isinstance(node, dict):
        for key, child in node.items():
            yield from _numbers(child, f"{path}.{key}")
    elif isinstance(node, (list, tuple)):
        for i, child in enumerate(node):
            yield from _numbers(child, f"{path}[{i}]")
    else:
        yield path, node


def test_sidecar_values_reach_the_model_exactly_as_written(model):
    """Today's sidecar is in the model's units: no value is touched (the results stay bitwise)."""
    import tomllib

    raw = tomllib.loads((ROBOT_DIR / "hamr_vi.toml").read_text())
    a = model.description.sidecar.actuator
    assert a.f31_blocked.value == raw["actuator"]["f31_blocked"]["value"] == 24.0e-3
    assert model.description.sidecar.flexure["qs1"].stiffness.value == 0.092
    loaded = dict(_numbers(model.description.sidecar.model_dump()))
    written = dict(_numbers(raw))
    for path, value in written.items():
        assert loaded[path] == value, path


def test_sidecar_in_other_units_gives_the_same_model(model, tmp_path):
    import tomllib

    import tomli_w

    raw = tomllib.loads((ROBOT_DIR / "hamr_vi.toml").read_text())
    other = _rewrite_units(raw)
    assert other["flexure"]["qs1"]["stiffness"] == {**raw["flexure"]["qs1"]["stiffness"], "value": 0.092e-3,
                                                    "unit": "N*m/rad"}
    shutil.copy(ROBOT_DIR / "hamr_vi.urdf", tmp_path / "hamr_vi.urdf")
    (tmp_path / "hamr_vi.toml").write_text(tomli_w.dumps(other))
    converted = load_model(tmp_path / "hamr_vi.toml")

    # every number the model reads, to rounding, and in the model's own units
    ours, theirs = dict(_numbers(model.description.sidecar.model_dump())), dict(_numbers(converted.description.sidecar.model_dump()))
    assert ours.keys() == theirs.keys()
    for path, value in ours.items():
        if isinstance(value, str):
            assert theirs[path] == value, path
        else:
            assert theirs[path] == pytest.approx(value, rel=1e-12, abs=1e-15), path
    assert int(converted.description.sidecar.encoder["table_samples"].value) == 21
    # and what the model makes of them: the bender force constant (parameter sheet 1.441e-3 N/V) and
    # the standing equilibrium (gravity, masses, springs)
    assert converted.description.actuator_force_per_volt[0] == pytest.approx(1.441e-3, rel=1e-3)
    np.testing.assert_allclose(converted.description.actuator_force_per_volt, model.description.actuator_force_per_volt,
                               rtol=1e-12)
    np.testing.assert_allclose(converted.statics.standing_equilibrium.q, model.statics.standing_equilibrium.q,
                               rtol=1e-9, atol=1e-12)
    # the URDF generator reads the sidecar's points in mm whatever the file's unit
    spec = importlib.util.spec_from_file_location("make_urdf", ROBOT_DIR / "make_urdf.py")
    make_urdf = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_urdf)
    urdf = make_urdf.build_urdf(read_sidecar(tmp_path / "hamr_vi.toml").model_dump())
    number = r"-?\d+(?:\.\d+)?(?:e-?\d+)?"
    committed = (ROBOT_DIR / "hamr_vi.urdf").read_text()
    assert re.split(number, urdf) == re.split(number, committed)
    np.testing.assert_allclose([float(x) for x in re.findall(number, urdf)],
                               [float(x) for x in re.findall(number, committed)], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("key, old, new, found, expected", [
    ("flexure.qs1.stiffness", 'value = 0.092, unit = "N*mm/rad"', 'value = 0.092, unit = "N/V"', "N/V", "N*mm/rad"),
    # a torque is not a torsional stiffness: angles are a dimension, as in FMI
    ("flexure.qs1.stiffness", 'value = 0.092, unit = "N*mm/rad"', 'value = 0.092, unit = "N*mm"', "N*mm", "N*mm/rad"),
    ("actuator.bias_voltage", 'value = 225.0, unit = "V"', 'value = 225.0, unit = "mm"', "mm", "V"),
    ("circuit.capacitance", 'value = 15.0, unit = "nF"', 'value = 15.0, unit = "nOhm"', "nOhm", "nF"),
])
def test_value_of_the_wrong_dimension_is_refused_by_file_key_and_units(tmp_path, key, old, new, found, expected):
    sidecar = _broken_copy(tmp_path, lambda s: s.replace(old, new, 1))
    with pytest.raises(DescriptionError) as err:
        load_description(sidecar)
    text = str(err.value)
    assert str(sidecar) in text and f"key '{key}'" in text
    assert f"unit '{found}'" in text and f"expected '{expected}'" in text


def test_unknown_unit_is_refused_by_file_and_key(tmp_path):
    sidecar = _broken_copy(tmp_path, lambda s: s.replace('unit = "N*mm/rad"', 'unit = "N*mm/radd"', 1))
    with pytest.raises(DescriptionError, match=r"key 'flexure.qs1.stiffness': unit 'N\*mm/radd' is not a unit"):
        load_description(sidecar)


def test_actuator_order_must_pair_swing_and_lift_per_leg(tmp_path):
    """Every 8-vector is (swing, lift) per leg in leg order; an order that is not is refused."""
    sidecar = _broken_copy(tmp_path, lambda s: s.replace('order = ["FL_swing", "FL_lift", "RL_swing", "RL_lift"',
                                                         'order = ["FL_lift", "FL_swing", "RL_swing", "RL_lift"', 1))
    with pytest.raises(DescriptionError, match=r"key 'actuator.order'.*each leg's swing then lift"):
        load_description(sidecar)


def test_robot_names_are_the_sidecars(model):
    d = model.description
    assert d.leg_names == ("FL", "RL", "FR", "RR")
    assert d.actuator_names == ("FL_swing", "FL_lift", "RL_swing", "RL_lift", "FR_swing", "FR_lift", "RR_swing", "RR_lift")
    assert d.encoder_gains == (140.0, 120.0)  # paper Sec. IV-C: Xs ~ 140, Xl ~ 120
    assert d.drive_range == (0.0, 225.0) and d.neutral_voltage == 112.5  # paper Sec. III: 0..225 V
