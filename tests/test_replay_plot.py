"""The replay plot (``sgenv replay LOG --plot FILE``, :func:`sgenv.replay.replay_figure`).

Drawn from a real short cube-palm episode log; every value checked here is read from
the MCAP file independently of sgenv (the ``mcap`` package's reader and ``json``), and
the geometry of the drawn box outlines is checked against the scene's box size.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from sgenv.cli import app
from sgenv.env import SharedGraspEnv
from sgenv.episode_log import EpisodeLogger
from sgenv.loop import open_planner, run_episode
from sgenv.replay import load_episode, replay_figure

runner = CliRunner()
STEPS = 8  # control periods of the logged episode: enough for lines, fast to run
# The drawn data are the logged floats themselves (JSON round trip is exact); this only
# absorbs the float64 arithmetic of the outline check (cos/sin, one rotation).
GEOMETRY_ATOL = 1e-12


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay-plot") / "cube-palm.mcap"
    env = SharedGraspEnv("cube-palm")
    with open_planner("local") as planner, EpisodeLogger(path) as logger:
        run_episode(env, planner, seed=0, steps=STEPS, logger=logger)
    env.close()
    return path


@pytest.fixture(scope="module")
def logged(log):
    """The episode's header and step messages, read with the ``mcap`` reader (not sgenv)."""
    header, steps = None, []
    with open(log, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            doc = json.loads(message.data)
            if channel.topic == "sgenv/step":
                steps.append(doc)
            elif channel.topic == "sgenv/episode" and doc["event"] == "start":
                header = doc
    assert header is not None and len(steps) == STEPS
    return header, steps


@pytest.fixture(scope="module")
def figure(log):
    return replay_figure(load_episode(log))


def _axis(fig, ylabel_part):
    found = [ax for ax in fig.axes if ylabel_part in ax.get_ylabel()]
    assert len(found) == 1, [ax.get_ylabel() for ax in fig.axes]
    return found[0]


def _line(ax, label):
    found = [ln for ln in ax.lines if ln.get_label() == label]
    assert len(found) == 1, [ln.get_label() for ln in ax.lines]
    return found[0]


def test_forces_and_torque_on_their_own_axes_with_units(figure, logged):
    _, steps = logged
    t = [s["time_s"] for s in steps]
    force = _axis(figure, "wrist force (N)")
    torque = _axis(figure, "torque τ (N·m)")
    assert force is not torque
    for k, label in enumerate(("f_x", "f_y")):
        line = _line(force, label)
        assert list(line.get_xdata()) == t
        assert list(line.get_ydata()) == [s["hand_wrench"][k] for s in steps]
    tau = [s["hand_wrench"][2] for s in steps]
    assert list(_line(torque, "τ").get_ydata()) == tau
    assert list(_line(torque, "τ").get_xdata()) == t
    # τ (N·m) is nowhere on the force axis
    assert all(list(ln.get_ydata()) != tau for ln in force.lines)
    # every time panel says its time unit on the bottom row
    assert {ax.get_xlabel() for ax in figure.axes if ax.get_xlabel().startswith("simulated")} == {
        "simulated time (s)"
    }


def test_contact_forces_are_the_logged_ones(figure, logged):
    _, steps = logged
    ax = _axis(figure, "contact force (N)")
    n = len(steps[0]["contact_normal_force"])
    drawn = [list(ln.get_ydata()) for ln in ax.lines if len(ln.get_xdata())]
    for k in range(n):
        assert [s["contact_normal_force"][k] for s in steps] in drawn
        assert [s["contact_tangential_force"][k] for s in steps] in drawn


def _style(line):
    return (line.get_color(), line.get_linestyle(), line.get_marker(), line.get_linewidth())


def test_margins_distinguishable_and_infinite_phi_c_shown(figure, logged):
    _, steps = logged
    ax = _axis(figure, "margin (rad)")
    by_gid = {ln.get_gid(): ln for ln in ax.lines}
    psi, phi_g = by_gid["psi"], by_gid["phi_g"]
    assert list(psi.get_ydata()) == [s["psi"] for s in steps]
    assert list(phi_g.get_ydata()) == [s["phi_g"] for s in steps]
    # in this episode Ψ = min(Φ_g, Φ_c) equals Φ_g (Φ_c = +inf, logged as null) ...
    assert all(s["phi_c"] is None and s["psi"] == s["phi_g"] for s in steps)
    # ... so Ψ is a wider, translucent line under Φ_g, which stays visible inside it
    assert psi.get_linewidth() >= 3 * phi_g.get_linewidth() and psi.get_alpha() < 1
    assert ax.lines.index(psi) < ax.lines.index(phi_g)
    # Φ_c = +inf: one marker per period, drawn above every finite margin, in the panel
    inf = by_gid["phi_c_inf"]
    assert list(inf.get_xdata()) == [s["time_s"] for s in steps]
    figure.canvas.draw()
    top = inf.get_transform().transform(np.column_stack([inf.get_xdata(), inf.get_ydata()]))[:, 1]
    finite = phi_g.get_transform().transform(phi_g.get_xydata())[:, 1]
    box = ax.get_window_extent()
    assert top.min() > finite.max() and top.max() <= box.y1
    title = ax.get_title(loc="left")
    assert "Φ_c = +∞" in title and "no other compatible mode" in title
    styles = {_style(ln) for ln in (psi, phi_g, inf)}
    assert len(styles) == 3
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(x.startswith("Ψ") for x in labels) and any(x.startswith("Φ_g") for x in labels)
    assert any(x.startswith("Φ_c") for x in labels)


def test_finite_phi_c_drawn_in_its_own_style(log):
    """The same real log with Φ_c finite in the first half of the periods (as when a
    competing mode exists): Φ_c is drawn there, dashed, and +∞ only in the rest."""
    ep = load_episode(log)
    half = len(ep.steps) // 2
    values = [0.2 + 0.01 * k for k in range(half)]
    ep.steps = [
        dataclasses.replace(s, phi_c=values[k]) if k < half else s for k, s in enumerate(ep.steps)
    ]
    ax = _axis(replay_figure(ep), "margin (rad)")
    by_gid = {ln.get_gid(): ln for ln in ax.lines}
    y = np.asarray(by_gid["phi_c"].get_ydata(), dtype=float)
    assert list(y[:half]) == values and np.isnan(y[half:]).all()
    assert list(by_gid["phi_c_inf"].get_xdata()) == [s.time_s for s in ep.steps[half:]]
    assert len({_style(by_gid[k]) for k in ("psi", "phi_g", "phi_c")}) == 3
    assert by_gid["phi_c"].get_linestyle() != by_gid["phi_g"].get_linestyle()


def test_object_trajectory_from_the_log(figure, logged):
    header, steps = logged
    pose = np.array([s["object_pose"] for s in steps])
    angle = _axis(figure, "object angle (rad)")
    assert list(_line(angle, "angle").get_ydata()) == list(pose[:, 2])
    position = _axis(figure, "object position (m)")
    assert list(_line(position, "x").get_ydata()) == list(pose[:, 0])
    assert list(_line(position, "y").get_ydata()) == list(pose[:, 1])
    path = [ax for ax in figure.axes if ax.get_xlabel() == "x (m)"]
    assert len(path) == 1 and path[0].get_ylabel() == "y (m)"
    path = path[0]
    centre = _line(path, "object centre")
    # the path starts at the scene's pose and then follows every logged pose
    start = header["scene"]["object"]["pose"]["position"]
    assert np.array_equal(centre.get_xydata(), np.vstack([start, pose[:, :2]]))
    # box outlines: closed rectangles of the scene's size, centred on a logged pose,
    # their bottom edge turned by the logged angle; the first and last instants included
    w, h = header["scene"]["object"]["size"]
    outlines = [ln for ln in path.lines if ln.get_label().startswith("t = ")]
    assert len(outlines) >= 3
    matched = []
    for ln in outlines:
        xy = ln.get_xydata()
        assert len(xy) == 5 and np.array_equal(xy[0], xy[-1])
        sides = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        assert np.allclose(sides, [w, h, w, h], atol=GEOMETRY_ATOL)
        c = xy[:4].mean(axis=0)
        theta = math.atan2(xy[1, 1] - xy[0, 1], xy[1, 0] - xy[0, 0])
        candidates = [(start[0], start[1], header["scene"]["object"]["pose"]["angle"])]
        candidates += [tuple(p) for p in pose]
        k = int(np.argmin([np.hypot(c[0] - p[0], c[1] - p[1]) for p in candidates]))
        assert np.allclose(c, candidates[k][:2], atol=GEOMETRY_ATOL)
        assert theta == pytest.approx(candidates[k][2], abs=GEOMETRY_ATOL)
        matched.append(k)
    assert matched[0] == 0 and matched[-1] == len(steps)


def test_plot_written_by_the_cli_into_a_new_folder(log, tmp_path):
    out = tmp_path / "new" / "folder" / "replay.png"
    res = runner.invoke(app, ["replay", str(log), "--plot", str(out)])
    assert res.exit_code == 0, res.output
    assert f"plot: {out}" in res.output
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in out.parent.iterdir()] == ["replay.png"]  # no temporary left
