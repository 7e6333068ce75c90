"""`hamr-cosim run` as users run it: files written, Ctrl-C stops cleanly, a killed run keeps its data."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cosim_testfmus import test_fmus, toy_loop_toml, write  # noqa: F401 - fixture

from hamr_cosim.cosim import read_results

CLI = [str(Path(sys.executable).parent / "hamr-cosim")]


def test_run_writes_metrics_results_and_recording(test_fmus, tmp_path):
    sc = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=2))
    r = subprocess.run([*CLI, "run", str(sc), "--out", str(tmp_path / "o"), "--headless"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "ok: 0.2 s simulated" in r.stdout and "mean_velocity_mm_per_cycle" in r.stdout
    for f in ("metrics.json", "results.parquet", "trial.rrd"):
        assert (tmp_path / "o" / f).is_file()


def test_a_failed_run_exits_1_naming_the_fmu_and_time(test_fmus, tmp_path):
    sc = write(tmp_path / "f.toml", toy_loop_toml(test_fmus, cycles=10, circuit_lines="parameters = { fail_at = 0.5 }"))
    r = subprocess.run([*CLI, "run", str(sc), "--out", str(tmp_path / "o"), "--quiet"], capture_output=True, text=True)
    assert r.returncode == 1
    assert "piezo_drive" in r.stderr and "t = 0.5 s" in r.stderr and "Traceback" not in r.stderr


def _rows_on_disk(results: Path) -> int:
    try:
        return len(read_results(results, columns=[]).time)
    except (OSError, ValueError):  # not started yet, or the part being read was just merged
        return 0


def _start_long_run(test_fmus, tmp_path):
    sc = write(tmp_path / "long.toml", toy_loop_toml(test_fmus, cycles=2000, name="long"))
    out = tmp_path / "o"
    # the run gets SIGINT's default disposition, as in a terminal: a test suite started as a
    # background job (CI scripts, `nohup … &`) passes SIGINT on ignored, and Python then never
    # turns it into KeyboardInterrupt
    proc = subprocess.Popen([*CLI, "run", str(sc), "--out", str(out), "--quiet"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    results = out / "results.parquet"
    deadline = time.time() + 60
    while time.time() < deadline:  # wait until at least two flushes (two simulated seconds) are on disk
        if _rows_on_disk(results) > 2 * 2500 + 1:
            break
        time.sleep(0.1)
    else:
        proc.kill()
        pytest.fail("the run wrote no results")
    return proc, out


def test_ctrl_c_stops_cleanly_and_keeps_what_was_recorded(test_fmus, tmp_path):
    proc, out = _start_long_run(test_fmus, tmp_path)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "interrupted" in stderr
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["status"] == "interrupted"
    res = read_results(out / "results.parquet")
    assert res.time[-1] == pytest.approx(doc["sim_time_s"]) and res.time[-1] >= 2.0
    assert doc["metrics"]["cycles_simulated"] >= 20
    assert (out / "trial.rrd").stat().st_size > 0


def test_a_killed_run_leaves_a_readable_results_file(test_fmus, tmp_path):
    proc, out = _start_long_run(test_fmus, tmp_path)
    proc.kill()
    proc.communicate(timeout=30)
    res = read_results(out / "results.parquet")  # complete rows, up to the last flush
    assert res.time[-1] >= 2.0 - 0.0004
    assert len(res.time) == round(res.time[-1] / 0.0004) + 1
    assert json.loads((out / "metrics.json").read_text())["status"] == "running"


def test_compare_reports_the_difference_in_mean_velocity(test_fmus, tmp_path):
    a = write(tmp_path / "a.toml", toy_loop_toml(test_fmus, cycles=3, name="a"))
    b = write(tmp_path / "b.toml", toy_loop_toml(test_fmus, cycles=3, name="b", circuit="piezo_si"))
    for sc, out in ((a, "ra"), (b, "rb")):
        subprocess.run([*CLI, "run", str(sc), "--out", str(tmp_path / out), "--quiet"], check=True, capture_output=True)
    r = subprocess.run([*CLI, "compare", str(tmp_path / "ra"), str(tmp_path / "rb"), "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    row = json.loads(r.stdout)["metrics"]["mean_velocity_mm_per_cycle"]
    ma = json.loads((tmp_path / "ra" / "metrics.json").read_text())["metrics"]["mean_velocity_mm_per_cycle"]
    mb = json.loads((tmp_path / "rb" / "metrics.json").read_text())["metrics"]["mean_velocity_mm_per_cycle"]
    assert row == pytest.approx({"a": ma, "b": mb, "difference": mb - ma})
    assert row["difference"] != 0.0
    text = subprocess.run([*CLI, "compare", str(tmp_path / "ra"), str(tmp_path / "rb")], capture_output=True, text=True).stdout
    assert "mean_velocity_mm_per_cycle" in text


def test_the_stop_flag_restores_the_previous_handlers_and_respects_an_ignored_sigint():
    from hamr_cosim import stop

    def mine(signum, frame):
        pass

    previous = {sig: signal.signal(sig, mine) for sig in stop.SIGNALS}
    try:
        with stop.stop_signals():
            for sig in stop.SIGNALS:
                assert signal.getsignal(sig) is stop._handle
            with stop.stop_signals():  # nested: one installation
                pass
            assert signal.getsignal(signal.SIGTERM) is stop._handle
            stop._handle(signal.SIGTERM, None)
            assert stop.requested() == signal.SIGTERM
            with pytest.raises(stop.Interrupted) as stopped:
                stop.check()
            assert stopped.value.exit_code == 143
            with pytest.raises(stop.Interrupted):  # a second request stops at once
                stop._handle(signal.SIGINT, None)
        for sig in stop.SIGNALS:
            assert signal.getsignal(sig) is mine
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        with stop.stop_signals():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # a background job's Ctrl-C is not ours
            assert signal.getsignal(signal.SIGHUP) is stop._handle
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        stop.clear()
