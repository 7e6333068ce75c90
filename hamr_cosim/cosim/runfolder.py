"""A run folder's state, as its metrics.json tells it.

While a trial runs, metrics.json says `"status": "running"` with the process that owns it (pid,
the process's start time from /proc, so a reused pid is not mistaken for it, and the host).  A
run that ends in any way the process sees (done, failed, Ctrl-C, SIGTERM, SIGHUP, a full disk)
rewrites it.  Only a kill the process cannot see (kill -9, a power cut, the OOM killer) leaves
"running" behind; `settle_killed` finds that case — the owner gone — and rewrites the document
as `"killed"` with what the results file kept, so no folder claims to be still running.
"""

from __future__ import annotations

import errno
import json
import math
import os
import socket
import time
from pathlib import Path


def _process_start(pid: int) -> str | None:
    """The process's start time in clock ticks since boot (/proc/PID/stat field 22), or None."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]


def run_owner() -> dict:
    """Who runs this trial: the keys of the "running" document."""
    return {"pid": os.getpid(), "pid_start": _process_start(os.getpid()), "host": socket.gethostname(),
            "started_unix": time.time()}


def _owner_alive(doc: dict) -> bool | None:
    """True/False, or None where it cannot be told (another host, no pid recorded)."""
    pid = doc.get("pid")
    if not isinstance(pid, int) or doc.get("host") != socket.gethostname():
        return None
    start = _process_start(pid)
    return start is not None and (doc.get("pid_start") is None or start == doc.get("pid_start"))


RESERVE_BYTES = 64 * 1024


def write_metrics_json(path: Path, doc: dict, reserve: bool = False) -> None:
    """metrics.json, replaced atomically (a reader sees the old or the new document, never half).
    `reserve`: pad the document with blanks to RESERVE_BYTES, so that when the disk is full by the
    end of the trial the final document can still be written over this one in place."""

    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None  # JSON has no NaN
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v

    text = json.dumps(clean(doc), indent=2).encode()
    if reserve:
        text += b" " * max(0, RESERVE_BYTES - len(text) - 1) + b"\n"
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_bytes(text)
        tmp.replace(path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        if err.errno != errno.ENOSPC or not path.is_file() or path.stat().st_size < len(text):
            raise
        with path.open("r+b") as f:  # the disk is full: over the reserved blocks
            f.write(text)
            f.truncate()


def settle_killed(metrics_path: Path, results_path: Path) -> dict | None:
    """If metrics_path says "running" and its process is gone, rewrite it as "killed" (rows and
    simulated time kept in results_path) and return the new document; otherwise None."""
    try:
        doc = json.loads(metrics_path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("status") != "running" or _owner_alive(doc) is not False:
        return None
    from hamr_cosim.cosim.results import read_results, recover

    rows, last = 0, None
    try:
        recover(results_path)  # the parts the killed writer left, merged into one file
        res = read_results(results_path, columns=[])
        rows, last = len(res.time), (float(res.time[-1]) if len(res.time) else None)
    except (OSError, ValueError):
        pass
    doc.update(status="killed", rows=rows, sim_time_s=last,
               failure={"fmu": None, "time": last,
                        "message": f"the process (pid {doc.get('pid')}) was killed without a chance to finish "
                                   f"(kill -9, out of memory or power); the results keep {rows} rows"})
    try:
        write_metrics_json(metrics_path, doc)
    except OSError:
        pass
    return doc
