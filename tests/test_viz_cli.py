"""`hamr-cosim view` and `run --live --connect`: trials opened together, and a run streamed to a
viewer's gRPC proxy while the master runs (the proxy's stream saved and read back)."""

from __future__ import annotations

import os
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
    from hamr_cosim.cosim import run_scenario

    for run in ("a", "b"):
        assert run_scenario(sc, tmp / "runs" / run).status == "ok"
    return tmp


def test_view_opens_several_trials_as_distinct_recordings(two_runs):
    r = _run(["view", str(two_runs / "runs"), "--dry-run"])
    assert r.returncode == 0, r.stderr
    files = [Path(a) for a in r.stdout.split()[1:]]
    assert len(files) == 2
    assert files[0] == (two_runs / "runs" / "a" / "trial.rrd").resolve()
    # both runs recorded under the scenario's name: the second is re-labelled, not merged
    assert recording_id(files[0]) == "toy" and recording_id(files[1]) == "toy#1"
    assert len(read_recording(files[1])["/chassis/height"].times) == len(read_recording(files[0])["/chassis/height"].times)
    assert blueprint_views(files[0])  # the layout of the application hamr-cosim, for both


def test_view_a_run_folder_and_its_summary(two_runs):
    r = _run(["view", str(two_runs / "runs" / "b"), "--dry-run", "--web"])
    assert r.returncode == 0 and "--web-viewer" in r.stdout and r.stdout.strip().endswith("b/trial.rrd")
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
    server = subprocess.Popen([str(BIN / "rerun"), "--serve-grpc", "--port", str(port)], stdout=subprocess.DEVNULL,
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
        saver = subprocess.Popen([str(BIN / "rerun"), url, "--save", str(saved), "--port", str(save_port)],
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
