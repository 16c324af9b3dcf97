"""Read, summarise, plot and re-check MCAP episode logs (:mod:`sgenv.episode_log`).

* :func:`load_episode` reads a log (complete, or cut short by a crash:
  ``EpisodeLog.truncated``) into an :class:`EpisodeLog`; a file that is not MCAP,
  holds a record that does not read (a schema or message that is not valid JSON,
  a channel without its schema), or has no episode channels raises
  :class:`ReplayError`, one line naming the file and the record. A cut file can
  be rewritten as a complete one with ``planner-service log-recover IN OUT``.
* :func:`summarize` -- scene, task, outcome, per-mode agreement, margins, forces.
* :func:`plot` -- the replay plot (:func:`replay_figure`): the wrist wrench (forces
  and torque on their own axes), contact forces, planned vs realized modes, the margins
  Ψ, Φ_g, Φ_c over (simulated) time, and the object's path and pose, to a PNG/SVG/PDF
  (matplotlib, Agg canvas).
* :func:`write_csv` -- the per-period table (``sgenv replay LOG --csv FILE``): one
  row per logged control period, see :func:`csv_table`.
* :func:`check` -- re-run the planner on every logged PlanRequest and list every
  reply that differs from the logged one (numbers compared with ``CHECK_RTOL`` /
  ``CHECK_ATOL``; the planner is deterministic, so any difference is a change
  of the planner or of its inputs).
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import statistics
import tempfile
import textwrap
from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec
import numpy as np

from planner_service.service.mcap_log import McapLog, McapLogError, iter_log
from planner_service.service.messages import Message, MessageError, PlanReply, PlanRequest, decode
from sgenv.episode_log import (
    TOPIC_COMMAND,
    TOPIC_EPISODE,
    TOPIC_REPLY,
    TOPIC_REQUEST,
    TOPIC_STATE,
    TOPIC_STEP,
)
from sgenv.messages import EnvStep, EpisodeInfo, HfvcCommand, RobotState

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "CHECK_ATOL",
    "CHECK_RTOL",
    "Difference",
    "EpisodeLog",
    "ReplayError",
    "check",
    "csv_table",
    "load_episode",
    "plot",
    "replay_figure",
    "summarize",
    "write_csv",
]

# Tolerances of --check. Replies travel as JSON with Python's shortest-repr
# floats (exact round trip), so a deterministic planner reproduces them exactly;
# 1e-9 only absorbs summation-order noise of a different BLAS.
CHECK_RTOL = 1e-9
CHECK_ATOL = 1e-12

_EXPECTED = {
    TOPIC_EPISODE: EpisodeInfo,
    TOPIC_STEP: EnvStep,
    TOPIC_REQUEST: PlanRequest,
    TOPIC_REPLY: PlanReply,
    TOPIC_COMMAND: HfvcCommand,
    TOPIC_STATE: RobotState,
}


class ReplayError(ValueError):
    """The file is not a readable episode log (one line: file and what was found)."""


@dataclass
class EpisodeLog:
    """What :func:`load_episode` recovered.

    Attributes
    ----------
    path : str
    start, end : EpisodeInfo or None
        Header and outcome (``end`` is None in a truncated log).
    steps : list of EnvStep
    requests : list of PlanRequest
    replies : dict of request id -> PlanReply
    commands : list of HfvcCommand
    states : list of RobotState
    complete : bool
        The file ended cleanly (footer read).
    truncation : str or None
        Why reading stopped early.
    damaged : list of str
        Chunks skipped because their checksum or data did not check.
    """

    path: str
    start: EpisodeInfo | None = None
    end: EpisodeInfo | None = None
    steps: list[EnvStep] = dc_field(default_factory=list)
    requests: list[PlanRequest] = dc_field(default_factory=list)
    replies: dict[str, PlanReply] = dc_field(default_factory=dict)
    commands: list[HfvcCommand] = dc_field(default_factory=list)
    states: list[RobotState] = dc_field(default_factory=list)
    complete: bool = False
    truncation: str | None = None
    damaged: list[str] = dc_field(default_factory=list)

    @property
    def truncated(self) -> bool:
        """The file was cut short (no footer), e.g. the writer was killed."""
        return not self.complete

    def readable(self) -> str:
        """What was read, e.g. ``"header, 12 steps, 12 plan requests, no outcome"``."""
        parts = [
            "header" if self.start else "no header",
            f"{len(self.steps)} steps",
            f"{len(self.requests)} plan requests",
            "outcome" if self.end else "no outcome",
        ]
        return ", ".join(parts)


def load_episode(path: str | os.PathLike[str]) -> EpisodeLog:
    """Read an episode log.

    Raises
    ------
    ReplayError
        The file cannot be opened, is empty or not MCAP, holds a record that does
        not read (see :func:`planner_service.service.mcap_log.iter_log`), has no
        episode channels, or holds a message that does not decode (naming topic
        and position).
    """
    where = os.fspath(path)
    ep = EpisodeLog(where)
    raw = McapLog()
    try:
        for i, m in enumerate(iter_log(path, raw)):
            cls = _EXPECTED.get(m.topic)
            if cls is None:
                continue
            try:
                msg: Message = decode(m.data, cls)
            except (
                MessageError,
                ValueError,
            ) as exc:  # ValueError: whatever else a decoder raises on bad data
                raise ReplayError(f"{where}: message {i} on {m.topic}: {exc}") from None
            if isinstance(msg, EpisodeInfo):
                if msg.event == "start":
                    ep.start = msg
                else:
                    ep.end = msg
            elif isinstance(msg, EnvStep):
                ep.steps.append(msg)
            elif isinstance(msg, PlanRequest):
                ep.requests.append(msg)
            elif isinstance(msg, PlanReply):
                ep.replies[msg.request_id] = msg
            elif isinstance(msg, HfvcCommand):
                ep.commands.append(msg)
            elif isinstance(msg, RobotState):
                ep.states.append(msg)
    except McapLogError as exc:
        raise ReplayError(" ".join(str(exc).split())) from None
    ep.complete, ep.truncation, ep.damaged = raw.complete, raw.truncation, list(raw.damaged)
    topics = sorted({t for t, _ in raw.channels.values()})
    if ep.start is None and not ep.steps:
        found = ", ".join(topics) if topics else "no channels"
        cut = f"; reading stopped: {raw.truncation}" if raw.truncation else ""
        raise ReplayError(f"{where}: not an sgenv episode log (found {found}){cut}")
    return ep


def perturbation_line(perturbation: dict[str, Any] | None) -> str:
    """``"nominal physics"`` or the perturbed fields ``"name value, ..."`` of a logged perturbation."""
    from sgenv.perturbation import SimPerturbation

    changed = SimPerturbation(**perturbation).changed() if perturbation else {}
    if not changed:
        return "nominal physics"
    return ", ".join(
        f"{k} {v:.6g}" if isinstance(v, float) else f"{k} {v}" for k, v in changed.items()
    )


def _median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


def summarize(ep: EpisodeLog) -> dict[str, Any]:
    """Plain-data summary of an episode (what ``sgenv replay`` prints)."""
    rest = ep.steps[1:]
    agree = sum(bool(s.agrees) for s in rest)
    table: dict[str | None, dict[str, Any]] = {}
    for s in rest:
        row = table.setdefault(
            s.planned_mode, {"planned": s.planned_mode, "periods": 0, "agree": 0, "realized": {}}
        )
        row["periods"] += 1
        row["agree"] += int(bool(s.agrees))
        row["realized"][s.realized_mode] = row["realized"].get(s.realized_mode, 0) + 1
    rows = sorted(table.values(), key=lambda r: -r["periods"])
    for row in rows:
        row["fraction"] = row["agree"] / row["periods"]
    psi = [s.psi for s in ep.steps if s.psi is not None]
    wrench = np.array([s.hand_wrench for s in ep.steps]) if ep.steps else np.zeros((0, 3))
    header = ep.start
    return {
        "path": ep.path,
        "scene": header.scene["name"] if header else None,
        "task": header.task if header else None,
        "seed": header.seed if header else None,
        "planner": header.planner if header else None,
        # the simulation's perturbation (every SimPerturbation field), None: nominal physics
        "perturbation": header.perturbation if header else None,
        "steps": len(ep.steps),
        "sim_time_s": ep.steps[-1].time_s if ep.steps else 0.0,
        "success": ep.end.success if ep.end else None,
        "reason": ep.end.reason if ep.end else None,
        "agreement": agree / len(rest) if rest else None,
        "agreement_periods": (agree, len(rest)),
        "table": rows,
        "psi_min": min(psi) if psi else None,
        "psi_median": _median(psi),
        "max_abs_wrench": np.max(np.abs(wrench), axis=0).tolist() if len(wrench) else None,
        "plan_ms_median": _median([s.plan_ms for s in ep.steps if s.plan_ms is not None]),
        "plan_requests": len(ep.requests),
        "complete": ep.complete,
        "truncated": ep.truncated,
        "truncation": ep.truncation,
        "damaged_chunks": len(ep.damaged),
    }


# ----------------------------------------------------------------------- plot
# Styles of the margin panel (label, colour, line style, marker, width): Ψ is drawn
# first as a wide translucent band, so the thin Φ line it equals shows inside it.
MARGIN_STYLES: dict[str, tuple[str, str, str, str, float]] = {
    "psi": ("Ψ = min(Φ_g, Φ_c)", "#1f77b4", "-", "none", 7.0),
    "phi_g": ("Φ_g (geometric margin)", "#2ca02c", "-", "s", 1.4),
    "phi_c": ("Φ_c (control margin)", "#d62728", "--", "^", 1.4),
}
# A margin logged as null while a plan exists is +inf (no other compatible mode, or
# Ψ of such a plan): drawn as markers at this fraction of the panel's height.
INF_MARGIN_AXES_Y = 0.94
# ... with the finite values kept below this fraction of the height, clear of them.
INF_MARGIN_HEADROOM = 0.85
# Markers per drawn margin line (markevery): enough to tell the styles apart, few
# enough not to hide the line in a long episode.
MARGIN_MARKERS = 12
# Box outlines drawn in the object-path panel (evenly spaced in time, first and last
# included; the header scene's pose is the first).
PATH_OUTLINES = 5
# Its legend goes this far (points) below the panel: under the tick labels and x label.
PATH_LEGEND_DROP_PT = 30.0
# Characters per line of the replay plot's title (the outcome's reason can be long:
# wrapped to two lines, shortened beyond).
TITLE_WIDTH = 120
# Figure size of the replay plot (in; saved at planner_service.figures.DPI).
REPLAY_FIGSIZE = (13.0, 12.5)


def replay_figure(ep: EpisodeLog) -> Figure:
    """The replay plot of an episode as a matplotlib ``Figure`` (Agg canvas, not saved).

    Left column, over simulated time: the wrist wrench f_H in H (forces f_x, f_y in N;
    torque τ in N·m on its own axis), the contact forces on the object (N; normal solid,
    tangential along t_L dashed), planned and realized modes (periods where they differ
    marked), and the margins Ψ, Φ_g, Φ_c (rad; Φ_c = +∞ shown as markers at the top
    edge). Right column: the object's path in the plane of W with the box outline at a
    few instants (and the hand frame's origin), and the object pose x, y (m) and
    angle (rad) over time.
    """
    from matplotlib.transforms import blended_transform_factory

    from planner_service.figures import _new_figure

    fig = _new_figure(*REPLAY_FIGSIZE)
    grid = fig.add_gridspec(5, 2, width_ratios=(1.55, 1.0))
    ax_force = fig.add_subplot(grid[0, 0])
    ax_tau, ax_contact, ax_mode, ax_margin = (
        fig.add_subplot(grid[k, 0], sharex=ax_force) for k in range(1, 5)
    )
    ax_path = fig.add_subplot(grid[0:3, 1])
    ax_xy = fig.add_subplot(grid[3, 1], sharex=ax_force)
    ax_angle = fig.add_subplot(grid[4, 1], sharex=ax_force)
    steps = ep.steps
    t = np.array([s.time_s for s in steps], dtype=float)

    wrench = np.array([s.hand_wrench for s in steps], dtype=float).reshape(-1, 3)
    ax_force.plot(t, wrench[:, 0], color="#1f77b4", label="f_x")
    ax_force.plot(t, wrench[:, 1], color="#ff7f0e", ls="--", label="f_y")
    ax_force.set_ylabel("wrist force (N)")
    ax_force.set_title("wrist wrench f_H in H (robot on hand)", fontsize=9, loc="left")
    ax_force.legend(loc="best", fontsize="small")
    ax_tau.plot(t, wrench[:, 2], color="#9467bd", label="τ")
    ax_tau.set_ylabel("wrist torque τ (N·m)")
    ax_tau.legend(loc="best", fontsize="small")

    _plot_contact_forces(ep, t, ax_contact)
    _plot_modes(ep, ax_mode)
    _plot_margins(
        ep, ax_margin, blended_transform_factory(ax_margin.transData, ax_margin.transAxes)
    )
    ax_margin.set_xlabel("simulated time (s)")

    pose = np.array([s.object_pose for s in steps], dtype=float).reshape(-1, 3)
    ax_xy.plot(t, pose[:, 0], color="#1f77b4", label="x")
    ax_xy.plot(t, pose[:, 1], color="#ff7f0e", ls="--", label="y")
    ax_xy.set_ylabel("object position (m)")
    ax_xy.set_title("object pose in W (box centre)", fontsize=9, loc="left")
    ax_xy.legend(loc="best", fontsize="small")
    ax_angle.plot(t, pose[:, 2], color="#8c564b", label="angle")
    ax_angle.set_ylabel("object angle (rad)")
    ax_angle.set_xlabel("simulated time (s)")
    ax_angle.legend(loc="best", fontsize="small")
    _plot_path(ep, pose, ax_path)

    for ax in (ax_force, ax_tau, ax_contact, ax_mode, ax_margin, ax_xy, ax_angle, ax_path):
        ax.grid(alpha=0.3)
    for ax in (ax_force, ax_tau, ax_contact, ax_mode, ax_xy):
        ax.tick_params(labelbottom=False)
    title = f"{ep.start.scene['name']} / {ep.start.task}" if ep.start else os.path.basename(ep.path)
    if ep.end is not None and ep.end.reason:
        title += f" ({ep.end.reason})"
    fig.suptitle(textwrap.fill(textwrap.shorten(title, 2 * TITLE_WIDTH), TITLE_WIDTH))
    return fig


def plot(ep: EpisodeLog, out: str | os.PathLike[str]) -> None:
    """Write :func:`replay_figure` to ``out`` (format by suffix: .png, .svg, .pdf).

    Missing folders are created (like ``--log`` and ``--csv``); the file is written
    through a temporary file and a rename, so nothing half-written is left.
    """
    from planner_service.figures import _save

    _save(replay_figure(ep), out)


def _contact_labels(ep: EpisodeLog, n: int) -> list[str]:
    """Legend names of the n logged contacts: stable names (as in the CSV), else e1.. h1.."""
    initial = _initial_names(ep)
    if len(initial) == n:
        return list(initial)
    if ep.start is not None:
        n_e = len(ep.start.scene["contacts"]["environment"])
        if n >= n_e:
            return [f"e{i + 1}" for i in range(n_e)] + [f"h{i + 1}" for i in range(n - n_e)]
    return [f"c{i + 1}" for i in range(n)]


def _plot_contact_forces(ep: EpisodeLog, t: np.ndarray, ax: Any) -> None:
    """Normal (solid) and tangential (dashed) force on the object per contact, N."""
    ax.set_ylabel("contact force (N)")
    ax.set_title("contact forces on the object", fontsize=9, loc="left")
    n = min((len(s.contact_normal_force) for s in ep.steps), default=0)
    if n == 0:
        return
    fn = np.array([s.contact_normal_force[:n] for s in ep.steps], dtype=float)
    ft = np.array([s.contact_tangential_force[:n] for s in ep.steps], dtype=float)
    colours = [f"C{k % 10}" for k in range(n)]
    for k, name in enumerate(_contact_labels(ep, n)):
        ax.plot(t, fn[:, k], color=colours[k], label=name)
        ax.plot(t, ft[:, k], color=colours[k], ls="--", lw=1.0)
    ax.plot([], [], color="#555555", label="normal f_n")
    ax.plot([], [], color="#555555", ls="--", lw=1.0, label="tangential f_t (along t_L)")
    ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize="x-small")


def _plot_modes(ep: EpisodeLog, ax: Any) -> None:
    """Planned mode as a band, realized mode as dots, periods not as planned (``agrees``
    false: another mode, or the same letters over other contacts) as red crosses."""
    steps = ep.steps
    modes = sorted(
        {s.realized_mode for s in steps} | {s.planned_mode for s in steps if s.planned_mode}
    )
    index = {m: i for i, m in enumerate(modes)}
    planned = np.array(
        [index[s.planned_mode] if s.planned_mode else np.nan for s in steps], dtype=float
    )
    t = np.array([s.time_s for s in steps], dtype=float)
    realized = np.array([index[s.realized_mode] for s in steps], dtype=float)
    ms = 5 if len(steps) <= 100 else 2
    if np.isfinite(planned).any():
        ax.plot(
            t, planned, color="#1f77b4", lw=6, alpha=0.3, drawstyle="steps-mid", label="planned"
        )
    ax.plot(t, realized, ls="none", marker="o", ms=ms, color="#333333", label="realized")
    differ = np.array([s.agrees is False for s in steps], dtype=bool)  # as in the summary
    if differ.any():
        ax.plot(
            t[differ],
            realized[differ],
            ls="none",
            marker="x",
            ms=7,
            mew=1.5,
            color="#d62728",
            label=f"not as planned ({int(differ.sum())} periods)",
        )
    ax.set_yticks(range(len(modes)), modes)
    ax.set_ylim(-0.6, len(modes) - 0.4)
    ax.set_ylabel("mode")
    ax.set_title(
        "contact modes (s separates, f fixed, l/r slides left/right)", fontsize=9, loc="left"
    )
    ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize="x-small")


def _plot_margins(ep: EpisodeLog, ax: Any, top_edge: Any) -> None:
    """Ψ (band), Φ_g and Φ_c (rad) over time; +∞ values as markers at the top edge."""
    t = np.array([s.time_s for s in ep.steps], dtype=float)
    has_plan = np.array([s.planned_mode is not None for s in ep.steps], dtype=bool)
    every = max(1, len(t) // MARGIN_MARKERS)
    notes = []
    for key, (label, colour, ls, marker, lw) in MARGIN_STYLES.items():
        values = np.array(
            [np.nan if getattr(s, key) is None else getattr(s, key) for s in ep.steps], dtype=float
        )
        infinite = has_plan & np.isnan(values)
        if np.isfinite(values).any():
            ax.plot(
                t,
                values,
                color=colour,
                ls=ls,
                lw=lw,
                marker=marker,
                markevery=every,
                ms=5,
                alpha=0.35 if key == "psi" else 1.0,
                solid_capstyle="butt",
                label=label,
                gid=key,
            )
        if infinite.any():
            ax.plot(
                t[infinite],
                np.full(int(infinite.sum()), INF_MARGIN_AXES_Y),
                transform=top_edge,
                color=colour,
                ls="none",
                marker=r"$\infty$" if key != "phi_c" else "^",
                markevery=every,
                ms=7,
                clip_on=False,
                label=f"{label.split(' ')[0]} = +∞",
                gid=f"{key}_inf",
            )
            if key == "phi_c":
                notes.append("Φ_c = +∞: no other compatible mode (▲ at the top edge)")
            else:
                notes.append(f"{label.split(' ')[0]} = +∞ drawn at the top edge")
    if notes and ax.lines:  # room above the finite values for the +inf markers
        lo, hi = ax.get_ylim()
        ax.set_ylim(lo, lo + (hi - lo) / INF_MARGIN_HEADROOM)
    if not has_plan.any():
        notes.append("no plan in any period")
    ax.set_ylabel("margin (rad)")
    ax.set_title(
        "stability margins" + (": " + "; ".join(notes) if notes else ""), fontsize=9, loc="left"
    )
    if ax.lines:
        ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize="x-small")


def _box_outline(size: tuple[float, float], pose: np.ndarray) -> np.ndarray:
    """The 5 points (closed) of a box of ``size`` (width, height) at ``pose`` (x, y, angle) in W."""
    w, h = size[0] / 2.0, size[1] / 2.0
    corners = np.array([[-w, -h], [w, -h], [w, h], [-w, h], [-w, -h]])
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return corners @ np.array([[c, s], [-s, c]]) + pose[:2]


def _plot_path(ep: EpisodeLog, pose: np.ndarray, ax: Any) -> None:
    """The object centre's path in W, the box outline at a few instants, the hand origin's path."""
    import matplotlib as mpl
    from matplotlib.transforms import offset_copy

    ax.set_title("object path in W (box outline at a few instants)", fontsize=9, loc="left")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="box")
    if len(pose) == 0:
        return
    times = [s.time_s for s in ep.steps]
    poses = list(pose)
    size: tuple[float, float] | None = None
    if ep.start is not None:
        obj = ep.start.scene["object"]
        size = (float(obj["size"][0]), float(obj["size"][1]))
        start = obj["pose"]
        poses.insert(0, np.array([*start["position"], start["angle"]], dtype=float))
        times.insert(0, 0.0)
        env = np.array(
            [c["position"] for c in ep.start.scene["contacts"]["environment"]], dtype=float
        )
        if len(env):
            ax.plot(
                env[:, 0],
                env[:, 1],
                ls="none",
                marker="^",
                color="k",
                ms=6,
                label="environment contacts (scene)",
            )
    path = np.array(poses)
    ax.plot(path[:, 0], path[:, 1], color="#555555", lw=1.2, label="object centre")
    hand = np.array([s.hand_pose for s in ep.steps], dtype=float).reshape(-1, 3)
    ax.plot(hand[:, 0], hand[:, 1], color="#17becf", ls=":", lw=1.5, label="hand frame H origin")
    if size is not None:
        picks = sorted({round(k) for k in np.linspace(0, len(poses) - 1, PATH_OUTLINES)})
        cmap = mpl.colormaps["viridis"]
        for j, k in enumerate(picks):
            outline = _box_outline(size, poses[k])
            colour = cmap(j / max(1, len(picks) - 1))
            ax.plot(
                outline[:, 0], outline[:, 1], color=colour, lw=1.3, label=f"t = {times[k]:.2f} s"
            )
            ax.plot([poses[k][0]], [poses[k][1]], marker="+", color=colour, ms=8)
    ax.set_anchor("N")  # the equal-aspect panel at the top of its slot, the legend below it
    below_label = offset_copy(ax.transAxes, fig=ax.figure, y=-PATH_LEGEND_DROP_PT, units="points")
    ax.legend(
        loc="upper center",
        bbox_to_anchor=(0.5, 0.0),
        bbox_transform=below_label,
        ncol=2,
        fontsize="x-small",
    )


# ------------------------------------------------------------------------ CSV
# Column suffixes of the logged 3-vectors (docs/method.md §1: poses in W, twists
# and wrenches in H).
_VECTOR_PARTS = {
    "hand_pose": ("x", "y", "angle"),
    "object_pose": ("x", "y", "angle"),
    "object_pose_estimate": ("x", "y", "angle"),
    "hand_twist": ("vx", "vy", "omega"),
    "object_twist": ("vx", "vy", "omega"),
    "hand_wrench": ("fx", "fy", "tau"),
}
# Per-contact lists of EnvStep, written as one column per contact name instead.
_PER_CONTACT = {"contact_normal_force": "fn", "contact_tangential_force": "ft"}


def _initial_names(ep: EpisodeLog) -> tuple[str, ...]:
    """Stable contact names (sgenv.geometry, e.g. ``table:box.c1``) of the header scene's contacts, scene order."""
    if ep.start is None:
        return ()
    from planner_service.core.scene import scene_from_dict
    from sgenv.geometry import ContactModel
    from sgenv.sim import SimConfig

    try:
        scene = scene_from_dict(ep.start.scene, source=f"{ep.path}: header scene")
        return tuple(ContactModel.of(scene, SimConfig().finger_radius).initial_names)
    except ValueError:  # a scene the contact model cannot name: fall back to scene order
        return ()


def _step_contact_names(ep: EpisodeLog, k: int, n: int, initial: tuple[str, ...] = ()) -> list[str]:
    """Names of the n per-contact entries of step k (the initial scene's contacts).

    The stable names of the header scene, else the logged robot state's, else scene order.
    """
    if initial and len(initial) == n:
        return list(initial)
    logged = ep.states[k].contacts if k < len(ep.states) else None
    if logged and len(logged) == n:
        return [str(c["name"]) for c in logged]
    if ep.start is not None:
        n_e = len(ep.start.scene["contacts"]["environment"])
        names = [f"environment[{i}]" for i in range(n_e)] + [f"hand[{i}]" for i in range(n - n_e)]
        if n >= n_e:
            return names
    return [f"contact[{i}]" for i in range(n)]


def _cells(name: str, value: Any, row: dict[str, Any]) -> None:
    """Flatten one logged field into ``row`` (scalars as they are, vectors and maps by part)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        row[name] = value
    elif isinstance(value, dict):
        for key, v in value.items():
            _cells(f"{name}:{key}", v, row)
    elif isinstance(value, list) and value and all(isinstance(v, str) for v in value):
        row[name] = " ".join(value)  # e.g. the contact names of the moment: one cell
    elif isinstance(value, list) and all(
        v is None or isinstance(v, (bool, int, float)) for v in value
    ):
        parts = _VECTOR_PARTS.get(name)
        if parts is not None and len(parts) == len(value):
            for part, v in zip(parts, value, strict=True):
                row[f"{name}_{part}"] = v
        else:
            for i, v in enumerate(value):
                row[f"{name}[{i}]"] = v
    else:  # nested structures: one JSON cell
        row[name] = json.dumps(value, separators=(",", ":"))


def csv_table(ep: EpisodeLog) -> tuple[list[str], list[dict[str, Any]]]:
    """The per-period table of an episode: column names and one row per logged step.

    Every field of the logged ``sgenv/step`` messages (time, stage, planned and
    realized modes, Ψ, Φ_g, Φ_c, the wrist wrench, poses, pose-estimate error,
    whatever the log holds), flattened: 3-vectors as ``<field>_<part>`` (e.g.
    ``hand_wrench_fx``), maps as ``<field>:<key>``, other lists as ``<field>[i]``.
    Lists of names (the contacts of the moment) are one space-separated cell.
    Per contact: ``fn:<name>`` and ``ft:<name>`` (normal and tangential force on
    the object, N, of the scene's contacts: by their stable names, e.g.
    ``table:box.c1``, else the logged robot state's names, else
    ``environment[i]`` / ``hand[i]`` in scene order) and ``planned:<name>`` /
    ``realized:<name>``, the mode letters by stable contact name (the logged
    ``planned_by_name`` / ``realized_by_name``; in a log without them, the mode
    strings' letters over the scene's contacts). Columns appear in order of first
    use; a cell a period does not have is empty.
    """
    rows: list[dict[str, Any]] = []
    columns: dict[str, None] = {}
    initial = _initial_names(ep)
    for k, step in enumerate(ep.steps):
        doc = msgspec.to_builtins(step)
        row: dict[str, Any] = {}
        per_contact = {key: doc.pop(key) for key in _PER_CONTACT if key in doc}
        by_name = {key: doc.pop(f"{key}_by_name", None) for key in ("planned", "realized")}
        for name, value in doc.items():
            _cells(name, value, row)
        n = max((len(v) for v in per_contact.values()), default=0)
        names = _step_contact_names(ep, k, n, initial)
        for key, values in per_contact.items():
            for name, v in zip(
                names, values, strict=False
            ):  # a damaged row may be short: what it has
                row[f"{_PER_CONTACT[key]}:{name}"] = v
        modes = {"planned": step.planned_mode, "realized": step.realized_mode}
        for key, letters in by_name.items():
            mode = modes[key]
            if letters is None and mode is not None and len(mode) == len(names):
                letters = dict(
                    zip(names, mode, strict=True)
                )  # an older log: the mode string over the scene's contacts
            for name, letter in (letters or {}).items():
                row[f"{key}:{name}"] = letter
        rows.append(row)
        columns.update(dict.fromkeys(row))
    return list(columns), rows


def _csv_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)  # shortest round-trip form
    return str(value)


def write_csv(ep: EpisodeLog, out: str | os.PathLike[str]) -> Path:
    """Write :func:`csv_table` to ``out`` (folders created; atomic: temp file, then rename).

    Raises
    ------
    OSError
        The file cannot be written (nothing is left behind).
    """
    path = Path(out)
    if path.is_dir():
        raise IsADirectoryError(21, "is a folder", str(path))
    columns, rows = csv_table(ep)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f)
            writer.writerow(columns)
            for row in rows:
                writer.writerow([_csv_cell(row.get(c)) for c in columns])
        from sgenv.video import set_default_mode

        set_default_mode(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


@dataclass(frozen=True)
class Difference:
    """One reply that did not reproduce."""

    request_id: str
    field: str
    logged: Any
    replayed: Any

    def __str__(self) -> str:
        return (
            f"{self.request_id}: {self.field}: logged {self.logged!r}, re-planned {self.replayed!r}"
        )


def _compare(a: Any, b: Any, path: str, out: list[tuple[str, Any, Any]]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            _compare(a.get(key), b.get(key), f"{path}.{key}" if path else key, out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append((path, f"{len(a)} items", f"{len(b)} items"))
            return
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _compare(x, y, f"{path}[{i}]", out)
    elif isinstance(a, float) and isinstance(b, float) and not isinstance(a, bool):
        if not math.isclose(a, b, rel_tol=CHECK_RTOL, abs_tol=CHECK_ATOL):
            out.append((path, a, b))
    elif a != b:
        out.append((path, a, b))


def check(ep: EpisodeLog, planner: Any | None = None) -> tuple[int, list[Difference]]:
    """Re-plan every logged request; returns (requests checked, differences).

    Parameters
    ----------
    planner : Planner, optional
        Default: a new :class:`~planner_service.core.local.LocalPlanner`.
    """
    from planner_service.core.local import LocalPlanner
    from sgenv.loop import ask

    if planner is None:
        planner = LocalPlanner()
    diffs: list[Difference] = []
    checked = 0
    for request in ep.requests:
        logged = ep.replies.get(request.request_id)
        if logged is None:
            diffs.append(Difference(request.request_id, "reply", "missing from the log", "-"))
            continue
        replayed = ask(planner, request)
        checked += 1
        found: list[tuple[str, Any, Any]] = []
        _compare(logged.selection_dict(), replayed.selection_dict(), "", found)
        diffs.extend(Difference(request.request_id, f, a, b) for f, a, b in found)
    return checked, diffs
