"""The master's observer interface (hamr_cosim/cosim/observer.py): what an observer is shown equals
what the results file holds, an observer that fails or hangs costs the trial nothing, and the
master alone (no observer) writes no recording."""

import threading
import time

import numpy as np
import pytest
from cosim_testfmus import test_fmus, toy_loop_toml, write  # noqa: F401 - fixture

from hamr_cosim.cosim import read_results, run_cosimulation
from hamr_cosim.cosim.observer import Observers, TrialEnd
from hamr_cosim.trial import run_scenario


class Probe:
    """Keeps everything it is shown."""

    def __init__(self, fail_at_block: int | None = None):
        self.files, self.summary = {}, {"probe": "seen"}
        self.trial, self.end, self.blocks, self.fail_at_block = None, None, [], fail_at_block
        self.calls = []

    def start(self, trial):
        self.calls.append("start")
        self.trial = trial

    def rows(self, t, values):
        self.calls.append("rows")
        if self.fail_at_block is not None and len(self.blocks) == self.fail_at_block:
            raise RuntimeError("the probe's disk is full")
        self.blocks.append((np.array(t), np.array(values)))

    def finish(self, end):
        self.calls.append("finish")
        self.end = end

    def abandon(self):
        self.calls.append("abandon")


def test_an_observer_sees_every_row_the_results_file_holds_and_the_metrics(test_fmus, tmp_path):
    sc = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=5))
    probe = Probe()
    r = run_cosimulation(sc, tmp_path / "out", observers=[probe], isolation="none")
    assert r.status == "ok", r.failure
    res = read_results(tmp_path / "out" / "results.parquet")
    assert probe.calls[0] == "start" and probe.calls[-1] == "finish" and set(probe.calls[1:-1]) == {"rows"}
    assert probe.trial.name == "toy" and probe.trial.run_folder == tmp_path / "out"
    assert [f"{role}.{var}" for role, var in probe.trial.columns] == list(res.columns)
    assert probe.trial.units["piezo_drive.i_shunt[1]"] == {"unit": "uA", "si_factor": 1e-6}
    t = np.concatenate([b[0] for b in probe.blocks])
    values = np.concatenate([b[1] for b in probe.blocks])
    assert len(t) == len(res.time) == 1251  # 0.5 s at 0.4 ms, both ends
    assert np.array_equal(t, res.time)
    # the file rounds Real columns to 36 mantissa bits; the observer gets the master's full values
    for j, name in enumerate(res.columns):
        assert np.allclose(values[:, j], res[name], rtol=2.0 ** -35, atol=0.0), name
    assert probe.end.status == "ok" and probe.end.text == "run completed"
    assert probe.end.sim_end == pytest.approx(0.5)
    assert probe.end.metrics == r.metrics and r.metrics["mean_velocity_mm_per_cycle"] > 0.5
    doc = __import__("json").loads((tmp_path / "out" / "metrics.json").read_text())
    assert doc["probe"] == "seen"  # an observer's summary reaches metrics.json
    assert not (tmp_path / "out" / "trial.rrd").exists()  # the master alone records no Rerun file
    assert "rrd" not in r.files


def test_an_observer_that_fails_is_stopped_and_named_and_the_trial_and_recording_go_on(test_fmus, tmp_path):
    sc = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=5, extra="[output]\nflush_s = 0.05"))
    broken, after = Probe(fail_at_block=1), Probe()
    r = run_scenario(sc, tmp_path / "out", observers=[broken, after], isolation="none")
    assert r.status == "ok", r.failure
    assert len(read_results(tmp_path / "out" / "results.parquet").time) == 1251
    assert len(broken.blocks) == 1 and broken.calls.count("rows") == 2  # not called again after its failure
    assert broken.calls[-1] == "finish"  # but told the end, to release what it holds
    assert sum(len(b[0]) for b in after.blocks) == 1251  # the observers after it see everything
    assert any("Probe: stopped: the probe's disk is full" in n for n in r.notes), r.notes
    assert (tmp_path / "out" / "trial.rrd").stat().st_size > 10_000  # the Rerun recorder went on too


def test_a_finish_that_hangs_is_left_behind_and_said():
    release = threading.Event()

    class Hangs(Probe):
        def finish(self, end):
            release.wait(10.0)

    hangs, fine = Hangs(), Probe()
    obs = Observers([hangs, fine])
    t0 = time.monotonic()
    obs.finish(TrialEnd("ok", "run completed", 0.5, {}), timeout_s=0.2)
    assert time.monotonic() - t0 < 2.0
    release.set()
    assert hangs.calls == ["abandon"] and fine.calls == ["finish"]
    assert obs.notes() == ["Hangs: did not finish within 0.2 s (its writer stopped)"]
