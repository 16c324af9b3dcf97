"""The "Your own scene" walkthrough (docs/scenes.md) holds: its commands run as written,
its derived rows are the rigid-body velocities they claim, its example plans and runs.

Every expected value here is derived independently of the planner: point velocities
from the rigid motion written with complex numbers (exact derivative) and by finite
differences, the example's motion from the goal and the contacts by hand, the example
box's contacts from its size and pose.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner_service import load_scene, select
from planner_service.core.contacts import ContactSystem
from planner_service.core.fixed_control import FixedStatus
from planner_service.core.scene import Goal, check_contacts_on_object
from planner_service.core.wrench_stamping import STATUSES

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "scenes.md"
BIN = Path(sys.executable).parent  # the venv's planner-service and sgenv
SCENE = "configs/examples/wide-box.yaml"
TASK = "configs/examples/wide-box-slide.yaml"

# Exact arithmetic on numbers of order 0.1 m and 1 rad/s: round-off only.
EXACT = 1e-12
# Central difference of a smooth motion with step H_FD: error ~ H_FD^2 * |ω|^3 * |r|.
H_FD = 1e-6
FD_TOL = 1e-8
# A CLI run compiles kernels from cold on a loaded 2-core machine at worst.
CLI_TIMEOUT_S = 300


def _doc() -> str:
    return DOC.read_text(encoding="utf-8")


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", MPLBACKEND="Agg")
    return subprocess.run(
        list(args), cwd=ROOT, env=env, capture_output=True, text=True, timeout=CLI_TIMEOUT_S
    )


def _json(*args: str) -> dict:
    res = _cli(*args, "--json")
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def _point_velocity(v: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Velocity of the object point at r (from H's origin) when the object point at H's
    origin moves with (v_x, v_y) and the object turns at ω: d/dt of v t + e^{iωt} r."""
    z = complex(v[0], v[1]) + 1j * v[2] * complex(r[0], r[1])
    return np.array([z.real, z.imag])


def _point_velocity_fd(v: np.ndarray, r: np.ndarray) -> np.ndarray:
    def at(t: float) -> complex:
        return complex(v[0], v[1]) * t + np.exp(1j * v[2] * t) * complex(r[0], r[1])

    z = (at(H_FD) - at(-H_FD)) / (2 * H_FD)
    return np.array([z.real, z.imag])


def _doc_pivot_row() -> np.ndarray:
    """The pivot row as the walkthrough derives it (in bold in step 4)."""
    m = re.search(r"the row \*\*`\[([^\]]+)\]`\*\*", _doc())
    assert m, "docs/scenes.md: the derived pivot row is missing"
    return np.array([float(x) for x in m.group(1).split(",")])


# ----------------------------------------------------------------- §3: the goal rows
def test_pivot_row_is_the_velocity_of_the_pivot_corner():
    row = _doc_pivot_row()
    cube = load_scene("cube-palm")
    assert cube.hand.angle == 0.0  # the derivation's step 1: H's axes are W's
    corner = np.array([-0.0435 / 2, 0.0])  # bottom-left corner of the 4.35 cm cube on y = 0
    r = corner - np.array(cube.hand.position)
    rng = np.random.default_rng(13)
    for _ in range(200):
        v_o = rng.normal(size=3) * (0.2, 0.2, 2.0)
        v_h = rng.normal(size=3)  # the hand's twist must not matter
        V = np.concatenate((v_o, v_h))
        assert row @ V == pytest.approx(_point_velocity(v_o, r)[0], abs=EXACT)
        assert row @ V == pytest.approx(_point_velocity_fd(v_o, r)[0], abs=FD_TOL)
    # the bundled scene file and task say the same row
    assert np.array(cube.goal.G[0]) == pytest.approx(row, abs=EXACT)
    assert cube.goal.b[0] < 0  # "slides left": the corner's x velocity is negative


def test_pivot_row_is_minus_the_left_tangent_row_and_the_y_row_the_normal_row():
    cube = load_scene("cube-palm")
    L = cube.characteristic_length
    system = ContactSystem.from_scene(cube)
    unscale = np.array([1.0, 1.0, L])  # rows act on scaled twists (docs/method.md §4)
    tangent, normal = system.env_tangent[1] * unscale, system.env_normal[1] * unscale
    assert tangent == pytest.approx(-_doc_pivot_row()[:3], abs=EXACT)
    # the corner's y velocity, [0, 1, r_x]: e2's normal row, which the contact imposes
    r = np.array([-0.0435 / 2, 0.0]) - np.array(cube.hand.position)
    rng = np.random.default_rng(7)
    for _ in range(50):
        v_o = rng.normal(size=3)
        assert normal @ v_o == pytest.approx(_point_velocity(v_o, r)[1], abs=EXACT)


def test_a_pivot_point_off_by_a_tenth_of_a_millimetre_makes_the_corner_slide():
    # "the corner stays put" with the row's point 0.1 mm below the true corner: the true
    # corner then moves at v_x + 0.0435 ω = (v_x + 0.0436 ω) − 1e-4 ω = −5e-5 m/s at
    # ω = 0.5: it slides left (letter l at e2); with the exact point it is fixed (f).
    cube = load_scene("cube-palm")
    turn = (0.0, 0.0, 1.0, 0.0, 0.0, 0.0)

    def best(G, b):
        sel = select(dataclasses.replace(cube, goal=Goal(G=G, b=b)))
        assert sel.best is not None and sel.best.psi > 0
        return sel.best.mode

    exact = best(((1.0, 0.0, 0.0435, 0.0, 0.0, 0.0), turn), (0.0, 0.5))
    off = best(((1.0, 0.0, 0.0436, 0.0, 0.0, 0.0), turn), (0.0, 0.5))
    only_turn = best((turn,), (0.5,))
    # e1 (right corner) lifts when the cube turns counter-clockwise about e2
    assert exact[:2] == "sf" and off[:2] == "sl" and only_turn[0] == "s"


# ----------------------------------------------------------------- §4: the example
def test_example_scene_is_a_box_with_contacts_on_its_faces():
    s = load_scene(SCENE)
    assert s.name not in [p.stem for p in (ROOT / "configs" / "scenes").glob("*.yaml")]
    check_contacts_on_object(s)  # raises naming the contact otherwise
    w, h = s.object.size
    centre = np.array(s.object.pose.position)
    # table contacts: the two bottom corners; palm: on the top face, normal down
    assert sorted(c.position for c in s.environment) == [
        pytest.approx((centre[0] - w / 2, centre[1] - h / 2)),
        pytest.approx((centre[0] + w / 2, centre[1] - h / 2)),
    ]
    for c in s.hand_contacts:
        p = s.hand.apply(np.array(c.position))
        assert p[1] == pytest.approx(centre[1] + h / 2) and abs(p[0] - centre[0]) < w / 2
        assert s.hand.rotation @ np.array(c.normal) == pytest.approx((0.0, -1.0))
    # no warning from the planner's CLI (it warns when contacts are off the box)
    res = _cli("planner-service", "modes", SCENE)
    assert res.returncode == 0 and "warning" not in res.stderr


def test_select_slides_both_corners_left_with_the_palm_moving_with_the_box():
    doc = _json("planner-service", "select", SCENE)
    best = doc["best"]
    assert best is not None and best["psi"] > 0
    mode = best["mode"]
    # moving left without turning, both corners on the table: both slide left (t_L = -x)
    assert mode[:2] == "ll"
    assert mode[2:] == "ff", "the walkthrough reads the plan with the palm sticking"
    # palm sticking: v_H = v_O; the goal and the two corners give v_O = (-0.05, 0, 0)
    hfvc = best["hfvc"]
    v_h = np.array([-0.05, 0.0, 0.0])
    assert np.array(hfvc["velocity_rows"]) @ v_h == pytest.approx(hfvc["omega_av"], abs=1e-9)
    assert np.linalg.norm(hfvc["eta_af"]) == pytest.approx(load_scene(SCENE).force_magnitude)
    # every status shown is explained in the walkthrough's table
    statuses_section = _doc().split("## 5.")[1]
    documented = set(re.findall(r"^\| `([a-z_]+)` \|", statuses_section, re.M))
    assert documented == set(STATUSES) | {s.value for s in FixedStatus}
    assert {c["status"] for c in doc["candidates"]} <= documented
    # stamp of the chosen mode is the same plan; sliding right cannot move the box left
    same = _json("planner-service", "stamp", SCENE, "--mode", mode)["best"]
    assert same["hfvc"] == hfvc
    right = _json("planner-service", "stamp", SCENE, "--mode", "rrff")["candidates"]
    assert [c["status"] for c in right] == ["goal_unreachable"]


@pytest.mark.slow
def test_the_walkthrough_commands_run_as_written(tmp_path: Path):
    doc = _doc()
    commands = re.findall(r"^\$ (.+)$", doc, re.M)
    assert len(commands) >= 4
    runs = [c for c in commands if c.startswith("sgenv run")]
    assert runs == [f"sgenv run {SCENE} --task {TASK}"]
    for command in commands:
        if command in runs:
            continue  # run below with --json: its one-line summary is checked
        res = _cli(*shlex.split(command))
        assert res.returncode == 0, (command, res.stderr)
        assert "warning" not in res.stderr, command
    # In process (--planner local): the embedded Zenoh planner of the command as written
    # must answer within one 20 ms control period, which a loaded 2-core machine can
    # miss (the episode then ends "planner_lost"); the planner itself is the same.
    summary = _json(*shlex.split(runs[0]), "--planner", "local")
    assert summary["scene"] == "wide-box" and summary["task"] == "wide-box-slide"
    assert summary["success"] is True
    assert summary["agreement"] >= 0.9  # the planned mode is the one physics realizes
    # 3 cm at the commanded 5 cm/s take 0.6 s at least (less one 0.02 s period of
    # rounding), within the task's budget of 1.2 s
    assert 0.58 <= summary["sim_time_s"] <= 1.2 + 1e-9
    # the figure command of §1, into a temporary folder instead of docs/figures
    m = re.search(
        r"`(planner-service plot cube-palm --kind frames -o) docs/figures/frames.png`", doc
    )
    assert m, "docs/scenes.md: the figure's command is missing"
    out = tmp_path / "frames.png"
    res = _cli(*shlex.split(m.group(1)), str(out))
    assert res.returncode == 0, res.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (ROOT / "docs" / "figures" / "frames.png").is_file()
