"""Opening trials in a Rerun viewer (`hamr-cosim view`): run folders or .rrd files, several at
once for comparison. The viewer is the `rerun` executable that comes with rerun-sdk.

Every run of a scenario records under the recording id = the scenario's name (so re-running it
replaces it in a live viewer). Two files with the same id would merge into one recording in the
viewer, so for a comparison the later ones are re-labelled into temporary copies (`recording_id`
`<id>#<k>`): each trial is its own recording, selectable in the viewer's recordings list, laid out
by the blueprint of the same application.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from rerun.chunk import RrdReader


class ViewError(ValueError):
    pass


def resolve_recordings(paths: list[Path | str]) -> list[Path]:
    """Each path: a .rrd file, a run folder (its trial.rrd), or a folder of run folders (every
    trial.rrd below it)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_file():
            if p.suffix != ".rrd":
                raise ViewError(f"{p}: not a .rrd recording; give a run folder or its trial.rrd")
            out.append(p)
        elif p.is_dir():
            found = [p / "trial.rrd"] if (p / "trial.rrd").is_file() else sorted(p.rglob("*.rrd"))
            if not found:
                raise ViewError(f"{p}: no .rrd recording in this folder; run a scenario into it first (hamr-cosim run)")
            out.extend(found)
        else:
            raise ViewError(f"{p}: no such file or folder")
    return list(dict.fromkeys(q.resolve() for q in out))


def rerun_executable() -> str:
    exe = Path(sys.executable).parent / "rerun"
    if exe.is_file():
        return str(exe)
    found = shutil.which("rerun")
    if not found:
        raise ViewError("the `rerun` viewer executable is not installed (it comes with the rerun-sdk package)")
    return found


def recording_id(path: Path) -> str | None:
    recs = RrdReader(str(path)).recordings()
    return recs[0].recording_id if recs else None


def distinct_recordings(files: list[Path], workdir: Path) -> list[Path]:
    """Copies of files whose recording id repeats an earlier one, re-labelled `<id>#<k>`."""
    seen: dict[str | None, int] = {}
    out = []
    for f in files:
        rid = recording_id(f)
        k = seen.get(rid, 0)
        seen[rid] = k + 1
        if k == 0:
            out.append(f)
            continue
        target = workdir / f"{f.parent.name}-{k}.rrd"
        reader = RrdReader(str(f))
        app = reader.recordings()[0].application_id
        # the recording store only: the viewer lays out every recording of the application with
        # the blueprint of the first file
        reader.stream().write_rrd(target, application_id=app, recording_id=f"{rid}#{k}")
        out.append(target)
    return out


def view_command(files: list[Path], web: bool = False) -> list[str]:
    cmd = [rerun_executable()]
    if web:
        cmd.append("--web-viewer")
    return cmd + [str(f) for f in files]


def open_viewer(paths: list[Path | str], web: bool = False, dry_run: bool = False) -> list[str]:
    """Open the trials in one viewer (blocking until it closes); returns the command."""
    files = resolve_recordings(paths)
    workdir = Path(tempfile.mkdtemp(prefix="hamr-cosim-view-"))
    try:
        cmd = view_command(distinct_recordings(files, workdir), web)
        if not dry_run:
            subprocess.run(cmd, check=False)
        return cmd
    finally:
        if not dry_run:
            shutil.rmtree(workdir, ignore_errors=True)
