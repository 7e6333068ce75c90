"""Where the project's files live, from a clone of the repository or installed from a wheel.

The repository keeps its data beside the package (mechanical/, electrical/, fmus/, scenarios/);
a wheel ships the same folders inside the package, as hamr_cosim/data/<folder> (pyproject.toml
maps them there), so that an installed package needs no checkout.  `data_root` is the one place
that knows which of the two it is; everything else asks `data_dir` for a folder.

Files the toolchain writes and reuses (built FMUs, derivative and plan caches) go under
`work_root`: the repository when running from a clone, else a per-user cache folder, since an
installed package's folder may not be writable.
"""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path

PACKAGE_DIR = Path(str(files("hamr_cosim")))
DATA_FOLDERS = ("mechanical", "electrical", "fmus", "scenarios")
_SHIPPED = PACKAGE_DIR / "data"  # the folders as a wheel installs them
_CLONE = PACKAGE_DIR.parent  # the repository, when the package runs from a clone (editable install)


def running_from_clone() -> bool:
    """Whether the package is the `hamr_cosim/` folder of a repository checkout."""
    return (_CLONE / "pyproject.toml").is_file() and (_CLONE / "mechanical").is_dir()


def data_root() -> Path:
    """The folder that holds mechanical/, electrical/, fmus/ and scenarios/."""
    if (_SHIPPED / "mechanical").is_dir():
        return _SHIPPED
    if running_from_clone():
        return _CLONE
    raise FileNotFoundError(f"hamr_cosim's data folders are missing: neither {_SHIPPED} nor {_CLONE} holds mechanical/; "
                            "reinstall the package (pip install hamr-cosim, or pip install -e . in a clone)")


def data_dir(name: str) -> Path:
    """One of the project's data folders (DATA_FOLDERS), wherever the package was installed from."""
    if name not in DATA_FOLDERS:
        raise ValueError(f"{name!r} is not one of the data folders {DATA_FOLDERS}")
    return data_root() / name


def work_root() -> Path:
    """Where built FMUs (fmus/build/) and caches (build/) go: the repository in a clone, else
    $XDG_CACHE_HOME/hamr-cosim (~/.cache/hamr-cosim)."""
    if running_from_clone():
        return _CLONE
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hamr-cosim"


def search_roots() -> list[Path]:
    """Where a scenario's relative path (e.g. fmus/build/encoder.fmu, scenarios/plans/x.csv) is
    looked for after the scenario's own folder: the work root, then the data root (one folder in
    a clone)."""
    return list(dict.fromkeys([work_root(), data_root()]))


# The folders the code reads, resolved once at import (a wheel's or the clone's).
ROBOT_DIR = data_dir("mechanical") / "hamr_vi"
SCENARIO_DIR = data_dir("scenarios")
FMU_SOURCE_DIR = data_dir("fmus")
FMU_BUILD_DIR = work_root() / "fmus" / "build"
BUILD_DIR = work_root() / "build"  # caches: planner derivatives, plans, the master's kernel
