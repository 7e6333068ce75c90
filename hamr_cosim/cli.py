"""`hamr-cosim` command line: a thin layer over the library (every command is one library call)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from hamr_cosim.model.description import DEFAULT_SIDECAR, DescriptionError

app = typer.Typer(add_completion=False, no_args_is_help=True, help="HAMR-VI co-simulation toolchain.")
model_app = typer.Typer(no_args_is_help=True, help="The symbolic HAMR-VI model.")
app.add_typer(model_app, name="model")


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
    for key, value in info.items():
        if isinstance(value, float):
            value = f"{value:.4g}"
        typer.echo(f"  {key:28s} {value}")


def main() -> None:  # pragma: no cover - console entry
    app()


# ----- planner (issue 4): thin wrappers over hamr_cosim.planner -----
@app.command("plan")
def plan_command(
    scenario: Path = typer.Argument(..., help="Scenario TOML with [surface] and [plan] (e.g. scenarios/gait-10hz-cardstock.toml)."),
    out: Path = typer.Option(None, "--out", help="Write NAME.plan.json and NAME.plan.csv here (default: the plan cache build/plans/)."),
    no_cache: bool = typer.Option(False, "--no-cache", help="Re-plan even if a plan with the same content hash is cached."),
    verbose: bool = typer.Option(False, "--verbose", help="Print IPOPT's iterations."),
) -> None:
    """Plan a gait or the jump with the variational contact-implicit optimiser (cached by content hash)."""
    from hamr_cosim.planner import ScenarioError, plan_scenario

    try:
        plan, path = plan_scenario(scenario, out=out, use_cache=not no_cache, verbose=verbose)
    except ScenarioError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    s = plan.solver
    typer.echo(f"{plan.name}: {s['status']} after {s['iterations']} iterations, {s['solve_time_s']:.1f} s "
               f"({s['n_variables']} variables, {s['n_constraints']} constraints)")
    for key, value in {**plan.metrics, **plan.residuals}.items():
        if isinstance(value, float):
            typer.echo(f"  {key:28s} {value:.4g}")
    typer.echo(f"  plan: {path} (+ .plan.csv)")
    if not s["success"]:
        raise typer.Exit(1)


@app.command("legtable")
def legtable_command(
    out: Path = typer.Option(Path("scenarios/plans/hamr_vi.legtable.csv"), "--out", help="Leg table CSV to write."),
    sidecar: Path = typer.Option(DEFAULT_SIDECAR, help="Robot sidecar TOML (names its URDF)."),
) -> None:
    """Write the encoder's H(x, z) leg velocity table (eq. 19) from the model's inverse kinematics."""
    from hamr_cosim.model import load_model
    from hamr_cosim.planner.legtable import leg_table, write_leg_table

    table = leg_table(load_model(sidecar))
    path = write_leg_table(out, table)
    typer.echo(f"leg table: {path} ({table['H'].shape[0]} legs x {len(table['z'])} x {len(table['x'])}, "
               f"IK residual {table['residual']:.1e} mm)")
