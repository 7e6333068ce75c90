"""The package installed from a wheel works without the repository: the wheel ships mechanical/,
electrical/, fmus/ (sources, not builds) and scenarios/ inside the package, and
`hamr-cosim model info` and `validate` run from a folder outside the repository in a fresh
virtual environment that holds only the wheel (its dependencies come from this environment's
site-packages, by a .pth line, so the test needs no download besides pip's build backend)."""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

from hamr_cosim.paths import FMU_BUILD_DIR, PACKAGE_DIR, running_from_clone

REPO = PACKAGE_DIR.parent
SCENARIO = "trot_10hz_cardstock_heuristic.toml"
# what a checkout holds that a wheel must not (builds, caches, environments)
_NOT_SOURCES = shutil.ignore_patterns(".git", ".venv", "build", "runs", "__pycache__", "*.egg-info", "*.fmu",
                                      ".pytest_cache", ".hypothesis", "*.rrd")

pytestmark = pytest.mark.skipif(not running_from_clone(), reason="builds the wheel from the repository")


def test_every_subpackage_is_listed_for_the_wheel():
    """pyproject.toml lists the packages (a find cannot map the data folders): a new subpackage
    left out of the list would be missing from the wheel."""
    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    on_disk = {".".join(p.parent.relative_to(REPO).parts) for p in PACKAGE_DIR.rglob("__init__.py")}
    assert on_disk <= listed, f"add to [tool.setuptools] packages: {sorted(on_disk - listed)}"
    assert not (PACKAGE_DIR / "data").exists(), "hamr_cosim/data/ is the wheel's copy of the data folders, not a source folder"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A wheel of this checkout installed alone in a fresh venv: (venv python, its hamr-cosim, env)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(REPO, src, ignore=_NOT_SOURCES)  # a clean copy: the build writes build/ beside the sources
    wheels = tmp / "wheels"
    pip = [sys.executable, "-m", "pip"]
    run = subprocess.run([*pip, "wheel", "--no-deps", "-q", "-w", str(wheels), str(src)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    (wheel,) = wheels.glob("hamr_cosim-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for shipped in ("hamr_cosim/data/mechanical/hamr_vi/hamr_vi.urdf", "hamr_cosim/data/mechanical/hamr_vi/hamr_vi.toml",
                    "hamr_cosim/data/electrical/encoder.py", "hamr_cosim/data/fmus/wrapper/hamr_fmu.c",
                    "hamr_cosim/data/fmus/models/controller.c", f"hamr_cosim/data/scenarios/{SCENARIO}",
                    "hamr_cosim/data/scenarios/plans/hamr_vi.legtable.csv", "hamr_cosim/cosim/kernel.c"):
        assert shipped in names, shipped
    assert not [n for n in names if n.endswith((".fmu", ".pyc"))], "builds and bytecode stay out of the wheel"

    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    run = subprocess.run([*pip, "--python", str(python), "install", "--no-deps", "-q", str(wheel)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                               check=True, capture_output=True, text=True).stdout.strip())
    # the dependencies: this environment's site-packages, after the venv's own (whose hamr_cosim wins)
    (site / "zz_dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    cache = tmp / "cache"  # the installed package's work root ($XDG_CACHE_HOME/hamr-cosim)
    env = {**os.environ, "XDG_CACHE_HOME": str(cache)}
    env.pop("PYTHONPATH", None)
    return python, venv / "bin" / "hamr-cosim", env, cache, tmp / "elsewhere"


def _run(cmd, env, cwd):
    cwd.mkdir(exist_ok=True)
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, env=env, cwd=cwd)


def test_the_installed_package_reads_its_shipped_data(installed):
    python, _, env, cache, cwd = installed
    out = _run([python, "-c", "import hamr_cosim.paths as p, json; print(json.dumps("
                "[str(p.PACKAGE_DIR), str(p.data_root()), str(p.work_root()), p.running_from_clone()]))"], env, cwd)
    assert out.returncode == 0, out.stderr
    package, data, work, from_clone = json.loads(out.stdout)
    assert not package.startswith(str(REPO)) and data == str(Path(package) / "data")
    assert work == str(cache / "hamr-cosim") and from_clone is False


def test_model_info_from_the_wheel(installed):
    _, cli, env, _, cwd = installed
    out = _run([cli, "model", "info", "--json"], env, cwd)
    assert out.returncode == 0, out.stderr[-3000:]
    info = json.loads(out.stdout)
    # the robot's size as the paper describes it: 4 legs x 8 coordinates + the chassis' 6, 3 loops
    # of 2 rows per leg, 2 actuators per leg, a 1.5 g robot [P]
    assert (info["n_q"], info["n_constraints"], info["n_inputs"], info["n_contacts"]) == (38, 24, 8, 4)
    assert info["mass_g"] == pytest.approx(1.5, rel=0.05)


def _validate(installed):
    """`validate scenarios/X.toml` from outside the repository names the shipped file: validate that."""
    python, cli, env, _, cwd = installed
    site = _run([python, "-c", "import hamr_cosim; print(hamr_cosim.__file__)"], env, cwd).stdout.strip()
    shipped = Path(site).parent / "data" / "scenarios" / SCENARIO
    hint = _run([cli, "validate", f"scenarios/{SCENARIO}"], env, cwd)
    assert hint.returncode == 2 and f"the shipped scenario of that name is {shipped}" in hint.stderr, hint.stderr
    return _run([cli, "validate", shipped], env, cwd)


def test_validate_a_shipped_scenario_from_the_wheel(installed, built_fmus):
    """The shipped scenario's `fmus/build/...` paths are found in the installed package's work
    root (here: this checkout's FMUs copied there, as `build-fmus` would put them)."""
    _, _, env, cache, cwd = installed
    missing = _validate(installed)
    assert missing.returncode == 2 and "build-fmus" in missing.stderr and "Traceback" not in missing.stderr
    target = cache / "hamr-cosim" / "fmus" / "build"
    target.mkdir(parents=True, exist_ok=True)
    for fmu in FMU_BUILD_DIR.glob("*.fmu"):
        shutil.copy2(fmu, target / fmu.name)
    out = _validate(installed)
    assert out.returncode == 0, out.stderr[-3000:]
    assert ": ok — 5 FMUs" in out.stdout


@pytest.mark.slow
def test_build_fmus_from_the_wheel_then_validate(installed):
    """The FMU sources ship: the installed package builds its FMUs itself."""
    _, cli, env, cache, cwd = installed
    shutil.rmtree(cache / "hamr-cosim" / "fmus", ignore_errors=True)
    out = _run([cli, "build-fmus"], env, cwd)
    assert out.returncode == 0, out.stderr[-3000:]
    assert len(list((cache / "hamr-cosim" / "fmus" / "build").glob("*.fmu"))) == 7
    out = _validate(installed)
    assert out.returncode == 0, out.stderr[-3000:]
