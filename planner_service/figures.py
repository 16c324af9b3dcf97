"""Figures of the method (paper Figs. 3–5, 8 and 9), drawn with matplotlib.

Every function draws what the library computes and nothing else: the cones come from
:func:`planner_service.core.planner.analyze`, the projections of the choice of force
from :func:`planner_service.core.wrench_stamping.force_projections`, the control and
its margins from :func:`planner_service.core.planner.select` / ``stamp``; the
optimization trace and the parameter map are the JSON results of Algorithm 2 and of
the feasible-parameter map.

* :func:`plot_scene` — the object, the contacts with their inward normals and friction
  cones, the hand frame H (``planner-service plot SCENE --kind scene``);
* :func:`plot_frames` — the frames W, O, H, inward normals and left tangents, the
  lever arms of the environment contacts and their velocity rows (``--kind frames``,
  docs/scenes.md);
* :func:`plot_cones` — ``C_e``, ``C_h`` and ``C_m = C_e ∩ C_h`` of a mode in the scaled
  wrench space (Figs. 3–4; ``--kind cones``);
* :func:`plot_projection` — the projections onto the force-controlled subspace, the
  chosen force direction and Φ_c (Fig. 5; ``--kind projection``);
* :func:`plot_optimization_trace` (Fig. 8) and :func:`plot_parameter_map` (Fig. 9).

The format follows the file suffix (:data:`FORMATS`). Figures are built as
:class:`matplotlib.figure.Figure` objects on an Agg canvas, without ``pyplot``, so no
global matplotlib state (backend, open figures) is touched. A file is written to a
temporary name in the target directory and renamed, so a failure leaves nothing
half-written. Nothing else in the package imports this module at import time
(matplotlib takes a noticeable fraction of a second to import).
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from planner_service.core.errors import PlannerError
from planner_service.core.scene import Scene

if TYPE_CHECKING:
    from matplotlib.artist import Artist
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from planner_service.core.cones import AngularSet, Cone
    from planner_service.core.wrench_stamping import Candidate, ModeAnalysis

__all__ = [
    "FORMATS",
    "figure_format",
    "plot_cones",
    "plot_disturbance_polar",
    "plot_frames",
    "plot_optimization_trace",
    "plot_parameter_map",
    "plot_projection",
    "plot_scene",
]

#: File suffix (lower case) → matplotlib format.
FORMATS: dict[str, str] = {".png": "png", ".svg": "svg", ".pdf": "pdf"}

#: Raster resolution of PNG files (dots per inch): sharp on screens and in the README.
DPI = 150

#: Metadata that would make every file differ from the last one (dates, tool
#: versions) is left out, so regenerating a committed figure changes it only when
#: the drawing changes.
_METADATA: dict[str, dict[str, Any]] = {
    "png": {"Software": None},
    "svg": {"Date": None, "Creator": None},
    "pdf": {"CreationDate": None, "Creator": None, "Producer": None},
}

#: Friction-cone wedges and normal arrows are this fraction of the scene's extent
#: long: visible next to the object without crossing the whole picture.
_GLYPH_FRACTION = 0.28

#: Samples per radian when an arc (a cone face cut by the unit sphere, an angular
#: set on the circle) is drawn as a polyline: smooth at the figures' sizes.
_ARC_SAMPLES_PER_RAD = 24

#: Norms below this are zero when a drawing direction is normalized (unit rays of
#: the cone module are exact to ~1e-15).
_ZERO = 1e-12

_COLOURS = {
    "env": "#1f77b4",  # blue: environment contacts, C_e
    "hand": "#ff7f0e",  # orange: hand contacts, C_h
    "mode": "#2ca02c",  # green: C_m, the goal projection, feasible samples
    "bad": "#d62728",  # red
    "grey": "#7f7f7f",
    "object": "#c7c7c7",
}

#: Colours of the competing modes' projections (cycled).
_OTHER_COLOURS = ("#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")


# ----------------------------------------------------------------------- saving
def figure_format(path: str | os.PathLike[str]) -> str:
    """The matplotlib format of ``path`` by its suffix.

    Raises
    ------
    ValueError
        ``"path: ..."`` when the suffix is not one of :data:`FORMATS`.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        shown = suffix or "no suffix"
        raise ValueError(
            f"path: unsupported figure format {shown!r} of {str(path)!r}; use {', '.join(FORMATS)}"
        )
    return FORMATS[suffix]


def _new_figure(width: float, height: float) -> Figure:
    """A figure on an Agg canvas (no pyplot, no global state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _save(fig: Figure, path: str | os.PathLike[str]) -> None:
    """Write ``fig`` to ``path`` (format by suffix) through a temporary file and a rename."""
    fmt = figure_format(path)
    target = Path(path)
    directory = target.parent if str(target.parent) else Path(".")
    directory.mkdir(parents=True, exist_ok=True)  # missing folders are made, as for --log
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=target.suffix, dir=directory)
    try:
        with os.fdopen(fd, "wb") as out:
            fig.savefig(out, format=fmt, metadata=_METADATA[fmt])
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a figure is an ordinary file
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# ----------------------------------------------------------------------- helpers
def _contact_tags(n_env: int, n_hand: int) -> list[str]:
    """``e1 .. e<n_env>, h1 .. h<n_hand>``: the contacts in mode-string order."""
    return [f"e{i + 1}" for i in range(n_env)] + [f"h{i + 1}" for i in range(n_hand)]


def _angle_text(x: float) -> str:
    return "+∞" if math.isinf(x) else f"{x:.4f}"


def _mode_cones_or_fail(scene: Scene, mode: str) -> ModeAnalysis:
    """:func:`analyze` the scene and check ``mode`` the way ``planner.stamp`` does."""
    from planner_service.core.planner import analyze_mode

    return analyze_mode(scene, mode)


def _xy(v: Any) -> tuple[float, float]:
    """A 2-vector as the tuple matplotlib's annotations and texts take."""
    return float(v[0]), float(v[1])


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > _ZERO else v


def _arc3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Points on the unit sphere from unit ``a`` to unit ``b`` (the shorter great arc;
    through a perpendicular direction when they are antipodal is not needed: faces are
    spanned by two rays less than π apart)."""
    angle = math.acos(max(-1.0, min(1.0, float(a @ b))))
    n = max(2, math.ceil(angle * _ARC_SAMPLES_PER_RAD) + 1)
    if angle < _ZERO:
        return np.array([a, b])
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (np.sin((1 - t) * angle) * a + np.sin(t * angle) * b) / math.sin(angle)


def _half_disc(line: np.ndarray, ray: np.ndarray) -> np.ndarray:
    """Unit-circle arc from ``line`` through ``ray`` (⊥ line) to ``-line``."""
    return np.vstack((_arc3(line, ray), _arc3(ray, -line)[1:]))


def _disc(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    t = np.linspace(0.0, 2 * math.pi, 97)[:, None]
    return np.cos(t) * u + np.sin(t) * v


def _cycle(rays: np.ndarray) -> np.ndarray:
    """The extreme rays of a pointed 3-D cone in cyclic order around its axis."""
    axis = _unit(rays.sum(axis=0))
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    u = _unit(np.cross(axis, helper))
    v = np.cross(axis, u)
    order = np.argsort(np.arctan2(rays @ v, rays @ u))
    return rays[order]


def _cone_geometry(cone: Cone) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """What to draw of a cone cut at unit length: (lines, faces).

    Lines are (2, 3) segments (rays from the origin; both ways for a lineality
    direction), faces are (k, 3) polygons through the origin spanned by consecutive
    boundary rays, as the cone module describes the cone (``kind``, ``rays``,
    ``lineality``, ``span``).
    """
    o = np.zeros(3)
    kind = cone.kind
    rays, lin = cone.rays, cone.lineality
    lines = [np.array([o, r]) for r in rays] + [np.array([-d, d]) for d in lin]
    faces: list[np.ndarray] = []
    if kind == "fan":
        faces.append(np.vstack((o, _arc3(rays[0], rays[1]))))
    elif kind == "pointed":
        cyc = _cycle(rays)
        for i in range(len(cyc)):
            faces.append(np.vstack((o, _arc3(cyc[i], cyc[(i + 1) % len(cyc)]))))
    elif kind == "half-plane":
        faces.append(np.vstack((o, _half_disc(lin[0], rays[0]))))
    elif kind == "plane":
        faces.append(_disc(cone.span[0], cone.span[1]))
    elif kind == "wedge":  # a line and a fan across it: two half-planes
        for r in rays:
            faces.append(np.vstack((o, _half_disc(lin[0], _unit(r - (r @ lin[0]) * lin[0])))))
    elif kind == "half-space":  # its boundary plane
        faces.append(_disc(lin[0], lin[1]))
    return lines, faces


# ----------------------------------------------------------------------- scene
def plot_scene(scene: Scene, path: str | os.PathLike[str], *, mode: str | None = None) -> None:
    """Draw the scene in W: object, contacts, inward normals, friction cones, hand frame.

    Parameters
    ----------
    scene : Scene
    path : path-like
        ``.png``, ``.svg`` or ``.pdf``.
    mode : str, optional
        If given (and valid for the scene), each contact label carries its letter.

    Raises
    ------
    PlannerError
        If ``mode`` is not a mode of the scene.
    ValueError
        If the suffix of ``path`` is not supported.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Polygon, Wedge

    figure_format(path)
    if mode is not None:
        _mode_cones_or_fail(scene, mode)
    R = scene.hand.rotation
    env_p = scene.environment_positions.reshape(-1, 2)
    env_n = scene.environment_normals.reshape(-1, 2)
    hand_p = scene.hand.apply(scene.hand_positions.reshape(-1, 2)).reshape(-1, 2)
    hand_n = scene.hand_normals.reshape(-1, 2) @ R.T
    points = np.vstack((env_p, hand_p, np.asarray(scene.hand.position)[None, :]))
    mus = list(scene.environment_friction) + list(scene.hand_friction)
    corners = None
    if scene.object is not None:
        w, h = scene.object.size
        box = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
        corners = scene.object.pose.apply(box)
        points = np.vstack((points, corners))
    extent = float(max(np.ptp(points[:, 0]), np.ptp(points[:, 1]), 1e-3))
    glyph = _GLYPH_FRACTION * extent

    fig = _new_figure(7.0, 6.0)
    ax = fig.add_subplot()
    if corners is not None:
        ax.add_patch(
            Polygon(corners, closed=True, facecolor=_COLOURS["object"], edgecolor="black", lw=1.2)
        )
    tags = _contact_tags(len(env_p), len(hand_p))
    drawn = [points]
    groups = [("env", env_p, env_n), ("hand", hand_p, hand_n)]
    k = 0
    for group, ps, ns in groups:
        colour = _COLOURS[group]
        for p, n in zip(ps, ns, strict=True):
            mu = mus[k]
            half = math.degrees(math.atan(mu))
            centre = math.degrees(math.atan2(n[1], n[0]))
            ax.add_patch(
                Wedge(
                    _xy(p), glyph, centre - half, centre + half, facecolor=colour, alpha=0.22, lw=0
                )
            )
            tip = p + 0.8 * glyph * n
            ax.annotate(
                "",
                xy=_xy(tip),
                xytext=_xy(p),
                arrowprops={"arrowstyle": "-|>", "color": colour, "lw": 1.6},
            )
            t = np.array([-n[1], n[0]])  # the surface the contact lies on
            seg = np.array([p - 0.35 * glyph * t, p + 0.35 * glyph * t])
            ax.plot(seg[:, 0], seg[:, 1], color=colour, lw=3.0, solid_capstyle="butt")
            ax.plot(*p, "o", color=colour, ms=5, mec="black", mew=0.6)
            label = tags[k] if mode is None else f"{tags[k]}: {mode[k]}"
            at = p - 0.42 * glyph * n
            ax.text(
                *_xy(at),
                f"{label}\nμ={mu:g}",
                ha="center",
                va="center",
                fontsize=9,
                color=colour,
                fontweight="bold",
            )
            rim = np.radians(np.linspace(centre - half, centre + half, 9))
            drawn.append(np.vstack(([at], p + glyph * np.column_stack((np.cos(rim), np.sin(rim))))))
            k += 1
    # The hand frame H: x_H red, y_H green.
    o = np.asarray(scene.hand.position, dtype=float)
    for axis, colour, name in ((R[:, 0], "#d62728", "$x_H$"), (R[:, 1], "#2ca02c", "$y_H$")):
        tip = o + 0.55 * glyph * axis
        ax.annotate(
            "",
            xy=_xy(tip),
            xytext=_xy(o),
            arrowprops={"arrowstyle": "->", "color": colour, "lw": 2},
        )
        beside = np.array([-axis[1], axis[0]])  # labels off the object's edges
        at = o + 0.62 * glyph * axis + 0.14 * glyph * beside
        ax.text(*_xy(at), name, color=colour, ha="center", va="center")
        drawn.append(np.array([o + 0.75 * glyph * axis]))
    ax.text(
        *_xy(o - 0.18 * glyph * (R[:, 0] + R[:, 1])), "H", ha="center", va="center", fontsize=10
    )
    allp = np.vstack(drawn)
    pad = 0.12 * extent
    ax.set_xlim(allp[:, 0].min() - pad, allp[:, 0].max() + pad)
    ax.set_ylim(allp[:, 1].min() - pad, allp[:, 1].max() + pad)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x in W (m)")
    ax.set_ylabel("y in W (m)")
    title = f"{scene.name}: contacts, inward normals, friction cones"
    if mode is not None:
        title += f"\nmode {mode} (s separates, f fixed, l/r slides left/right)"
    ax.set_title(title)
    handles = [
        Patch(facecolor=_COLOURS["object"], edgecolor="black", label="object"),
        Patch(facecolor=_COLOURS["env"], alpha=0.4, label="environment contact: cone atan(μ)"),
        Patch(facecolor=_COLOURS["hand"], alpha=0.4, label="hand contact: cone atan(μ)"),
        Line2D([], [], color="black", marker=r"$\rightarrow$", ls="", ms=12, label="inward normal"),
        Line2D([], [], color="#d62728", label="hand frame H ($x_H$, $y_H$)"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=2, fontsize=9, frameon=False)
    _save(fig, path)


# ----------------------------------------------------------------------- frames
def _point_rows(scene: Scene, point_w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lever arm ``r`` (in H) of a W point from H's origin and the rows on ``v_O`` of
    that object point's velocity along x_H and y_H: ``v + ω ẑ × r``."""
    r = scene.hand.rotation.T @ (np.asarray(point_w, dtype=float) - np.asarray(scene.hand.position))
    return r, np.array([1.0, 0.0, -r[1]]), np.array([0.0, 1.0, r[0]])


def _row_text(row: np.ndarray) -> str:
    return "[" + ", ".join(f"{x + 0.0:.4g}" for x in row) + ", 0, 0, 0]"


def plot_frames(scene: Scene, path: str | os.PathLike[str]) -> None:
    """Draw the frames and sign conventions of a scene (docs/scenes.md).

    W, the object frame O (the box centre), the hand frame H; each contact's inward
    normal ``n`` and left tangent ``t_L = ẑ × n`` (the direction in which the object
    slides, relative to the table or to the hand, in mode letter ``l``); the lever arm
    ``r`` from H's origin to each environment contact and, beside the drawing, the
    rows on ``V = [v_O; v_H]`` of that object point's velocity along x_H and y_H
    (``v + ω ẑ × r``), and the scene's goal ``G V = b``.

    Parameters
    ----------
    scene : Scene
    path : path-like
        ``.png``, ``.svg`` or ``.pdf``.

    Raises
    ------
    ValueError
        If the suffix of ``path`` is not supported.
    """
    from matplotlib.patches import Polygon

    figure_format(path)
    R = scene.hand.rotation
    env_p = scene.environment_positions.reshape(-1, 2)
    env_n = scene.environment_normals.reshape(-1, 2)
    hand_p = scene.hand.apply(scene.hand_positions.reshape(-1, 2)).reshape(-1, 2)
    hand_n = scene.hand_normals.reshape(-1, 2) @ R.T
    o_h = np.asarray(scene.hand.position, dtype=float)
    points = np.vstack((env_p, hand_p, o_h[None, :], np.zeros((1, 2))))
    if scene.object is not None:
        w, h = scene.object.size
        corners = scene.object.pose.apply(np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2)
        points = np.vstack((points, corners))
    extent = float(max(np.ptp(points[:, 0]), np.ptp(points[:, 1]), 1e-3))
    glyph = 0.22 * extent

    fig = _new_figure(11.5, 6.8)
    ax, side = fig.subplots(1, 2, width_ratios=(1.3, 1.0))
    if scene.object is not None:
        ax.add_patch(
            Polygon(corners, closed=True, facecolor=_COLOURS["object"], edgecolor="black", lw=1.2)
        )

    def arrow(start: np.ndarray, vec: np.ndarray, colour: str, style: str = "-|>", **kw: Any):
        ax.annotate(
            "",
            xy=_xy(start + vec),
            xytext=_xy(start),
            arrowprops={"arrowstyle": style, "color": colour, "lw": 1.8, **kw},
        )

    def frame(origin: np.ndarray, rot: np.ndarray, name: str, colour: str, size: float) -> None:
        for k, axis in enumerate(("x", "y")):
            arrow(origin, size * rot[:, k], colour, "->")
            at = origin + 1.12 * size * rot[:, k] + 0.1 * size * rot[:, 1 - k] * (1 - 2 * k)
            ax.text(*_xy(at), f"${axis}_{name}$", color=colour, ha="center", va="center")
        ax.plot(*origin, "o", color=colour, ms=4)
        ax.text(
            *_xy(origin - 0.16 * size * (rot[:, 0] + rot[:, 1])),
            name,
            color=colour,
            ha="center",
            va="center",
            fontsize=11,
            fontweight="bold",
        )

    frame(np.zeros(2), np.eye(2), "W", "black", 0.6 * glyph)
    if scene.object is not None:
        frame(
            np.asarray(scene.object.pose.position),
            scene.object.pose.rotation,
            "O",
            "#9467bd",
            0.45 * glyph,
        )
    frame(o_h, R, "H", "#d62728", 0.7 * glyph)

    tags = _contact_tags(len(env_p), len(hand_p))
    k = 0
    for group, ps, ns in (("env", env_p, env_n), ("hand", hand_p, hand_n)):
        colour = _COLOURS[group]
        for p, n in zip(ps, ns, strict=True):
            t = np.array([-n[1], n[0]])
            arrow(p, 0.55 * glyph * n, colour)
            arrow(p, 0.55 * glyph * t, colour, "-|>", ls="--")
            ax.plot(*p, "o", color=colour, ms=6, mec="black", mew=0.6)
            ax.text(
                *_xy(p + 0.45 * glyph * n - 0.12 * glyph * t),
                "n",
                color=colour,
                ha="center",
                va="center",
            )
            ax.text(
                *_xy(p + 0.45 * glyph * t + 0.1 * glyph * n),
                "$t_L$",
                color=colour,
                ha="center",
                va="center",
            )
            ax.text(
                *_xy(p - 0.3 * glyph * n - 0.25 * glyph * t),
                tags[k],
                color=colour,
                ha="center",
                va="center",
                fontweight="bold",
            )
            k += 1
    # lever arms from H's origin to the environment contacts
    lines = ["velocity rows of the object point at each", "environment contact (v_O in H):"]
    for i, p in enumerate(env_p):
        r, row_x, row_y = _point_rows(scene, p)
        ax.plot(*zip(o_h, p, strict=True), ls=":", color=_COLOURS["grey"], lw=1.2)
        ax.text(
            *_xy(o_h + 0.55 * (p - o_h)),
            f"$r_{{e{i + 1}}}$",
            color=_COLOURS["grey"],
            ha="center",
            va="bottom",
        )
        lines += [
            f"e{i + 1}: r = ({r[0]:.4g}, {r[1]:.4g}) m in H",
            f"  along x_H: {_row_text(row_x)}",
            f"  along y_H: {_row_text(row_y)}",
        ]
    lines += ["", "v_point = v + ω ẑ × r = (v_x − ω r_y, v_y + ω r_x)", ""]
    if scene.goal is not None:
        lines.append("goal G V = b, V = [v_O; v_H] in H:")
        for row, b in zip(scene.goal.G, scene.goal.b, strict=True):
            lines.append("  [" + ", ".join(f"{x + 0.0:.4g}" for x in row) + f"] · V = {b:g}")
    lines += [
        "",
        "n: unit normal INTO the object",
        "t_L = ẑ × n: the object slides along t_L",
        "  in letter l (left), against it in r (right),",
        "  relative to the table (e) or the hand (h)",
        "W world, O object (box centre), H hand",
    ]
    side.axis("off")
    note = side.text(
        0.0,
        1.0,
        "\n".join(lines),
        va="top",
        ha="left",
        fontsize=9.5,
        family="monospace",
        transform=side.transAxes,
    )
    note.set_in_layout(False)  # the side panel is only a text block: keep the plot's labels
    pad = 0.25 * extent
    ax.set_xlim(points[:, 0].min() - pad, points[:, 0].max() + pad)
    ax.set_ylim(points[:, 1].min() - pad, points[:, 1].max() + pad)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x in W (m)")
    ax.set_ylabel("y in W (m)")
    fig.suptitle(f"{scene.name}: frames, inward normals n, left tangents $t_L$")
    _save(fig, path)


# ----------------------------------------------------------------------- cones
#: Plot axes (x, y, z) of the wrench coordinates (f_x, f_y, τ/L): f_y is drawn
#: vertical, since the contact normals of the bundled scenes, and so the cones, point
#: mostly along ±y.
_PLOT_AXES = (0, 2, 1)


#: Margin around the unit-length cones (in the wrench units of the axes).
_CONE_PAD = 0.1

#: Smallest axis range of the cone plot, so that a cone lying in a plane still shows
#: the third axis.
_CONE_MIN_RANGE = 0.6
#: Rounding allowed beyond unit length in a cone drawing: its points are unit rays and
#: arcs between them (a few operations on unit vectors, errors near 1e-16).
_UNIT_CUT_TOL = 1e-9


def _draw_cone(ax: Any, cone: Cone, colour: str, alpha: float, lw: float, ls: str) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    lines, faces = _cone_geometry(cone)
    for seg in lines:
        seg = seg[:, _PLOT_AXES]
        ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], color=colour, lw=lw, ls=ls)
    if faces:
        ax.add_collection3d(
            Poly3DCollection(
                [f[:, _PLOT_AXES] for f in faces],
                facecolor=colour,
                edgecolor=colour,
                alpha=alpha,
                lw=0.3,
            )
        )


def plot_cones(scene: Scene, mode: str, path: str | os.PathLike[str]) -> None:
    """Draw ``C_e``, ``C_h`` and ``C_m`` of ``mode`` in the scaled wrench space (Figs. 3–4).

    The cones are those of :func:`planner_service.core.planner.analyze`:
    ``space.wrench_cones(mode)`` and ``mode_cones[mode]``, in H, scaled
    ``(f_x, f_y, τ/L)`` (docs/method.md §2, §4), cut at unit length.

    Raises
    ------
    PlannerError
        If ``mode`` is not a mode of the scene (:class:`InfeasibleModeError` if it
        cannot occur).
    ValueError
        If the suffix of ``path`` is not supported.
    """
    from matplotlib.patches import Patch
    from matplotlib.ticker import MaxNLocator

    figure_format(path)
    a = _mode_cones_or_fail(scene, mode)
    ce, ch = a.space.wrench_cones(mode)
    cm = a.mode_cones[mode]
    fig = _new_figure(7.5, 6.8)
    ax = fig.add_subplot(projection="3d")
    # C_m lies in both others and often equals one of them: drawn first, wide and
    # translucent, with the others' rays dashed on top so that all three stay visible.
    entries = [
        (cm, _COLOURS["mode"], 0.45, 4.0, "-", r"$C_m = C_e \cap C_h$"),
        (ce, _COLOURS["env"], 0.14, 1.8, "--", r"$C_e$ environment"),
        (ch, _COLOURS["hand"], 0.14, 1.8, "--", r"$C_h$ hand"),
    ]
    handles = []
    for cone, colour, alpha, lw, ls, label in entries:
        _draw_cone(ax, cone, colour, alpha, lw, ls)
        shown = "{0}" if cone.is_zero else cone.kind
        handles.append(Patch(facecolor=colour, alpha=max(alpha, 0.35), label=f"{label} ({shown})"))
    handles = handles[1:] + handles[:1]
    ax.scatter([0], [0], [0], color="black", s=10)
    # Limits: the drawn geometry and the origin, padded, at one scale on all axes.
    drawn = [np.zeros((1, 3))]
    for cone in (ce, ch, cm):
        lines, faces = _cone_geometry(cone)
        drawn += lines + faces
    pts = np.vstack(drawn)[:, _PLOT_AXES]
    if not np.all(np.abs(pts) <= 1.0 + _UNIT_CUT_TOL):  # cut at unit length: |x| <= 1
        raise RuntimeError(
            f"cone drawing of mode {mode!r} of {scene.name!r} leaves the unit ball: "
            f"max |x| = {np.abs(pts).max()!r}; C_e {ce.arrays!r}, C_h {ch.arrays!r}, "
            f"C_m {cm.arrays!r}"
        )
    lo = np.minimum(pts.min(axis=0), 0.0) - _CONE_PAD
    hi = np.maximum(pts.max(axis=0), 0.0) + _CONE_PAD
    short = np.maximum(_CONE_MIN_RANGE - (hi - lo), 0.0) / 2  # flat cones keep some depth
    lo, hi = lo - short, hi + short
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(hi - lo))
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):  # legible ticks on the short τ/L axis too
        axis.set_major_locator(MaxNLocator(nbins=5))
    for i in range(3):  # the coordinate axes through the origin, inside the box
        e = np.zeros((2, 3))
        e[:, i] = (lo[i], hi[i])
        ax.plot(e[:, 0], e[:, 1], e[:, 2], color="black", lw=0.5, alpha=0.4)
    names = (r"$f_x$ (N, unit rays)", r"$f_y$ (N, unit rays)", r"$\tau / L$ (N, unit rays)")
    ax.set_xlabel(names[_PLOT_AXES[0]])
    ax.set_ylabel(names[_PLOT_AXES[1]])
    ax.set_zlabel(names[_PLOT_AXES[2]], labelpad=10)
    ax.view_init(elev=22, azim=-62)
    L = a.system.characteristic_length
    if cm.is_zero:
        margin = r"F-infeasible: $C_e \cap C_h = \{0\}$"
    else:
        margin = rf"$\Phi_g$ = {_angle_text(a.phi_g[mode])} rad"
    ax.set_title(
        f"{scene.name}, mode {mode}: wrench cones in H, scaled (L = {L:g} m)\n{margin}",
        fontsize=11,
    )
    ax.legend(handles=handles, loc="upper left", fontsize=9)
    _save(fig, path)


# ----------------------------------------------------------------------- projection
def _stamped(scene: Scene, mode: str | None) -> Candidate:
    """The candidate of ``mode`` (WrenchStamping) or of Algorithm 1's choice."""
    from planner_service.core.planner import select, stamp
    from planner_service.core.wrench_stamping import Status

    if mode is None:
        best = select(scene).best
        if best is None:
            raise PlannerError(
                "mode",
                "Algorithm 1 finds no mode with Ψ > 0, so there is no force choice to "
                "draw; give one with --mode",
                source=scene.name,
            )
        return best
    cand = stamp(scene, mode).candidates[0]
    if cand.status != Status.SOLUTION:
        raise PlannerError(
            "mode",
            f"{mode!r} is not a WrenchStamping solution ({cand.status}: "
            f"{Status(cand.status).text}), so it has no force-controlled subspace to draw",
            source=scene.name,
        )
    return cand


def _set_segments(s: AngularSet, radius: float = 1.0) -> list[np.ndarray]:
    """Polylines (k, 2) of the directions of an angular set at ``radius``."""
    out = []
    for start, width in s.arcs:
        if width <= 0:
            out.append(radius * np.array([[math.cos(start), math.sin(start)]]))
        else:
            t = np.linspace(start, start + width, max(2, math.ceil(width * _ARC_SAMPLES_PER_RAD)))
            out.append(radius * np.column_stack((np.cos(t), np.sin(t))))
    return out


def _draw_angular(ax: Axes, s: AngularSet, colour: str, radius: float, alpha: float) -> None:
    """An angular set in R^2: sectors (arcs) or rays (points) from the origin."""
    from matplotlib.patches import Polygon

    for seg in _set_segments(s, radius):
        if len(seg) == 1:
            ax.plot([0, seg[0, 0]], [0, seg[0, 1]], color=colour, lw=7, alpha=0.6)
            ax.plot(*seg[0], "o", color=colour, ms=6)
        else:
            ax.add_patch(
                Polygon(np.vstack(([0, 0], seg)), closed=True, fc=colour, alpha=alpha, lw=0)
            )
            ax.plot(seg[:, 0], seg[:, 1], color=colour, lw=4, solid_capstyle="butt")


def _interval(s: AngularSet) -> list[tuple[float, float]]:
    """The directions of a 1-D angular set as segments of the line: 0 → [0, 1], π → [-1, 0]."""
    return [(0.0, 1.0) if math.cos(start) > 0 else (-1.0, 0.0) for start, _ in s.arcs]


def _rows_text(rows: np.ndarray) -> str:
    return "\n".join(
        f"$P_{i + 1}$ = (" + ", ".join(f"{x:+.3f}" for x in r) + ")" for i, r in enumerate(rows)
    )


def plot_projection(scene: Scene, path: str | os.PathLike[str], *, mode: str | None = None) -> None:
    """Draw the choice of force of WrenchStamping (paper Fig. 5).

    The projections ``P(C_m*)`` of the mode's cone and ``P(C_m)`` of every compatible
    F-feasible mode onto the force-controlled subspace ``P = R_a^(af)`` (a line with
    intervals for ``n_af = 1``, the unit circle with arcs for ``n_af = 2``), the chosen
    direction ``a`` (``η_af = −K_F a``) and Φ_c. Without ``mode``, the mode Algorithm 1
    selects.

    Raises
    ------
    PlannerError
        If the scene has no goal, ``mode`` is not a mode of the scene or not a
        WrenchStamping solution, or (without ``mode``) Algorithm 1 finds no solution.
    ValueError
        If the suffix of ``path`` is not supported.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from planner_service.core.planner import analyze
    from planner_service.core.wrench_stamping import force_projections

    figure_format(path)
    cand = _stamped(scene, mode)
    hfvc = cand.hfvc
    assert hfvc is not None  # a solution carries its control
    m = cand.mode
    n_af = hfvc.n_af
    if n_af == 0:
        raise PlannerError(
            "mode",
            f"{m!r} is controlled in velocity only (n_af = 0): no force-controlled "
            "subspace to draw",
            source=scene.name,
        )
    proj = force_projections(analyze(scene), m, hfvc)
    eta = np.asarray(hfvc.eta_af, dtype=float)
    direction = -eta / np.linalg.norm(eta) if np.linalg.norm(eta) > _ZERO else None
    others = list(proj.others.items())
    colours = {name: _OTHER_COLOURS[i % len(_OTHER_COLOURS)] for i, (name, _) in enumerate(others)}
    rows = [(m, proj.goal, _COLOURS["mode"])] + [(n, s, colours[n]) for n, s in others]
    handles: list[Artist] = [
        Patch(fc=_COLOURS["mode"], alpha=0.6, label=f"$P(C_m)$ of {m} (goal mode)")
    ]
    handles += [
        Patch(fc=colours[name], alpha=0.5, label=f"$P(C_m)$ of {name} (compatible)")
        for name, _ in others
    ]
    if not others:
        handles.append(Patch(fc="none", ec="none", label="no other compatible mode"))
    handles.append(
        Line2D([], [], color="black", lw=2, marker=">", label=r"chosen $a$ ($\eta_{af} = -K_F a$)")
    )
    if n_af == 2:
        # With competitors, a second panel unrolls the angle: Φ_c is often a few degrees.
        if others:
            fig = _new_figure(12.0, 6.4)
            ax, unrolled = fig.subplots(1, 2, width_ratios=(1.0, 1.05))
        else:
            fig = _new_figure(7.5, 7.0)
            ax, unrolled = fig.add_subplot(), None
        t = np.linspace(0, 2 * math.pi, 181)
        ax.plot(np.cos(t), np.sin(t), color=_COLOURS["grey"], lw=0.8, ls="--")
        for i, (name, s) in enumerate(others):
            _draw_angular(ax, s, colours[name], 1.0 + _RING_STEP * (i + 1), 0.18)
        _draw_angular(ax, proj.goal, _COLOURS["mode"], 1.0, 0.35)
        if direction is not None:
            ax.annotate(
                "",
                xy=_xy(0.95 * direction),
                xytext=(0, 0),
                arrowprops={"arrowstyle": "-|>", "color": "black", "lw": 1.8},
            )
            ax.text(*_xy(direction + 0.06 * _unit(direction)), "a", fontsize=12)
        r = 1.0 + _RING_STEP * (len(others) + 1) + 0.15
        ax.set_xlim(-r, r)
        ax.set_ylim(-r, r)
        ax.set_aspect("equal")
        ax.axhline(0, color="black", lw=0.4)
        ax.axvline(0, color="black", lw=0.4)
        ax.set_xlabel(r"$P_1 \cdot w$ (N, unit directions)")
        ax.set_ylabel(r"$P_2 \cdot w$ (N, unit directions)")
        if unrolled is not None:
            ax.set_title("unit circle of the force-controlled plane", fontsize=10)
            theta = (
                math.atan2(direction[1], direction[0])
                if direction is not None
                else proj.goal.middle()
            )
            _draw_unrolled(unrolled, rows, theta, cand.phi_c, direction is not None)
    else:
        fig = _new_figure(7.5, 4.6)
        ax = fig.add_subplot()
        for y, (_, s, colour) in enumerate(rows):
            for lo, hi in _interval(s):
                ax.plot([lo, hi], [-y, -y], color=colour, lw=10, alpha=0.6, solid_capstyle="butt")
            if s.is_empty:
                ax.plot([0], [-y], "o", color=colour)
        if direction is not None:
            ax.annotate(
                "",
                xy=(0.9 * float(direction[0]), 0.35),
                xytext=(0, 0.35),
                arrowprops={"arrowstyle": "-|>", "color": "black", "lw": 2},
            )
            ax.text(0.45 * float(direction[0]), 0.45, "a", ha="center", fontsize=12)
        ax.axvline(0, color="black", lw=0.6)
        ax.set_yticks([-y for y in range(len(rows))], [name for name, _, _ in rows])
        ax.set_ylim(-len(rows) + 0.4, 0.9)
        ax.set_xlim(-1.3, 1.3)
        ax.set_xlabel(r"$P_1 \cdot w$ (N, unit directions)")
        ax.set_ylabel("mode")
        ax.grid(True, alpha=0.3)
    ax.text(
        0.01,
        0.01,
        r"$P = R_a^{(af)}$ on $(f_x, f_y, \tau/L)$:" + "\n" + _rows_text(hfvc.scaled_force_rows),
        transform=ax.transAxes,
        fontsize=8,
        va="bottom",
        family="monospace",
    )
    ax.grid(True, alpha=0.3)
    fig.suptitle(
        f"{scene.name}, mode {m}: projections onto the force-controlled subspace "
        f"($n_{{af}}$ = {n_af})\n"
        rf"$\Phi_c$ = {_angle_text(cand.phi_c)} rad, $\Psi$ = {_angle_text(cand.psi)} rad"
        + (" (no competing mode)" if math.isinf(cand.phi_c) else ""),
        fontsize=11,
    )
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize=9, frameon=False)
    _save(fig, path)


#: Radial step between the rings on which competing projections are drawn.
_RING_STEP = 0.09

#: The unrolled-angle panel shows at least this window (rad) around the chosen
#: direction, so that narrow sets are not blown up to a misleading width.
_MIN_WINDOW = 0.3


def _wrap(angle: float) -> float:
    """``angle`` in (−π, π]."""
    return math.pi - (math.pi - angle) % (2 * math.pi)


def _unrolled_pieces(s: AngularSet, theta: float) -> list[tuple[float, float]]:
    """The arcs of ``s`` as intervals of angle offsets from ``theta`` in [−π, π]."""
    out = []
    for start, width in s.arcs:
        lo = _wrap(start - theta)
        hi = lo + width
        if hi > math.pi:
            out += [(lo, math.pi), (-math.pi, min(hi - 2 * math.pi, math.pi))]
        else:
            out.append((lo, hi))
    return out


def _draw_unrolled(
    ax: Axes,
    rows: Sequence[tuple[str, AngularSet, str]],
    theta: float,
    phi_c: float,
    chosen: bool,
) -> None:
    """Each projection as intervals of angle (offset from the chosen direction), one row
    per mode: the narrow angles of Φ_c become readable."""
    ends = [0.0]
    for y, (_, s, colour) in enumerate(rows):
        for lo, hi in _unrolled_pieces(s, theta):
            if hi - lo <= 0:
                ax.plot([lo], [-y], "D", color=colour, ms=8)
            else:
                ax.plot([lo, hi], [-y, -y], color=colour, lw=10, alpha=0.6, solid_capstyle="butt")
            ends += [lo, hi]
    if chosen:
        ax.axvline(0, color="black", lw=1.4, ls="--")
        ax.text(0, 0.6, "a ", ha="right", va="center", fontsize=12)
    if math.isfinite(phi_c) and len(rows) > 1:
        near = min(
            (e for _, s, _ in rows[1:] for piece in _unrolled_pieces(s, theta) for e in piece),
            key=lambda e: abs(abs(e) - phi_c),
        )
        ax.annotate(
            "",
            xy=(near, 0.35),
            xytext=(0, 0.35),
            arrowprops={"arrowstyle": "<->", "color": "black", "lw": 1.2},
        )
        ax.text(near / 2, 0.42, r"$\Phi_c$", ha="center", va="bottom", fontsize=11)
        ends.append(near)
    lo, hi = min(ends), max(ends)
    pad = max(0.15 * (hi - lo), 0.5 * max(_MIN_WINDOW - (hi - lo), 0.0))
    ax.set_xlim(max(lo - pad, -math.pi - 0.05), min(hi + pad, math.pi + 0.05))
    ax.set_yticks([-y for y in range(len(rows))], [name for name, _, _ in rows])
    ax.set_ylim(-len(rows) + 0.4, 0.9)
    ax.set_xlabel("angle from the chosen direction a (rad)")
    ax.set_ylabel("mode")
    ax.grid(True, alpha=0.3)
    ax.set_title("the same sets, angle unrolled", fontsize=10)


# ----------------------------------------------------------------------- Algorithm 2
def _unit_of(name: str) -> str:
    """Unit of a parameter by its name (docs/method.md §8 naming scheme)."""
    last = name.rsplit(".", 1)[-1]
    if last in ("x", "y"):
        return "m"
    if last in ("angle", "normal_angle"):
        return "rad"
    return "–"  # friction coefficients


def _labels(names: Iterable[str]) -> list[str]:
    return [f"{n} ({_unit_of(n)})" for n in names]


def _phi(x: Any) -> float:
    """A JSON margin: null stands for +∞ (as in the planner's JSON)."""
    return math.inf if x is None else float(x)


def plot_optimization_trace(result: Mapping[str, Any], path: str | os.PathLike[str]) -> None:
    """Draw an Algorithm 2 run (paper Fig. 8): parameters and Φ_g per iteration.

    Parameters
    ----------
    result : dict
        The JSON of ``planner-service optimize``: ``scene``, ``mode``, ``parameters``
        (names), ``iterations``, ``trace`` (``values``, ``phi_g``, ``kink`` per
        iteration) and ``best`` (``values``, ``phi_g``).
    path : path-like
        ``.png``, ``.svg`` or ``.pdf``.
    """
    figure_format(path)
    names = list(result["parameters"])
    trace = list(result["trace"])
    values = np.array([t["values"] for t in trace], dtype=float).reshape(len(trace), len(names))
    phi = np.array([_phi(t["phi_g"]) for t in trace])
    kinks = np.array([bool(t.get("kink", False)) for t in trace])
    it = np.arange(len(trace))
    best = result["best"]
    best_values = np.asarray(best["values"], dtype=float)
    match = [i for i in range(len(trace)) if np.allclose(values[i], best_values)]
    best_it = match[0] if match else int(np.argmax(phi)) if len(phi) else 0

    # One panel per unit (m, rad, friction): values of different units share no axis.
    units = list(dict.fromkeys(_unit_of(n) for n in names)) or ["–"]
    fig = _new_figure(7.5, 3.0 + 2.2 * len(units))
    *tops, bottom = fig.subplots(len(units) + 1, 1, sharex=True)
    colours = [f"C{j % 10}" for j in range(len(names))]
    for top, unit in zip(tops, units, strict=True):
        for j, name in enumerate(names):
            if _unit_of(name) != unit:
                continue
            top.plot(it, values[:, j], lw=1.6, color=colours[j], label=name)
            top.plot([best_it], [best_values[j]], "*", color=colours[j], ms=12, mec="black")
        top.set_ylabel(f"parameter ({unit})" if unit != "–" else "parameter (–)")
        top.legend(fontsize=9, loc="best")
        top.grid(True, alpha=0.3)
    bottom.plot(it, phi, color=_COLOURS["mode"], lw=1.6, label=r"$\Phi_g$")
    if kinks.any():
        bottom.plot(it[kinks], phi[kinks], "x", color=_COLOURS["bad"], ms=7, label="kink")
    bottom.plot(
        [best_it],
        [_phi(best["phi_g"])],
        "*",
        color="gold",
        ms=14,
        mec="black",
        label=rf"best $\Phi_g$ = {_angle_text(_phi(best['phi_g']))} rad",
    )
    bottom.set_xlabel("iteration")
    bottom.set_ylabel(r"$\Phi_g$ (rad)")
    bottom.grid(True, alpha=0.3)
    bottom.legend(fontsize=9, loc="best")
    fig.suptitle(
        f"{result['scene']}, mode {result['mode']}: Algorithm 2, "
        f"{int(result['iterations'])} iterations"
    )
    _save(fig, path)


def _feasible(sample: Mapping[str, Any]) -> bool:
    """Φ_g > 0 and, when the nominal control was checked, a WrenchStamping solution."""
    from planner_service.core.wrench_stamping import Status

    status = sample.get("status")
    return _phi(sample["phi_g"]) > 0 and (status is None or status == Status.SOLUTION)


def plot_parameter_map(result: Mapping[str, Any], path: str | os.PathLike[str]) -> None:
    """Draw a feasible-parameter map (paper Fig. 9).

    Two parameters: a scatter, green where the mode holds (Φ_g > 0 and, when a
    status is given, the nominal control's status is ``solution``), red where Φ_g = 0,
    grey where Φ_g > 0 but the nominal control fails; the nominal point black. One
    parameter: Φ_g (and Ψ when given) against it. Three or more: the first two.

    Parameters
    ----------
    result : dict
        The JSON of ``planner-service range``: ``scene``, ``mode``, ``parameters``,
        ``nominal`` (``values``, ``phi_g``) and ``samples`` (``values``, ``phi_g``,
        ``status``, ``psi``).
    path : path-like
        ``.png``, ``.svg`` or ``.pdf``.
    """
    figure_format(path)
    names = list(result["parameters"])
    samples = list(result["samples"])
    nominal = result["nominal"]
    nom = np.asarray(nominal["values"], dtype=float)
    x = np.array([s["values"] for s in samples], dtype=float).reshape(len(samples), len(names))
    phi = np.array([_phi(s["phi_g"]) for s in samples])
    ok = np.array([_feasible(s) for s in samples], dtype=bool)
    lost = phi <= 0
    failed = ~ok & ~lost
    labels = _labels(names)
    n_ok = int(ok.sum())
    fig = _new_figure(7.0, 6.0 if len(names) >= 2 else 5.0)
    ax = fig.add_subplot()
    title = f"{result['scene']}, mode {result['mode']}: feasible parameters"
    summary = f"{n_ok} of {len(samples)} samples feasible"
    if len(names) == 1:
        order = np.argsort(x[:, 0])
        xs = x[order, 0]
        finite = np.where(np.isfinite(phi[order]), phi[order], np.nan)
        ax.plot(xs, finite, color=_COLOURS["mode"], lw=1.4, label=r"$\Phi_g$")
        ax.scatter(
            xs[ok[order]],
            finite[ok[order]],
            color=_COLOURS["mode"],
            s=12,
            zorder=3,
            label="feasible",
        )
        ax.scatter(
            xs[~ok[order]],
            np.nan_to_num(finite[~ok[order]]),
            color=_COLOURS["bad"],
            s=12,
            zorder=3,
            label="infeasible",
        )
        psi = [s.get("psi") for s in samples]
        if any(p is not None for p in psi):
            pv = np.array([np.nan if p is None else float(p) for p in psi])[order]
            ax.plot(xs, pv, color="#9467bd", lw=1.2, ls="--", label=r"$\Psi$ (nominal control)")
        ax.plot(nom[0], _phi(nominal["phi_g"]), "o", color="black", ms=7, label="nominal")
        ax.set_xlabel(labels[0])
        ax.set_ylabel("margin (rad)")
    else:
        checked = any(smp.get("status") is not None for smp in samples)
        for mask, colour, text in (
            (
                ok,
                _COLOURS["mode"],
                r"feasible ($\Phi_g$ > 0, nominal HFVC holds)" if checked else r"$\Phi_g$ > 0",
            ),
            (lost, _COLOURS["bad"], r"$\Phi_g$ = 0 (no force balance)"),
            (failed, _COLOURS["grey"], r"$\Phi_g$ > 0, nominal HFVC fails"),
        ):
            if mask.any():
                ax.scatter(
                    x[mask, 0], x[mask, 1], s=10, color=colour, label=f"{text}: {int(mask.sum())}"
                )
        ax.plot(nom[0], nom[1], "o", color="black", ms=8, label="nominal")
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        if len(names) > 2:
            summary += f"; first 2 of {len(names)} parameters shown"
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{title}\n{summary}", fontsize=11)
    fig.legend(loc="outside lower center", ncols=2, fontsize=9, frameon=False)
    _save(fig, path)


# ----------------------------------------------------------------------- disturbance margin
#: Unbounded margins, and margins beyond the radial cap, are drawn on a ring this
#: factor outside the largest margin shown.
_UNBOUNDED_RING = 1.15

#: Radial cap of the polar plot: this many times the median finite margin. Near a
#: direction where the disturbance only presses the object into its cones the margin
#: grows without bound (hundreds of N at one angle); uncapped, that spike flattens
#: every other direction into the centre.
_POLAR_CAP_FACTOR = 3.0


def plot_disturbance_polar(result: Mapping[str, Any], path: str | os.PathLike[str]) -> None:
    """Draw the disturbance margin of a plan over force directions (docs/method.md §9).

    A polar plot in W: at each force direction (the angle of the force acting at the
    object's centre) the largest force in N the mode still balances; unbounded
    directions sit on a dotted ring outside the largest finite margin. The weight's
    direction (−y) is marked with the margin along it and the weight ``m g`` as a
    dashed circle; the pure-torque margins are written beside the plot.

    Parameters
    ----------
    result : dict
        The JSON of ``planner-service disturbance``: ``scene``, ``mode``, ``psi``,
        ``weight``, ``weight_load``, ``point``, ``margins`` (``kind``, ``angle``,
        ``margin``, ``unit``) with at least one ``kind == "force"`` entry.
    path : path-like
        ``.png``, ``.svg`` or ``.pdf``.

    Raises
    ------
    ValueError
        If there is no polar sweep in ``result`` or the suffix of ``path`` is not supported.
    """
    figure_format(path)
    margins = list(result["margins"])
    force = sorted(
        (m for m in margins if m["kind"] == "force"),
        key=lambda m: float(m["angle"]) % (2 * math.pi),
    )
    if not force:
        raise ValueError("result: margins: no polar sweep (kind 'force') to draw")
    theta = np.array([float(m["angle"]) % (2 * math.pi) for m in force])
    r = np.array([_phi(m["margin"]) for m in force])
    finite = r[np.isfinite(r)]
    gravity = [m for m in margins if m["kind"] == "gravity"]
    weight = result.get("weight")
    extra = [_phi(g["margin"]) for g in gravity] + ([float(weight)] if weight else [])
    cap = _POLAR_CAP_FACTOR * float(np.median(finite)) if finite.size else math.inf
    shown = [x for x in (*finite.tolist(), *extra) if math.isfinite(x) and x <= cap]
    top = max(shown, default=1.0) or 1.0
    ring = _UNBOUNDED_RING * top
    beyond = ~np.isfinite(r) | (r > cap)  # drawn on the ring, value written beside
    drawn = np.where(beyond, ring, r)

    fig = _new_figure(7.0, 6.2)
    ax: Any = fig.add_subplot(projection="polar")  # PolarAxes: set_theta_*, set_rlim
    closed_t = np.append(theta, theta[0] + 2 * math.pi)
    closed_r = np.append(drawn, drawn[0])
    ax.fill(closed_t, closed_r, color=_COLOURS["mode"], alpha=0.18, lw=0)
    ax.plot(closed_t, closed_r, color=_COLOURS["mode"], lw=1.8, label="margin (N)")
    ax.plot(theta[~beyond], r[~beyond], "o", color=_COLOURS["mode"], ms=3)
    if beyond.any():
        ring_t = np.linspace(0, 2 * math.pi, 361)
        ax.plot(ring_t, np.full_like(ring_t, ring), ":", color=_COLOURS["grey"], lw=1)
        ax.plot(
            theta[beyond],
            drawn[beyond],
            "^",
            color=_COLOURS["mode"],
            ms=6,
            label=f"beyond {top:.3g} N (value written)",
        )
        for t, v in zip(theta[beyond], r[beyond], strict=True):
            ax.text(
                t,
                ring * 1.07,
                "+∞" if math.isinf(v) else f"{v:.0f}",
                fontsize=7,
                ha="center",
                va="center",
                color=_COLOURS["mode"],
            )
    if weight:
        circle_t = np.linspace(0, 2 * math.pi, 361)
        ax.plot(
            circle_t,
            np.full_like(circle_t, float(weight)),
            "--",
            color=_COLOURS["grey"],
            lw=1,
            label=f"object weight m g = {float(weight):.3g} N",
        )
    if weight and not gravity:  # the weight's direction, even without its margin
        ax.annotate(
            "gravity",
            xy=(1.5 * math.pi, 0.35 * ring),
            xytext=(0.0, 0.0),
            arrowprops={"arrowstyle": "-|>", "color": _COLOURS["bad"], "lw": 1.4},
            color=_COLOURS["bad"],
            fontsize=8,
            ha="left",
            va="top",
        )
    for g in gravity:
        gm = _phi(g["margin"])
        ga = float(g["angle"]) % (2 * math.pi)
        gr = gm if gm <= cap else ring
        ax.annotate(
            "",
            xy=(ga, gr),
            xytext=(0.0, 0.0),
            arrowprops={"arrowstyle": "-|>", "color": _COLOURS["bad"], "lw": 1.6},
        )
        ax.plot(
            [ga],
            [gr],
            "*",
            color=_COLOURS["bad"],
            ms=13,
            mec="black",
            label=f"along gravity (−y): {_angle_text(gm)} N",
        )
    ax.set_theta_zero_location("E")
    ax.set_theta_direction(1)
    ax.set_rlim(0, ring * 1.12)
    ax.set_rlabel_position(157.5)
    ax.text(math.radians(157.5), ring * 1.3, "N", ha="center", va="center", fontsize=11)
    ax.grid(True, alpha=0.4)

    lines = []
    for m in margins:
        if m["kind"] == "torque":
            sign = "+" if m["direction"][2] > 0 else "−"
            turn = "counter-clockwise" if sign == "+" else "clockwise"
            lines.append(f"pure torque {sign}τ ({turn}): {_angle_text(_phi(m['margin']))} N·m")
    psi = result.get("psi")
    if psi is not None or "psi" in result:
        lines.append(f"Ψ = {_angle_text(_phi(psi))} rad")
    if result.get("weight_load"):
        lines.append("weight applied as a constant load")
    if lines:
        fig.text(0.01, 0.01, "\n".join(lines), fontsize=9, va="bottom", ha="left")
    px, py = result.get("point", (0.0, 0.0))
    ax.set_title(
        f"{result['scene']}, mode {result['mode']}: disturbance margin\n"
        f"largest force at the object's centre ({px:g}, {py:g}) m, W axes",
        fontsize=11,
    )
    fig.legend(loc="outside lower right", fontsize=9, frameon=False)
    _save(fig, path)
