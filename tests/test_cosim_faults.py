"""A trial survives its FMUs and its signals: an FMU that segfaults, aborts, exits or hangs, a
SIGTERM, a SIGHUP, a Ctrl-C in the first instant, a kill -9 and a full disk each end with a
status, the rows up to the fault and one message (README "Faults")."""

import errno
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from cosim_testfmus import test_fmus, toy_loop_toml, write  # noqa: F401 - fixture

from hamr_cosim.cosim import read_results
from hamr_cosim.trial import run_scenario

CLI = [str(Path(sys.executable).parent / "hamr-cosim")]
H = 0.0004  # the toy loop's master step


def _work_dirs(folder: Path) -> set[str]:
    return {p for p in os.listdir(folder) if p.startswith("hamr-cosim-")}


def _crashing(test_fmus, tmp_path, mode: int, extra: str = "") -> Path:
    return write(tmp_path / f"crash{mode}.toml", toy_loop_toml(
        test_fmus, cycles=10, name=f"crash{mode}", circuit_lines=f"parameters = {{ crash_at = 0.3, crash_mode = {mode} }}",
        extra=extra))


@pytest.mark.parametrize("mode, what", [(1, "crashed (SIGSEGV)"), (2, "crashed (SIGABRT)"), (3, "ended the process (exit code 3)")])
def test_an_fmu_that_crashes_fails_the_trial_naming_it_and_keeps_the_rows(test_fmus, tmp_path, mode, what, monkeypatch):
    scratch = tmp_path / "tmp"  # this trial's own temporary folder (another suite may run beside this one)
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    r = run_scenario(_crashing(test_fmus, tmp_path, mode), tmp_path / "out")
    assert r.status == "failed"
    assert r.failure["fmu"] == "piezo_drive" and r.failure["fmu_file"] == "circuit.fmu"
    assert what in r.failure["message"] and "doStep" in r.failure["message"]
    assert r.failure["time"] == pytest.approx(0.3)
    res = read_results(tmp_path / "out" / "results.parquet")
    assert res.time[-1] == pytest.approx(0.3)  # every row up to the step that crashed
    assert len(res.time) == round(0.3 / H) + 1
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert doc["status"] == "failed" and doc["rows"] == len(res.time) and doc["failure"]["fmu"] == "piezo_drive"
    assert not _work_dirs(scratch)  # the FMUs' temporary folder is gone


def test_a_hung_fmu_is_ended_by_the_step_timeout(test_fmus, tmp_path):
    sc = _crashing(test_fmus, tmp_path, 4, extra="[master]\nstep_timeout_s = 1.0")
    t0 = time.monotonic()
    r = run_scenario(sc, tmp_path / "out")
    assert time.monotonic() - t0 < 30
    assert r.status == "failed" and r.failure["fmu"] == "piezo_drive"
    assert "step_timeout_s = 1 s" in r.failure["message"] and "doStep" in r.failure["message"]
    assert read_results(tmp_path / "out" / "results.parquet").time[-1] == pytest.approx(0.3)


def test_the_cli_reports_a_crash_in_one_line(test_fmus, tmp_path):
    r = subprocess.run([*CLI, "run", str(_crashing(test_fmus, tmp_path, 1)), "--out", str(tmp_path / "o"), "--quiet"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1
    assert "piezo_drive" in r.stderr and "SIGSEGV" in r.stderr and "t = 0.3 s" in r.stderr
    assert "Traceback" not in r.stderr + r.stdout


def _popen_run(sc: Path, out: Path):
    # SIGINT's default disposition, as in a terminal (a suite started in the background ignores it)
    return subprocess.Popen([*CLI, "run", str(sc), "--out", str(out), "--quiet"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _rows_on_disk(results: Path) -> int:
    try:
        return len(read_results(results, columns=[]).time)
    except (OSError, ValueError):  # not started yet, or the part being read was just merged
        return 0


def _wait_for_rows(results: Path, rows: int, timeout: float = 60.0) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if _rows_on_disk(results) > rows:
            return
        time.sleep(0.05)
    pytest.fail("the run wrote no results")


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129), (signal.SIGINT, 130)])
def test_signals_stop_a_run_cleanly_with_their_exit_code(test_fmus, tmp_path, sig, code):
    sc = write(tmp_path / "long.toml", toy_loop_toml(test_fmus, cycles=2000, name="long"))
    out = tmp_path / "o"
    proc = _popen_run(sc, out)
    _wait_for_rows(out / "results.parquet", 500)
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr and f"interrupted ({signal.Signals(sig).name})" in stderr
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["status"] == "interrupted" and doc["failure"]["signal"] == signal.Signals(sig).name
    res = read_results(out / "results.parquet")
    assert res.time[-1] == pytest.approx(doc["sim_time_s"]) and len(res.time) == doc["rows"] > 500


@pytest.mark.parametrize("delay_s", [0.15, 0.3, 0.6, 1.0, 1.5])
def test_ctrl_c_at_start_up_stops_without_a_traceback(test_fmus, tmp_path, delay_s):
    """From the interpreter's first line of ours (hamr_cosim.entry, ~30 ms after the start on an
    idle machine; before it, Python's own start-up takes it): during the imports, the checks, the
    FMUs' loading or the first steps."""
    sc = write(tmp_path / "long.toml", toy_loop_toml(test_fmus, cycles=2000, name="long"))
    out = tmp_path / "o"
    proc = _popen_run(sc, out)
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr + stdout and "interrupted (SIGINT)" in stderr
    if (out / "metrics.json").exists():  # the trial had started: it says how it ended
        assert json.loads((out / "metrics.json").read_text())["status"] == "interrupted"


def test_kill_9_keeps_the_rows_and_the_next_validate_reports_it_killed(test_fmus, tmp_path):
    """The fault the process cannot see: the rows reach the OS at least every 0.5 s of wall time
    (here the FMU hangs at t = 0.3 s, so after 1.5 s every row up to it must be on disk), the
    worker dies with the master, and the next validate settles the folder as "killed"."""
    sc = _crashing(test_fmus, tmp_path, 4)
    out = tmp_path / "o"
    proc = _popen_run(sc, out)
    _wait_for_rows(out / "results.parquet", 10)
    time.sleep(1.5)
    proc.kill()
    proc.communicate(timeout=30)
    res = read_results(out / "results.parquet")
    assert res.time[-1] == pytest.approx(0.3) and len(res.time) == round(0.3 / H) + 1
    assert json.loads((out / "metrics.json").read_text())["status"] == "running"  # nothing could rewrite it
    time.sleep(0.2)
    # the worker is a fork of the master: its command line names the run folder too
    assert subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True).stdout.split() == []
    r = subprocess.run([*CLI, "validate", str(sc), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "was killed at t = 0.3 s" in r.stdout and f"{len(res.time)} rows" in r.stdout
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["status"] == "killed" and doc["rows"] == len(res.time)
    again = subprocess.run([*CLI, "run", str(_crashing(test_fmus, tmp_path, 0)), "--out", str(out), "--quiet"],
                           capture_output=True, text=True)
    assert again.returncode == 0, again.stderr


def _small_tmpfs(path: Path, size: str) -> bool:
    path.mkdir()
    if os.geteuid() != 0:
        return False
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True).returncode == 0


def test_a_full_disk_fails_the_run_with_a_clear_error(test_fmus, tmp_path, monkeypatch):
    """On a 1 MiB tmpfs where one can be mounted (root): the command line, which must end; else a
    simulated ENOSPC from the results writer, in this process."""
    sc = write(tmp_path / "long.toml", toy_loop_toml(test_fmus, cycles=200, name="long"))
    disk = tmp_path / "disk"
    mounted = _small_tmpfs(disk, "1m")
    try:
        t0 = time.monotonic()
        if mounted:
            r = subprocess.run([*CLI, "run", str(sc), "--out", str(disk / "o"), "--quiet"], capture_output=True,
                               text=True, timeout=120)
            assert r.returncode == 1 and "no space left on the device" in r.stderr and "results.parquet" in r.stderr
            assert "Traceback" not in r.stderr
        else:
            from hamr_cosim.cosim.results import ResultsWriter

            def full(self, times, rows):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

            monkeypatch.setattr(ResultsWriter, "extend", full)
            r = run_scenario(sc, disk / "o")
            assert r.status == "failed" and "no space left on the device" in r.failure["message"]
        assert time.monotonic() - t0 < 60  # nothing hangs
        doc = json.loads((disk / "o" / "metrics.json").read_text())
        assert doc["status"] == "failed" and "no space left" in doc["failure"]["message"]
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(disk)], check=False)
