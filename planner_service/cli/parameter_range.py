"""``planner-service range``: feasible-parameter maps (paper §VI-D) over
:func:`~planner_service.core.parameter_range.parameter_range`, serial, on a local
process pool (``--workers N``) or on a running dask.distributed scheduler
(``--dask ADDRESS``)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import typer

from planner_service.cli.executors import (
    DASK_TIMEOUT,
    check_executor_options,
    executor,
    progress,
)
from planner_service.cli.output import check_figure_path, emit_json, fail, load_or_fail
from planner_service.core.errors import InputError
from planner_service.core.parameter_range import ParameterRange, parameter_range
from planner_service.core.parameters import ParameterSpace, parse_bound


def _fmt(x: float) -> str:
    return "+inf" if math.isinf(x) else f"{x:.4f}"


def _print(result: ParameterRange) -> None:
    from rich.console import Console

    console = Console()
    n = result.values.shape[0]
    console.print(
        f"[bold]{result.scene}[/], mode {result.mode}: {n} point(s) over "
        + ", ".join(
            f"{p} in [{lo:g}, {hi:g}]"
            for p, (lo, hi) in zip(result.parameters, result.ranges, strict=True)
        )
    )
    console.print(
        "  nominal "
        + ", ".join(f"{p} = {v:g}" for p, v in zip(result.parameters, result.nominal, strict=True))
        + f": Φ_g = {_fmt(result.nominal_phi_g)} rad"
    )
    console.print(f"  Φ_g > 0 at {result.fraction_positive:.1%} of the points")
    enforced = result.fraction_enforced
    if enforced is not None:
        console.print(f"  the nominal HFVC still enforces the mode (Ψ > 0) at {enforced:.1%}")
    h = result.safe_half_width
    bound = " (at least: the sampled range ends there)" if result.safe_limited_by_range else ""
    console.print(
        f"  safe box around nominal: ±{h:.4g} in every parameter{bound} "
        "(largest box centred on nominal with no infeasible point)"
    )


def range_command(
    scene: str = typer.Argument(..., help="Example name or scene file."),
    mode: str = typer.Option(..., "--mode", "-m", help="Mode string, e.g. llf."),
    vary: list[str] = typer.Option(
        ..., "--vary", help="Parameter range P=LO:HI, e.g. env.0.x=-0.2:0.2 (repeatable)."
    ),
    samples: int | None = typer.Option(None, "--samples", help="Number of uniform random points."),
    grid: int | None = typer.Option(
        None, "--grid", help="K: linspace(LO, HI, K) per parameter, full product."
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the random points."),
    hfvc_from_nominal: bool = typer.Option(
        False,
        "--hfvc-from-nominal",
        help="Also judge the HFVC computed at the nominal scene at every point.",
    ),
    workers: int | None = typer.Option(None, "--workers", help="Run on N local worker processes."),
    dask: str | None = typer.Option(
        None, "--dask", help="Run on the dask.distributed scheduler at ADDRESS."
    ),
    dask_timeout: float = typer.Option(
        DASK_TIMEOUT, "--dask-timeout", help="Seconds to wait for the scheduler."
    ),
    plot: Path | None = typer.Option(None, "--plot", help="Write the map figure (.png/.svg/.pdf)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON document on stdout."),
) -> None:
    """Feasible-parameter map: Φ_g of a mode (and the nominal HFVC) over a box of parameters."""
    if plot is not None:
        check_figure_path("--plot", plot)  # format, and a folder on the way that is a file, ...
    if samples is not None and grid is not None:
        fail("--samples, --grid: give one of them, not both")
    if samples is None and grid is None:
        fail("--samples, --grid: give one of them (e.g. --samples 1000)")
    if samples is not None and samples < 1:
        fail(f"--samples: must be >= 1, got {samples}")
    if grid is not None and grid < 2:
        fail(f"--grid: must be >= 2, got {grid}")
    if seed < 0:
        fail(f"--seed: must be >= 0, got {seed}")
    check_executor_options(workers, dask, dask_timeout)
    s = load_or_fail(scene)
    ranges: dict[str, tuple[float, float]] = {}
    try:
        for text in vary:
            name, lo, hi = parse_bound(text, field="--vary")
            if name in ranges:
                fail(f"--vary: {name} is given twice")
            ranges[name] = (lo, hi)
        ParameterSpace.of(s, list(ranges), field="--vary")  # names, with the flag's name
    except InputError as exc:
        fail(str(exc))
    total = samples if samples is not None else grid ** len(ranges)  # type: ignore[operator]
    try:
        with (
            executor(workers, dask, dask_timeout) as pool,
            progress(total, enabled=not as_json and sys.stderr.isatty()) as on_progress,
        ):
            result = parameter_range(
                s,
                mode,
                ranges,
                samples=samples,
                grid=grid,
                seed=seed,
                hfvc_from_nominal=hfvc_from_nominal,
                executor=pool,
                on_progress=on_progress,
            )
    except InputError as exc:
        fail(str(exc))
    doc = result.to_dict()
    if plot is not None:
        from planner_service.figures import plot_parameter_map

        plot_parameter_map(doc, plot)
    if as_json:
        emit_json(doc)
    else:
        _print(result)


def register(app: typer.Typer) -> None:
    """Add ``range`` to the ``planner-service`` app."""
    app.command("range")(range_command)
