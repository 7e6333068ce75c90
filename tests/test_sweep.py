"""`hamr-cosim sweep` (hamr_cosim.sweep): the expansion of a base scenario, trials on a Dask
cluster, the table, reruns, a worker killed under a trial, Ctrl-C, perturbations, `run --set`.
The trials are the toy loop of cosim_testfmus (2 cycles, ~0.3 s each)."""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pyarrow as pa
import pytest
from cosim_testfmus import test_fmus, toy_loop_toml, write  # noqa: F401 - fixture

from hamr_cosim.trial import run_scenario
from hamr_cosim.scenario import ScenarioError
from hamr_cosim.sweep import expand, read_table, run_sweep, sweep_spec, write_scenario_with
from hamr_cosim.sweep.table import FIXED_COLUMNS

CLI = [str(Path(sys.executable).parent / "hamr-cosim")]
KEYS = ["fmus.controller.parameters.amplitude", "surface.mu"]


def _relative_base(test_fmus, folder: Path, **kw) -> Path:
    """The toy loop with its FMUs beside it, named by relative paths (as the shipped scenarios
    name fmus/build/...)."""
    fmus = folder / "fmus"
    fmus.mkdir(parents=True, exist_ok=True)
    text = toy_loop_toml(test_fmus, **kw)
    for role in ("controller", "circuit", "mechanics", "mocap"):
        shutil.copy(test_fmus[role], fmus / test_fmus[role].name)
        text = text.replace(f'"{test_fmus[role]}"', f'"fmus/{test_fmus[role].name}"')
    return write(folder / "toy.toml", text)


@pytest.fixture(scope="module")
def swept(test_fmus, tmp_path_factory):
    """A 2 x 2 sweep on the default 2-worker LocalCluster."""
    d = tmp_path_factory.mktemp("sweep")
    base = _relative_base(test_fmus, d / "base", cycles=2)
    spec = sweep_spec(base, sets=[f"{KEYS[0]}=80,100", f"{KEYS[1]}=0.3,0.5"])
    t0 = time.monotonic()
    result = run_sweep(spec, d / "out", workers=2)
    return spec, result, d / "out", time.monotonic() - t0


def test_a_2x2_sweep_has_one_row_per_trial_with_the_metrics_of_a_single_run(swept, tmp_path):
    spec, result, out, _ = swept
    assert result.ok and result.ran == 4 and result.skipped == 0
    table = read_table(out)
    rows = table.to_pylist()
    assert [(r[KEYS[0]], r[KEYS[1]]) for r in rows] == [(80, 0.3), (80, 0.5), (100, 0.3), (100, 0.5)]
    trials = {t.hash: t for t in expand(spec)}
    for row in rows:
        assert row["status"] == "ok" and row["message"] == ""
        run_dir = Path(row["run_dir"])
        assert run_dir == out.absolute() / "trials" / row["trial"] and row["trial"] in trials
        # the trial's scenario names its FMUs by absolute paths: it runs from its own folder
        scenario = (run_dir / "scenario.toml").read_text()
        assert f'fmu = "{(out.parent / "base" / "fmus" / "circuit.fmu").resolve()}"' in scenario
        # the same expanded scenario run on its own, in this process: the same metrics, the same rows
        single = run_scenario(run_dir / "scenario.toml", tmp_path / row["trial"])
        doc = json.loads((tmp_path / row["trial"] / "metrics.json").read_text())
        assert single.status == "ok"
        scalars = {f"metric.{k}": v for k, v in doc["metrics"].items() if v is None or isinstance(v, (bool, int, float))}
        assert scalars and {k: row[k] for k in scalars} == scalars
        assert (run_dir / "results.parquet").read_bytes() == (tmp_path / row["trial"] / "results.parquet").read_bytes()
    assert len({r["metric.forward_distance_mm"] for r in rows}) == 4  # the keys reached the FMUs


def test_the_table_keeps_its_schema(swept):
    _, _, out, _ = swept
    table = read_table(out)
    names = table.column_names
    assert names[:4] == list(FIXED_COLUMNS) and names[4:6] == KEYS
    assert all(n.startswith("metric.") for n in names[6:])
    assert table.schema.field("trial").type == pa.string() and table.schema.field(KEYS[0]).type == pa.int64()
    assert table.schema.field(KEYS[1]).type == pa.float64()
    assert table.schema.field("metric.forward_distance_mm").type == pa.float64()
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["set"] == {KEYS[0]: [80, 100], KEYS[1]: [0.3, 0.5]} and meta["zip"] is False
    assert [t["trial"] for t in meta["trials"]] == table.column("trial").to_pylist()
    assert meta["summary"]["ok"] == 4 and meta["summary"]["failed"] == 0
    assert not [p for p in os.listdir(out) if p.endswith(".tmp")]  # replaced atomically, nothing left over


def test_a_rerun_runs_no_trial(swept):
    spec, _, out, first_wall = swept
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("trials/*/metrics.json")}
    t0 = time.monotonic()
    result = run_sweep(spec, out, workers=2)
    assert result.ran == 0 and result.skipped == 4 and result.ok
    assert {p: p.stat().st_mtime_ns for p in out.glob("trials/*/metrics.json")} == stamps
    assert time.monotonic() - t0 < min(first_wall, 3.0)  # no cluster was even started
    assert len(read_table(out)) == 4


@pytest.mark.parametrize("allowed_failures", [None, 0], ids=["retried", "killed-worker"])
def test_a_worker_killed_under_a_trial_does_not_end_the_sweep(test_fmus, tmp_path, allowed_failures):
    """The dask worker process running a trial (its FMU hangs) is killed with SIGKILL.  By default
    the scheduler runs the trial again on a worker (the nanny restarts the dead one), where the hang
    fails it by the step timeout; with allowed-failures = 0 the scheduler gives up on it at once
    (KilledWorker: `retries` are for errors the task raises): a failed row saying the worker died.
    The other trials are ok either way."""
    import dask
    from distributed import LocalCluster

    base = write(tmp_path / "hang.toml", toy_loop_toml(
        test_fmus, cycles=2, name="hang", circuit_lines="parameters = { crash_at = 0.05 }",
        extra="[master]\nstep_timeout_s = 3.0"))
    spec = sweep_spec(base, sets=["fmus.piezo_drive.parameters.crash_mode=0,0,0,4", "surface.mu=0.3,0.4,0.5,0.6"], zip=True)
    trials = expand(spec)
    hang = next(t for t in trials if t.values["fmus.piezo_drive.parameters.crash_mode"] == 4)
    others = [t for t in trials if t is not hang]
    out = tmp_path / "out"
    config = {} if allowed_failures is None else {"distributed.scheduler.allowed-failures": allowed_failures}
    killed: list[int] = []
    done = threading.Event()

    def killer():
        """Kill the process that runs the hanging trial (its pid is in the trial's "running"
        metrics.json), once, when the other trials have finished."""
        metrics = out / "trials" / hang.hash / "metrics.json"
        while not done.is_set():
            time.sleep(0.05)
            try:
                final = all(json.loads((out / "trials" / t.hash / "metrics.json").read_text())["status"] == "ok"
                            for t in others)
                doc = json.loads(metrics.read_text())
            except (OSError, ValueError):
                continue
            pid = doc.get("pid")
            if final and doc["status"] == "running" and os.path.exists(f"/proc/{pid}"):
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                return

    with dask.config.set(config), LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                               dashboard_address=None, silence_logs=50) as cluster:
        thread = threading.Thread(target=killer, daemon=True)
        thread.start()
        try:
            result = run_sweep(spec, out, scheduler=cluster.scheduler_address)
        finally:
            done.set()
            thread.join()
    rows = {r["trial"]: r for r in result.rows}
    assert len(rows) == 4 and len(killed) == 1
    assert all(rows[t.hash]["status"] == "ok" for t in others)
    row = rows[hang.hash]
    assert row["status"] == "failed" and not result.ok
    if allowed_failures is None:
        # the attempt that was killed could not write this: the failure is the retry's own (hung again)
        assert "step_timeout_s" in row["message"] and "piezo_drive" in row["message"]
    else:
        assert "worker process running the trial died" in row["message"]
        assert json.loads((out / "trials" / hang.hash / "metrics.json").read_text())["status"] == "killed"
    assert read_table(out).num_rows == 4


def test_a_bad_set_key_exits_2_naming_it_before_anything_runs(test_fmus, tmp_path):
    base = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=2))
    r = subprocess.run([*CLI, "sweep", str(base), "--out", str(tmp_path / "o"), "--set", "gains.Kp_swign=0,1"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "[gains.Kp_swign]" in r.stderr and "did you mean 'Kp_swing'" in r.stderr
    assert "Traceback" not in r.stderr + r.stdout and not (tmp_path / "o").exists()
    for bad, named in [("fmus.piezo_drv.parameters.C=1", "role 'piezo_drv'"),  # a misspelt role
                       ("fmus.piezo_drive.parameters.Cx=1", "no variable 'Cx'"),  # checked against the FMU
                       ("surface.mu=0.3,-1", "surface.mu = -1"),  # the trial it is in
                       ("duration_cycles.x=1", "not a table")]:
        with pytest.raises(ScenarioError, match=named) as err:
            run_sweep(sweep_spec(base, sets=[bad]), tmp_path / "o")
        assert err.value.key == bad.split("=")[0]
    assert not (tmp_path / "o").exists()


def test_zip_with_unequal_lengths_is_refused(test_fmus, tmp_path):
    base = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=2))
    with pytest.raises(ScenarioError, match=r"differ in length \(surface.mu has 3, gains.Kp_swing has 2\)"):
        sweep_spec(base, sets=["surface.mu=0.3,0.4,0.5", "gains.Kp_swing=0,1"], zip=True)
    sweep = write(tmp_path / "s.toml", 'base = "toy.toml"\nzip = true\n[set]\nsurface.mu = [0.3, 0.4]\n'
                                       '"gains.Kp_swing" = [0]\n')
    with pytest.raises(ScenarioError, match="differ in length"):
        sweep_spec(sweep)
    zipped = expand(sweep_spec(base, sets=["surface.mu=0.3,0.4", "gains.Kp_swing=0,1"], zip=True))
    assert [t.values for t in zipped] == [{"surface.mu": 0.3, "gains.Kp_swing": 0}, {"surface.mu": 0.4, "gains.Kp_swing": 1}]


def test_perturbation_draws_are_reproducible_per_seed_and_per_element(test_fmus, tmp_path):
    base = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=2, extra="[surface]\nmu = 0.5\n"))
    sweep = write(tmp_path / "s.toml", 'base = "toy.toml"\nsamples = 5\nseed = 3\n[perturb]\n'
                                       '"surface.mu" = "±10%"\n"fmus.piezo_drive.parameters.C" = "N(0, 0.05)"\n')
    draws = [t.values for t in expand(sweep_spec(sweep))]
    assert draws == [t.values for t in expand(sweep_spec(sweep))]  # same seed, same values
    assert draws != [t.values for t in expand(sweep_spec(sweep, seed=4))]
    assert len(draws) == 5 and len({d["surface.mu"] for d in draws}) == 5
    assert all(0.45 <= d["surface.mu"] <= 0.55 for d in draws)
    # C is not in the scenario: perturbed around the FMU's start value (1e-8 F)
    assert all(abs(d["fmus.piezo_drive.parameters.C"] / 1e-8 - 1) < 0.3 for d in draws)
    # adding a perturbed key leaves the others' draws alone; a vector is drawn element by element
    vec = write(tmp_path / "v.toml", toy_loop_toml(test_fmus, cycles=2, extra="[surface]\nmu = 0.5\n",
                                                   circuit_lines="parameters = { X = [1.0, 2.0, 3.0] }"))
    spec = sweep_spec(vec, perturb=["surface.mu=±10%", "fmus.piezo_drive.parameters.X=U(-0.2,0.2)"], samples=5, seed=3)
    trials = expand(spec, check_fmus=False)  # X is a scalar in the toy FMU: a vector only in this document
    assert [t.values["surface.mu"] for t in trials] == [d["surface.mu"] for d in draws]
    for t in trials:
        x = t.values["fmus.piezo_drive.parameters.X"]
        assert len(set(xi / nominal for xi, nominal in zip(x, [1.0, 2.0, 3.0]))) == 3
        assert all(0.8 <= xi / nominal <= 1.2 for xi, nominal in zip(x, [1.0, 2.0, 3.0]))
        assert t.document["fmus"]["piezo_drive"]["parameters"]["X"] == x
    with pytest.raises(ScenarioError, match="only numbers"):
        expand(sweep_spec(base, perturb=["name=±10%"], samples=2))
    with pytest.raises(ScenarioError, match="--samples"):
        sweep_spec(base, perturb=["surface.mu=±10%"])


def test_a_parameter_that_surface_or_gains_overrides_is_not_swept_silently(test_fmus, tmp_path):
    base = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=2, extra="[surface]\nmu = 0.5\n"))
    with pytest.raises(ScenarioError, match=r"\[surface\] mu sets this parameter too.*sweep surface.mu instead"):
        expand(sweep_spec(base, sets=["fmus.mechanics.parameters.mu=0.3,0.4"]))


def test_run_set_overrides_one_trial_through_the_same_expansion(test_fmus, tmp_path):
    base = _relative_base(test_fmus, tmp_path / "base", cycles=2)
    r = subprocess.run([*CLI, "run", str(base), "--out", str(tmp_path / "o"), "--quiet", "--set", "surface.mu=0.3",
                        "--set", "fmus.controller.parameters.amplitude=90"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert doc["status"] == "ok" and doc["file"] == str(tmp_path / "o" / "scenario.toml")
    # the same trial as the sweep's expansion of the same key values
    trial = expand(sweep_spec(base, sets=["surface.mu=0.3", "fmus.controller.parameters.amplitude=90"]))[0]
    assert (tmp_path / "o" / "scenario.toml").read_text() == trial.toml()
    r = subprocess.run([*CLI, "run", str(base), "--out", str(tmp_path / "p"), "--set", "surface.mu=0.3,0.4"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "`run` runs one trial" in r.stderr and not (tmp_path / "p").exists()
    assert "[gains]\nKp_swing = 2\n" in write_scenario_with(base, ["gains.Kp_swing=2"], tmp_path / "q").read_text()


def test_ctrl_c_stops_the_sweep_keeps_the_table_and_exits_130(test_fmus, tmp_path):
    base = write(tmp_path / "long.toml", toy_loop_toml(test_fmus, cycles=3000, name="long"))
    out = tmp_path / "o"
    # SIGINT's default disposition, as in a terminal; the whole process group gets it, as from a terminal
    proc = subprocess.Popen([*CLI, "sweep", str(base), "--out", str(out), "--set", "surface.mu=0.3,0.4,0.5", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:  # until two trials run
        docs = [json.loads(p.read_text()) for p in out.glob("trials/*/metrics.json") if p.stat().st_size]
        if sum(d.get("status") == "running" for d in docs) == 2:
            break
        time.sleep(0.1)
    time.sleep(0.5)
    t0 = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert time.monotonic() - t0 < 15
    assert "Traceback" not in stdout + stderr and "interrupted (SIGINT)" in stderr and "sweep interrupted" in stderr
    assert read_table(out).num_rows == 0  # none finished: the table is there, empty
    statuses = sorted(json.loads(p.read_text())["status"] for p in out.glob("trials/*/metrics.json"))
    assert statuses == ["interrupted", "interrupted"]  # stopped cleanly, rows kept: run again by the next sweep
    assert json.loads((out / "sweep.json").read_text())["summary"]["stopped_by"] == "Interrupted"


def test_atomic_writes_leave_the_old_file_or_the_new_one(tmp_path):
    from hamr_cosim.atomic import replacing, write_atomic

    target = write_atomic(tmp_path / "a.json", "old")
    with pytest.raises(RuntimeError):
        with replacing(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("the writer died")
    assert target.read_text() == "old" and os.listdir(tmp_path) == ["a.json"]
    write_atomic(target, "new")
    assert target.read_text() == "new" and os.listdir(tmp_path) == ["a.json"]


@pytest.mark.parametrize("key, path", [
    ('fmus.mechanics.parameters."start_q[1]"', ("fmus", "mechanics", "parameters", "start_q[1]")),
    ("fmus.mechanics.parameters.'start_q[1]'", ("fmus", "mechanics", "parameters", "start_q[1]")),
    ("fmus.mechanics.parameters.start_q[1]", ("fmus", "mechanics", "parameters", "start_q[1]")),
    ('"gains".Kp_swing', ("gains", "Kp_swing")),
    ('fmus."piezo_drive".parameters.body.mass', ("fmus", "piezo_drive", "parameters", "body.mass")),
    ('connections[2]."delay"', ("connections", 2, "delay")),
])
def test_a_key_segment_may_be_quoted_as_in_toml(key, path):
    from hamr_cosim.sweep.keys import parse_assignment, parse_key

    assert parse_key(key) == path
    assert parse_assignment(f"{key}=1,2") == (key, [1, 2])


@pytest.mark.parametrize("key, words", [('fmus.mechanics.parameters."start_q[1]', "unclosed quote"),
                                         ('"gains"x.Kp_swing', "not a quoted key"), ("gains..Kp_swing", "not a key")])
def test_a_malformed_quoted_key_is_refused_naming_it(key, words):
    from hamr_cosim.sweep.keys import parse_key

    with pytest.raises(ScenarioError, match=words):
        parse_key(key)


def test_run_set_with_a_quoted_variable_key_writes_what_the_unquoted_one_writes(built_fmus, tmp_path):
    base = Path(__file__).resolve().parents[1] / "scenarios" / "trot_10hz_cardstock_heuristic.toml"
    quoted = write_scenario_with(base, ['fmus.mechanics.parameters."start_q[1]"=0.5'], tmp_path / "q").read_text()
    bare = write_scenario_with(base, ["fmus.mechanics.parameters.start_q[1]=0.5"], tmp_path / "b").read_text()
    settings = lambda text: [ln for ln in text.splitlines() if not ln.startswith("#")]  # noqa: E731 - not the header
    assert settings(quoted) == settings(bare) and '"start_q[1]" = 0.5' in quoted
