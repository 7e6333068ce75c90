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


@app.command("build-fmus")
def build_fmus_command(
    out: Path = typer.Option(None, "--out", help="Output folder (default: fmus/build, ignored by git)."),
    only: list[str] = typer.Option(None, "--only", help="Build only these FMUs (repeatable)."),
) -> None:
    """Generate and compile the FMI 2.0 Co-Simulation FMUs from the model definitions."""
    from hamr_cosim.fmu.build import DEFAULT_BUILD_DIR, FmuBuildError, build_fmus

    try:
        built = build_fmus(out or DEFAULT_BUILD_DIR, names=only or None)
    except FmuBuildError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    for name, path in built.items():
        typer.echo(f"{name:18s} {path}")


def main() -> None:  # pragma: no cover - console entry
    app()
