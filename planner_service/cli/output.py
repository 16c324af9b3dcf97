"""Shared pieces of the ``planner-service`` command line: one-line errors, JSON output, tables for people.

Commands: ``examples``, ``modes SCENE``, ``select SCENE``, ``stamp SCENE --mode M``
(and ``serve`` / ``query`` from :mod:`planner_service.cli.service`). ``--json`` prints
one JSON document on stdout and nothing else. Bad input prints one line
``error: <source>: <field>: <problem>`` on stderr and exits with code 2.
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import typer

from planner_service.core.planner import ModeTable
from planner_service.core.scene import Scene, SceneError, check_contacts_on_object, load_scene
from planner_service.core.wrench_stamping import Selection, Status

if TYPE_CHECKING:  # rich is imported when printing for people: `--json` runs start faster
    from rich.console import Console

#: Exit code for bad input (scene, flag, mode), as for a usage error.
EXIT_BAD_INPUT = 2

_LETTER_TEXT = {"s": "separates", "f": "fixed", "l": "slides left", "r": "slides right"}


def fail(message: str) -> NoReturn:
    """Print ``error: message`` (one line) on stderr and exit with code 2."""
    sys.stderr.write(f"error: {' '.join(str(message).split())}\n")
    raise typer.Exit(EXIT_BAD_INPUT)


def _rejected_input(exc: BaseException) -> Any:
    """The value a flag rejected, when typer's converter (pydantic) says which."""
    errors = getattr(exc.__cause__, "errors", None)
    try:
        return errors()[0]["input"] if callable(errors) else None
    except (TypeError, LookupError):
        return None


def check_output_path(flag: str, path: str | os.PathLike[str]) -> Path:
    """The file an output flag (``--plot``, ``--csv``, ``--log``, ...) will write, checked
    before any work: missing folders are fine (the writers make them), but a folder on
    the way that is a file, a path that is a folder or an unwritable folder is
    :func:`fail` (``"<flag>: <path>: cannot write: <why>"``, exit 2)."""
    target = Path(path)
    problem = None
    if target.is_dir():
        problem = "is a folder"
    else:
        parent = target.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            problem = f"{parent} is a file, not a folder"
        elif not os.access(parent, os.W_OK | os.X_OK):
            problem = f"folder {parent} is not writable"
    if problem is not None:
        fail(f"{flag}: {target}: cannot write: {problem}")
    return target


def check_figure_path(flag: str, path: str | os.PathLike[str]) -> Path:
    """:func:`check_output_path` for a figure file, whose format is its suffix
    (:data:`planner_service.figures.FORMATS`): another suffix is :func:`fail`
    (``"<flag>: '<path>' has format '.jpg'; use one of .png, .svg, .pdf"``)."""
    from planner_service.figures import FORMATS

    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        given = f"format {suffix!r}" if suffix else "no suffix"
        fail(f"{flag}: {str(path)!r} has {given}; use one of {', '.join(FORMATS)}")
    return check_output_path(flag, path)


def run_app(app: typer.Typer) -> NoReturn:
    """Run a typer ``app`` as a command: usage errors as one line, exit code 2.

    A mistyped flag, an unknown command or a bad flag value prints
    ``error: <command>: <problem>`` on stderr (click's own message, on one line) instead
    of click's multi-line box; ``--help`` and a bare command still print the help.
    """
    # Matched by class name: typer >= 0.29 vendors click (``typer._click``), older
    # typers raise click's own classes; both have these names.
    from planner_service.core._jit import print_compile_notice

    print_compile_notice()  # "compiling numeric kernels ..." on stderr, when they compile
    try:
        result = app(standalone_mode=False)
    except Exception as exc:
        kinds = {cls.__name__ for cls in type(exc).__mro__}
        if "NoArgsIsHelpError" in kinds:  # a bare command: its help, as before
            exc.show()  # type: ignore[attr-defined]
            sys.exit(EXIT_BAD_INPUT)
        if "UsageError" in kinds:  # unknown command/option, bad or missing value
            ctx = getattr(exc, "ctx", None)
            where = f"{ctx.command_path}: " if ctx is not None else ""
            message = " ".join(exc.format_message().split())  # type: ignore[attr-defined]
            given = _rejected_input(exc)
            if given is not None and repr(given) not in message:
                message += f", got {given!r}"
            sys.stderr.write(f"error: {where}{message}\n")
            sys.exit(EXIT_BAD_INPUT)
        if "ClickException" in kinds:  # e.g. a file option that cannot be opened
            message = " ".join(exc.format_message().split())  # type: ignore[attr-defined]
            sys.stderr.write(f"error: {message}\n")
            sys.exit(getattr(exc, "exit_code", 1))
        if "Abort" in kinds:
            sys.stderr.write("error: aborted\n")
            sys.exit(1)
        raise
    # Without standalone mode, typer returns the code of a ``typer.Exit`` (``fail``:
    # 2) or the command's own return value (None for every command here).
    sys.exit(result if isinstance(result, int) and not isinstance(result, bool) else 0)


def emit_json(document: Any) -> None:
    """Print one JSON document (strict: no NaN/Infinity) on stdout."""
    sys.stdout.write(json.dumps(document, allow_nan=False) + "\n")


def load_or_fail(scene: str) -> Scene:
    """:func:`load_scene`, or :func:`fail` with the scene error."""
    try:
        return load_scene(scene)
    except SceneError as exc:
        fail(str(exc))


def warn(message: str) -> None:
    """Print ``warning: message`` (one line) on stderr; the command carries on."""
    sys.stderr.write(f"warning: {' '.join(str(message).split())}\n")


def warn_if_off_object(scene: Scene) -> None:
    """Warn (never fail) when a contact of ``scene`` is not on its ``object`` box.

    The planner only needs the contacts, so it still answers; ``sgenv run`` (which
    builds the box from ``object``) rejects such a scene. A scene without an
    ``object`` has nothing to check against.
    """
    if scene.object is None:
        return
    try:
        check_contacts_on_object(scene)
    except SceneError as exc:
        warn(f"{exc} (planning anyway: the planner uses the contacts as given)")


def positive_or_fail(name: str, value: float | None) -> float | None:
    """``value`` if None or a positive finite number, else :func:`fail` naming the flag."""
    if value is not None and not (math.isfinite(value) and value > 0):
        fail(f"{name}: must be a positive finite number, got {value}")
    return value


#: Printed under a table that shows Φ_c = +inf (docs/method.md §7).
INF_FOOTNOTE = "+inf: Φ_c = +∞ means no other compatible mode (docs/method.md §7)"
#: Printed under a table that shows Φ_g = +inf (docs/method.md §6).
INF_PHI_G_FOOTNOTE = "+inf: Φ_g = +∞ means the mode's cone has no facet (docs/method.md §5)"


def _angle(x: float) -> str:
    return "+inf" if math.isinf(x) else f"{x:.4f}"


def describe_mode(mode: str, n_env: int) -> str:
    """``'slff'`` → ``'e1 separates, e2 slides left, h1 fixed, h2 fixed'``."""
    parts = []
    for i, c in enumerate(mode):
        tag = f"e{i + 1}" if i < n_env else f"h{i - n_env + 1}"
        parts.append(f"{tag} {_LETTER_TEXT[c]}")
    return ", ".join(parts)


#: Values printed for people below this magnitude are round-off of exact zeros.
_PRINT_ZERO = 1e-12


def _number(x: float) -> str:
    return f"{0.0 if abs(x) < _PRINT_ZERO else x: .4g}"


def _vector(v: Any) -> str:
    return "[" + ", ".join(_number(x) for x in v) + "]"


def print_selection(
    selection: Selection, n_env: int, console: Console | None = None, show_infeasible: bool = False
) -> None:
    """Human-readable Algorithm 1 / WrenchStamping result: table, chosen mode, its control.

    F-infeasible modes are counted but not listed unless ``show_infeasible``.
    """
    from rich.console import Console
    from rich.table import Table

    console = console or Console()
    table = Table(title=f"{selection.scene}: wrench stamping", title_justify="left")
    for col in ("mode", "status", "Φ_g", "Φ_c", "Ψ"):
        table.add_column(col, justify="right" if col != "status" else "left")
    for c in selection.candidates:
        if (
            c.status == Status.F_INFEASIBLE
            and not show_infeasible
            and len(selection.candidates) > 1
        ):
            continue
        solved = c.status == Status.SOLUTION
        table.add_row(
            c.mode,
            c.status,
            _angle(c.phi_g),
            _angle(c.phi_c) if solved else "-",
            _angle(c.psi) if solved else "-",
            style="bold green" if selection.best is c else None,
        )
    console.print(table)
    solutions = [c for c in selection.candidates if c.status == Status.SOLUTION]
    if any(math.isinf(c.phi_c) for c in solutions):
        console.print(INF_FOOTNOTE)
    if any(math.isinf(c.phi_g) for c in solutions):
        console.print(INF_PHI_G_FOOTNOTE)
    counts: dict[str, int] = {}
    for c in selection.candidates:
        counts[c.status] = counts.get(c.status, 0) + 1
    for status, n in counts.items():
        hidden = " (not listed)" if status == Status.F_INFEASIBLE and not show_infeasible else ""
        console.print(f"  {n:3d} {status}: {Status(status).text}{hidden}")
    best = selection.best
    if best is None:
        console.print("[bold red]No mode can be enforced robustly (no solution with Ψ > 0).[/]")
        return
    h = best.hfvc
    assert h is not None
    console.print(f"[bold]Chosen mode {best.mode}[/] ({describe_mode(best.mode, n_env)})")
    console.print(
        f"  Ψ = {_angle(best.psi)} rad  (Φ_g = {_angle(best.phi_g)}, Φ_c = {_angle(best.phi_c)})"
    )
    console.print(f"  velocity control ({h.n_av}), v_H = (vx, vy, ω) of the hand in H:")
    for row, w in zip(h.velocity_rows, h.omega_av, strict=True):
        console.print(f"    {_vector(row)} · v_H = {_number(w)}")
    console.print(f"  force control ({h.n_af}), f_H = (fx, fy, τ) on the hand in H:")
    for row, e in zip(h.force_rows, h.eta_af, strict=True):
        console.print(f"    {_vector(row)} · f_H = {_number(e)}")


def print_mode_table(table_data: ModeTable, n_env: int, console: Console | None = None) -> None:
    """Human-readable mode table, F-feasible modes first by decreasing Φ_g."""
    from rich.console import Console
    from rich.table import Table

    console = console or Console()
    rows = sorted(table_data.modes, key=lambda r: (not r.f_feasible, -r.phi_g))
    n_feasible = sum(r.f_feasible for r in rows)
    table = Table(
        title=f"{table_data.scene}: {len(rows)} modes, {n_feasible} F-feasible",
        title_justify="left",
    )
    for col in ("mode", "F-feasible", "Φ_g"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(r.mode, "yes" if r.f_feasible else "no", _angle(r.phi_g))
    console.print(table)
    if any(math.isinf(r.phi_g) for r in rows):
        console.print(INF_PHI_G_FOOTNOTE)
    console.print(
        f"Contacts: e1..e{n_env} environment, then h1.. hand; letters "
        "s separate, f fixed, l slide left, r slide right."
    )
