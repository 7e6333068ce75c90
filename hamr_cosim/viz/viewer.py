"""Opening trials in a Rerun viewer (`hamr-cosim view`): run folders or .rrd files, several at
once for comparison. The viewer is the `rerun` executable that comes with rerun-sdk.

Every run of a scenario records under the recording id = the scenario's name (so re-running it
replaces it in a live viewer). Two files with the same id would merge into one recording in the
viewer, so for a comparison the later ones are re-labelled into temporary copies (`recording_id`
`<id>#<k>`): each trial is its own recording, selectable in the viewer's recordings list, laid out
by the blueprint of the same application.

Where the viewer listens: the `rerun` executable starts a gRPC server (port 9876: SDKs stream into
it, viewers read from it) and, for the web viewer, an HTTP server (port 9090), both without any
authentication and, by rerun's own default, on every interface (0.0.0.0). hamr-cosim passes
`--bind 127.0.0.1` unless asked for another address (`--bind ADDR`): nothing listens beyond this
machine unless the user opens it on purpose. rerun-sdk 0.46's Python API cannot choose the
address of the viewer it spawns (rr.spawn, rr.serve_grpc and rr.serve_web_viewer have no bind
parameter; only rr.GrpcServerSink(bind_ip=...) has), so the live viewer is started here through
the `rerun` command line (`spawn_viewer`) rather than rr.spawn.
"""

from __future__ import annotations

import ipaddress
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from hamr_cosim.viz.readback import rrd_reader

LOOPBACK = "127.0.0.1"
GRPC_PORT = 9876  # rerun's defaults
WEB_PORT = 9090


class ViewError(ValueError):
    pass


# -- where the viewer's servers listen -------------------------------------------------------


def bind_address(addr: str | None) -> str:
    """The IP address the viewer's servers bind to (default: loopback); `localhost` is 127.0.0.1."""
    if addr is None or addr == "localhost":
        return LOOPBACK
    try:
        return str(ipaddress.ip_address(addr.strip("[]")))
    except ValueError:
        raise ViewError(f"--bind {addr}: not an IP address (e.g. 127.0.0.1, ::1, 0.0.0.0 for every interface)") from None


def is_loopback(addr: str) -> bool:
    return ipaddress.ip_address(bind_address(addr)).is_loopback


def bind_warning(addr: str, ports: dict[str, int | None]) -> str | None:
    """The warning for a bind address other machines can reach (None for loopback)."""
    if is_loopback(addr):
        return None
    servers = [f"{what} (port {port or 'any free'})" for what, port in ports.items() if port is not None]
    where = (" and ".join(servers) or "servers") + (" listens" if len(servers) == 1 else " listen")
    on = "every network interface" if ipaddress.ip_address(bind_address(addr)).is_unspecified else addr
    return (f"warning: --bind {addr}: Rerun's {where} on {on}: other machines can connect, without "
            "authentication, read the trial and send data into the viewer. Use it on a trusted network only, "
            "and stop the viewer when done.")


def connect_host(bind: str) -> str:
    """The address a client on this machine connects to for a server bound to `bind`."""
    ip = ipaddress.ip_address(bind_address(bind))
    if ip.is_unspecified:
        return LOOPBACK if ip.version == 4 else "::1"
    return str(ip)


def grpc_url(host: str, port: int) -> str:
    if ":" in host:
        host = f"[{host}]"
    return f"rerun+http://{host}:{port}/proxy"


def _listening(host: str, port: int) -> bool:
    try:
        socket.create_connection((host, port), timeout=0.5).close()
        return True
    except OSError:
        return False


def has_display() -> bool:
    """Can a native viewer open a window here? (Linux: an X or Wayland display.)"""
    if not sys.platform.startswith("linux"):
        return True
    return any(os.environ.get(v) for v in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"))


@dataclass
class LiveViewer:
    url: str  # the gRPC URL to stream to
    pid: int | None  # the process started here (None: one was already listening)
    command: list[str]
    native: bool  # a native viewer (else a gRPC server only: no display here)
    log: Path | None

    def note(self) -> str:
        if self.pid is None:
            return (f"live: streaming to the Rerun viewer or server already listening at {self.url} "
                    "(started earlier: its bind address is its own)")
        if self.native:
            return f"live: Rerun viewer (pid {self.pid}) listening at {self.url}"
        return (f"live: no display for a native viewer: a Rerun gRPC server (pid {self.pid}) keeps the trial at "
                f"{self.url}; open it with `rerun {self.url}`; stop it with `kill {self.pid}`")


def spawn_viewer(bind: str | None = None, port: int | None = None, *, timeout_s: float = 20.0) -> LiveViewer:
    """Start a viewer for a live trial, its gRPC server bound to `bind` (default loopback) on `port`
    (default 9876), detached so it outlives the run (as rr.spawn's is), and wait until it listens.
    A server already listening there is reused (re-running a scenario replaces its recording). On a
    machine without a display, where a native viewer cannot start, a gRPC server only
    (`rerun --serve-grpc`): it keeps the stream for a viewer that connects later."""
    bind = bind_address(bind)
    port = GRPC_PORT if port is None else int(port)
    host = connect_host(bind)
    url = grpc_url(host, port)
    if _listening(host, port):
        return LiveViewer(url, None, [], True, None)
    native = has_display()
    cmd = [rerun_executable(), "--bind", bind, "--port", str(port)]
    # as rr.spawn starts it (rerun_bindings.spawn), plus the address
    cmd += ["--memory-limit", "75%", "--server-memory-limit", "1GiB", "--expect-data-soon"] if native else ["--serve-grpc"]
    log = Path(tempfile.gettempdir()) / f"hamr-cosim-rerun-{port}.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True, env={**os.environ, "RERUN_APP_ONLY": "true"})
    deadline = time.monotonic() + timeout_s
    while not _listening(host, port):
        if proc.poll() is not None:
            tail = log.read_text(errors="replace").strip().splitlines()[-3:]
            raise ViewError(f"the Rerun viewer ({' '.join(cmd)}) exited with code {proc.returncode}: " + " / ".join(tail))
        if time.monotonic() > deadline:
            proc.terminate()
            raise ViewError(f"the Rerun viewer ({' '.join(cmd)}) did not listen at {url} within {timeout_s:g} s; see {log}")
        time.sleep(0.1)
    return LiveViewer(url, proc.pid, cmd, native, log)


# -- opening recorded trials ----------------------------------------------------------------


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
    """The viewer: the binary that rerun-sdk ships (rerun_cli/rerun, or $RERUN_CLI_PATH), else the
    `rerun` script beside this Python or on PATH (a Python wrapper that runs that binary as its
    child: the process to stop would not be the one listening)."""
    if os.environ.get("RERUN_CLI_PATH") and Path(os.environ["RERUN_CLI_PATH"]).is_file():
        return os.environ["RERUN_CLI_PATH"]
    try:
        import rerun_cli

        binary = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if binary.is_file() and os.access(binary, os.X_OK):
            return str(binary)
    except ImportError:
        pass
    exe = Path(sys.executable).parent / "rerun"
    if exe.is_file():
        return str(exe)
    found = shutil.which("rerun")
    if not found:
        raise ViewError("the `rerun` viewer executable is not installed (it comes with the rerun-sdk package)")
    return found


def recording_id(path: Path) -> str | None:
    recs = rrd_reader(path).recordings()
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
        reader = rrd_reader(f)
        app = reader.recordings()[0].application_id
        # the recording store only: the viewer lays out every recording of the application with
        # the blueprint of the first file
        reader.stream().write_rrd(target, application_id=app, recording_id=f"{rid}#{k}")
        out.append(target)
    return out


def view_command(files: list[Path], web: bool = False, bind: str | None = None, port: int | None = None,
                 web_port: int | None = None) -> list[str]:
    """The `rerun` command line: its servers (gRPC, and HTTP for the web viewer) bound to `bind`
    (default loopback), on `port` / `web_port` (default rerun's 9876 / 9090)."""
    cmd = [rerun_executable(), "--bind", bind_address(bind)]
    if port is not None:
        cmd += ["--port", str(port)]
    if web:
        cmd.append("--web-viewer")
        if web_port is not None:
            cmd += ["--web-viewer-port", str(web_port)]
    return cmd + [str(f) for f in files]


def open_viewer(paths: list[Path | str], web: bool = False, dry_run: bool = False, *, bind: str | None = None,
                port: int | None = None, web_port: int | None = None) -> list[str]:
    """Open the trials in one viewer (blocking until it closes); returns the command."""
    files = resolve_recordings(paths)
    workdir = Path(tempfile.mkdtemp(prefix="hamr-cosim-view-"))
    try:
        cmd = view_command(distinct_recordings(files, workdir), web, bind, port, web_port)
        if not dry_run:
            subprocess.run(cmd, check=False)
        return cmd
    finally:
        if not dry_run:
            shutil.rmtree(workdir, ignore_errors=True)
