"""`hamr-cosim view` and `run --live --connect`: trials opened together, and a run streamed to a
viewer's gRPC proxy while the master runs (the proxy's stream saved and read back). Where the
viewers that `view --web` and `run --live` start listen: loopback only unless `--bind ADDR`
(their listening sockets read from /proc/<pid>/fd and /proc/<pid>/net/tcp, tcp6)."""

from __future__ import annotations

import ipaddress
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cosim_testfmus import test_fmus, toy_loop_toml, write  # noqa: F401 - the session fixture

from hamr_cosim.viz.readback import blueprint_views, read_recording
from hamr_cosim.viz.viewer import recording_id

BIN = Path(sys.executable).parent
CLI = [str(BIN / "hamr-cosim")]


def _run(args, **kw):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, **kw)


@pytest.fixture(scope="module")
def two_runs(test_fmus, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("viz_cli")
    sc = write(tmp / "toy.toml", toy_loop_toml(test_fmus, cycles=1, name="toy"))
    from hamr_cosim.trial import run_scenario

    for run in ("a", "b"):
        assert run_scenario(sc, tmp / "runs" / run).status == "ok"
    return tmp


def test_view_opens_several_trials_as_distinct_recordings(two_runs):
    r = _run(["view", str(two_runs / "runs"), "--dry-run"])
    assert r.returncode == 0, r.stderr
    files = [Path(a) for a in r.stdout.split()[1:] if a.endswith(".rrd")]
    assert r.stdout.split()[1:3] == ["--bind", "127.0.0.1"]
    assert len(files) == 2
    assert files[0] == (two_runs / "runs" / "a" / "trial.rrd").resolve()
    # both runs recorded under the scenario's name: the second is re-labelled, not merged
    assert recording_id(files[0]) == "toy" and recording_id(files[1]) == "toy#1"
    assert len(read_recording(files[1])["/chassis/height"].times) == len(read_recording(files[0])["/chassis/height"].times)
    assert blueprint_views(files[0])  # the layout of the application hamr-cosim, for both


def test_view_a_run_folder_and_its_summary(two_runs):
    r = _run(["view", str(two_runs / "runs" / "b"), "--dry-run", "--web"])
    assert r.returncode == 0 and "--web-viewer" in r.stdout and r.stdout.strip().endswith("b/trial.rrd")
    assert " --bind 127.0.0.1 " in r.stdout and not r.stderr  # loopback unless asked
    r = _run(["view", str(two_runs / "runs" / "b" / "trial.rrd"), "--summary"])
    assert r.returncode == 0
    assert "/world/robot/FL_L4" in r.stdout and "/legs/FL/x" in r.stdout and "blueprint views" in r.stdout


def test_view_of_nothing_is_a_clear_error(tmp_path):
    r = _run(["view", str(tmp_path / "missing")])
    assert r.returncode == 2 and "no such file or folder" in r.stderr
    r = _run(["view", str(tmp_path)])
    assert r.returncode == 2 and "no .rrd recording" in r.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc):
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)


def test_live_run_streams_the_rich_recording_to_a_viewer(test_fmus, tmp_path):
    port, save_port = _free_port(), _free_port()
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    server = subprocess.Popen([str(BIN / "rerun"), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    saver = None
    try:
        deadline = time.time() + 20
        while True:  # wait for the proxy to listen
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                if time.time() > deadline:
                    raise
                time.sleep(0.2)
        sc = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=1, name="toy_live"))
        r = _run(["run", str(sc), "--out", str(tmp_path / "o"), "--live", "--connect", url, "--quiet"])
        assert r.returncode == 0, r.stderr
        # the proxy buffers the stream: a late client receives it and saves it
        saved = tmp_path / "from_viewer.rrd"
        saver = subprocess.Popen([str(BIN / "rerun"), url, "--save", str(saved), "--bind", "127.0.0.1", "--port", str(save_port)],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        deadline, last = time.time() + 20, -1
        while time.time() < deadline:
            time.sleep(1.0)
            size = saved.stat().st_size if saved.exists() else 0
            if size > 0 and size == last:
                break
            last = size
        _stop(saver)
        saver = None
        streamed = read_recording(saved)
        local = read_recording(tmp_path / "o" / "trial.rrd")
        for entity in ("/chassis/height", "/legs/FL/x", "/world/robot/FL_L4", "/trial/scenario", "/trial/metrics"):
            assert len(streamed[entity].times) == len(local[entity].times) > 0, entity
        assert any(v["origin"] == "/world" for v in blueprint_views(saved))
    finally:
        if saver is not None:
            _stop(saver)
        _stop(server)


def test_run_options_set_the_3d_rate_and_the_plan_ghost(test_fmus, tmp_path):
    import json

    import numpy as np

    sc = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=2, name="toy_opts"))
    q = np.zeros((2, 38))
    q[:, 2] = [12.0, 12.5]
    (tmp_path / "g.plan.json").write_text(json.dumps({"times_s": [0.0, 0.2], "q": q.tolist(), "periodic": False}))
    r = _run(["run", str(sc), "--out", str(tmp_path / "o"), "--quiet", "--pose-hz", "50", "--plan-ghost", str(tmp_path / "g.plan.json")])
    assert r.returncode == 0, r.stderr
    rrd = read_recording(tmp_path / "o" / "trial.rrd")
    t, tr = rrd["/world/robot/chassis"].timed("Transform3D:translation")
    assert len(t) == 11  # 0.2 s at 50 Hz
    t, tr = rrd["/world/plan/chassis"].timed("Transform3D:translation")
    assert len(t) == 11 and tr[-1][0][2] == pytest.approx(12.5) and tr[0][0][2] == pytest.approx(12.0)


# -- where the viewers listen ------------------------------------------------------------------


def _decode(hex_addr: str) -> tuple[str, int]:
    """/proc/net/tcp{,6} local_address: the address as 32-bit words in host (little-endian) order."""
    addr, port = hex_addr.split(":")
    raw = bytes.fromhex(addr)
    raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
    return str(ipaddress.ip_address(raw)), int(port, 16)


def _listening_sockets(pids) -> set[tuple[str, int]]:
    """(address, port) of every TCP socket in LISTEN state that one of the processes holds."""
    inodes, netns_pid = set(), None
    for pid in pids:
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
            netns_pid = netns_pid or pid
        except OSError:  # gone meanwhile
            continue
    out = set()
    if netns_pid is None:
        return out
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/{netns_pid}/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:  # 0A: LISTEN
                out.add(_decode(f[1]))
    return out


def _process_group(pgid: int) -> list[int]:
    pids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[2]) == pgid:  # fields after comm: state ppid pgrp
                pids.append(int(d))
    return pids


def _wait_listening(pids_of, ports: set[int], timeout: float = 30.0) -> set[tuple[str, int]]:
    deadline = time.time() + timeout
    while True:
        socks = _listening_sockets(pids_of())
        if ports <= {p for _, p in socks}:
            return socks
        if time.time() > deadline:
            raise AssertionError(f"not listening on {ports} after {timeout:g} s: {socks}")
        time.sleep(0.2)


def _is_loopback(addr: str) -> bool:
    ip = ipaddress.ip_address(addr)
    return ip.is_loopback or (ip.version == 6 and ip.ipv4_mapped is not None and ip.ipv4_mapped.is_loopback)


NO_DISPLAY = {"DISPLAY": "", "WAYLAND_DISPLAY": "", "WAYLAND_SOCKET": "", "BROWSER": "true"}  # no window, no browser


def _view_web(run_dir: Path, tmp_path: Path, *extra: str):
    port, web_port = _free_port(), _free_port()
    err = open(tmp_path / f"view-{port}.err", "w+")
    proc = subprocess.Popen([*CLI, "view", str(run_dir), "--web", "--port", str(port), "--web-port", str(web_port), *extra],
                            stdout=subprocess.DEVNULL, stderr=err, start_new_session=True, env={**os.environ, **NO_DISPLAY})
    return proc, port, web_port, err


def _spawned_pid(stdout: str) -> int:
    m = re.search(r"\(pid (\d+)\)", stdout)
    assert m, stdout
    pid = int(m.group(1))
    assert "rerun" in Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
    return pid


def _stop_pid(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    for _ in range(50):
        if not Path(f"/proc/{pid}").exists() or Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
            return
        time.sleep(0.1)
    os.kill(pid, signal.SIGKILL)


def test_view_web_and_run_live_listen_on_loopback_only(two_runs, test_fmus, tmp_path):
    # view --web: the web viewer's HTTP server and the gRPC server, in the process group of the command
    proc, port, web_port, err = _view_web(two_runs / "runs" / "a", tmp_path)
    try:
        socks = _wait_listening(lambda: _process_group(proc.pid), {port, web_port})
    finally:
        _stop(proc)
    assert socks and all(_is_loopback(a) for a, _ in socks), socks
    err.seek(0)
    assert "warning" not in err.read()
    # run --live: the viewer it starts (a gRPC server only, with no display), detached from the run
    sc = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=1, name="toy_bind"))
    port = _free_port()
    r = _run(["run", str(sc), "--out", str(tmp_path / "o"), "--live", "--port", str(port), "--quiet"],
             env={**os.environ, **NO_DISPLAY})
    pid = None
    try:
        assert r.returncode == 0, r.stderr
        pid = _spawned_pid(r.stdout)
        socks = _wait_listening(lambda: [pid], {port})
    finally:
        if pid is not None:
            _stop_pid(pid)
    assert socks and all(_is_loopback(a) for a, _ in socks), socks
    assert "warning" not in r.stderr and f"rerun+http://127.0.0.1:{port}/proxy" in r.stdout


def test_bind_opens_the_viewers_on_purpose_with_a_warning(two_runs, test_fmus, tmp_path):
    proc, port, web_port, err = _view_web(two_runs / "runs" / "a", tmp_path, "--bind", "0.0.0.0")
    try:
        socks = _wait_listening(lambda: _process_group(proc.pid), {port, web_port})
    finally:
        _stop(proc)
    assert {("0.0.0.0", port), ("0.0.0.0", web_port)} <= socks, socks
    err.seek(0)
    warning = err.read()
    assert "warning: --bind 0.0.0.0" in warning and "without authentication" in warning, warning
    assert f"port {port}" in warning and f"port {web_port}" in warning

    sc = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=1, name="toy_bind_all"))
    port = _free_port()
    r = _run(["run", str(sc), "--out", str(tmp_path / "o"), "--bind", "0.0.0.0", "--port", str(port), "--quiet"],
             env={**os.environ, **NO_DISPLAY})  # --bind implies --live
    pid = None
    try:
        assert r.returncode == 0, r.stderr
        pid = _spawned_pid(r.stdout)
        socks = _wait_listening(lambda: [pid], {port})
    finally:
        if pid is not None:
            _stop_pid(pid)
    assert ("0.0.0.0", port) in socks, socks
    assert "warning: --bind 0.0.0.0" in r.stderr and "without authentication" in r.stderr
    # the loopback addresses need no warning; a name that is not an address is an error
    r = _run(["view", str(two_runs / "runs" / "a"), "--dry-run", "--bind", "::1"])
    assert r.returncode == 0 and " --bind ::1 " in r.stdout and "warning" not in r.stderr
    r = _run(["view", str(two_runs / "runs" / "a"), "--dry-run", "--bind", "viewer.example"])
    assert r.returncode == 2 and "not an IP address" in r.stderr
    r = _run(["run", str(sc), "--connect", "rerun+http://127.0.0.1:1/proxy", "--bind", "0.0.0.0"])
    assert r.returncode == 2 and "--connect" in r.stderr


def test_the_native_live_viewer_is_started_with_the_bind_address(monkeypatch):
    """With a display, `run --live` starts the native viewer (not a server only) with --bind."""
    from hamr_cosim.viz import viewer

    seen = []

    class FakeViewer:
        def __init__(self, cmd, **kw):
            seen.append(cmd)
            self.pid, self.returncode = 1, 1

        def poll(self):
            return 1

    monkeypatch.setattr(viewer, "has_display", lambda: True)
    monkeypatch.setattr(viewer, "_listening", lambda host, port: False)
    monkeypatch.setattr(viewer.subprocess, "Popen", FakeViewer)
    with pytest.raises(viewer.ViewError, match="exited with code 1"):
        viewer.spawn_viewer(port=_free_port())
    cmd = seen[0]
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1" and "--serve-grpc" not in cmd and "--expect-data-soon" in cmd
    with pytest.raises(viewer.ViewError, match="exited with code 1"):
        viewer.spawn_viewer("::", port=_free_port())
    assert seen[1][seen[1].index("--bind") + 1] == "::"
    assert viewer.connect_host("::") == "::1" and viewer.grpc_url("::1", 9876) == "rerun+http://[::1]:9876/proxy"
