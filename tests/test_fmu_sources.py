"""Every FMU is also a source FMU: its sources/ folder and buildDescription.xml are enough to
rebuild its binary, and the rebuilt FMU computes what the shipped one does."""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.model_description import read_build_description

from hamr_cosim.fmu.build import DEFINITIONS

STEP = 0.0004
DURATION = 0.02


def _rebuild(fmu: Path, work: Path) -> Path:
    """Unzip `fmu`, compile its sources/ as its buildDescription.xml says (with gcc, nothing from
    this repository), put the library in place of the shipped one and zip it again."""
    unzipped = work / "unzipped"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(unzipped)
    sources = unzipped / "sources"
    (config,) = read_build_description(str(unzipped), validate=True)  # against the FMI 3.0 schema
    (file_set,) = config.sourceFileSets
    # fmpy reads neither the compiler options nor the libraries: take them from the XML itself
    xml = ET.parse(sources / "buildDescription.xml").getroot()
    options = xml.find("BuildConfiguration/SourceFileSet").get("compilerOptions", "").split()
    libraries = [lib.get("name") for lib in xml.findall("BuildConfiguration/Library")]
    library = work / f"{config.modelIdentifier}.so"
    cmd = ["gcc", "-shared", "-fPIC", "-std=c99", *options,
           *(f"-D{d.name}={d.value}" if d.value is not None else f"-D{d.name}" for d in file_set.preprocessorDefinitions),
           *(f"-I{sources / d}" for d in file_set.includeDirectories),
           *(str(sources / f) for f in file_set.sourceFiles), "-o", str(library), *(f"-l{n}" for n in libraries)]
    subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=work)
    (shipped,) = (unzipped / "binaries").glob(f"*/{config.modelIdentifier}.so")  # linux64 or x86_64-linux
    shutil.copyfile(library, shipped)
    rebuilt = work / fmu.name
    with zipfile.ZipFile(rebuilt, "w", zipfile.ZIP_DEFLATED) as z:
        for path in sorted(unzipped.rglob("*")):
            if path.is_file():
                z.write(path, path.relative_to(unzipped).as_posix())
    return rebuilt


def _drive(md) -> np.ndarray:
    """Every Real input swept around its start value (30 Hz), sampled at every step."""
    inputs = [v for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
    time = np.arange(0.0, DURATION + STEP / 2, STEP)
    signal = np.zeros(len(time), dtype=[("time", np.float64)] + [(v.name, np.float64) for v in inputs])
    signal["time"] = time
    for k, v in enumerate(inputs):
        start = float(v.start)
        signal[v.name] = start + 0.02 * (1 + abs(start)) * np.sin(2 * np.pi * 30 * time + k)
    return signal


def _outputs(fmu: Path, drive: np.ndarray, md) -> np.ndarray:
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    result = simulate_fmu(str(fmu), fmi_type="CoSimulation", stop_time=DURATION, step_size=STEP,
                          output_interval=STEP, input=drive, output=outputs)
    return np.column_stack([result[name] for name in outputs])


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_sources_rebuild_into_an_fmu_that_computes_the_same(built_fmus, name, tmp_path):
    md = read_model_description(str(built_fmus[name]))
    # FMI 2's own list of the files to compile agrees with the build description
    (listed,) = md.buildConfigurations
    (described,) = read_build_description(str(built_fmus[name]))
    assert listed.sourceFileSets[0].sourceFiles == described.sourceFileSets[0].sourceFiles
    rebuilt = _rebuild(built_fmus[name], tmp_path)
    drive = _drive(md)
    shipped_outputs = _outputs(built_fmus[name], drive, md)
    rebuilt_outputs = _outputs(rebuilt, drive, md)
    assert len(shipped_outputs) == round(DURATION / STEP) + 1
    assert np.ptp(shipped_outputs, axis=0).max() > 0  # the run really moved something
    np.testing.assert_array_equal(rebuilt_outputs, shipped_outputs)
