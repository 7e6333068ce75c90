"""The robot description files: the URDF and its sidecar, read and checked."""

import shutil
import subprocess
import sys

import numpy as np
import pytest

from hamr_cosim.model.description import DescriptionError, load_description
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
