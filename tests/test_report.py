"""`hamr-cosim report`: a report rendered from short real trials (the 10 Hz card-stock gait and its
heuristic baseline, the jump), a toy-loop run and hand-made sweep tables; its figures are real
PNGs, every image it references exists, the Fig. 7a chart's paper values are the parameter
sheet's, and bad input exits 2 naming the path."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from cosim_testfmus import test_fmus, toy_loop_toml, write  # noqa: F401 - fixture

from hamr_cosim.paths import SCENARIO_DIR, work_root
from hamr_cosim.report import ReportError, read_sweep, write_report

CLI = [str(Path(sys.executable).parent / "hamr-cosim")]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _short(tmp: Path, scenario: str, duration: str) -> Path:
    """A copy of a shipped scenario with a shorter duration (its name, and so its committed plan, kept)."""
    return write(tmp / f"{scenario}.toml", f'extends = "{(SCENARIO_DIR / f"{scenario}.toml").as_posix()}"\n{duration}\n')


def _sweep(path: Path, rows: list[dict], metadata: dict | None = None) -> Path:
    table = pa.Table.from_pylist(rows)
    if metadata:
        table = table.replace_schema_metadata(metadata)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)
    return path


@pytest.fixture(scope="module")
def inputs(built_fmus, test_fmus, tmp_path_factory):
    from hamr_cosim.trial import run_scenario

    tmp = tmp_path_factory.mktemp("report")
    runs = {}
    for name, duration in (("gait-10hz-cardstock", "duration_cycles = 3"), ("heuristic-10hz-cardstock", "duration_cycles = 3"),
                           ("jump-cardstock", "duration_s = 0.15")):
        result = run_scenario(_short(tmp, name, duration), tmp / "runs" / name)
        assert result.status == "ok", result.failure
        runs[name] = tmp / "runs" / name
    toy = write(tmp / "toy.toml", toy_loop_toml(test_fmus, cycles=3, extra='[output]\nrecord = ["mechanics.com_x", '
                                                                        '"mechanics.foot_x", "mechanics.com_z", "piezo_drive.i_shunt"]'))
    assert run_scenario(toy, tmp / "runs" / "toy").status == "ok"
    runs["toy"] = tmp / "runs" / "toy"
    rng = np.random.default_rng(13)
    rows = []
    for kp in (2.0, 4.0, 6.0):  # a gain swept, the friction perturbed: 4 samples per gain, one trial failed
        for mu in rng.uniform(0.4, 0.6, 4):
            i = len(rows)
            failed = i == 5
            rows.append({"trial": i, "run_dir": f"runs/sweep/{i:03d}", "status": "failed" if failed else "ok",
                         "message": "FMU 'mechanics' failed at t = 0.1 s" if failed else "",
                         "gains.Kp_swing": kp, "surface.mu": float(mu),
                         "metric.mean_velocity_mm_per_cycle": None if failed else 8 + 0.3 * kp + rng.normal(0, 0.3),
                         "metric.slip": None if failed else 0.1 + rng.normal(0, 0.02)})
    sweeps = {"robust": _sweep(tmp / "robust" / "sweep.parquet", rows)}
    grid = [{"trial": i, "run_dir": f"runs/grid/{i}", "status": "ok", "message": "", "gains.Kp_lift": a,
             "gains.Kd_lift": b, "metric.mean_velocity_mm_per_cycle": 5 + a - 10 * b, "metric.slip": 0.05 * a}
            for i, (a, b) in enumerate((a, b) for a in (2.0, 4.0, 6.0) for b in (0.01, 0.02))]
    sweeps["grid"] = _sweep(tmp / "grid.parquet", grid)
    return tmp, runs, sweeps


@pytest.fixture(scope="module")
def rendered(inputs):
    tmp, runs, sweeps = inputs
    out = tmp / "out"
    args = [*map(str, runs.values()), str(sweeps["robust"].parent), str(sweeps["grid"]), "--out", str(out)]
    done = subprocess.run([*CLI, "report", *args], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return out, json.loads((out / "report.json").read_text())


def test_every_figure_is_a_png_and_every_image_the_report_shows_exists(rendered):
    from matplotlib.image import imread

    out, doc = rendered
    files = [f["file"] for f in doc["figures"]]
    expected = {"fig7a_velocity.png", "legs_gait-10hz-cardstock.png", "legs_heuristic-10hz-cardstock.png",
                "jump_jump-cardstock.png", "trials_slip_yaw_power.png", "sweep_robust_metrics.png",
                "sweep_robust_robustness.png", "sweep_grid_metrics.png"}
    assert expected <= set(files), files
    assert "sweep_grid_robustness.png" not in files  # a grid without repeated samples has no spreads
    for name in files:
        path = out / name
        data = path.read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 8_000, (name, len(data))
        image = imread(path)
        assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 300 and image.std() > 0.01, name
    text = (out / "report.md").read_text()
    shown = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert sorted(shown) == sorted(files)
    assert all((out / s).is_file() for s in shown)
    assert {p.name for p in out.glob("*.png")} == set(files)  # nothing stale, nothing unreferenced
    for n, f in enumerate(doc["figures"], 1):  # each figure captioned, saying where its numbers come from
        assert f"**Figure {n}.**" in text and len(f["caption"]) > 80
    for source in ("metrics.json", "results.parquet", "plan.plan.json", "hamr_parameters.md", "Fig. 7a", "Fig. 9"):
        assert source in text, source
    # a metrics table per input: every run a row, every sweep a table with its failed trial
    for run in ("gait-10hz-cardstock", "heuristic-10hz-cardstock", "jump-cardstock", "toy"):
        assert re.search(rf"^\| {run} \|", text, re.M), run
    assert "## Sweep robust" in text and "## Sweep grid" in text and "**failed**: FMU 'mechanics'" in text


def _parameter_sheet() -> Path | None:
    for base in (os.environ.get("HAMR_REFERENCE_DIR"), work_root().parent / "shared" / "reference", "/work/shared/reference"):
        if base and (Path(base) / "hamr_parameters.md").is_file():
            return Path(base) / "hamr_parameters.md"
    return None


def test_the_velocity_chart_draws_the_parameter_sheets_paper_figures(rendered):
    sheet = _parameter_sheet()
    if sheet is None:
        pytest.skip("shared/reference/hamr_parameters.md is not on this machine (set HAMR_REFERENCE_DIR)")
    rows = {}
    for line in sheet.read_text().splitlines():  # §10 "Results to reproduce": | 2 Hz closed loop | 9.77 mm/cycle ... |
        m = re.match(r"\| (\d+) Hz closed loop \| (.*?) \|", line)
        if m:
            rows[m.group(1)] = m.group(2)
    assert set(rows) == {"2", "10", "30"}
    mean = {f: float(re.match(r"([\d.]+) mm/cycle", text).group(1)) for f, text in rows.items()}
    manual = {f: float(m.group(1)) for f, text in rows.items() if (m := re.search(r"manually tuned gaits ([\d.]+)", text))}
    card = {f"{f} Hz cardstock": float(m.group(1)) for f, text in rows.items()
            if (m := re.search(r"card-stock \*\*([\d.]+) mm/cycle", text))}
    assert mean == {"2": 9.77, "10": 8.98, "30": 4.24} and manual == {"2": 7.71} and card == {"10 Hz cardstock": 10.87}

    _, doc = rendered
    fig7a = next(f["data"] for f in doc["figures"] if f["file"] == "fig7a_velocity.png")
    assert fig7a["paper"] == {"frequency_mean": mean, "manual_mean": manual, "per_surface": card}
    drawn = fig7a["plotted_paper"]  # the inputs are 10 Hz card-stock runs: that group's paper figures are drawn
    assert drawn == {"per_surface": card, "frequency_mean": {"10 Hz": mean["10"]}, "manual_mean": {}}
    series = fig7a["series"]
    assert fig7a["conditions"] == ["10 Hz cardstock"]
    assert series["plan"]["10 Hz cardstock"] == pytest.approx(12.0, abs=0.05)  # the committed plan's advance
    assert 3 < series["closed_loop"]["10 Hz cardstock"] < 14 and 3 < series["heuristic"]["10 Hz cardstock"] < 14


def test_the_leg_and_jump_figures_draw_the_recorded_signals(rendered):
    _, doc = rendered
    legs = next(f["data"] for f in doc["figures"] if f["file"] == "legs_gait-10hz-cardstock.png")
    assert legs["cycle_index"] == 2 and legs["window_s"] == pytest.approx([0.2, 0.3])  # after the 2 ramp cycles
    assert legs["signals"] == {"planned_x": "controller.leg_des_x", "true_x": "mechanics.leg_x", "estimated_x": "encoder.leg_est_x",
                               "mocap_x": "mocap.mocap_leg_x", "planned_z": "controller.leg_des_z", "true_z": "mechanics.leg_z",
                               "estimated_z": "encoder.leg_est_z", "mocap_z": "mocap.mocap_leg_z"}
    jump = next(f["data"] for f in doc["figures"] if f["file"] == "jump_jump-cardstock.png")
    assert jump["planned_apex_mm"] == pytest.approx(24.0, abs=0.01)
    assert jump["standing_mm"] == pytest.approx(11.68, abs=0.01)
    assert jump["paper_apex_mm"] == pytest.approx(jump["standing_mm"] + 9.96)
    assert 15 < jump["closed_loop_apex_mm"] < 26
    trials = next(f["data"] for f in doc["figures"] if f["file"] == "trials_slip_yaw_power.png")["trials"]
    assert set(trials) == {"gait-10hz-cardstock", "heuristic-10hz-cardstock", "jump-cardstock", "toy"}
    assert trials["gait-10hz-cardstock"]["average_input_power_mW"] > 0 and trials["toy"]["slip"] is not None


def test_sweeps_find_their_perturbed_samples_and_draw_lines_heat_maps_and_boxes(inputs, rendered):
    _, _, sweeps = inputs
    robust, grid = read_sweep(sweeps["robust"]), read_sweep(sweeps["grid"])
    assert robust.perturbed == ["surface.mu"] and robust.design == ["gains.Kp_swing"] and robust.has_samples
    assert grid.perturbed == [] and not grid.has_samples
    _, doc = rendered
    data = {f["file"]: f["data"] for f in doc["figures"]}
    assert data["sweep_robust_metrics.png"]["kind"] == "line" and data["sweep_grid_metrics.png"]["kind"] == "heat map"
    assert data["sweep_robust_metrics.png"]["rows_failed"] == 1
    boxes = data["sweep_robust_robustness.png"]["metrics"]["mean_velocity_mm_per_cycle"]
    assert [b["n"] for b in boxes] == [4, 3, 4]  # the failed trial left out of its design point
    heat = data["sweep_grid_metrics.png"]["metrics"]["mean_velocity_mm_per_cycle"]
    assert heat["mean"][2][0] == pytest.approx(5 + 6.0 - 0.1)  # Kp_lift 6, Kd_lift 0.01

    # named seeds, and keys marked in the table's metadata, are perturbations too
    rows = [{"trial": i, "run_dir": "r", "status": "ok", "message": "", "gains.Kp_swing": float(i % 2),
             "fmus.mocap.parameters.noise_seed": i, "surface.mu": 0.5, "metric.v": float(i)} for i in range(6)]
    seeded = read_sweep(_sweep(inputs[0] / "seeded.parquet", rows))
    assert seeded.perturbed == ["fmus.mocap.parameters.noise_seed"] and seeded.design == ["gains.Kp_swing", "surface.mu"]
    marked = read_sweep(_sweep(inputs[0] / "marked.parquet", rows, {b"hamr_cosim.perturbed": b'["surface.mu"]'}))
    assert marked.perturbed == ["fmus.mocap.parameters.noise_seed", "surface.mu"]


def test_bad_input_exits_2_with_one_message_naming_the_path(inputs, tmp_path):
    _, runs, _ = inputs
    empty = tmp_path / "not-a-run"
    empty.mkdir()
    corrupt = tmp_path / "broken" / "sweep.parquet"
    corrupt.parent.mkdir()
    corrupt.write_bytes(b"PAR1 this is not a parquet file")
    no_columns = _sweep(tmp_path / "odd.parquet", [{"a": 1.0, "metric.v": 2.0}])
    orphan = tmp_path / "orphan"
    orphan.mkdir()
    doc = json.loads((runs["toy"] / "metrics.json").read_text())
    (orphan / "metrics.json").write_text(json.dumps({**doc, "file": str(tmp_path / "gone.toml")}))
    garbled = tmp_path / "garbled"
    garbled.mkdir()
    (garbled / "metrics.json").write_text("{not json")
    cases = [(empty, "no metrics.json"), (corrupt.parent, "not a readable Parquet"), (orphan, "gone.toml")]
    more = [(corrupt, "not a readable Parquet"), (no_columns, "no column trial"), (garbled, "cannot be read as JSON"),
            (tmp_path / "missing", "does not exist")]
    for path, what in more:  # the library's error, which the command prints (as for the cases below)
        with pytest.raises(ReportError, match=re.escape(what)) as err:
            write_report([runs["toy"], path], tmp_path / "out")
        assert err.value.path in (path, path / "metrics.json") and str(path) in str(err.value)
    for path, what in cases:
        done = subprocess.run([*CLI, "report", str(runs["toy"]), str(path), "--out", str(tmp_path / "out")],
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 2, (path, done.stdout, done.stderr)
        err = done.stderr.strip()
        assert len(err.splitlines()) == 1 and str(path) in err and what in err and "Traceback" not in err, err
    assert not (tmp_path / "out").exists()  # every input is read before anything is written
    done = subprocess.run([*CLI, "report", "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "--paper" in done.stderr
