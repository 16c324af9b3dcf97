"""``planner-service optimize``: Algorithm 2 (Geometrical Parameter Optimization) over
the library's :func:`~planner_service.core.geometry_optimization.optimize_geometry`."""

from __future__ import annotations

import math
from pathlib import Path

import typer

from planner_service.cli.output import check_figure_path, emit_json, fail, load_or_fail
from planner_service.core.errors import InputError
from planner_service.core.geometry_optimization import (
    DEFAULT_ITERATIONS,
    GeometryOptimization,
    optimize_geometry,
)
from planner_service.core.parameters import parse_bound


def _fmt(x: float) -> str:
    return "+inf" if math.isinf(x) else f"{x:.6f}"


def _print(result: GeometryOptimization) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    start, best = result.trace[0], result.best
    table = Table(title=f"{result.scene}: Algorithm 2, mode {result.mode}")
    table.add_column("parameter")
    table.add_column("start", justify="right")
    table.add_column("optimum", justify="right")
    table.add_column("bounds", justify="right")
    for k, name in enumerate(result.parameters):
        lo, hi = result.bounds[k]
        table.add_row(
            name, f"{start.values[k]:.6g}", f"{best.values[k]:.6g}", f"[{lo:.6g}, {hi:.6g}]"
        )
    console.print(table)
    console.print(
        f"Φ_g {_fmt(start.phi_g)} → {_fmt(best.phi_g)} rad after {result.iterations} "
        f"iteration(s); {result.stop}"
    )


def optimize_command(
    scene: str = typer.Argument(..., help="Example name or scene file."),
    mode: str = typer.Option(..., "--mode", "-m", help="Mode string whose Φ_g is maximized."),
    vary: list[str] = typer.Option(
        ..., "--vary", help="Parameter to vary, e.g. hand.0.x (repeatable)."
    ),
    iterations: int = typer.Option(DEFAULT_ITERATIONS, "--iterations", help="Most ascent steps."),
    bounds: list[str] = typer.Option(
        [], "--bounds", help="Bounds P=LO:HI of a varied parameter (repeatable)."
    ),
    plot: Path | None = typer.Option(
        None, "--plot", help="Write the trace figure (.png/.svg/.pdf)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON document on stdout."),
) -> None:
    """Algorithm 2: gradient ascent of Φ_g over scene parameters (paper §V-B)."""
    if plot is not None:
        check_figure_path("--plot", plot)  # format, and a folder on the way that is a file, ...
    s = load_or_fail(scene)
    try:
        given: dict[str, tuple[float, float]] = {}
        for text in bounds:
            name, lo, hi = parse_bound(text, field="--bounds")
            if name in given:
                fail(f"--bounds: {name} is bounded twice")
            given[name] = (lo, hi)
        result = optimize_geometry(s, mode, vary, iterations=iterations, bounds=given)
    except InputError as exc:
        fail(str(exc))
    doc = result.to_dict()
    if plot is not None:
        from planner_service.figures import plot_optimization_trace

        plot_optimization_trace(doc, plot)
    if as_json:
        emit_json(doc)
    else:
        _print(result)


def register(app: typer.Typer) -> None:
    """Add ``optimize`` to the ``planner-service`` app."""
    app.command("optimize")(optimize_command)
