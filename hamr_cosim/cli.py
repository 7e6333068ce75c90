"""`hamr-cosim` command line: a thin layer over the library (every command is one library call)."""

from __future__ import annotations

import json
import signal
from contextlib import contextmanager
from pathlib import Path

import typer

from hamr_cosim.model.description import DEFAULT_SIDECAR, DescriptionError

# rich_markup_mode=None: help texts are plain text, so "[surface]" and "[plan]" (TOML tables) show
app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="HAMR-VI co-simulation toolchain.")


def _version(value: bool) -> None:
    if value:
        from hamr_cosim import __version__

        typer.echo(f"hamr-cosim {__version__}")
        raise typer.Exit()


@app.callback()
def _main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")) -> None:
    """HAMR-VI co-simulation toolchain."""


model_app = typer.Typer(no_args_is_help=True, help="The symbolic HAMR-VI model.")
app.add_typer(model_app, name="model")


@contextmanager
def _scenario_errors_exit_2():
    """A bad scenario is the user's to fix: its one message, exit code 2, no traceback."""
    from hamr_cosim.scenario.errors import ScenarioError

    try:
        yield
    except ScenarioError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None


@model_app.command("info")
def model_info_command(
    as_json: bool = typer.Option(False, "--json", help="Print machine-readable JSON."),
    sidecar: Path = typer.Option(DEFAULT_SIDECAR, help="Robot sidecar TOML (names its URDF)."),
) -> None:
    """Dimensions, mass, standing COM height, constraint rank and stride, computed from the model."""
    from hamr_cosim.model import load_model
    from hamr_cosim.model.summary import model_info

    try:
        info = model_info(load_model(sidecar))
    except DescriptionError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    if as_json:
        typer.echo(json.dumps(info, indent=2))
        return
    typer.echo("HAMR-VI model")
    _echo_table(info)


def _echo_table(table: dict, indent: int = 2) -> None:
    """One `key value` line each, numbers to 4 significant digits; a nested table as its key and
    its own lines, indented."""
    for key, value in table.items():
        if isinstance(value, dict):
            typer.echo(f"{'':{indent}s}{key}")
            _echo_table(value, indent + 2)
            continue
        if isinstance(value, float):
            value = f"{value:.4g}"
        typer.echo(f"{'':{indent}s}{key:{30 - indent}s} {value}")


@app.command("build-fmus")
def build_fmus_command(
    out: Path = typer.Option(None, "--out", help="Output folder (default: fmus/build, ignored by git)."),
    only: list[str] = typer.Option(None, "--only", help="Build only these FMUs (repeatable)."),
    force: bool = typer.Option(False, "--force", help="Rebuild even the FMUs that are up to date (same GUID)."),
    fmi: str = typer.Option("2", "--fmi", help="FMI version: 2 (into the output folder), 3 (into its fmi3/ subfolder) or both."),
    interface: str = typer.Option("cs", "--interface", help="cs (Co-Simulation), me (Model Exchange, the circuits: "
                                                            "into a me/ subfolder) or both."),
) -> None:
    """Generate and compile the FMUs (FMI 2.0, 3.0 or both; Co-Simulation, Model Exchange or both) from the
    model definitions (an FMU whose GUID, a hash of everything it is made from, is unchanged is kept unless --force)."""
    from hamr_cosim.fmu.build import DEFAULT_BUILD_DIR, FmuBuildError, build_fmus, fmi_versions, interfaces

    try:
        built = [(version, kind, build_fmus(out or DEFAULT_BUILD_DIR, names=only or None, fmi=version, interface=kind,
                                            force=force))
                 for kind in interfaces(interface) for version in fmi_versions(fmi)]
    except FmuBuildError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    for version, kind, paths in built:
        for name, path in paths.items():
            typer.echo(f"{name:18s} FMI {version}.0 {kind.upper()}  {path}")


def run_app() -> int:
    """The command line (entered through `hamr_cosim.entry`, which has made the signals stop
    requests): a stop request ends a command with 128 + the signal's number and one line, an
    unexpected error with one line and exit code 1 (HAMR_COSIM_DEBUG=1: the traceback)."""
    import os

    from hamr_cosim import stop

    try:
        stop.check()  # a Ctrl-C during the start-up's imports
        with stop.raising():  # commands that never look at the flag stop at once; `run` looks
            app()
    except stop.Interrupted as err:
        typer.echo(f"interrupted ({err.name})", err=True)
        return err.exit_code
    except Exception as err:  # noqa: BLE001 - no traceback reaches a user
        if os.environ.get("HAMR_COSIM_DEBUG"):
            raise
        typer.echo(f"internal error: {type(err).__name__}: {err}\n(a bug in hamr-cosim: please report it with "
                   "the command; HAMR_COSIM_DEBUG=1 shows the traceback)", err=True)
        return 1
    return 0


def main() -> None:  # pragma: no cover - console entry without the early signal set-up
    raise SystemExit(run_app())


# -- co-simulation: `validate` and `run` (thin wrappers over hamr_cosim.cosim) -----------------


@app.command("validate")
def validate_command(
    scenario: Path = typer.Argument(..., help="Scenario TOML file, or an SSP archive (.ssp)."),
    out: Path = typer.Option(None, "--out", help="Its run folder (default runs/<scenario name>): a run left "
                                                 "\"running\" there by a killed process is marked \"killed\"."),
) -> None:
    """Check a scenario (schema, files, FMU ports, units, loops) without running it."""
    from hamr_cosim.cosim import validate_scenario
    from hamr_cosim.cosim.master import settle_run_folder

    with _scenario_errors_exit_2():
        system = validate_scenario(scenario)
    sc = system.scenario
    typer.echo(f"{scenario}: ok — {len(system.roles)} FMUs, {len(system.links)} connected signals, "
               f"{sc.duration:g} s in {sc.n_steps} steps of {sc.spec.master.step:g} s")
    for note in system.notes:
        typer.echo(f"note: {note}")
    killed = settle_run_folder(sc, out)
    if killed is not None:
        t = killed.get("sim_time_s")
        typer.echo(f"note: the run in {out or 'runs/' + sc.spec.name} was killed"
                   + (f" at t = {t:.4g} s" if t is not None else "") + f"; its results keep {killed['rows']} rows "
                   "(metrics.json now says \"killed\")")


@app.command("export-ssp")
def export_ssp_command(
    scenario: Path = typer.Argument(..., help="Scenario TOML file."),
    out: Path = typer.Option(..., "--out", help="The SSP archive to write (NAME.ssp)."),
) -> None:
    """Export a scenario as an SSP 1.0 archive (its FMUs, SystemStructure.ssd, the parameter values as
    an SSV, the whole scenario as a hamr-cosim annotation) for OMSimulator and other SSP tools;
    `hamr-cosim run NAME.ssp` runs it again."""
    from hamr_cosim.ssp import export_ssp

    with _scenario_errors_exit_2():
        written = export_ssp(scenario, out)
    typer.echo(f"{scenario} -> {written}")


@app.command("run")
def run_command(
    scenario: Path = typer.Argument(..., help="Scenario TOML file, or an SSP archive (.ssp)."),
    out: Path = typer.Option(None, "--out", help="Run folder (default runs/<scenario name>)."),
    headless: bool = typer.Option(True, "--headless/--live", help="Write trial.rrd only, or also stream to a Rerun viewer."),
    connect: str = typer.Option(None, "--connect", metavar="URL",
                                help="Stream to the viewer at this gRPC URL (e.g. rerun+http://127.0.0.1:9876/proxy) instead of spawning one (implies --live)."),
    bind: str = typer.Option(None, "--bind", metavar="ADDR",
                             help="IP address the spawned viewer's gRPC server listens on (default 127.0.0.1: this machine only; "
                                  "0.0.0.0: every interface, with a warning: no authentication). Implies --live."),
    port: int = typer.Option(None, "--port", min=1, max=65535, help="Port of the spawned viewer's gRPC server (default 9876). Implies --live."),
    pose_hz: float = typer.Option(None, "--pose-hz", help="3-D frames per simulated second in trial.rrd (default 200; 0: no 3-D)."),
    plan_ghost: Path = typer.Option(None, "--plan-ghost", help="NAME.plan.json whose q is drawn as the planned-pose ghost "
                                    "(default: the one beside the scenario's plan CSV, if any)."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
    sets: list[str] = typer.Option(None, "--set", metavar="KEY=VALUE",
                                   help="Override a scenario key by its dotted path with a TOML value (gains.Kp_swing=5, "
                                        "surface.mu=0.29; repeatable); the scenario that runs is written to the run folder "
                                        "as scenario.toml."),
) -> None:
    """Run a scenario: metrics.json, results.parquet and trial.rrd in the run folder. Ctrl-C stops
    cleanly and keeps what was recorded, as do SIGTERM and SIGHUP. Exit code 0 ok, 1 the run failed, 2 bad
    scenario, 130 / 143 / 129 interrupted by SIGINT / SIGTERM / SIGHUP."""
    from hamr_cosim import stop

    with stop.stop_signals():  # the run (and its imports) look at the stop flag: no Ctrl-C lost in an import
        stop.check()
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        from hamr_cosim.trial import run_scenario

        # The bar starts with the first simulated step, so a bad scenario prints only its error.
        bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[sim]}"),
                       TimeElapsedColumn(), disable=quiet)
        task = bar.add_task(scenario.stem, total=1.0, sim="")
        if sets:
            from hamr_cosim.sweep import write_scenario_with

            with _scenario_errors_exit_2():  # checked like the scenario itself, before anything runs
                scenario = write_scenario_with(scenario, sets, out)

        def progress(t: float, duration: float) -> None:
            if not bar.live.is_started:
                bar.start()
            bar.update(task, completed=t / duration, sim=f"t = {t:.3f} / {duration:g} s")

        from hamr_cosim.viz.recorder import VizOptions

        viz = VizOptions()
        if pose_hz is not None:
            viz.pose_rate_hz = pose_hz
        if plan_ghost is not None:
            viz.plan_json = plan_ghost.resolve()
        try:
            if connect and (bind is not None or port is not None):
                typer.echo("error: --bind and --port are for the viewer hamr-cosim starts; --connect streams to one "
                           "already running (its address is its own)", err=True)
                raise typer.Exit(2)
            if connect:
                live = connect
            elif not headless or bind is not None or port is not None:
                live = _live_viewer(scenario, bind, port)
            else:
                live = False
            with _scenario_errors_exit_2():
                result = run_scenario(scenario, out, live=live, viz=viz, progress=progress)
        finally:
            bar.stop()
    m = result.metrics
    summary = {k: m[k] for k in ("mean_velocity_mm_per_cycle", "slip", "drive_energy_J") if k in m}
    typer.echo(f"{result.status}: {result.sim_time:.4g} s simulated in {result.wall_time:.3g} s -> {result.out_dir}")
    for note in result.notes:
        typer.echo(f"note: {note}")
    if summary:
        typer.echo("  " + ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in summary.items()))
    if result.status == "failed":
        f = result.failure
        when = f" at t = {f['time']:.6g} s" if f.get("time") is not None else ""
        if f.get("fmu"):
            typer.echo(f"error: FMU '{f['fmu']}' ({f.get('fmu_file')}) failed{when}: {f['message']}", err=True)
        else:
            typer.echo(f"error: the run failed{when}: {f['message']}", err=True)
        raise typer.Exit(1)
    if result.status == "interrupted":
        f = result.failure or {}
        typer.echo(f"interrupted ({f.get('signal', 'SIGINT')}) at t = {result.sim_time:.4g} s; results kept in "
                   f"{result.out_dir}", err=True)
        raise typer.Exit(128 + signal.Signals[f.get("signal", "SIGINT")].value)


def _bind_or_exit_2(bind: str | None, ports: dict[str, int | None]) -> str:
    """The viewer's bind address (default loopback); the warning for one other machines reach."""
    from hamr_cosim.viz.viewer import ViewError, bind_address, bind_warning

    try:
        addr = bind_address(bind)
    except ViewError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    warning = bind_warning(addr, ports)
    if warning:
        typer.echo(warning, err=True)
    return addr


def _live_viewer(scenario: Path, bind: str | None, port: int | None) -> str | bool:
    """`run --live`: spawn the viewer (servers bound to `bind`, default loopback) and return the
    URL the recording streams to; False (the trial is recorded to trial.rrd only) if none starts."""
    from hamr_cosim.cosim import validate_scenario
    from hamr_cosim.viz.viewer import GRPC_PORT, ViewError, spawn_viewer

    addr = _bind_or_exit_2(bind, {"gRPC server": port or GRPC_PORT})
    with _scenario_errors_exit_2():  # a bad scenario starts no viewer
        validate_scenario(scenario)
    try:
        viewer = spawn_viewer(addr, port)
    except (ViewError, OSError) as err:
        typer.echo(f"note: no live viewer: {err}; the trial is recorded to trial.rrd only", err=True)
        return False
    typer.echo(viewer.note())
    return viewer.url


@app.command("compare")
def compare_command(
    a: Path = typer.Argument(..., help="First run folder (or its metrics.json)."),
    b: Path = typer.Argument(..., help="Second run folder."),
    as_json: bool = typer.Option(False, "--json", help="Print machine-readable JSON."),
) -> None:
    """Metrics of two trials side by side, with the difference b - a."""
    from hamr_cosim.cosim.compare import compare_runs

    try:
        result = compare_runs(a, b)
    except (OSError, ValueError) as err:
        typer.echo(f"error: cannot read the runs' metrics.json: {err}", err=True)
        raise typer.Exit(2) from None
    if as_json:
        typer.echo(json.dumps(result, indent=2))
        return
    typer.echo(f"a: {result['a']['scenario']} ({result['a']['status']})   b: {result['b']['scenario']} ({result['b']['status']})")
    for k, row in result["metrics"].items():
        typer.echo(f"  {k:34s} {row['a']:12.5g} {row['b']:12.5g} {row['difference']:+12.4g}")


@app.command("export-csv")
def export_csv_command(
    run: Path = typer.Argument(..., help="A run folder (its one results .parquet) or a results .parquet file."),
    out: Path = typer.Option(None, "--out", help="CSV file to write (default: beside the results, .csv)."),
) -> None:
    """The results of a trial as CSV (time, then every recorded column in the FMU's unit, at the
    precision stored), the units in CSV_NAME.columns.json. Reads a killed run's parts too."""
    from hamr_cosim.cosim.results import export_csv, parts_folder

    results = run
    if run.is_dir():
        found = sorted({p if p.suffix == ".parquet" else p.with_name(p.name.removesuffix(".parts"))
                        for p in [*run.glob("*.parquet"), *run.glob("*.parquet.parts")]})
        if len(found) != 1:
            what = "no results file" if not found else f"{len(found)} results files ({', '.join(p.name for p in found)})"
            typer.echo(f"error: {run} holds {what}; name the .parquet file", err=True)
            raise typer.Exit(2)
        results = found[0]
    elif not (run.is_file() or parts_folder(run).is_dir()):
        typer.echo(f"error: {run}: no such run folder or results file", err=True)
        raise typer.Exit(2)
    try:
        target = export_csv(results, out)
    except (OSError, ValueError) as err:
        typer.echo(f"error: {results} could not be exported: {err}", err=True)
        raise typer.Exit(1) from None
    typer.echo(f"{target} ({target.stat().st_size / 1e6:.1f} MB)")


# ----- planner: thin wrappers over hamr_cosim.planner -----
@app.command("plan")
def plan_command(
    scenario: Path = typer.Argument(..., help="Scenario TOML with [surface] and [plan] (e.g. scenarios/gait-10hz-cardstock.toml)."),
    out: Path = typer.Option(None, "--out", help="Write NAME.plan.json and NAME.plan.csv here (default: the plan cache build/plans/)."),
    no_cache: bool = typer.Option(False, "--no-cache", help="Re-plan even if a plan with the same content hash is cached."),
    verbose: bool = typer.Option(False, "--verbose", help="Print IPOPT's iterations."),
) -> None:
    """Plan a gait or the jump with the variational contact-implicit optimiser (cached by content
    hash). The scenario is checked as `validate` checks it (exit code 2 for a bad one)."""
    from hamr_cosim.cosim import validate_scenario
    from hamr_cosim.planner import plan_scenario
    from hamr_cosim.planner.nlp import PlannerError

    with _scenario_errors_exit_2():
        problem = validate_scenario(scenario).scenario.planning_problem()
    try:
        plan, path = plan_scenario(problem, out=out, use_cache=not no_cache, verbose=verbose)
    except (PlannerError, RuntimeError) as err:  # the solver's own errors: one message, no traceback
        typer.echo(f"error: planning {scenario} failed: {str(err).strip().splitlines()[-1]}", err=True)
        raise typer.Exit(1) from None
    s = plan.solver
    typer.echo(f"{plan.name}: {s['status']} after {s['iterations']} iterations, {s['solve_time_s']:.1f} s "
               f"({s['n_variables']} variables, {s['n_constraints']} constraints)")
    if isinstance(s.get("initial_guess"), dict):  # [plan] warm_start
        typer.echo(f"  started from plan {s['initial_guess']['plan']} (objective {s['initial_guess']['objective']:.9g}); "
                   f"objective {s['objective']:.9g}")
    for key, value in {**plan.metrics, **plan.residuals}.items():
        if isinstance(value, float):
            typer.echo(f"  {key:28s} {value:.4g}")
    typer.echo(f"  plan: {path} (+ .plan.csv)")
    if not s["success"]:
        raise typer.Exit(1)


@app.command("tune")
def tune_command(
    scenario: Path = typer.Argument(None, help="Scenario TOML whose gait frequency ([plan] frequency_hz) and surface "
                                               "([surface] mu) the gains are for (default: 10 Hz on card-stock)."),
    out: Path = typer.Option(None, "--out", help="Write gains.json, bode.png and step.png here."),
    verify: bool = typer.Option(False, "--verify", help="Also run the held-robot step and sine trials through the "
                                                        "FMUs and compare them with the linear model (needs --out)."),
    gain_margin: float = typer.Option(6.0, "--gain-margin", help="Required gain margin, dB."),
    phase_margin: float = typer.Option(45.0, "--phase-margin", help="Required phase margin, degrees."),
    sensitivity: float = typer.Option(6.0, "--sensitivity-peak", help="Largest allowed |1/(1+L)|, dB."),
) -> None:
    """Design the leg controller's Kp, Kd (eq. 22) from the linearised loop (python-control)."""
    from hamr_cosim.tuning import tune

    gait_hz, mu = 10.0, 0.51
    if scenario is not None:
        from hamr_cosim.scenario.loader import load_scenario

        with _scenario_errors_exit_2():
            spec = load_scenario(scenario).spec
        gait_hz = spec.plan.frequency_hz or gait_hz
        mu = spec.surface.mu if spec.surface is not None else mu
    if verify and out is None:
        typer.echo("error: --verify writes its trials into the --out folder: give --out DIR", err=True)
        raise typer.Exit(2)
    try:
        result = tune(gait_hz, mu, out, verify, gain_margin, phase_margin, sensitivity)
    except ValueError as err:
        typer.echo(f"error: {err}; relax --gain-margin / --phase-margin / --sensitivity-peak", err=True)
        raise typer.Exit(1) from None
    for line in result.lines:
        typer.echo(line)
    for name, path in result.files.items():
        typer.echo(f"  {name}: {path}")


@app.command("legtable")
def legtable_command(
    out: Path = typer.Option(None, "--out", help="Leg table CSV to write."),
    force: bool = typer.Option(False, "--force", help="Without --out: overwrite the committed table in scenarios/plans/."),
    sidecar: Path = typer.Option(DEFAULT_SIDECAR, help="Robot sidecar TOML (names its URDF)."),
) -> None:
    """Write the encoder's H(x, z) leg velocity table (eq. 19) from the model's inverse kinematics:
    to --out, or over the committed table with --force."""
    from hamr_cosim.model import load_model
    from hamr_cosim.model.legtable import LEG_TABLE_FILE, leg_table, write_leg_table

    if out is None and not force:
        typer.echo(f"error: give --out FILE, or --force to overwrite the committed table {LEG_TABLE_FILE}", err=True)
        raise typer.Exit(2)
    out = out or LEG_TABLE_FILE
    try:
        table = leg_table(load_model(sidecar))
    except DescriptionError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    path = write_leg_table(out, table)
    typer.echo(f"leg table: {path} ({table['H'].shape[0]} legs x {len(table['z'])} x {len(table['x'])}, "
               f"IK residual {table['residual']:.1e} mm)")


@app.command("view")
def view_command(
    paths: list[Path] = typer.Argument(..., help="Run folders or .rrd files (several: compared in one viewer)."),
    web: bool = typer.Option(False, "--web", help="Open Rerun's web viewer in the browser instead of the native one."),
    bind: str = typer.Option(None, "--bind", metavar="ADDR",
                             help="IP address the viewer's servers (gRPC; HTTP with --web) listen on (default 127.0.0.1: this "
                                  "machine only; 0.0.0.0: every interface, with a warning: no authentication)."),
    port: int = typer.Option(None, "--port", min=1, max=65535, help="Port of the viewer's gRPC server (default 9876)."),
    web_port: int = typer.Option(None, "--web-port", min=0, max=65535, help="Port of the web viewer's HTTP server with --web (default 9090)."),
    summary: bool = typer.Option(False, "--summary", help="Print each recording's entities and sample counts; open nothing."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the viewer command; open nothing."),
) -> None:
    """Open one or more trials in one Rerun viewer (the layout each trial was saved with)."""
    from hamr_cosim.viz.viewer import GRPC_PORT, WEB_PORT, ViewError, open_viewer, resolve_recordings

    try:
        if summary:
            from hamr_cosim.viz.readback import summary as rrd_summary

            for f in resolve_recordings(paths):
                typer.echo(rrd_summary(f))
            return
        resolve_recordings(paths)  # a bad path is its one error, before any warning
        addr = _bind_or_exit_2(bind, {"gRPC server": port or GRPC_PORT,
                                     "web viewer": (WEB_PORT if web_port is None else web_port) if web else None})
        cmd = open_viewer(paths, web=web, dry_run=dry_run, bind=addr, port=port, web_port=web_port)
    except ViewError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    if dry_run:
        typer.echo(" ".join(cmd))


@app.command("report")
def report_command(
    inputs: list[Path] = typer.Argument(None, help="Run folders (metrics.json + results.parquet), sweep folders or "
                                                   "sweep .parquet tables."),
    out: Path = typer.Option(..., "--out", help="Folder for report.md, its PNG figures and report.json."),
    paper: bool = typer.Option(False, "--paper", help="Run the paper's trials (9 gaits, their heuristic baselines, "
                                                      "the jump; finished ones reused), then report them."),
    runs: Path = typer.Option(None, "--runs", help="With --paper: the trials' run folders (default runs/paper)."),
    rerun: bool = typer.Option(False, "--rerun", help="With --paper: run every trial again, reuse none."),
    readme: Path = typer.Option(None, "--readme", help="With --paper: also write the closed-loop table into this "
                                                       "file between its closed-loop-table markers."),
    perturbed: list[str] = typer.Option(None, "--perturbed", metavar="KEY",
                                        help="A sweep key whose values are robustness samples (repeatable; "
                                             "default: detected)."),
) -> None:
    """Write a Markdown report with PNG figures (the paper's Fig. 7a, 8 and 9 kinds, slip / yaw /
    power per trial, sweeps against their keys) from run folders and sweep tables, or of the
    paper's trials with --paper. Exit code 2 for an input that cannot be read."""
    from hamr_cosim.report import ReportError

    if paper == bool(inputs):
        typer.echo("error: give run folders / sweep tables, or --paper (not both)", err=True)
        raise typer.Exit(2)
    if not paper and (runs is not None or rerun or readme is not None):
        typer.echo("error: --runs, --rerun and --readme go with --paper", err=True)
        raise typer.Exit(2)
    try:
        if paper:
            from hamr_cosim.report.paper import paper_report

            def progress(trial) -> None:
                v = trial.metrics.get("mean_velocity_mm_per_cycle")
                figure = f", {v:.2f} mm/cycle" if isinstance(v, float) and v == v else ""
                typer.echo(f"{trial.scenario}: {trial.status}{figure}{' (reused)' if trial.reused else ''}")

            with _scenario_errors_exit_2():
                report = paper_report(out, runs, reuse=not rerun, readme=readme, progress=progress)
        else:
            from hamr_cosim.report import write_report

            report = write_report(inputs, out, perturbed=perturbed or None,
                                  command="hamr-cosim report " + " ".join(str(p) for p in inputs) + f" --out {out}")
    except ReportError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"report: {report.path} ({len(report.figures)} figures)")


# ----- sweeps: a thin wrapper over hamr_cosim.sweep -----
@app.command("sweep")
def sweep_command(
    source: Path = typer.Argument(..., help="Base scenario TOML, or a sweep file (TOML: base = \"x.toml\", tables set and "
                                            "perturb, zip, samples, seed)."),
    out: Path = typer.Option(..., "--out", help="Sweep folder: sweep.parquet, sweep.json, trials/<hash>/ (a rerun skips "
                                                "the trials finished there)."),
    sets: list[str] = typer.Option(None, "--set", metavar="KEY=V1,V2,...",
                                   help="Sweep a scenario key (dotted path) over TOML values; several --set: their "
                                        "Cartesian product."),
    zip_: bool = typer.Option(False, "--zip", help="Pair the --set lists value by value (equal lengths) instead."),
    perturb: list[str] = typer.Option(None, "--perturb", metavar="KEY=±10%|KEY=N(0,0.05)",
                                      help="Draw a number (or each element of a vector) relatively around its nominal value."),
    samples: int = typer.Option(None, "--samples", min=1, help="Perturbation samples (trials) per --set combination."),
    seed: int = typer.Option(None, "--seed", min=0, help="Seed of the perturbation draws (default 0)."),
    workers: int = typer.Option(None, "--workers", min=1, help="Worker processes of the local Dask cluster (default 2)."),
    scheduler: str = typer.Option(None, "--scheduler", metavar="ADDRESS",
                                  help="Run on the Dask cluster of this scheduler (tcp://HOST:8786) instead."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
) -> None:
    """Run a scenario over swept and perturbed parameters on dask.distributed; one row per trial in
    SWEEP/sweep.parquet. Exit code 0 all trials ok, 1 some failed, 2 bad sweep, 130 / 143 / 129
    interrupted (the table keeps what finished)."""
    from hamr_cosim import stop

    with stop.stop_signals():
        stop.check()
        from hamr_cosim.sweep import SweepError, run_sweep, sweep_spec
        from hamr_cosim.sweep.progress import SweepBar

        if workers is not None and scheduler:
            typer.echo("error: --workers is for the local cluster; with --scheduler the cluster's own workers run the "
                       "trials", err=True)
            raise typer.Exit(2)
        try:
            with _scenario_errors_exit_2():
                spec = sweep_spec(source, sets or [], zip_, perturb or [], samples, seed)
                with SweepBar(f"sweep {out.name}", disable=quiet) as bar:
                    result = run_sweep(spec, out, workers=workers or 2, scheduler=scheduler, progress=bar)
        except SweepError as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(2) from None
        except stop.Interrupted:
            summary = _sweep_summary(out)
            typer.echo(f"sweep interrupted: {summary.get('ok', 0) + summary.get('failed', 0)} of {summary.get('trials', '?')} "
                       f"trials finished; table: {out / 'sweep.parquet'} (a rerun runs the rest)", err=True)
            raise
    typer.echo(f"{len(result.rows)} trials ({result.ran} run, {result.skipped} done before): "
               f"{len(result.rows) - result.failed} ok, {result.failed} failed in {result.wall_time_s:.3g} s -> {result.table}")
    for note in result.notes:
        typer.echo(f"note: {note}")
    for row in result.rows:
        if row["status"] != "ok":
            values = ", ".join(f"{k} = {row[k]}" for k in [*spec.sets, *spec.perturb] if k in row)
            typer.echo(f"failed: {row['trial']} ({values}): {row['message']}", err=True)
    if result.failed:
        raise typer.Exit(1)


def _sweep_summary(out: Path) -> dict:
    try:
        return json.loads((out / "sweep.json").read_text()).get("summary", {})
    except (OSError, ValueError, AttributeError):
        return {}
