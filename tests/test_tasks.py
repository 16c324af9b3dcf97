"""Staged tasks (sgenv.tasks): task files, goal rows, stage switching, success and agreement.

Expected values are derived by hand: the scene files' goals (written independently
of the task files), the planar adjoint of a pose, stage progress from poses fed in,
the force loop's authority at ``force_gain`` 1e-4 (docs in sgenv/control.py).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from planner_service.core.scene import Contact, Pose, load_scene, scene_from_dict, scene_to_dict
from sgenv.cli import app
from sgenv.control import ControlGains
from sgenv.env import SharedGraspEnv
from sgenv.loop import open_planner, run_episode
from sgenv.tasks import (
    DROP_PENALTY,
    ROW_BUILDERS,
    SUCCESS_BONUS,
    GoalContext,
    TaskError,
    TaskRun,
    default_task,
    load_task,
    pose_free_row,
    task_from_dict,
    task_names,
)

ROOT = Path(__file__).parent.parent
BUNDLED = ("pivot-slide", "finger-slide", "finger-pivot", "step-crawl")
MIN_AGREEMENT = 0.95  # the number for the four tasks with preload and force_gain 1e-4
SLOW_FORCE_GAIN = 1e-4  # (m/s)/N: a force loop 10x slower than the default
runner = CliRunner()


@pytest.fixture(scope="module")
def planner():
    with open_planner("local") as p:
        yield p


def _rot(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def _task(stages, **extra):
    return task_from_dict(
        {"name": "t", "scene": "cube-palm", "stages": stages, **extra}, source="t.yaml"
    )


# ------------------------------------------------------------- task files
def test_bundled_tasks_resolve_by_name_and_keep_the_scene_goals():
    """The four tasks' stage goals at the start are the scene files' goals (same behaviour as before)."""
    files = sorted(p.stem for p in (ROOT / "configs" / "tasks").glob("*.yaml"))
    assert task_names() == files and set(BUNDLED) <= set(files)
    for name in BUNDLED:
        task = load_task(name)
        assert task.name == name and len(task.stages) == 1
        scene = load_scene(task.scene)
        goal = task.stages[0].goal_at(GoalContext(scene.hand, scene.object.pose, scene))
        assert goal == scene.goal, name
    assert (
        load_task(ROOT / "configs" / "tasks" / "pivot-slide.yaml").stages
        == load_task("pivot-slide").stages
    )
    assert default_task(load_scene("cube-palm")).name == "pivot-slide"
    assert default_task(load_scene("finger-pivot")).name == "finger-pivot"


def test_sgenv_tasks_lists_every_task_file():
    res = runner.invoke(app, ["tasks"])
    assert res.exit_code == 0
    table = res.stdout.split("\n\n")[0].splitlines()  # a header, the tasks; then notes
    assert table[0].split()[0] == "task"
    listed = [line.split()[0] for line in table[1:] if line.strip()]
    assert listed == task_names()


# ------------------------------------------------------------- goal rows
def test_row_templates_by_hand():
    scene = load_scene("cube-palm")
    a, p = 0.3, np.array([0.02, 0.05])  # hand turned by 0.3 rad at p
    ctx = GoalContext(Pose((float(p[0]), float(p[1])), a), scene.object.pose, scene)
    stage = _task(
        [
            {
                "goal": [
                    {"object_still": True},
                    {
                        "hand_velocity": 0.2,
                        "direction": [0, 2],
                        "point": "hand[1]",
                    },  # y of H at hand contact 1
                    {
                        "row": [0, 0, 0, 1, 0, 0],
                        "b": 0.1,
                        "frame": "world",
                    },  # hand point at W origin, x_W
                    {"hand_rotation": -0.1},
                ],
                "duration": 1.0,
            }
        ]
    ).stages[0]
    goal = stage.goal_at(ctx)
    G, b = np.array(goal.G), np.array(goal.b)
    assert G.shape == (6, 6) and list(b) == [0, 0, 0, 0.2, 0.1, -0.1]
    # object still: the object's twist in W, Ad_WH v_O = 0 with Ad = [[R, (p_y, -p_x)], [0 0 1]]
    ad = np.array([[math.cos(a), -math.sin(a), p[1]], [math.sin(a), math.cos(a), -p[0]], [0, 0, 1]])
    np.testing.assert_allclose(G[:3], np.hstack([ad, np.zeros((3, 3))]), atol=1e-15)
    # velocity along y_H of the hand point at hand contact 1 (-a_c, 0): vy + w * (-a_c)
    ac = scene.object.size[0] / 2
    np.testing.assert_allclose(G[3], [0, 0, 0, 0, 1, -ac], atol=1e-15)
    # world row [0 0 0 1 0 0] acts on Ad v_H: its x component = R[0] v + p_y w
    np.testing.assert_allclose(G[4], [0, 0, 0, math.cos(a), -math.sin(a), p[1]], atol=1e-15)
    np.testing.assert_allclose(G[5], [0, 0, 0, 0, 0, 1])
    # the paper's G2 in our words: object still + hand rotation
    g2 = _task([{"goal": [{"object_still": True}, {"hand_rotation": -0.1}], "duration": 1}]).stages[
        0
    ]
    assert g2.num_rows == 4


def test_world_frame_velocity_row_turns_with_the_hand():
    """x_W velocity of the object point at the hand contact 0: d_H = R^T x_W, p_H = the contact."""
    scene = load_scene("cube-palm")
    stage = _task(
        [
            {
                "goal": [
                    {
                        "object_velocity": -0.1,
                        "direction": [3, 0],
                        "frame": "world",
                        "point": "hand[0]",
                    }
                ],
                "duration": 1,
            }
        ]
    ).stages[0]
    for a in (0.0, 0.4, -1.2):
        G = np.array(stage.goal_at(GoalContext(Pose((0.1, 0.2), a), None, scene)).G)
        d = _rot(a).T @ np.array([1.0, 0.0])
        px, py = scene.hand_contacts[0].position
        np.testing.assert_allclose(G[0], [d[0], d[1], px * d[1] - py * d[0], 0, 0, 0], atol=1e-15)


# ----------------------------------------------------------- bad task files
BAD = [
    ({"colour": 1}, "colour: unknown field"),
    (
        {"stages": [{"goal": [{"object_rotation": 1}], "duration": 1, "speed": 2}]},
        "stages[0].speed: unknown field",
    ),
    (
        {"stages": [{"goal": [{"row": [0, 0, 1, 0, 0], "b": 1}], "duration": 1}]},
        "stages[0].goal[0].row: must be a goal row of 6 numbers",
    ),
    (
        {"stages": [{"goal": [{"row": [0, 0, 1, 0, 0, 0]}], "duration": 1}]},
        "stages[0].goal[0].b: missing (required by row)",
    ),
    (
        {"stages": [{"goal": [{"object_velocity": 1}], "duration": 1}]},
        "stages[0].goal[0].direction: missing",
    ),
    (
        {"stages": [{"goal": [{"object_rotation": 1, "frame": "world"}], "duration": 1}]},
        "stages[0].goal[0].frame: not an option of object_rotation",
    ),
    (
        {
            "stages": [
                {
                    "goal": [{"object_velocity": 1, "direction": [1, 0], "frame": "body"}],
                    "duration": 1,
                }
            ]
        },
        "stages[0].goal[0].frame: must be one of hand, world",
    ),
    (
        {"stages": [{"goal": [{"object_velocity": 1, "direction": [0, 0]}], "duration": 1}]},
        "stages[0].goal[0].direction: must be a nonzero 2-vector",
    ),
    (
        {
            "stages": [
                {
                    "goal": [{"object_velocity": 1, "direction": [1, 0], "point": "palm"}],
                    "duration": 1,
                }
            ]
        },
        "stages[0].goal[0].point: must be a 2-vector [x, y] or a contact",
    ),
    (
        {"stages": [{"goal": [{"object_rotation": 1, "hand_rotation": 1}], "duration": 1}]},
        "stages[0].goal[0]: needs exactly one row template key",
    ),
    (
        {
            "stages": [
                {
                    "goal": [{"object_still": True}, {"hand_still": True}, {"hand_rotation": 1}],
                    "duration": 1,
                }
            ]
        },
        "stages[0].goal: has 7 rows",
    ),
    ({"stages": [{"goal": [], "duration": 1}]}, "stages[0].goal: needs at least one goal row"),
    (
        {"stages": [{"goal": [{"object_rotation": 1}]}]},
        "stages[0]: needs exactly one of duration (s) or steps",
    ),
    (
        {"stages": [{"goal": [{"object_rotation": 1}], "duration": 1, "steps": 2}]},
        "stages[0]: needs exactly one of duration",
    ),
    (
        {"stages": [{"goal": [{"object_rotation": 1}], "duration": -1}]},
        "stages[0].duration: must be > 0",
    ),
    (
        {
            "stages": [
                {"goal": [{"object_rotation": 1}], "duration": 1, "until": {"object_angle": 0}}
            ]
        },
        "stages[0].until.object_angle: must be nonzero",
    ),
    (
        {
            "stages": [
                {"goal": [{"object_rotation": 1}], "duration": 1, "until": {"displacement": 0.1}}
            ]
        },
        "stages[0].until.direction: missing",
    ),
    (
        {
            "stages": [
                {"name": "a", "goal": [{"object_rotation": 1}], "duration": 1},
                {"name": "a", "goal": [{"object_rotation": 1}], "duration": 1},
            ]
        },
        "stages[1].name: 'a' repeats",
    ),
    ({"failure": {"tilted": [0.3, -0.3]}}, "failure.tilted: must be [min, max] with min < max"),
    ({"success": {"min_agreement": 1.5}}, "success.min_agreement: must be <= 1"),
]


@pytest.mark.parametrize("edit, message", BAD)
def test_bad_task_files_name_the_field(edit, message, tmp_path):
    data = {
        "name": "t",
        "scene": "cube-palm",
        "stages": [{"goal": [{"object_rotation": 0.1}], "duration": 1.0}],
    }
    data.update(edit)
    path = tmp_path / "t.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(TaskError) as err:
        load_task(path)
    text = str(err.value)
    assert text.startswith(f"{path}: {message}"), text
    assert "\n" not in text


def test_task_files_that_cannot_be_read_or_resolved(tmp_path):
    with pytest.raises(TaskError, match=r"^task: unknown task 'nope' \(known: .*pivot-slide"):
        load_task("nope")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(TaskError, match=r"bad\.yaml: line \d+, column \d+: invalid YAML"):
        load_task(bad)
    bad.write_text("")
    with pytest.raises(TaskError, match=r"bad\.yaml: \(top level\): must be a mapping"):
        load_task(bad)
    with pytest.raises(TaskError, match="missing.yaml: file: cannot read"):
        load_task(tmp_path / "missing.yaml")


def test_a_task_that_does_not_fit_the_scene():
    needs_two = _task(
        [{"goal": [{"object_velocity": 1, "direction": [1, 0], "point": "hand[1]"}], "duration": 1}]
    )
    needs_two.check_scene(load_scene("cube-palm"))
    with pytest.raises(
        TaskError,
        match=r"^t\.yaml: stages\[0\]\.goal\[0\]\.point: 'hand\[1\]' needs hand contact 1, "
        r"but scene 'finger-slide' has 1 hand contact$",
    ):
        needs_two.check_scene(load_scene("finger-slide"))
    # object still fixes omega already: an extra object_rotation row is dependent
    dependent = _task([{"goal": [{"object_still": True}, {"object_rotation": 0.1}], "duration": 1}])
    with pytest.raises(TaskError, match=r"stages\[0\]\.goal: the 4 rows are linearly dependent"):
        dependent.check_scene(load_scene("cube-palm"))


# ------------------------------------------------------------- the run logic
def _poses(angle: float = 0.0, x: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    return np.array([x, 0.02, angle]), np.array([x, 0.04, angle])


def test_stages_switch_at_their_end_conditions_and_count_agreement_per_stage():
    task = _task(
        [
            {
                "name": "turn",
                "goal": [{"object_rotation": 0.5}],
                "until": {"object_angle": 0.1},
                "duration": 1.0,
            },
            {
                "name": "back",
                "goal": [{"object_rotation": -0.5}],
                "until": {"object_angle": -0.1},
                "duration": 1.0,
            },
        ]
    )
    run = TaskRun(task, 0.02, *_poses())
    angles = [
        0.02,
        0.04,
        0.06,
        0.08,
        0.10,  # stage turn: done at 0.10 (5 periods)
        0.08,
        0.06,
        0.04,
        0.02,
        0.0,
    ]  # stage back: done at 0.0 (-0.1 from its start)
    agrees = [True, False, True, True, True, True, True, False, False, True]
    statuses, total = [], 0.0
    for k, (a, ok) in enumerate(zip(angles, agrees, strict=True)):
        assert run.stage.name == ("turn" if k < 5 else "back")
        s = run.update(*_poses(a), held=True, agrees=ok, time=0.02 * (k + 1))
        statuses.append(s)
        total += s.reward
    assert [s.stage for s in statuses] == [0] * 5 + [1] * 5
    assert [s.stage_done for s in statuses] == [False] * 4 + [True] + [False] * 4 + [True]
    assert statuses[-1].success and not any(s.success for s in statuses[:-1])
    assert total == pytest.approx(1.0 + SUCCESS_BONUS)
    # each stage skips its first period: turn 3 of 4 (False at k=1), back 2 of 4 (k=7, 8 False)
    assert run.summaries() == [
        {"name": "turn", "success": True, "periods": 5, "agreement": 0.75},
        {"name": "back", "success": True, "periods": 5, "agreement": 0.5},
    ]
    assert run.agreement == pytest.approx(6 / 9)  # the episode skips its first period only
    with pytest.raises(RuntimeError, match="finished"):
        run.update(*_poses(), held=True, agrees=True, time=0.3)


def test_a_stage_is_not_done_while_the_object_is_not_held():
    run = TaskRun(
        _task([{"goal": [{"object_rotation": 1}], "until": {"object_angle": 0.1}, "duration": 1}]),
        0.02,
        *_poses(),
    )
    s = run.update(*_poses(0.2), held=False, agrees=True, time=0.02)
    assert not s.success and not s.dropped
    assert run.update(*_poses(0.2), held=True, agrees=True, time=0.04).success


def test_timed_stages_planning_steps_and_time_limits():
    task = _task(
        [
            {"name": "wait", "goal": [{"hand_rotation": 0.1}], "steps": 3, "step_duration": 0.06},
            {
                "name": "turn",
                "goal": [{"object_rotation": 1}],
                "until": {"object_angle": 0.5},
                "duration": 0.1,
            },
        ]
    )
    stage = task.stages[0]
    assert stage.duration_s(0.02) == pytest.approx(0.18) and stage.planning_periods(0.02) == 3
    assert task.stages[1].planning_periods(0.02) is None
    run = TaskRun(task, 0.02, *_poses())
    for k in range(1, 10):  # 0.18 s = 9 periods
        s = run.update(*_poses(), held=True, agrees=True, time=0.02 * k)
        assert s.stage_done is (k == 9) and run.stage_changed is (k == 9)
    for k in range(10, 15):  # 0.1 s = 5 periods without turning: truncated
        s = run.update(*_poses(), held=True, agrees=True, time=0.02 * k)
    assert (
        s.truncated
        and not s.success
        and s.reason.startswith("time limit 0.1 s: stage turn: progress 0")
    )
    assert [x["success"] for x in run.summaries()] == [True, False]


@pytest.mark.parametrize(
    "case, pose, held, reason",
    [
        ("dropped", _poses(0.0), False, "dropped: no hand or no environment contact for 3 periods"),
        (
            "tilted",
            _poses(0.4),
            True,
            "tilted: object turned 0.400 rad since the start (allowed [-0.2, 0.3])",
        ),
        ("backwards", _poses(-0.15), True, "dropped: object moved backwards by 0.15"),
    ],
)
def test_failures(case, pose, held, reason):
    task = _task(
        [{"goal": [{"object_rotation": 1}], "until": {"object_angle": 0.1}, "duration": 1}],
        failure={"dropped": 3, "tilted": [-0.2, 0.3]},
    )
    run = TaskRun(task, 0.02, *_poses())
    for k in range(1, 4):
        s = run.update(*pose, held=held, agrees=True, time=0.02 * k)
        if s.dropped:
            break
    assert s.dropped and not s.success and s.reason.startswith(reason), s.reason
    assert s.reward == pytest.approx(pose[0][2] / 0.1 - DROP_PENALTY if k == 1 else -DROP_PENALTY)


def test_success_means_the_stated_criteria():
    stages = [{"goal": [{"object_rotation": 1}], "until": {"object_angle": 0.1}, "duration": 1}]
    for success, angle, agrees, expected in (
        (
            {"object_angle": {"value": 0.2, "tolerance": 0.05}},
            0.12,
            True,
            "object turned 0.1200 rad, wanted 0.2",
        ),
        ({"object_angle": {"value": 0.1, "tolerance": 0.05}}, 0.12, True, None),
        ({"min_agreement": 0.9}, 0.12, False, "agreement 0.000 below 0.9"),
        ({}, 0.12, False, None),  # agreement is reported, not required, unless the task says so
    ):
        run = TaskRun(_task(stages, success=success), 0.02, *_poses())
        run.update(*_poses(0.05), held=True, agrees=agrees, time=0.02)
        s = run.update(*_poses(angle), held=True, agrees=agrees, time=0.04)
        assert s.success is (expected is None), s.reason
        if expected is not None:
            assert s.dropped and s.reason == f"criteria not met: {expected}" + (
                " +- 0.05" if "wanted" in expected else ""
            )


# ------------------------------------------------------------- in the loop
def test_a_staged_episode_plans_on_each_stage_goal(planner):
    """Slide left 2 cm, right 2 cm, then left in 3-period planning steps: the planner follows the stages."""
    task = task_from_dict(
        {
            "name": "there-and-back",
            "scene": "finger-slide",
            "stages": [
                {
                    "name": "left",
                    "goal": [{"object_velocity": -0.1, "direction": [1, 0]}],
                    "until": {"displacement": 0.02, "direction": [-1, 0]},
                    "duration": 0.5,
                },
                {
                    "name": "right",
                    "goal": [{"object_velocity": 0.1, "direction": [1, 0]}],
                    "until": {"displacement": 0.02, "direction": [1, 0]},
                    "duration": 0.5,
                },
                {
                    "name": "left-in-steps",
                    "goal": [{"object_velocity": -0.1, "direction": [1, 0]}],
                    "steps": 3,
                    "step_duration": 0.06,
                },
            ],
            "success": {"displacement": {"value": -0.018, "direction": [1, 0], "tolerance": 0.004}},
            "failure": {"tilted": [-0.05, 0.05]},
        }
    )
    env = SharedGraspEnv(task=task)
    start = np.array(env.initial_scene.object.pose.position)
    result = run_episode(env, planner, seed=0)
    end = env.state.object_pose
    env.close()
    assert result.success, result.reason
    by_stage = {}
    for r in result.records:
        by_stage.setdefault(r.stage, []).append(r)
    assert list(by_stage) == ["left", "right", "left-in-steps"]
    assert {r.planned_mode for r in by_stage["left"]} == {"llf"}  # both corners slide left
    assert {r.planned_mode for r in by_stage["right"]} == {"rrf"}  # and right
    # 2 cm at 0.1 m/s = 0.2 s = 10 periods per sliding stage (+1 for the lag of the first)
    assert 10 <= len(by_stage["left"]) <= 12 and 10 <= len(by_stage["right"]) <= 12
    # the timed stage: 3 steps x 3 periods, the planner asked at the first period of each step
    steps = by_stage["left-in-steps"]
    assert [r.plan_ms > 0 for r in steps] == [True, False, False] * 3
    assert end[0] - start[0] == pytest.approx(
        -0.1 * 0.18, abs=3e-3
    )  # the last stage moved it 1.8 cm
    summary = result.summary()
    assert [s["name"] for s in summary["stages"]] == ["left", "right", "left-in-steps"]
    assert all(s["success"] for s in summary["stages"]) and summary["agreement"] >= MIN_AGREEMENT


@pytest.mark.parametrize(
    "task, drops_without",
    [("pivot-slide", True), ("finger-pivot", True), ("finger-slide", False), ("step-crawl", False)],
)
def test_preload_makes_the_slow_force_loop_work(planner, task, drops_without):
    """force_gain 1e-4: from zero force the loop pushes at most k_f K_F = 1.5 mm/s, slower than
    the pivots' velocity-controlled motion lifts the hand off, so without the preload the pivot
    tasks lose the hand contact at once; pressed to K_F first, all four succeed and agree."""
    outcomes = {}
    for preload in (False, True):
        env = SharedGraspEnv(
            task=task, gains=ControlGains(force_gain=SLOW_FORCE_GAIN), preload=preload
        )
        outcomes[preload] = run_episode(env, planner, seed=0)
        env.close()
    with_preload, without = outcomes[True], outcomes[False]
    print(
        f"\n{task}: without preload {without.summary()['success']} ({without.reason}), "
        f"agreement {without.agreement()}; with: {with_preload.success}, agreement {with_preload.agreement()}"
    )
    assert with_preload.success, with_preload.reason
    assert with_preload.agreement() >= MIN_AGREEMENT
    if drops_without:
        assert not without.success and without.reason.startswith(
            "dropped: no hand or no environment contact"
        )
        assert without.steps == 3
    else:  # the slides keep the finger on: the first period does not realize the plan
        assert without.records[0].realized_mode != without.records[0].planned_mode


def test_task_done_is_not_agreement(planner):
    """pivot-slide with the table's friction x4: the cube turns (task done) but never as planned."""
    data = scene_to_dict(load_scene("cube-palm"))
    for c in data["contacts"]["environment"]:
        c["friction"] *= 4
    scene = scene_from_dict(data, source="test")
    env = SharedGraspEnv(scene, "pivot-slide")
    result = run_episode(env, planner, seed=0)
    env.close()
    summary = result.summary()
    assert summary["success"] and summary["agreement"] < 0.5
    assert summary["stages"][0]["agreement"] < 0.5


# ------------------------------------------------------------------ CLI
def test_cli_json_summary_is_the_only_stdout():
    res = runner.invoke(
        app, ["run", "finger-pivot", "--planner", "local", "--json", "--steps", "3"]
    )
    assert res.exit_code == 0, res.stderr  # ran, did not succeed: still 0 with --json
    lines = res.stdout.strip().splitlines()
    assert len(lines) == 1
    out = json.loads(lines[0])
    assert list(out) == [
        "scene",
        "task",
        "seed",
        "success",
        "reason",
        "periods",
        "agreement",
        "stages",
        "sim_time_s",
        "wall_time_s",
    ]
    assert (out["scene"], out["task"], out["seed"], out["success"], out["periods"]) == (
        "finger-pivot",
        "finger-pivot",
        0,
        False,
        3,
    )
    assert out["stages"] == [
        {"name": "pivot", "success": False, "periods": 3, "agreement": out["agreement"]}
    ]
    assert out["sim_time_s"] >= 3 * 0.02  # three periods after the preload


def test_cli_bad_task_file_exits_2_and_writes_nothing(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        yaml.safe_dump(
            {
                "name": "b",
                "scene": "cube-palm",
                "stages": [{"goal": [{"row": [1, 0, 0], "b": 0.1}], "duration": 1}],
            }
        )
    )
    log = tmp_path / "run.mcap"
    res = runner.invoke(
        app,
        ["run", "cube-palm", "--task", str(bad), "--planner", "local", "--json", "--log", str(log)],
    )
    assert res.exit_code == 2 and res.stdout == ""
    assert (
        res.stderr.strip()
        == f"error: {bad}: stages[0].goal[0].row: must be a goal row of 6 numbers "
        f"(G acts on V = [v_O; v_H]), got [1, 0, 0]"
    )
    assert not log.exists()
    mismatched = tmp_path / "two.yaml"
    mismatched.write_text(
        yaml.safe_dump(
            {
                "name": "two",
                "scene": "cube-palm",
                "stages": [
                    {
                        "goal": [
                            {"object_velocity": -0.1, "direction": [1, 0], "point": "hand[1]"}
                        ],
                        "duration": 1,
                    }
                ],
            }
        )
    )
    res = runner.invoke(
        app, ["run", "finger-slide", "--task", str(mismatched), "--planner", "local"]
    )
    assert res.exit_code == 2 and "stages[0].goal[0].point" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


# ------------------------------------------------- goal rows reused across poses
ROW_VARIANTS = [
    {"object_rotation": 0.5},
    {"hand_rotation": -0.2},
    {"hand_still": True},
    {"object_still": True},
    {"object_velocity": -0.1, "direction": [1, 0], "point": [0, -0.0435], "frame": "hand"},
    {"object_velocity": -0.1, "direction": [1, 1], "point": [0.01, -0.02], "frame": "world"},
    {"object_velocity": 0.1, "direction": [1, 0]},
    {"object_velocity": 0.1, "direction": [0, 1], "frame": "world"},
    {"hand_velocity": 0.2, "direction": [0, 2], "point": "hand[1]"},
    {"hand_velocity": 0.2, "direction": [3, 4], "point": "environment[0]"},
    {"hand_velocity": -0.3, "direction": [3, 4], "point": "hand[0]", "frame": "world"},
    {"row": [0.5, 0, 0.1, 0, 1, 0], "b": 0.1},
    {"row": [0, 0, 0, 1, 0, 0.2], "b": -0.1, "frame": "world"},
]


def _contexts(scene, rng, n):
    """Contexts at random hand and object poses (H turned by up to ~1 rad) on ``scene``."""
    for _ in range(n):
        h, o = rng.normal(0.0, [0.05, 0.05, 1.0]), rng.normal(0.0, [0.05, 0.05, 1.0])
        yield GoalContext(
            Pose((float(h[0]), float(h[1])), float(h[2])),
            Pose((float(o[0]), float(o[1])), float(o[2])),
            scene,
        )


def _built_anew(stage, ctx):
    """The reference goal: every row by its template's builder at ``ctx``, stacked, as bits."""
    parts = [ROW_BUILDERS[r.template](r, ctx) for r in stage.rows]
    G, b = np.vstack([g for g, _ in parts]), np.concatenate([v for _, v in parts])
    return [[x.hex() for x in map(float, row)] for row in G], [x.hex() for x in map(float, b)]


def _bits(goal):
    return [[x.hex() for x in row] for row in goal.G], [x.hex() for x in goal.b]


def test_a_pose_free_row_is_one_whose_rows_do_not_change_with_the_poses():
    """pose_free_row against brute force: the row's builder at many random poses."""
    scene = load_scene("cube-palm")
    rng = np.random.default_rng(4)
    free = 0
    for variant in ROW_VARIANTS:
        row = _task([{"goal": [variant], "duration": 1}]).stages[0].rows[0]
        built = {
            (g.tobytes(), b.tobytes())
            for g, b in (ROW_BUILDERS[row.template](row, ctx) for ctx in _contexts(scene, rng, 20))
        }
        assert pose_free_row(row) == (len(built) == 1), variant
        free += len(built) == 1
    assert 0 < free < len(ROW_VARIANTS)


def test_goals_with_rows_reused_are_the_goals_built_anew():
    """Stage.goal_at (pose-free rows built once per scene) = every row built at the poses,
    bit for bit, over mixed stages, random poses and two scenes asked about in turn (hand[1]
    differs between them); pose_free_goal is that goal exactly when every row is pose-free."""
    a = load_scene("cube-palm")
    b = dataclasses.replace(
        a,
        hand_contacts=(
            Contact((0.01, 0.0), (0.0, -1.0), 1.2),
            Contact((-0.015, 0.0), (0.0, -1.0), 1.2),
        ),
    )
    rng = np.random.default_rng(5)
    stages = [[v] for v in ROW_VARIANTS]
    stages += [
        [ROW_VARIANTS[i], ROW_VARIANTS[j]] for i, j in rng.integers(0, len(ROW_VARIANTS), (25, 2))
    ]
    stages += [[ROW_VARIANTS[0], ROW_VARIANTS[4], ROW_VARIANTS[8], ROW_VARIANTS[11]]]
    pose_free_stages = 0
    for rows in stages:
        stage = _task([{"goal": rows, "duration": 1}]).stages[0]
        every_row_free = all(pose_free_row(r) for r in stage.rows)
        pose_free_stages += every_row_free
        for ctx in _contexts(a, rng, 3):
            for scene in (a, b, a):
                ctx_s = GoalContext(ctx.hand, ctx.object, scene)
                goal = stage.goal_at(ctx_s)
                assert _bits(goal) == _built_anew(stage, ctx_s), rows
                fixed = stage.pose_free_goal(scene)
                assert (fixed is not None) == every_row_free
                if fixed is not None:
                    assert _bits(fixed) == _bits(goal)
    assert 0 < pose_free_stages < len(stages)
