"""Figures of the robustness experiments (docs/robustness.md): margins against simulated
break-away sizes, and the §VI-D prediction-vs-simulation map.

Both draw from the JSON documents of :mod:`sgenv.robustness` (``to_dict``), so the
benchmark script can re-plot stored results. matplotlib's Agg canvas, saved through
:func:`planner_service.figures._save` (a temporary file renamed: nothing half-written).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["plot_break_away", "plot_control_law_map"]

# (key, label, marker, colour, size, filled): Ψ last, large and hollow, so that it shows
# around the Φ it equals
_MARGINS = (
    ("phi_g", "Φ_g", "s", "#2ca02c", 5, True),
    ("phi_c", "Φ_c", "^", "#d62728", 5, True),
    ("psi", "Ψ", "o", "#1f77b4", 11, False),
)
_UNITS = {
    "external_force_y": "N along gravity",
    "sensor_rotation": "rad, ±",
    "force_direction_error": "rad, ±",
    "table_friction_scale": "scale of μ_e, ±",
    "hand_friction_scale": "scale of μ_h, ±",
}


# fields whose sizes are angles (rad), comparable with the margins: drawn with the line
# margin = break-away (for force_direction_error, Φ_c is the predicted break-away)
_ANGLES = ("sensor_rotation", "force_direction_error")


def plot_break_away(documents: Sequence[dict[str, Any]], path: str | os.PathLike[str]) -> None:
    """Ψ, Φ_g, Φ_c (rad) against the break-away size, one panel per perturbation field.

    ``documents`` are :meth:`sgenv.robustness.RobustnessResult.to_dict` results (one or
    several cases, drawn in the same panels, one label per entry); a break-away below the
    first size is drawn at 0, a censored one (held at the largest size tried, dashed) with
    an arrow.
    """
    from planner_service.figures import _new_figure, _save

    fields: list[str] = []
    for d in documents:
        fields += [f for f in d["perturbations"] if f not in fields]
    fig = _new_figure(4.2 * len(fields), 4.0)
    axes = fig.subplots(1, len(fields), squeeze=False)[0]
    for ax, field in zip(axes, fields, strict=True):
        for d in documents:
            if field not in d["perturbations"]:
                continue
            top = float(d["ranges"][field]["sizes"][-1]) if "ranges" in d else None
            labels: dict[tuple[float, float], list[str]] = {}  # plans at one point share a label
            for m in d["modes"]:
                size = m["break_away"][field]
                x = 0.0 if size is None else float(size)
                for key, _name, marker, colour, ms, filled in _MARGINS:
                    y = m[key]
                    if y is None:  # +inf (no competing mode): not drawn
                        continue
                    ax.plot(
                        [x],
                        [y],
                        marker=marker,
                        color=colour,
                        ls="none",
                        ms=ms,
                        mfc=colour if filled else "none",
                        mew=1.5,
                        alpha=0.85,
                    )
                if field in m.get("censored", []) and top:
                    ax.annotate(
                        "",
                        xy=(x + 0.08 * top, m["psi"]),
                        xytext=(x, m["psi"]),
                        arrowprops={"arrowstyle": "->", "color": "#1f77b4"},
                    )
                labels.setdefault((round(x, 9), round(m["psi"], 9)), []).append(m["label"])
            for k, (xy, names) in enumerate(sorted(labels.items())):
                ax.annotate(
                    " / ".join(names),
                    xy,
                    fontsize=6,
                    xytext=(4, 4 + 7 * (k % 2)),
                    textcoords="offset points",
                )
            if top:
                ax.set_xlim(-0.05 * top, 1.2 * top)
                ax.axvline(top, color="#999999", lw=0.8, ls="--")
                if field in _ANGLES:  # sizes in rad: a margin predicts the size it equals
                    ylim = ax.get_ylim()
                    ax.plot([0, top], [0, top], color="#d62728", lw=0.6, ls=":")
                    ax.set_ylim(ylim)
        rho = [d["spearman"].get(field) for d in documents if field in d["spearman"]]
        shown = ", ".join("–" if r is None else f"{r:.2f}" for r in rho)
        ax.set_title(f"{field}\nSpearman ρ(Ψ, break-away): {shown}", fontsize=8)
        ax.set_xlabel(f"break-away size ({_UNITS.get(field, '')})")
        ax.set_ylabel("margin (rad)")
        ax.grid(alpha=0.3)
    for _key, name, marker, colour, ms, filled in _MARGINS:
        axes[0].plot(
            [],
            [],
            marker=marker,
            color=colour,
            ls="none",
            ms=ms,
            mfc=colour if filled else "none",
            label=name,
        )
    axes[0].plot(
        [], [], color="#999999", lw=0.8, ls="--", label="largest size tried (→: held there)"
    )
    if any(f in _ANGLES for f in fields):
        axes[0].plot([], [], color="#d62728", lw=0.6, ls=":", label="margin = break-away (rad)")
    axes[0].legend(fontsize=7, loc="best")
    _save(fig, path)


def plot_control_law_map(document: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """The §VI-D map: prediction (Ψ > 0 of the fixed nominal HFVC, filled green / grey)
    and simulation (task done with the mode kept: ring blue / red cross) overlaid, over
    the two corner positions; the nominal corners starred."""
    from planner_service.figures import _new_figure, _save

    pts = np.array([p["values"] for p in document["points"]], dtype=float)
    pred = np.array([p["predicted"] for p in document["points"]], dtype=bool)
    sim = np.array([p["simulated"] for p in document["points"]], dtype=bool)
    fig = _new_figure(7.4, 5.0)
    ax = fig.subplots()
    ax.scatter(pts[pred, 0], pts[pred, 1], s=90, c="#2ca02c", alpha=0.45, label="predicted: Ψ > 0")
    ax.scatter(
        pts[~pred, 0], pts[~pred, 1], s=90, c="#bbbbbb", alpha=0.45, label="predicted: Ψ ≤ 0"
    )
    ax.scatter(
        pts[sim, 0],
        pts[sim, 1],
        s=30,
        facecolors="none",
        edgecolors="#1f77b4",
        lw=1.5,
        label="simulated: done, mode kept",
    )
    ax.scatter(
        pts[~sim, 0], pts[~sim, 1], s=25, marker="x", c="#d62728", lw=1.2, label="simulated: failed"
    )
    nominal = document.get("nominal")
    if nominal:
        ax.plot(
            [nominal[0]],
            [nominal[1]],
            marker="*",
            ms=14,
            color="k",
            ls="none",
            label="nominal (HFVC computed)",
        )
    c = document["confusion"]
    ax.set_title(
        f"{document['scene']} {document['mode']}: agreement {100 * document['agreement']:.0f} % "
        f"(TP {c['tp']}, TN {c['tn']}, FP {c['fp']}, FN {c['fn']})",
        fontsize=8,
    )
    x_name, y_name = document["parameters"][:2]
    ax.set_xlabel(f"{x_name} (m): right table corner")
    ax.set_ylabel(f"{y_name} (m): left table corner")
    ax.grid(alpha=0.3)
    if len(document["parameters"]) > 2:
        ax.set_title(
            ax.get_title() + f"\n(projected; also varied: {', '.join(document['parameters'][2:])})",
            fontsize=8,
        )
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    _save(fig, path)
