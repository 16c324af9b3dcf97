"""The cube flip (configs/tasks/cube-flip.yaml, docs/cube-flip.md).

Expected values come from the geometry and the friction cones, not from the code:

* a cube balanced on one bottom corner and touched by the palm at one top corner is a
  two-force member: it can be held still only while the line between the two corners
  lies inside the table's friction cone, i.e. for cube turns within
  45° ± arctan(μ_e) (μ_e = 0.25: 30.96°..59.04°) -- the window the choreography
  re-orients the palm in;
* the kinematic rehearsal of the choreography must end with the cube turned 90° onto
  its right face (corners c1 and c2 on the table) and Ψ > 0 at every planning step;
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from benchmark_scripts import load_benchmark

from planner_service.core.planar import rotation
from planner_service.core.planner import select
from planner_service.core.scene import Goal, load_scene, scene_from_dict

ROOT = Path(__file__).resolve().parents[1]
SIDE = 0.0435  # m: the cube-palm cube
MU_E, MU_H = 0.25, 1.2
WINDOW_MARGIN = math.radians(1.0)  # rad: test the window 1° inside and outside its edges

G2 = Goal(
    G=((1, 0, 0, 0, 0, 0), (0, 1, 0, 0, 0, 0), (0, 0, 1, 0, 0, 0), (0, 0, 0, 0, 0, 1)),
    b=(0, 0, 0, 0.1),
)


def _balanced_on_corner(turn: float) -> dict:
    """The cube turned clockwise by ``turn`` about its bottom-right corner (at (a/2, 0)),
    the palm touching only its top-left corner, the palm's normal along the line between
    the two corners (the best a single palm contact can do: the palm's cone is centred on it)."""
    a = SIDE
    pivot = np.array([a / 2, 0.0])
    r = rotation(-turn)
    centre = pivot + r @ np.array([-a / 2, a / 2])
    top_left = pivot + r @ np.array([-a, a])
    line = (pivot - top_left) / np.linalg.norm(pivot - top_left)  # palm force direction on the cube
    palm_angle = math.atan2(line[0], -line[1])  # palm normal (sin t, -cos t) along the line
    hand = top_left  # H at the touched corner
    return {
        "name": "cube-on-corner",
        "characteristic_length": 0.15,
        "force_magnitude": 15.0,
        "hand": {"position": [float(hand[0]), float(hand[1])], "angle": palm_angle},
        "object": {
            "shape": "box",
            "size": [a, a],
            "mass": 0.05,
            "pose": {"position": [float(centre[0]), float(centre[1])], "angle": -turn},
        },
        "contacts": {
            "environment": [{"position": [a / 2, 0.0], "normal": [0.0, 1.0], "friction": MU_E}],
            "hand": [{"position": [0.0, 0.0], "normal": [0.0, -1.0], "friction": MU_H}],
        },
        "goal": {"G": [list(g) for g in G2.G], "b": list(G2.b)},
    }


@pytest.mark.parametrize("side", [-1.0, 1.0])
def test_corner_balance_window_is_the_table_friction_cone(side):
    half_width = math.atan(MU_E)  # the line c1-c3 may lean this far from vertical
    inside = math.pi / 4 + side * (half_width - WINDOW_MARGIN)
    outside = math.pi / 4 + side * (half_width + WINDOW_MARGIN)
    held = select(scene_from_dict(_balanced_on_corner(inside)))
    assert held.best is not None and held.best.mode == "ff" and held.best.psi > 0
    lost = select(scene_from_dict(_balanced_on_corner(outside)))
    assert lost.best is None
    assert {c.mode: str(c.status) for c in lost.candidates}["ff"] == "f_infeasible"


def test_rehearsal_flips_the_cube_onto_its_adjacent_face_with_positive_margin():
    design = load_benchmark("cube_flip_design")
    steps, samples, summary = design.rehearse()
    assert summary["problems"] == []
    assert len(steps) >= 4 * design.STEPS
    assert all(s.mode is not None and s.psi > 0 for s in steps)
    assert all(s.best_psi > 0 for s in samples)
    assert summary["final_object_turn_deg"] == pytest.approx(-90.0, abs=0.5)
    assert {"table:box.c1", "table:box.c2"} <= set(summary["final_contacts"])


def test_task_file_stages_match_the_choreography():
    from sgenv.tasks import load_task

    task = load_task("cube-flip")
    task.check_scene(load_scene("cube-palm"))
    assert [s.steps for s in task.stages] == [8, 8, 8, 8]
    # the G1 stages turn the cube clockwise by almost the flip; what is left keeps corner c2
    # above the table (never driven into it) but inside the contact gap (the planner of
    # the last stage sees it on the table): 0 < a sin(rest) <= gap
    from sgenv.geometry import DEFAULT_CONTACT_GAP

    turns = [s.until.target for s in task.stages if s.until is not None]
    rest = -math.pi / 2 - (turns[0] + turns[2])
    assert rest < 0 and 0 < SIDE * math.sin(-rest) <= DEFAULT_CONTACT_GAP
    for s in task.stages:  # eight steps leave at least 10 % over the nominal turn / 0.1 rad/s
        assert s.steps * s.step_duration >= 1.1 * s.until.amount / 0.1 * (1 - 1e-6)


# ------------------------------------------------------------ what the flip needs from the simulator
A = SIDE
WIDE = 4 * SIDE  # the task's palm: 4 side lengths (docs/cube-flip.md)
FACE_TOLERANCE = 5e-4  # m: a corner this close to the table rests on it (the planner's contact gap)
ANGLE_WINDOW = math.radians(3.0)  # the task's success window: 90° ± 3°


def _corners(pose) -> np.ndarray:
    """Box corners c0..c3 (CCW from bottom-left, box frame) in W, by hand."""
    x, y, t = pose
    local = np.array([[-A / 2, -A / 2], [A / 2, -A / 2], [A / 2, A / 2], [-A / 2, A / 2]])
    return local @ rotation(t).T + np.array([x, y])


def test_task_asks_for_a_wide_palm_and_friction_anchors():
    from sgenv.env import SharedGraspEnv
    from sgenv.sim import SimConfig
    from sgenv.tasks import load_task

    task = load_task("cube-flip")
    cfg = task.sim_config(SimConfig(solver_iterations=60))
    assert cfg.palm_width == pytest.approx(WIDE, abs=1e-4) and cfg.friction_anchor
    assert cfg.solver_iterations == 60  # fields the task does not name come from the settings
    assert load_task("pivot-slide").sim_config() == SimConfig()  # other tasks ask for nothing
    env = SharedGraspEnv("cube-palm", "cube-flip")
    try:
        assert env.sim.config.palm_width == cfg.palm_width
        # the palm box PyBullet collides with is that wide (full extent along H's x)
        ids = env.sim.pybullet_ids
        shape = env.sim.bullet.collision_shapes(ids["hand"], 2)[0]
        assert shape.dimensions[0] == pytest.approx(cfg.palm_width, abs=1e-9)
    finally:
        env.close()
    narrow = SharedGraspEnv("cube-palm", "pivot-slide")
    try:  # default: the palm spans exactly the scene's two hand contacts (H x = -a/2 .. a/2)
        shape = narrow.sim.bullet.collision_shapes(narrow.sim.pybullet_ids["hand"], 2)[0]
        assert shape.dimensions[0] == pytest.approx(A, abs=1e-9)
    finally:
        narrow.close()


@pytest.mark.parametrize(
    "bad, field",
    [
        ({"palm_width": -0.1}, "sim.palm_width"),
        ({"palm_width": 5.0}, "sim.palm_width"),
        ({"friction_anchor": "yes"}, "sim.friction_anchor"),
        ({"solver_iteration": 200}, "sim.solver_iteration"),
    ],
)
def test_bad_sim_section_is_a_one_line_error_naming_the_field(bad, field):
    import yaml

    from sgenv.tasks import TaskError, task_from_dict

    data = yaml.safe_load((ROOT / "configs" / "tasks" / "cube-flip.yaml").read_text())
    data["sim"] = bad
    with pytest.raises(TaskError) as err:
        task_from_dict(data, source="t.yaml")
    assert str(err.value).startswith(f"t.yaml: {field}: ") and "\n" not in str(err.value)


def _face_on_palm(turn: float):
    """The cube turned by ``turn`` (clockwise < 0) about c1 = (a/2, 0), the palm flat on its old
    left face c3-c0 (H at the face's midpoint): the object pose and the hand pose, by hand."""
    r = rotation(turn)
    centre = np.array([A / 2, 0.0]) + r @ np.array([-A / 2, A / 2])
    mid = centre + r @ np.array([-A / 2, 0.0])
    # the palm's normal (0, -1) in H must be the face's inward normal R(turn) (1, 0): angle turn + 90°
    return np.array([*centre, turn]), np.array([*mid, turn + math.pi / 2])


def test_wide_palm_sees_the_far_corner_of_the_face_it_lies_on():
    """The scene's palm ends are its two contacts (H x = -/+a/2); a palm 4a wide ends at -/+2a.
    With the palm flat on the cube's old left face and H moved 1.5a along the palm, corners c0
    and c3 lie at H x = -2a + a/2 .. -a (off the narrow palm, on the wide one)."""
    from sgenv.geometry import ContactModel

    scene = load_scene("cube-palm")
    wide = ContactModel.of(scene, 0.005, WIDE)
    assert wide.palm_ends == (
        pytest.approx((2 * A, 0.0)),
        pytest.approx((-2 * A, 0.0)),
    ) or wide.palm_ends == (pytest.approx((-2 * A, 0.0)), pytest.approx((2 * A, 0.0)))
    obj, hand = _face_on_palm(math.radians(-60.0))
    # shift H along the palm by 1.5 a: c0 and c3 then lie at H x = -2a .. -a (beyond the narrow palm)
    along = rotation(hand[2]) @ np.array([1.5 * A, 0.0])
    hand = hand + np.array([*along, 0.0])
    names_wide = {c.name for c in wide.detect(obj, hand)}
    assert {"palm:box.c0", "palm:box.c3", "table:box.c1"} <= names_wide
    names_narrow = {c.name for c in ContactModel.of(scene, 0.005).detect(obj, hand)}
    assert "palm:box.c0" not in names_narrow and "palm:box.c3" not in names_narrow
    for c in wide.detect(
        obj, hand
    ):  # a corner on the palm gets the palm's normal (into the object)
        if c.name.startswith("palm:"):
            assert c.normal == pytest.approx(
                tuple(rotation(hand[2]) @ np.array([0.0, -1.0])), abs=1e-12
            )


def _palm_distance(hand, p) -> float:
    n = rotation(hand[2]) @ np.array([0.0, -1.0])
    return float(n @ (np.asarray(p) - hand[:2]))


def test_estimate_settles_on_the_face_the_plan_says_lies_on_the_palm():
    """An estimate 1.4° off about c3 (c0 1.06 mm off the palm, as in the failing flip) is put back:
    the made contacts end within the elastic band, so the angle error is at most SETTLE_DEPTH / a."""
    from sgenv.geometry import SETTLE_DEPTH, HandPoseEstimator

    scene = load_scene("cube-palm")
    truth, hand = _face_on_palm(math.radians(-70.0))
    c3 = _corners(truth)[3]
    off = math.radians(1.4)
    wrong = np.array([*(c3 + rotation(off) @ (truth[:2] - c3)), truth[2] + off])
    assert _palm_distance(hand, _corners(wrong)[0]) == pytest.approx(A * math.sin(off), rel=1e-9)
    est = HandPoseEstimator(scene, finger_radius=0.005, palm_width=WIDE)
    est.pose = wrong.copy()
    made = {"table:box.c1": "f", "palm:box.c0": "f", "palm:box.c3": "f", "table:box.c0": "s"}
    settled = est.settle(made, hand)
    corners = _corners(settled)
    slack = (
        1e-7  # m: what the damped iterations leave of the 1.06 mm (< 1e-7 relative, sgenv.geometry)
    )
    for d in (_palm_distance(hand, corners[0]), _palm_distance(hand, corners[3]), corners[1][1]):
        assert -SETTLE_DEPTH - slack <= d <= slack
    assert abs(settled[2] - truth[2]) <= 2 * SETTLE_DEPTH / A  # both palm corners in the band
    # contacts already in the band: no change
    est.pose = truth.copy()
    assert np.array_equal(est.settle(made, hand), truth)


def _flip(pose_source: str, seed: int = 0):
    """One cube-flip episode (1 N wrist noise) with the physical checks made every period."""
    from planner_service.core.local import LocalPlanner
    from sgenv.env import SharedGraspEnv
    from sgenv.loop import run_episode
    from sgenv.sim import CONTACT_FORCE_TOLERANCE, SimConfig

    env = SharedGraspEnv(
        "cube-palm", "cube-flip", sim_config=SimConfig(sensor_noise=(1.0, 1.0, 0.15))
    )
    unheld = []  # periods in which no table or no palm contact carried force (truth, simulator)

    def check(record):
        forces = {c.name: c.normal_force for c in env.state.named_contacts}
        table = any(f > CONTACT_FORCE_TOLERANCE for n, f in forces.items() if n.startswith("table"))
        palm = any(f > CONTACT_FORCE_TOLERANCE for n, f in forces.items() if n.startswith("palm"))
        if not (table and palm):
            unheld.append(record.step)

    try:
        result = run_episode(env, LocalPlanner(), seed=seed, on_step=check, pose_source=pose_source)
        final = env.sim.state().object_pose.copy()
        start = env.initial_scene.object.pose.angle
    finally:
        env.close()
    return result, final, start, unheld


@pytest.mark.slow
@pytest.mark.parametrize("pose_source", ["truth", "hand"])
def test_cube_flip_in_pybullet_rests_on_its_adjacent_face(pose_source):
    """The physical outcome, from the geometry: turned 90° ± 3° clockwise, corners c1 and c2 (the
    adjacent face) on the table, c0 and c3 up at the cube's side, and never dropped."""
    result, final, start, unheld = _flip(pose_source)
    assert result.success, result.reason
    assert [s["name"] for s in result.stages] == ["tip", "roll", "lower", "release"]
    assert all(s["success"] for s in result.stages)
    assert abs((final[2] - start) + math.pi / 2) <= ANGLE_WINDOW
    heights = _corners(final)[:, 1]
    assert abs(heights[1]) <= FACE_TOLERANCE and abs(heights[2]) <= FACE_TOLERANCE
    assert heights[0] == pytest.approx(A, abs=A * math.sin(ANGLE_WINDOW) + FACE_TOLERANCE)
    assert heights[3] == pytest.approx(A, abs=A * math.sin(ANGLE_WINDOW) + FACE_TOLERANCE)
    assert unheld == []


def test_a_contact_that_was_not_there_at_the_start_holds_the_object():
    """The drop check counts the contacts of the moment: with the initial palm corners c2, c3
    unloaded but the old left face's corner c0 pressing on the palm, the cube is held."""
    import dataclasses

    from sgenv.env import SharedGraspEnv

    env = SharedGraspEnv("cube-palm", "cube-flip")
    try:
        env.reset(seed=0)
        state = env.state
        by_name = {c.name: c for c in state.named_contacts}
        palm = [
            dataclasses.replace(by_name[n], normal_force=0.0)
            for n in ("palm:box.c2", "palm:box.c3")
        ]
        table = [by_name["table:box.c1"]]
        new = dataclasses.replace(by_name["palm:box.c3"], name="palm:box.c0", normal_force=5.0)
        assert env._held(dataclasses.replace(state, named_contacts=tuple(table + palm + [new])))
        assert not env._held(dataclasses.replace(state, named_contacts=tuple(table + palm)))
        assert not env._held(dataclasses.replace(state, named_contacts=tuple(palm + [new])))
    finally:
        env.close()
