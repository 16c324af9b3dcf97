"""``planner-service disturbance``: the disturbance margin of a plan in newtons
(docs/method.md §9) over :func:`~planner_service.core.disturbance_margin.disturbance_margin`."""

from __future__ import annotations

import math
from pathlib import Path

import typer

from planner_service.cli.output import check_figure_path, emit_json, fail, load_or_fail
from planner_service.core.disturbance_margin import (
    DEFAULT_POLAR_DIRECTIONS,
    MAX_POLAR_DIRECTIONS,
    DisturbanceMargin,
    disturbance_margin,
)
from planner_service.core.errors import InputError


def _parse_direction(text: str) -> tuple[float, float, float]:
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        fail(f"--direction: must be three numbers fx,fy,tau, got {text!r}")
    if len(values) != 3:
        fail(f"--direction: must be three numbers fx,fy,tau, got {text!r}")
    if not all(math.isfinite(v) for v in values):
        fail(f"--direction: must be finite, got {text!r}")
    if math.hypot(values[0], values[1]) == 0.0 and values[2] == 0.0:
        fail(f"--direction: has zero length: {text!r}")
    return values[0], values[1], values[2]


def _fmt(x: float | None, unit: str = "") -> str:
    if x is None:
        return "-"
    if math.isinf(x):
        return "+inf"
    return f"{x:.4g}{(' ' + unit) if unit else ''}"


def _print(result: DisturbanceMargin) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    table = Table(
        title=f"{result.scene}, mode {result.mode}: disturbance margin "
        f"(W axes, force at ({result.point[0]:g}, {result.point[1]:g}))",
        title_justify="left",
    )
    for col in ("kind", "direction (fx, fy, τ)", "angle (deg)", "margin", "status"):
        table.add_column(col, justify="left" if col in ("kind", "status") else "right")
    for m in result.margins:
        d = ", ".join(f"{v: .3f}" for v in m.direction)
        angle = "-" if m.angle is None else f"{math.degrees(m.angle):.1f}"
        table.add_row(m.kind, f"({d})", angle, _fmt(m.margin, m.unit), m.status)
    console.print(table)
    console.print(
        f"  Ψ = {_fmt(result.psi)} rad (Φ_g = {_fmt(result.phi_g)}, Φ_c = {_fmt(result.phi_c)}), "
        f"K_F = {result.force_magnitude:g} N"
        + ("" if result.weight is None else f", object weight m g = {result.weight:.4g} N")
        + (" (applied as a load)" if result.weight_load else "")
    )
    if not result.balanced:
        console.print(
            "[bold red]No force balance even without a disturbance: the plan's force command "
            "cannot be held in its mode.[/]"
        )


def disturbance_command(
    scene: str = typer.Argument(..., help="Example name or scene file."),
    mode: str | None = typer.Option(
        None, "--mode", "-m", help="Mode of the plan (default: Algorithm 1's choice)."
    ),
    direction: list[str] = typer.Option(
        [],
        "--direction",
        help="Wrench direction fx,fy,tau in W, tau about the object's centre (repeatable).",
    ),
    polar: int | None = typer.Option(
        None,
        "--polar",
        help=f"Polar sweep over N force directions, plus pure torques "
        f"and the weight when the scene has an object block "
        f"(default {DEFAULT_POLAR_DIRECTIONS} when no --direction is given).",
    ),
    gravity: bool = typer.Option(
        False,
        "--gravity",
        help="Also the margin along the object's weight (needs its object block).",
    ),
    with_weight: bool = typer.Option(
        False, "--with-weight", help="Apply the object's weight as a constant load (gravity on)."
    ),
    plot: Path | None = typer.Option(
        None, "--plot", help="Write the polar figure (.png/.svg/.pdf); needs a polar sweep."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON document on stdout."),
) -> None:
    """Largest external wrench on the object, in N, that the plan's mode still balances."""
    if polar is not None and not 1 <= polar <= MAX_POLAR_DIRECTIONS:
        fail(f"--polar: must be an integer in 1..{MAX_POLAR_DIRECTIONS}, got {polar}")
    if plot is not None:
        check_figure_path("--plot", plot)  # format, and a folder on the way that is a file, ...
    directions = [_parse_direction(t) for t in direction]
    n_polar = polar if polar is not None else (0 if directions else DEFAULT_POLAR_DIRECTIONS)
    if plot is not None and n_polar == 0:
        fail("--plot: needs a polar sweep (--polar N)")
    s = load_or_fail(scene)
    if s.object is None:
        if gravity:
            fail(f"{s.name}: --gravity: needs the scene's object block (its mass and centre)")
        if with_weight:
            fail(f"{s.name}: --with-weight: needs the scene's object block (its mass and centre)")
    # a polar sweep also reports the margin along the weight when the scene knows it
    want_gravity = gravity or (n_polar > 0 and s.object is not None)
    try:
        result = disturbance_margin(
            s,
            mode,
            directions=directions,
            polar=n_polar,
            torques=n_polar > 0,
            gravity=want_gravity,
            weight_load=with_weight,
        )
    except InputError as exc:
        fail(str(exc))
    doc = result.to_dict()
    if plot is not None:
        from planner_service.figures import plot_disturbance_polar

        plot_disturbance_polar(doc, plot)
    if as_json:
        emit_json(doc)
    else:
        _print(result)


def register(app: typer.Typer) -> None:
    """Add ``disturbance`` to the ``planner-service`` app."""
    app.command("disturbance")(disturbance_command)
