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


def test_direct_feedthrough_is_declared_from_the_equations(built_fmus):
    def deps(name):
        md = read_model_description(str(built_fmus[name]))
        return {u.variable.name: sorted(d.name for d in u.dependencies) for u in md.outputs}

    lumped = deps("piezo_lumped")
    assert lumped["u_act[1]"] == []  # a state: no feedthrough, so the circuit-mechanics loop needs no delay
    assert lumped["i_shunt[3]"] == ["u_sig[3]"]
    ideal = deps("piezo_ideal")
    assert ideal["u_act[2]"] == ["u_sig[2]"]
    assert ideal["i_shunt[2]"] == ["tip_velocity[2]", "u_sig[2]"]
    for name in ("sfb_mechanics", "encoder", "mocap", "controller", "piezo_nonlinear"):
        assert all(d == [] for d in deps(name).values()), name


def test_feedthrough_outputs_follow_inputs_between_steps(built_fmus):
    from fmu_harness import FmuHarness

    with FmuHarness(built_fmus["piezo_ideal"]) as h:
        h.set_vector("u_sig", [150.0] * 8)
        assert h.get_vector("u_act", 8)[0] == 150.0
