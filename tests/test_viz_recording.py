"""The trial recording read back with Rerun's own reader: entity paths, sample counts and values
of a short synthetic trial whose results table has every PORTS.md column (the pose from the model,
so the 3-D robot can be checked against it), and a real master run on the test FMUs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from cosim_testfmus import test_fmus, toy_loop_toml, write  # noqa: F401 - the session fixture
from hamr_cosim.cosim.results import ResultsWriter, read_results
from hamr_cosim.viz import TrialContext, VizOptions, record_results
from hamr_cosim.viz.readback import blueprint_views, read_recording
from hamr_cosim.viz.robot3d import RobotKinematics
from hamr_cosim.units import parse

H = 0.0004
DURATION = 0.2
N_ROWS = round(DURATION / H) + 1
FN = 3.6e-3  # N, a quarter of the robot's weight
LEGS = ("FL", "RL", "FR", "RR")  # the sidecar's leg order; actuators (swing, lift) per leg
ACTUATORS = tuple(f"{leg}_{kind}" for leg in LEGS for kind in ("swing", "lift"))


def _vec(role, var, n, unit, values, cols):
    for i in range(n):
        cols[f"{role}.{var}[{i + 1}]"] = (unit, values[:, i])


def synthetic_trial(out: Path) -> dict:
    """A 0.2 s trial at 2.5 kHz: chassis moving, actuators oscillating, legs and feet from the model."""
    kin = RobotKinematics()
    t = np.arange(N_ROWS) * H
    w = 2 * math.pi * 10
    phase = np.arange(8) * 0.7
    defl = 0.15 * np.sin(w * t[:, None] + phase)  # mm
    tip_velocity = 0.15 * w * np.cos(w * t[:, None] + phase) * 1e-3  # mm/s -> m/s
    pose = np.column_stack([5.0 * t, 0.2 * t, 12.0 + 0.3 * np.sin(w * t), 0.02 * np.sin(w * t),
                            0.03 * np.cos(w * t), 0.01 * t])
    leg_map = kin.model.kinematics.functions["leg_position"]
    Q = np.stack([kin.configuration(defl[i], pose[i]) for i in range(N_ROWS)])
    legs = np.stack([np.asarray(leg_map(q)) for q in Q])  # (n, 3, 4)
    feet = kin.feet(Q)  # (n, 4, 3)
    kin._guess = None
    leg_x, leg_z = legs[:, 0, :], legs[:, 2, :]
    touching = np.column_stack([np.sin(w * t) >= 0, np.sin(w * t) < 0, np.sin(w * t) < 0, np.sin(w * t) >= 0])
    fn = FN * touching
    u_sig = 112.5 + 100 * np.sin(w * t[:, None] + phase)
    cols: dict[str, tuple[str, np.ndarray]] = {}
    for name, k in zip(("chassis_x", "chassis_y", "chassis_z", "chassis_roll", "chassis_pitch", "chassis_yaw"), range(6)):
        cols[f"mechanics.{name}"] = ("rad" if k >= 3 else "mm", pose[:, k])
        cols[f"mocap.mocap_{name}"] = ("rad" if k >= 3 else "mm", np.roll(pose[:, k], 5))
    _vec("mechanics", "tip_deflection", 8, "mm", defl, cols)
    _vec("mechanics", "tip_velocity", 8, "m/s", tip_velocity, cols)
    _vec("mechanics", "leg_x", 4, "mm", leg_x, cols)
    _vec("mechanics", "leg_z", 4, "mm", leg_z, cols)
    for a, k in zip("xyz", range(3)):
        _vec("mechanics", f"foot_{a}", 4, "mm", feet[:, :, k], cols)
    _vec("mechanics", "contact_fn", 4, "N", fn, cols)
    _vec("mechanics", "contact_fx", 4, "N", 0.3 * fn, cols)
    _vec("mechanics", "contact_fy", 4, "N", 0.6 * fn, cols)  # |ft| = 0.67 fn > mu fn: sliding
    cols["mechanics.com_z"] = ("mm", pose[:, 2] - 0.4)
    _vec("controller", "u_sig", 8, "V", u_sig, cols)
    _vec("controller", "u_ff", 8, "V", u_sig - 3.0, cols)
    _vec("controller", "leg_des_x", 4, "mm", leg_x - 0.1, cols)
    _vec("controller", "leg_des_z", 4, "mm", leg_z + 0.2, cols)
    _vec("piezo_drive", "u_act", 8, "V", u_sig - 1.0, cols)
    _vec("piezo_drive", "i_shunt", 8, "uA", 5.0 * np.cos(w * t[:, None] + phase), cols)
    _vec("encoder", "i_m", 8, "uA", np.zeros((N_ROWS, 8)) + 1.5, cols)
    _vec("encoder", "leg_est_x", 4, "mm", leg_x + 0.05, cols)
    _vec("encoder", "leg_est_z", 4, "mm", leg_z - 0.05, cols)
    _vec("mocap", "mocap_leg_x", 4, "mm", np.roll(leg_x, 5, axis=0), cols)
    _vec("mocap", "mocap_leg_z", 4, "mm", np.roll(leg_z, 5, axis=0), cols)
    names = list(cols)
    units = {n: {"unit": cols[n][0], "si_factor": parse(cols[n][0]).factor} for n in names}
    writer = ResultsWriter(out / "results.parquet", names, units, buffer_rows=1000)
    values = np.column_stack([cols[n][1] for n in names])
    for i in range(N_ROWS):
        writer.append(t[i], values[i])
    writer.close()
    return {"t": t, "pose": pose, "feet": feet, "fn": fn, "defl": defl, "Q": Q}


@pytest.fixture(scope="module")
def trial(tmp_path_factory):
    out = tmp_path_factory.mktemp("viz_trial")
    truth = synthetic_trial(out)
    ctx = TrialContext.for_scenario(None, out / "results.parquet")
    ctx.mu, ctx.frequency_hz = 0.5, 10.0
    metrics = {"mean_velocity_mm_per_cycle": 0.5, "per_cycle_mm": [0.4, 0.6], "slip": 0.1}
    record_results(out / "results.parquet", out / "trial.rrd", name="synthetic", context=ctx, metrics=metrics,
                   options=VizOptions(pose_rate_hz=200.0), block_rows=200)
    return {"out": out, "truth": truth, "rrd": read_recording(out / "trial.rrd"), "res": read_results(out / "results.parquet")}


def test_every_plot_entity_exists_with_one_sample_per_row(trial):
    rrd = trial["rrd"]
    expected = ["chassis/height", "chassis/attitude", "chassis/position", "legs/all/contact_normal",
                "legs/all/tracking_error_x", "legs/all/tracking_error_z"]
    expected += [f"legs/{leg}/{p}" for leg in LEGS for p in ("x", "z", "tracking_error", "estimation_error", "contact_force", "foot")]
    expected += [f"actuators/{a}/{p}" for a in ACTUATORS for p in ("voltage", "current", "tip_deflection")]
    for entity in expected:
        t, v = rrd[f"/{entity}"].scalars()
        assert len(t) == N_ROWS, entity
        assert t[0] == 0.0 and t[-1] == pytest.approx(DURATION), entity
        assert np.all(np.isfinite(v)), entity
    # one series per line, named in the legend: planned / true / estimated / mocap
    names = rrd["/legs/FL/x"].column("SeriesLines:names")[0]
    assert names == ["planned", "true", "estimated", "mocap"]
    assert rrd["/legs/FL/x"].scalars()[1].shape == (N_ROWS, 4)
    # the master's raw layout is kept
    assert len(rrd["/signals/mechanics/chassis_z"].scalars()[0]) == N_ROWS


def test_recorded_values_equal_the_results_file(trial):
    rrd, res = trial["rrd"], trial["res"]
    t, height = rrd["/chassis/height"].scalars()
    np.testing.assert_allclose(t, res.time, rtol=0, atol=1e-9)  # ns timeline
    np.testing.assert_allclose(height[:, 0], res["mechanics.chassis_z"], rtol=0, atol=1e-12)  # true
    np.testing.assert_allclose(height[:, 1], res["mocap.mocap_chassis_z"], atol=1e-12)  # mocap
    assert 11.6 < height[:, 0].min() < 11.8 and 12.2 < height[:, 0].max() < 12.4
    _, att = rrd["/chassis/attitude"].scalars()
    np.testing.assert_allclose(att[:, 1], np.degrees(res["mechanics.chassis_pitch"]), atol=1e-9)
    _, err = rrd["/legs/RL/tracking_error"].scalars()  # true - planned
    np.testing.assert_allclose(err[:, 0], 0.1, atol=1e-9)
    np.testing.assert_allclose(err[:, 1], -0.2, atol=1e-9)
    _, est = rrd["/legs/FR/estimation_error"].scalars()
    np.testing.assert_allclose(est, np.tile([0.05, -0.05], (N_ROWS, 1)), atol=1e-9)
    _, cur = rrd["/actuators/FL_lift/current"].scalars()  # i_shunt, i_m true, i_m estimated
    np.testing.assert_allclose(cur[:, 1], res["mechanics.tip_velocity[2]"] / 120.0 * 1e6, rtol=1e-12)
    np.testing.assert_allclose(cur[:, 2], 1.5)
    _, f = rrd["/legs/FL/contact_force"].scalars()  # mN
    np.testing.assert_allclose(f[:, 0], res["mechanics.contact_fn[1]"] * 1e3)
    assert f[:, 0].max() == pytest.approx(3.6)


def test_robot_links_follow_the_model_pose_at_the_decimated_rate(trial):
    rrd, truth = trial["rrd"], trial["truth"]
    kin = RobotKinematics()
    assert len([e for e in rrd if e.startswith("/world/robot/") and e.count("/") == 3]) == len(kin.links) == 33
    frames = round(DURATION * 200) + 1
    t, tr = rrd["/world/robot/chassis"].timed("Transform3D:translation")
    assert len(t) == frames
    rows = np.rint(t / H).astype(int)
    np.testing.assert_allclose(np.array(tr)[:, 0, :], truth["pose"][rows, :3], atol=1e-4)
    # the foot drawn at the end of FL_L4 is the model's foot: loop closure recovered from the deflections
    t, tr = rrd["/world/robot/FL_L4"].timed("Transform3D:translation")
    _, qu = rrd["/world/robot/FL_L4"].timed("Transform3D:quaternion")
    foot_local = kin.model.kinematics.foot_point("FL")
    for k in (0, frames // 2, frames - 1):
        x, y, z, w = np.array(qu[k][0], float)
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        foot = R @ foot_local + np.array(tr[k][0])
        np.testing.assert_allclose(foot, truth["feet"][rows[k], 0], atol=2e-3)
    # static geometry from the URDF: the chassis box and the leg rods
    assert rrd["/world/robot/chassis/boxes"].column("Boxes3D:half_sizes")[0][0] == pytest.approx([22.55, 9.8, 0.75])
    assert len(rrd["/world/robot/FL_L3/rods"].column("Cylinders3D:lengths")[0]) == 2


def test_contact_arrows_and_friction_cones_per_touching_foot(trial):
    rrd, truth = trial["rrd"], trial["truth"]
    t, vectors = rrd["/world/contact/forces"].timed("Arrows3D:vectors")
    _, colours = rrd["/world/contact/forces"].timed("Arrows3D:colors")
    rows = np.rint(t / H).astype(int)
    assert len(t) == round(DURATION * 200) + 1
    for k, r in enumerate(rows):
        touching = truth["fn"][r] > 0
        assert len(vectors[k]) == touching.sum()
        np.testing.assert_allclose([v[2] for v in vectors[k]], 3.6, rtol=1e-6)  # 1 mm per mN
        assert all(c == 0xDC2828FF for c in colours[k])  # |ft| > mu fn: drawn as sliding (red)
    _, strips = rrd["/world/contact/friction_cones"].timed("LineStrips3D:strips")
    assert [len(s) for s in strips] == [5 * int((truth["fn"][r] > 0).sum()) for r in rows]
    # each contact's cone: a ring of 17 points at the normal arrow's tip, radius mu fn, and 4
    # spokes from the foot to it
    _, origins = rrd["/world/contact/forces"].timed("Arrows3D:origins")
    mu = 0.5  # the fixture's TrialContext.mu
    for k in range(len(rows)):
        for c, (origin, vector) in enumerate(zip(origins[k], vectors[k])):
            ring, *spokes = [np.asarray(p, float) for p in strips[k][5 * c:5 * c + 5]]
            assert ring.shape == (17, 3) and all(s.shape == (2, 3) for s in spokes)
            np.testing.assert_allclose(ring[:, 2], origin[2] + vector[2], rtol=1e-6)
            radius = np.hypot(ring[:, 0] - origin[0], ring[:, 1] - origin[1])
            np.testing.assert_allclose(radius, radius[0], rtol=1e-5)
            if mu is not None:
                np.testing.assert_allclose(radius[0], mu * vector[2], rtol=1e-5)
            for s, a in zip(spokes, (0, 4, 8, 12)):
                np.testing.assert_allclose(s, [origin, ring[a]], rtol=1e-6, atol=1e-6)


def test_planned_feet_ghost_without_a_plan_file(trial):
    rrd = trial["rrd"]
    t, pts = rrd["/world/plan/feet"].timed("Points3D:positions")
    assert len(t) == round(DURATION * 200) + 1 and all(len(p) == 4 for p in pts)
    assert "/world/plan/chassis" not in rrd  # no plan JSON: no full-body ghost
    notes = [n for row in rrd["/trial/notes"].column("TextLog:text") for n in row]
    assert any("no plan JSON" in n for n in notes)


def test_metrics_and_cycle_markers(trial):
    rrd = trial["rrd"]
    text = rrd["/trial/metrics"].column("TextDocument:text")[0][0]
    assert "mean_velocity_mm_per_cycle" in text and "0.5" in text
    t, v = rrd["/trial/metrics/slip"].scalars()
    assert v[0, 0] == pytest.approx(0.1) and t[0] == pytest.approx(DURATION)
    t, _ = rrd["/trial/cycles"].timed("TextLog:text")
    np.testing.assert_allclose(t, [0.0, 0.1])
    t, d = rrd["/trial/per_cycle_displacement"].scalars()
    np.testing.assert_allclose(t, [0.1, 0.2])
    np.testing.assert_allclose(d[:, 0], [0.4, 0.6])


def test_blueprint_is_in_the_recording(trial):
    views = blueprint_views(trial["out"] / "trial.rrd")
    by_origin = {v["origin"]: v for v in views}
    assert by_origin["/world"]["class"] == "3D"
    for origin in ("/chassis/height", "/legs/FL/x", "/legs/RR/contact_force", "/actuators/RR_lift/current"):
        assert by_origin[origin]["class"] == "TimeSeries"
    assert by_origin["/trial/metrics"]["class"] == "TextDocument"


def test_full_body_ghost_from_a_plan_json(trial, tmp_path):
    truth = trial["truth"]
    q = truth["Q"][[0, 50, 125, 250 % N_ROWS]]
    plan = {"times_s": [0.0, 0.02, 0.05, 0.1], "q": q.tolist(), "periodic": True, "period_s": 0.1}
    (tmp_path / "gait.plan.json").write_text(json.dumps(plan))
    ctx = TrialContext.for_scenario(None, trial["out"] / "results.parquet")
    record_results(trial["out"] / "results.parquet", tmp_path / "t.rrd", context=ctx,
                   options=VizOptions(pose_rate_hz=50.0, plan_json=tmp_path / "gait.plan.json"))
    rrd = read_recording(tmp_path / "t.rrd")
    t, tr = rrd["/world/plan/chassis"].timed("Transform3D:translation")
    assert len(t) == round(DURATION * 50) + 1
    from hamr_cosim.viz.robot3d import PlanConfigurations

    expected = PlanConfigurations(tmp_path / "gait.plan.json").at(t)[:, :3]
    np.testing.assert_allclose(np.array(tr)[:, 0, :], expected, atol=1e-4)
    # a periodic plan's chassis advances by one period's travel per period
    i02, i12 = int(np.argmin(abs(t - 0.02))), int(np.argmin(abs(t - 0.12)))
    np.testing.assert_allclose(np.array(tr[i12][0]) - np.array(tr[i02][0]),
                               [q[3, 0] - q[0, 0], q[3, 1] - q[0, 1], 0.0], atol=1e-4)
    ghost_colours = rrd["/world/plan/FL_L4/rods"].column("Cylinders3D:colors")[0]
    assert len(ghost_colours) == 2 and all(c & 0xFF == 70 for c in ghost_colours)  # translucent
    assert "/world/plan/feet" not in rrd


def test_pose_rate_is_configurable_and_zero_turns_the_3d_off(trial, tmp_path):
    ctx = TrialContext.for_scenario(None, trial["out"] / "results.parquet")
    record_results(trial["out"] / "results.parquet", tmp_path / "off.rrd", context=ctx, options=VizOptions(pose_rate_hz=0))
    rrd = read_recording(tmp_path / "off.rrd")
    assert not any(e.startswith("/world") for e in rrd)
    assert len(rrd["/chassis/height"].scalars()[0]) == N_ROWS


def test_master_run_records_scenario_metrics_and_blueprint(test_fmus, tmp_path):
    from hamr_cosim.trial import run_scenario

    sc = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=2))
    result = run_scenario(sc, tmp_path / "out")
    assert result.status == "ok"
    rrd = read_recording(tmp_path / "out" / "trial.rrd")
    doc = rrd["/trial/scenario"].column("TextDocument:text")[0][0]
    assert sc.read_text().strip() in doc
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())["metrics"]
    _, v = rrd["/trial/metrics/forward_distance_mm"].scalars()
    assert v[0, 0] == pytest.approx(metrics["forward_distance_mm"]) and v[0, 0] > 0
    t, _ = rrd["/trial/cycles"].timed("TextLog:text")
    np.testing.assert_allclose(t, [0.0, 0.1])
    res = read_results(tmp_path / "out" / "results.parquet")
    _, legx = rrd["/legs/FL/x"].scalars()  # true (mechanics.leg_x) and mocap
    np.testing.assert_allclose(legx[:, 0], res["mechanics.leg_x[1]"])
    np.testing.assert_allclose(legx[:, 1], res["mocap.mocap_leg_x[1]"])
    assert rrd["/legs/FL/x"].column("SeriesLines:names")[0] == ["true", "mocap"]
    # the toy mechanics has no chassis pose: the robot stands, and the recording says why
    notes = [n for row in rrd["/trial/notes"].column("TextLog:text") for n in row]
    assert any("chassis pose" in n for n in notes)
    assert len(rrd["/world/robot/chassis"].timed("Transform3D:translation")[0]) == round(0.2 * 200) + 1
    assert any(v["origin"] == "/world" for v in blueprint_views(tmp_path / "out" / "trial.rrd"))


def test_legs_posed_from_leg_positions_when_deflections_are_not_recorded(trial, tmp_path):
    """The shipped scenarios record leg_x/z (connected to mocap) but not tip_deflection: the 3-D
    legs then come from the inverse leg map and must still put the feet where the model has them."""
    from hamr_cosim.cosim.results import Results

    res = trial["res"]
    keep = {k: v for k, v in res.columns.items() if not k.startswith("mechanics.tip_deflection")}
    ctx = TrialContext.for_scenario(None, trial["out"] / "results.parquet")
    record_results(Results(res.time, keep, res.units), tmp_path / "legs.rrd", context=ctx, options=VizOptions(pose_rate_hz=50))
    rrd = read_recording(tmp_path / "legs.rrd")
    notes = [n for row in rrd["/trial/notes"].column("TextLog:text") for n in row]
    assert any("inverse leg map" in n for n in notes)
    t, tr = rrd["/world/robot/RR_L4"].timed("Transform3D:translation")
    _, qu = rrd["/world/robot/RR_L4"].timed("Transform3D:quaternion")
    rows = np.rint(t / H).astype(int)
    foot_local = RobotKinematics().model.kinematics.foot_point("RR")
    for k in range(len(t)):
        x, y, z, w = np.array(qu[k][0], float)
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(R @ foot_local + np.array(tr[k][0]), trial["truth"]["feet"][rows[k], 3], atol=2e-3)


def test_a_broken_3d_scene_never_loses_the_trial(trial, tmp_path):
    ctx = TrialContext.for_scenario(None, trial["out"] / "results.parquet")
    record_results(trial["out"] / "results.parquet", tmp_path / "broken.rrd", context=ctx,
                   options=VizOptions(sidecar=tmp_path / "missing.toml"))
    rrd = read_recording(tmp_path / "broken.rrd")
    notes = [n for row in rrd["/trial/notes"].column("TextLog:text") for n in row]
    assert any(n.startswith("3-D scene disabled") for n in notes)
    assert len(rrd["/chassis/height"].scalars()[0]) == N_ROWS
    assert not any(e.startswith("/world/robot") for e in rrd)


def test_the_recorders_own_columns_are_those_of_rerun_s_public_api():
    """The recorder builds the Arrow arrays of its most frequent calls itself (viz/recorder.py
    `_Columns`): they must be what `rr.Scalars.columns` and `rr.Transform3D.columns` build."""
    import rerun as rr
    from rerun._send_columns import build_column_args

    from hamr_cosim.viz.recorder import _Columns

    class Stream:
        def to_native(self):
            return None

    sent = []
    out = _Columns(Stream())
    assert out._send is not None, "this Rerun lacks the native call: the recorder falls back to the public API"
    out._send = lambda entity, timelines, components, recording: sent.append((timelines, components))
    rng = np.random.default_rng(3)
    t = np.arange(7) * H
    one, three = rng.normal(size=7), rng.normal(size=(7, 3))
    translation, quaternion = rng.normal(size=(7, 3)), rng.normal(size=(7, 4))
    out.at(t)
    out.scalars("a", one)
    out.scalars("b", three)
    out.transforms("c", translation, quaternion)
    index = [rr.TimeColumn("sim_time", duration=t)]
    expected = [build_column_args(index, rr.Scalars.columns(scalars=one)),
                build_column_args(index, rr.Scalars.columns(scalars=three)),
                build_column_args(index, rr.Transform3D.columns(translation=translation, quaternion=quaternion))]
    for (timelines, components), (want_timelines, want_components) in zip(sent, expected, strict=True):
        assert timelines["sim_time"].equals(want_timelines["sim_time"])
        assert [str(d) for d in components] == [str(d) for d in want_components]
        for got, want in zip(components.values(), want_components.values()):
            assert got.type == want.type and got.equals(want), (got.type, want.type)
