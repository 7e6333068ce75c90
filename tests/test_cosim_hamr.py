"""The closed loop on OUR FMUs (fmus/build/, made by `hamr-cosim build-fmus`) and the
heuristic gait (hamr_cosim.gaits.heuristic). Skipped, with the reason, only while those files are
absent; every piece of master logic they use is tested on hand-written FMUs in test_cosim_master.py."""

import json

import numpy as np
import pytest
from cosim_testfmus import piezo_si_fmu, write

from hamr_cosim.cosim import read_results, validate_scenario
from hamr_cosim.trial import run_scenario
from hamr_cosim.cosim.compare import compare_runs
from hamr_cosim.paths import FMU_BUILD_DIR, SCENARIO_DIR

BUILD = FMU_BUILD_DIR
BASELINE = SCENARIO_DIR / "trot_10hz_cardstock_heuristic.toml"
CORE = ["controller", "sfb_mechanics", "mocap", "encoder"]


@pytest.fixture(autouse=True, scope="module")
def _our_fmus(built_fmus):
    """Our FMUs, built (or found up to date) before these trials run."""


def need(*fmus):
    missing = [f"{n}.fmu" for n in (*CORE, *fmus) if not (BUILD / f"{n}.fmu").is_file()]
    assert not missing, f"our FMUs {missing} are not in fmus/build/ after the build"


def variant(tmp_path, name, circuit=None, cycles=None, held_drive=False):
    text = BASELINE.read_text()
    if held_drive:
        # as a plain third-party circuit sees the drive: held over each step (our circuits ramp it
        # by default), the tip velocity held too (it takes no input derivatives), and the encoder
        # reads the controller's held value, not the circuit's u_drive
        text = text.replace('fmu = "fmus/build/piezo_lumped.fmu"',
                            'fmu = "fmus/build/piezo_lumped.fmu"\nparameters = { input_hold = 0 }')
        text = text.replace('to = "piezo_drive.tip_velocity"\nextrapolate = true', 'to = "piezo_drive.tip_velocity"')
        text = text.replace('from = "piezo_drive.u_drive"\nto = "encoder.u_sig"',
                            'from = "controller.u_sig"\nto = "encoder.u_sig"\ndelay = true')
    if circuit is not None:
        text = text.replace('fmu = "fmus/build/piezo_lumped.fmu"\nparameters = { input_hold = 0 }', f'fmu = "{circuit}"')
        text = text.replace('fmu = "fmus/build/piezo_lumped.fmu"', f'fmu = "{circuit}"')
    if cycles is not None:
        text = text.replace("duration_cycles = 15", f"duration_cycles = {cycles}")
    return write(tmp_path / f"{name}.toml", text.replace('name = "trot_10hz_cardstock_heuristic"', f'name = "{name}"'))


def test_shipped_scenarios_validate_against_our_fmus():
    need("piezo_lumped", "piezo_ideal", "piezo_nonlinear")
    for path in sorted(SCENARIO_DIR.glob("*.toml")):
        validate_scenario(path)


def test_two_cycles_of_the_heuristic_trot_run(tmp_path):
    need("piezo_lumped")
    r = run_scenario(variant(tmp_path, "short", cycles=2), tmp_path / "out")
    assert r.status == "ok", r.failure
    res = read_results(tmp_path / "out" / "results.parquet")
    assert np.all(np.isfinite(res["mechanics.com_x"]))


SHORT = 6  # cycles in the default suite: 3 ramp cycles left out, 3 steady ones measured


def walks_forward(r):
    assert r.status == "ok", r.failure
    m = r.metrics
    print(f"heuristic trot: {m['mean_velocity_mm_per_cycle']:.2f} mm/cycle, slip {m['slip']:.2f}")
    assert 2.0 < m["mean_velocity_mm_per_cycle"] < 12.0  # the paper's manually tuned gaits: ~4-8
    assert 0.0 < m["slip"] < 1.0


def test_heuristic_trot_at_10hz_on_card_stock_walks_forward(tmp_path):
    need("piezo_lumped")
    walks_forward(run_scenario(variant(tmp_path, "trot", cycles=SHORT), tmp_path / "out"))


@pytest.mark.slow
def test_heuristic_trot_walks_forward_over_the_papers_15_cycles(tmp_path):
    need("piezo_lumped")
    walks_forward(run_scenario(BASELINE, tmp_path / "out"))


def test_swapping_lumped_for_ideal_changes_u_act_but_not_the_velocity_much(tmp_path):
    need("piezo_lumped", "piezo_ideal")
    # the shipped circuit_piezo_*.toml differ in that one line (test_scenario_shipped.py)
    a = run_scenario(variant(tmp_path, "lumped", cycles=SHORT), tmp_path / "lumped")
    b = run_scenario(variant(tmp_path, "ideal", circuit="fmus/build/piezo_ideal.fmu", cycles=SHORT), tmp_path / "ideal")
    assert a.status == b.status == "ok"
    ra, rb = read_results(tmp_path / "lumped" / "results.parquet"), read_results(tmp_path / "ideal" / "results.parquet")
    du = np.abs(ra.vector("piezo_drive.u_act") - rb.vector("piezo_drive.u_act")).max()
    row = compare_runs(tmp_path / "lumped", tmp_path / "ideal")["metrics"]["mean_velocity_mm_per_cycle"]
    va, vb = row["a"], row["b"]
    print(f"lumped {va:.3f} vs ideal {vb:.3f} mm/cycle: difference {row['difference']:+.3f} mm/cycle; max |du_act| {du:.2f} V")
    assert du > 0.05  # the circuit matters to u_act (the shunt drop Rs i)...
    assert vb == pytest.approx(va, rel=0.25, abs=0.5)  # ...but hardly to the gait at 10 Hz


@pytest.mark.slow
def test_the_shipped_circuit_scenarios_all_run(tmp_path):
    need("piezo_lumped", "piezo_ideal", "piezo_nonlinear")
    for name in ("lumped", "ideal", "nonlinear"):
        r = run_scenario(SCENARIO_DIR / f"circuit_piezo_{name}.toml", tmp_path / name)
        assert r.status == "ok", r.failure
        assert r.metrics["mean_velocity_mm_per_cycle"] > 0


def test_third_party_si_circuit_in_place_of_piezo_lumped_agrees(tmp_path):
    need("piezo_lumped")
    si = piezo_si_fmu(tmp_path / "fmus")
    ours = run_scenario(variant(tmp_path, "ours", cycles=SHORT, held_drive=True), tmp_path / "ours")
    theirs = run_scenario(variant(tmp_path, "theirs", circuit=si, cycles=SHORT, held_drive=True), tmp_path / "theirs")
    assert ours.status == theirs.status == "ok"
    ro, rt = read_results(tmp_path / "ours" / "results.parquet"), read_results(tmp_path / "theirs" / "results.parquet")
    # i_shunt is uA in ours and A in theirs: compared in SI through the recorded units. Over the
    # first three cycles the trials agree sample by sample (later, contact events let tiny
    # differences grow, as in any contact-rich trial), and their metrics agree.
    io = ro.vector("piezo_drive.i_shunt") * ro.si_factor("piezo_drive.i_shunt")
    it = rt.vector("piezo_drive.i_shunt") * rt.si_factor("piezo_drive.i_shunt")
    early = ro.time < 0.3
    assert np.sqrt(np.mean((io[early] - it[early]) ** 2)) < 1e-3 * np.sqrt(np.mean(io[early] ** 2))
    assert np.abs(ro.vector("piezo_drive.u_act")[early] - rt.vector("piezo_drive.u_act")[early]).max() < 0.01
    assert theirs.metrics["mean_velocity_mm_per_cycle"] == pytest.approx(ours.metrics["mean_velocity_mm_per_cycle"], rel=0.05)
    assert theirs.metrics["drive_energy_J"] == pytest.approx(ours.metrics["drive_energy_J"], rel=0.02)
    assert json.loads((tmp_path / "theirs" / "metrics.json").read_text())["status"] == "ok"


def test_the_trot_walks_alike_ten_metres_from_the_worlds_origin(tmp_path):
    """The mechanics is translation invariant; its numerics were not: started 10 m away the trot
    failed at t = 0.18 s (Newton could not reach its tolerance, whose last bits there come from
    the world positions: a foot's velocity is the difference of two positions ~10 000 mm).  It now
    converges at the rounding floor of the unknowns where it must (floor_steps > 0) and walks as at
    the origin, within what rounding changes in a compliant contact trial; at the origin no step
    needs the floor, so the results there are the same bits as before."""
    need("piezo_lumped")
    text = variant(tmp_path, "origin", cycles=SHORT).read_text()
    text = text.replace('record = ["', 'record = ["mechanics.floor_steps", "', 1)
    origin = write(tmp_path / "origin.toml", text)
    far = write(tmp_path / "far.toml", text.replace(
        'fmu = "fmus/build/sfb_mechanics.fmu"\n',
        'fmu = "fmus/build/sfb_mechanics.fmu"\nparameters = { "start_q[1]" = 10000.0, "start_q[2]" = -10000.0 }\n', 1))
    runs = {}
    for name, sc in (("origin", origin), ("far", far)):
        r = run_scenario(sc, tmp_path / name)
        assert r.status == "ok", r.failure
        runs[name] = (r.metrics, read_results(tmp_path / name / "results.parquet"))
    (m0, r0), (m1, r1) = runs["origin"], runs["far"]
    assert r0["mechanics.floor_steps"][-1] == 0 and r1["mechanics.floor_steps"][-1] > 0
    assert r1["mechanics.chassis_x"][0] == pytest.approx(10000.0, abs=1.0)
    dx = (r1["mechanics.chassis_x"] - r1["mechanics.chassis_x"][0]) - (r0["mechanics.chassis_x"] - r0["mechanics.chassis_x"][0])
    dy = (r1["mechanics.chassis_y"] - r1["mechanics.chassis_y"][0]) - (r0["mechanics.chassis_y"] - r0["mechanics.chassis_y"][0])
    v0, v1 = m0["mean_velocity_mm_per_cycle"], m1["mean_velocity_mm_per_cycle"]
    print(f"origin {v0:.6f}, 10 m away {v1:.6f} mm/cycle; path difference max {np.abs(dx).max():.2e} mm in x, "
          f"{np.abs(dy).max():.2e} mm in y; {r1['mechanics.floor_steps'][-1]:.0f} steps at the floor")
    assert v1 == pytest.approx(v0, rel=1e-4)  # measured: equal to 4 digits over the 6 cycles
    assert np.abs(dx).max() < 5e-4 and np.abs(dy).max() < 5e-4  # measured ~1e-4 mm
