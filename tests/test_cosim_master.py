"""The co-simulation master on hand-written C FMUs (FMI 2.0 CS/ME, FMI 3.0 CS) loaded by fmpy."""

import json

import numpy as np
import pytest
from cosim_testfmus import test_fmus, toy_loop_toml, write  # noqa: F401 - fixture

from hamr_cosim.cosim import read_results, validate_scenario
from hamr_cosim.trial import run_scenario


def chain_toml(fmus, *, source="ramp", first="gain", second="gain", delay=False, duration=0.01, extra=""):
    """ramp -> g1 -> g2, both gains with direct feedthrough."""
    return f'''
name = "chain"
duration_s = {duration}
[master]
step = 0.001
[fmus.g2]
fmu = "{fmus[second]}"
[fmus.g1]
fmu = "{fmus[first]}"
[fmus.src]
fmu = "{fmus[source]}"
parameters = {{ slope = 1000.0 }}
[[connections]]
from = "src.y"
to = "g1.u"
[[connections]]
from = "g1.y"
to = "g2.u"
delay = {str(delay).lower()}
[output]
record = ["g2.y"]
{extra}
'''


def test_toy_loop_runs_and_writes_results_rrd_and_metrics(test_fmus, tmp_path):
    sc = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus))
    r = run_scenario(sc, tmp_path / "out")
    assert r.status == "ok", r.failure
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert doc["status"] == "ok" and doc["sim_time_s"] == pytest.approx(0.5)
    res = read_results(tmp_path / "out" / "results.parquet")
    # every connected signal, at the master rate (0.4 ms), from 0 to the end
    assert len(res.time) == 1251 and res.time[-1] == pytest.approx(0.5)
    for col in ("controller.u_sig[8]", "piezo_drive.u_act[1]", "mechanics.tip_velocity[3]", "mocap.mocap_leg_x[4]"):
        assert col in res.columns
    assert res.units["piezo_drive.i_shunt[1]"] == {"unit": "uA", "si_factor": 1e-6}
    assert doc["metrics"]["mean_velocity_mm_per_cycle"] > 0.5
    assert 0 < doc["metrics"]["drive_energy_J"]
    assert (tmp_path / "out" / "trial.rrd").stat().st_size > 10_000


def rrd_rows(path):
    """entity path -> number of rows in a .rrd file (read back with rerun's own reader)."""
    from hamr_cosim.viz.readback import rrd_reader

    rows = {}
    for chunk in rrd_reader(path).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        if chunk.entity_path.startswith("/signals"):
            assert "sim_time" in chunk.timeline_names
    return rows


def test_trial_rrd_holds_every_signal_on_the_sim_time_timeline(test_fmus, tmp_path):
    sc = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=1))
    run_scenario(sc, tmp_path / "out")
    rows = rrd_rows(tmp_path / "out" / "trial.rrd")
    for entity in ("controller/u_sig", "piezo_drive/u_act", "piezo_drive/i_shunt", "mocap/mocap_leg_x", "mechanics/com_x"):
        assert rows[f"/signals/{entity}"] == 251
    assert rows["/run/status"] == 1


def test_multi_rate_mocap_holds_its_sample_for_its_own_step(test_fmus, tmp_path):
    sc = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=1))
    run_scenario(sc, tmp_path / "out")
    res = read_results(tmp_path / "out" / "results.parquet")
    mocap, leg = res["mocap.mocap_leg_x[1]"], res["mechanics.leg_x[1]"]
    # The mocap (2 ms = 5 master steps) changes only at its own communication points...
    changes = np.flatnonzero(np.diff(mocap) != 0) + 1
    assert len(changes) > 10 and np.all(changes % 5 == 0)
    # ...where it shows the leg position it sampled one mocap step (2 ms) earlier.
    k = changes[5]
    assert mocap[k] == pytest.approx(leg[k - 5], abs=1e-12)


def test_exchange_follows_the_feedthrough_chain_within_one_communication_point(test_fmus, tmp_path):
    # Declared out of order (g2 first): the exchange order still runs src -> g1 -> g2, so at every
    # row g2.y = k^2 ramp(t), with no lag.
    r = run_scenario(write(tmp_path / "c.toml", chain_toml(test_fmus)), tmp_path / "o1")
    assert r.status == "ok"
    res = read_results(tmp_path / "o1" / "results.parquet")
    assert res["g1.y"] == pytest.approx(2.0 * 1000.0 * res.time, abs=1e-9)
    assert res["g2.y"] == pytest.approx(4.0 * 1000.0 * res.time, abs=1e-9)
    # With delay = true the second link feeds the previous communication point's value.
    run_scenario(write(tmp_path / "d.toml", chain_toml(test_fmus, delay=True)), tmp_path / "o2")
    res = read_results(tmp_path / "o2" / "results.parquet")
    assert res["g2.y"][1:] == pytest.approx(4.0 * 1000.0 * res.time[:-1], abs=1e-9)
    assert res["g2.y"][0] == 0.0
    # at t = 0 a delayed connection feeds the source's initial output, not zero
    run_scenario(write(tmp_path / "e.toml", chain_toml(test_fmus, delay=True).replace(
        "[fmus.g1]", "[fmus.g1]\nparameters = { offset = 1.0 }")), tmp_path / "o3")
    res = read_results(tmp_path / "o3" / "results.parquet")
    assert res["g2.y"][0] == pytest.approx(2.0 * 1.0) and res["g2.y"][1] == pytest.approx(2.0 * 1.0)


def test_exchange_order_is_computed_from_the_feedthrough_and_the_declaration_order_does_not_matter(test_fmus, tmp_path):
    system = validate_scenario(write(tmp_path / "c.toml", chain_toml(test_fmus)))
    assert list(system.roles) == ["g2", "g1", "src"] and system.order.index("g1") < system.order.index("g2")
    # Jacobi stepping: the toy loop with its FMU tables in reverse order gives the same bytes.
    text = toy_loop_toml(test_fmus, cycles=1)
    head, rest = text.split("[fmus.controller]", 1)
    tables, conns = rest.split("[[connections]]", 1)
    blocks = ("[fmus.controller]" + tables).split("\n[fmus.")
    parts = ["[fmus." + b if i else b for i, b in enumerate(blocks)]
    reordered = head + "\n".join(parts[::-1]) + "\n[[connections]]" + conns
    assert reordered.index("[fmus.mocap]") < reordered.index("[fmus.controller]")
    run_scenario(write(tmp_path / "a.toml", text), tmp_path / "a")
    run_scenario(write(tmp_path / "b.toml", reordered), tmp_path / "b")
    assert (tmp_path / "a" / "results.parquet").read_bytes() == (tmp_path / "b" / "results.parquet").read_bytes()


def test_units_that_differ_by_scale_are_converted(test_fmus, tmp_path):
    # src.y in mm feeds a gain declared in m: its output is 1e-3 times the mm gain's.
    run_scenario(write(tmp_path / "c.toml", chain_toml(test_fmus, first="gain_m", second="gain")), tmp_path / "o")
    res = read_results(tmp_path / "o" / "results.parquet")
    assert res["g1.y"] == pytest.approx(2.0 * res.time, abs=1e-12)  # 2 * 1000 mm/s * t in m
    assert res["g2.y"] == pytest.approx(4.0 * 1000.0 * res.time, abs=1e-9)  # back in mm


def test_fmi3_co_simulation_fmus_run_with_fmi2_ones(test_fmus, tmp_path):
    run_scenario(write(tmp_path / "c.toml", chain_toml(test_fmus, source="ramp3", first="gain3")), tmp_path / "o")
    res = read_results(tmp_path / "o" / "results.parquet")
    assert res["g2.y"] == pytest.approx(4.0 * 1000.0 * res.time, abs=1e-9)
    doc = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert doc["fmus"]["g1"]["fmi"] == 3 and doc["fmus"]["g2"]["fmi"] == 2


def test_model_exchange_fmu_is_integrated_by_cvode(test_fmus, tmp_path):
    toml = f'''
name = "me"
duration_s = 0.1
[master]
step = 0.001
[fmus.src]
fmu = "{test_fmus['ramp']}"
parameters = {{ slope = 10.0 }}
[fmus.int]
fmu = "{test_fmus['integrator']}"
interface = "me"
tolerance = 1e-8
[[connections]]
from = "src.y"
to = "int.u"
[output]
record = ["int.x"]
'''
    run_scenario(write(tmp_path / "me.toml", toml), tmp_path / "o")
    res = read_results(tmp_path / "o" / "results.parquet")
    # u is held over each step (u_k = 10 t_k), so x(t_n) = sum_k 10 t_k h = 5 h^2 n (n - 1)
    n = np.arange(len(res.time))
    assert res["int.x"] == pytest.approx(5 * 0.001**2 * n * (n - 1), abs=1e-9)
    # the same FMU's own CS interface gives the same answer (its RK4 is exact for a held input)
    run_scenario(write(tmp_path / "cs.toml", toml.replace('interface = "me"', 'interface = "cs"')), tmp_path / "c")
    assert read_results(tmp_path / "c" / "results.parquet")["int.x"] == pytest.approx(res["int.x"], abs=1e-9)


def test_third_party_si_circuit_agrees_with_ours_through_unit_conversion(test_fmus, tmp_path):
    # circuit_si declares i_shunt in A (plain SI) instead of uA; the drive-energy metric reads it
    # through the recorded unit, and the trial is the same.
    ours = run_scenario(write(tmp_path / "a.toml", toy_loop_toml(test_fmus)), tmp_path / "a")
    theirs = run_scenario(write(tmp_path / "b.toml", toy_loop_toml(test_fmus, circuit="circuit_si")), tmp_path / "b")
    ra, rb = read_results(tmp_path / "a" / "results.parquet"), read_results(tmp_path / "b" / "results.parquet")
    assert rb["piezo_drive.i_shunt[1]"] * 1e6 == pytest.approx(ra["piezo_drive.i_shunt[1]"], rel=1e-9, abs=1e-9)
    assert rb["mechanics.com_x"] == pytest.approx(ra["mechanics.com_x"], abs=1e-9)
    assert theirs.metrics["drive_energy_J"] == pytest.approx(ours.metrics["drive_energy_J"], rel=1e-9)
    assert theirs.metrics["mean_velocity_mm_per_cycle"] == pytest.approx(ours.metrics["mean_velocity_mm_per_cycle"], rel=1e-9)


def test_the_si_lumped_piezo_circuit_follows_its_drive_closely(test_fmus, tmp_path):
    # The third-party circuit used against our piezo_lumped in test_cosim_hamr: at 10 Hz its
    # Rs·zeta·C = 14 us lag leaves u_act within a fraction of a volt of u_sig.
    r = run_scenario(write(tmp_path / "p.toml", toy_loop_toml(test_fmus, circuit="piezo_si", cycles=1)), tmp_path / "o")
    assert r.status == "ok"
    res = read_results(tmp_path / "o" / "results.parquet")
    u_sig, u_act = res.vector("controller.u_sig"), res.vector("piezo_drive.u_act")
    assert np.abs(u_act[1:] - u_sig[:-1]).max() < 1.0 and np.abs(u_act - u_sig).max() > 1e-3
    assert res.units["piezo_drive.i_shunt[1]"]["si_factor"] == 1.0


def test_an_fmu_failing_at_half_a_second_leaves_results_and_a_failed_metrics_json(test_fmus, tmp_path):
    sc = write(tmp_path / "f.toml", toy_loop_toml(test_fmus, cycles=10, circuit_lines="parameters = { fail_at = 0.5 }"))
    r = run_scenario(sc, tmp_path / "out")
    assert r.status == "failed"
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert doc["status"] == "failed"
    assert doc["failure"]["fmu"] == "piezo_drive" and doc["failure"]["fmu_file"] == "circuit.fmu"
    assert doc["failure"]["time"] == pytest.approx(0.5)
    assert "failing as asked" in doc["failure"]["message"]  # the FMU's own log message
    res = read_results(tmp_path / "out" / "results.parquet")
    assert res.time[-1] == pytest.approx(0.5) and len(res.time) == 1251
    assert doc["metrics"]["cycles_simulated"] == 5  # metrics of what was recorded
    assert (tmp_path / "out" / "trial.rrd").stat().st_size > 10_000


def test_a_nan_output_stops_the_run_naming_the_fmu_variable_and_time(test_fmus, tmp_path):
    sc = write(tmp_path / "n.toml", toy_loop_toml(test_fmus, circuit_lines="parameters = { nan_at = 0.2 }"))
    r = run_scenario(sc, tmp_path / "out")
    assert r.status == "failed"
    assert r.failure["fmu"] == "piezo_drive" and r.failure["time"] == pytest.approx(0.2)
    assert "u_act[1]" in r.failure["message"] and "not finite" in r.failure["message"]
    res = read_results(tmp_path / "out" / "results.parquet")
    assert res.time[-1] == pytest.approx(0.2 - 0.0004)
    assert np.all(np.isfinite(res["piezo_drive.u_act[1]"]))


def test_two_runs_of_the_same_scenario_give_identical_results(test_fmus, tmp_path):
    sc = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=2))
    run_scenario(sc, tmp_path / "a")
    run_scenario(sc, tmp_path / "b")
    assert (tmp_path / "a" / "results.parquet").read_bytes() == (tmp_path / "b" / "results.parquet").read_bytes()
    ma = json.loads((tmp_path / "a" / "metrics.json").read_text())["metrics"]
    mb = json.loads((tmp_path / "b" / "metrics.json").read_text())["metrics"]
    assert ma == mb


def test_validate_reads_the_fmus_without_running(test_fmus, tmp_path):
    system = validate_scenario(write(tmp_path / "toy.toml", toy_loop_toml(test_fmus)))
    assert set(system.roles) == {"controller", "piezo_drive", "mechanics", "mocap"}
    assert system.roles["mocap"].ratio == 5
    assert not (tmp_path / "runs").exists()


def test_a_failing_model_exchange_fmu_is_reported_with_its_time(test_fmus, tmp_path):
    toml = f'''
name = "me_fail"
duration_s = 0.1
[master]
step = 0.001
[fmus.src]
fmu = "{test_fmus['ramp']}"
[fmus.int]
fmu = "{test_fmus['integrator']}"
interface = "me"
parameters = {{ fail_at = 0.05 }}
[[connections]]
from = "src.y"
to = "int.u"
'''
    r = run_scenario(write(tmp_path / "me.toml", toml), tmp_path / "o")
    assert r.status == "failed" and r.failure["fmu"] == "int"
    assert "failing as asked" in r.failure["message"]  # the ME FMU's log is quoted, not printed
    assert 0.049 <= r.failure["time"] <= 0.05
    assert read_results(tmp_path / "o" / "results.parquet").time[-1] == pytest.approx(r.failure["time"])


def test_the_results_reader_drops_a_line_cut_short_by_a_kill(tmp_path):
    p = tmp_path / "r.csv"
    p.write_text("time,a.x\n0,1\n0.0004,2\n0.0008,3")  # no newline: the writer was killed mid-line
    res = read_results(p)
    assert res.time.tolist() == [0, 0.0004] and res["a.x"].tolist() == [1, 2]


def test_results_io_leaves_ctrl_c_to_python(tmp_path):
    """Arrow installs its own SIGINT handler during CSV reads and writes unless told not to; a
    Ctrl-C in that window never reached the master.  Watch the process's SIGINT disposition
    (sigaction) while a large results file is written and read."""
    import ctypes
    import threading

    from hamr_cosim.cosim.results import ResultsWriter

    class SigAction(ctypes.Structure):
        _fields_ = [("handler", ctypes.c_void_p), ("mask", ctypes.c_ulong * 16), ("flags", ctypes.c_int),
                    ("restorer", ctypes.c_void_p)]

    libc = ctypes.CDLL(None)

    def disposition():
        action = SigAction()
        libc.sigaction(2, None, ctypes.byref(action))
        return action.handler

    before, seen, done = disposition(), set(), threading.Event()

    def watch():
        while not done.is_set():
            seen.add(disposition())

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        writer = ResultsWriter(tmp_path / "r.parquet", [f"c{i}" for i in range(20)], {}, buffer_rows=50_000)
        for k in range(200_000):
            writer.append(k * 1e-4, np.full(20, 0.5))
        writer.close()
        assert len(read_results(tmp_path / "r.parquet").time) == 200_000
    finally:
        done.set()
        watcher.join()
    assert seen == {before}


class _InputsRecorder:
    """Stands in for a running FMU: the inputs the master fills, the slopes it hands over."""

    def __init__(self, n):
        self.in_values = np.zeros(n)
        self.slopes = []

    def set_input_derivatives(self, vrs, slopes):
        self.slopes.append((list(vrs), list(slopes)))


def test_extrapolated_inputs_get_their_sources_slope_and_a_stale_source_is_extrapolated():
    """Input 0 from a source of the master's rate (v = 2 t), input 1 held as FMI says, input 2 from
    a source publishing every 5th step (v = 3 t at its points): each extrapolated input gets the
    slope of its source's last two publications, and between them starts from the extrapolation."""
    from types import SimpleNamespace

    from hamr_cosim.cosim.stepping import _Slot

    fmu = _InputsRecorder(3)
    role = SimpleNamespace(feedthrough={}, outputs=[])
    slot = _Slot(role, fmu, in_vrs=[10, 11, 12], src_idx=np.arange(3), delayed=np.zeros(3, bool), factor=np.ones(3),
                 out_vrs=[], out_slice=slice(0, 0), extrapolated=[True, False, True], src_ratio=[1, 1, 5])
    H = 0.001
    seen = []
    for k in range(16):
        t = k * H
        published = 3.0 * (t // (5 * H)) * 5 * H  # the slow source's value, held between its points
        fmu.in_values[:] = [2.0 * t, 7.0, published]
        slot.extrapolate(k, t)
        seen.append(fmu.in_values.copy())
        slot.send_slopes()
    assert fmu.slopes[0] == ([10, 12], [0.0, 0.0])  # no history yet: held
    assert fmu.slopes[3][1][0] == pytest.approx(2.0)
    assert all(s[0] == [10, 12] for s in fmu.slopes)  # input 1 is never given a slope
    assert fmu.slopes[12][1][1] == pytest.approx(3.0)  # after the slow source's second publication
    assert seen[12][2] == pytest.approx(3.0 * 12 * H)  # from 11 ms: between publications, extrapolated
    assert seen[10][2] == pytest.approx(3.0 * 10 * H) and seen[12][1] == 7.0


def test_a_connection_is_delayed_or_extrapolated_not_both(test_fmus, tmp_path):
    from hamr_cosim.scenario import ScenarioError

    text = toy_loop_toml(test_fmus).replace('to = "piezo_drive.tip_velocity"',
                                            'to = "piezo_drive.tip_velocity"\ndelay = true\nextrapolate = true', 1)
    assert "extrapolate = true" in text
    with pytest.raises(ScenarioError, match="delayed or extrapolated"):
        validate_scenario(write(tmp_path / "both.toml", text))
