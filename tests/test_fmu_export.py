"""Every FMU we export is a standard, self-contained FMI 2.0 CS FMU."""

import subprocess
import zipfile

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from hamr_cosim.fmu.build import DEFINITIONS
from hamr_cosim.fmu.units import UNITS


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_fmu_validates_without_messages(built_fmus, name):
    assert validate_fmu(str(built_fmus[name])) == []


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_binary_needs_only_libc_and_libm(built_fmus, name, tmp_path):
    with zipfile.ZipFile(built_fmus[name]) as z:
        z.extract(f"binaries/linux64/{name}.so", tmp_path)
    out = subprocess.run(["readelf", "-d", str(tmp_path / "binaries/linux64" / f"{name}.so")],
                         check=True, capture_output=True, text=True).stdout
    needed = sorted(line.split("[")[1].rstrip("]") for line in out.splitlines() if "(NEEDED)" in line)
    assert set(needed) <= {"libc.so.6", "libm.so.6"}, needed


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_every_variable_has_unit_and_description(built_fmus, name):
    md = read_model_description(str(built_fmus[name]))
    declared = {u.name: u for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit in declared, v.name
            unit = declared[v.unit]
            assert unit.baseUnit is not None
            assert float(unit.baseUnit.factor) == pytest.approx(UNITS[v.unit].factor)


def test_no_fmu_feeds_an_input_straight_through(built_fmus):
    """Circuits describe the end of the last step (input_hold), discrete models compute in the step:
    so no loop of ours needs a delay to be well defined."""
    for name in DEFINITIONS:
        md = read_model_description(str(built_fmus[name]))
        assert all(not u.dependencies for u in md.outputs), name


def test_feedthrough_is_read_off_the_equations():
    from hamr_cosim.fmu.build import direct_feedthrough, fmu_spec

    spec = fmu_spec("piezo_ideal")
    spec.input_hold = False  # as a plain equation model, u_act = u_sig feeds through
    deps = direct_feedthrough(spec)
    assert deps["u_act[2]"] == ["u_sig[2]"]
    assert deps["i_shunt[2]"] == ["u_sig[2]", "tip_velocity[2]"]
    lumped = fmu_spec("piezo_lumped")
    lumped.input_hold = False
    deps = direct_feedthrough(lumped)
    assert deps["u_act[1]"] == [] and deps["i_shunt[3]"] == ["u_sig[3]"]
