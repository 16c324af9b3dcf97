"""``planner-service plot SCENE --kind K [--mode M] -o FILE``: figures of the method.

Kinds (drawn by :mod:`planner_service.figures`, imported only when the command runs,
so the other commands do not pay for importing matplotlib):

* ``scene`` — object, contacts, inward normals, friction cones, the hand frame;
* ``frames`` — the frames W, O, H, normals and left tangents, velocity rows of the
  environment contacts' points (docs/scenes.md);
* ``cones`` — ``C_e``, ``C_h`` and ``C_m`` of ``--mode`` in the scaled wrench space;
* ``projection`` — the projections onto the force-controlled subspace, the chosen
  force direction and Φ_c, for ``--mode`` or the mode Algorithm 1 selects.

The format follows the suffix of ``-o`` (``.png``, ``.svg``, ``.pdf``). Bad input is one
line ``error: <source>: <field>: <problem>`` on stderr, exit code 2, and no file.
"""

from __future__ import annotations

from pathlib import Path

import typer

from planner_service.cli.output import check_figure_path, fail, load_or_fail
from planner_service.core.errors import InputError

#: The figure kinds of ``planner-service plot``.
KINDS = ("scene", "frames", "cones", "projection")


def plot_command(
    scene: str = typer.Argument(..., help="Example name or scene file."),
    kind: str = typer.Option(..., "--kind", "-k", help="scene, frames, cones or projection."),
    mode: str | None = typer.Option(
        None,
        "--mode",
        "-m",
        help="Mode string (required for cones; projection: default the mode Algorithm 1 selects).",
    ),
    output: Path = typer.Option(..., "--output", "-o", help="Figure file: .png, .svg or .pdf."),
) -> None:
    """Draw a figure of the method: the scene, a mode's cones or the force choice."""
    if kind not in KINDS:
        fail(f"--kind: unknown kind {kind!r}; use one of {', '.join(KINDS)}")
    check_figure_path("-o", output)  # missing folders are made, like --plot's
    if kind == "cones" and mode is None:
        fail("--mode: required for --kind cones (see `planner-service modes SCENE`)")
    s = load_or_fail(scene)

    from planner_service import figures

    try:
        if kind == "scene":
            figures.plot_scene(s, output, mode=mode)
        elif kind == "frames":
            figures.plot_frames(s, output)
        elif kind == "cones":
            assert mode is not None
            figures.plot_cones(s, mode, output)
        else:
            figures.plot_projection(s, output, mode=mode)
    except InputError as exc:
        fail(str(exc))
    except OSError as exc:
        fail(f"-o: cannot write {str(output)!r}: {exc.strerror or exc}")


def register(app: typer.Typer) -> None:
    """Add ``plot`` to the ``planner-service`` app."""
    app.command("plot")(plot_command)
