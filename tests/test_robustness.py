"""Margins against physics (sgenv/robustness.py): break-away search, Spearman, sweeps,
cases, the §VI-D map and the command, checked against independent facts."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from planner_service.core.disturbance_margin import disturbance_margin
from planner_service.core.planner import stamp
from planner_service.core.scene import Goal, load_scene
from sgenv.robustness import (
    KEEP_FRACTION,
    RobustnessError,
    box_on_corners,
    break_away_index,
    case_from_dict,
    case_names,
    confusion_matrix,
    kept_fraction,
    load_case,
    parse_perturb,
    run_control_law_map,
    run_robustness,
    spearman,
)
from sgenv.sim import SharedGraspSim, SimDisturbance

X_VELOCITY = {"G": [[1, 0, 0, 0, 0, 0]], "b": [-0.02]}


# ------------------------------------------------------------------ pure functions
@pytest.mark.parametrize("threshold", [-1.0, 0.0, 0.3, 0.55, 0.99, 5.0])
def test_break_away_of_a_monotone_predicate_is_the_largest_size_below_its_threshold(threshold):
    sizes = np.linspace(0.0, 1.0, 11)
    holds = [s <= threshold for s in sizes]
    idx = break_away_index(holds)
    below = [i for i, s in enumerate(sizes) if s <= threshold]  # brute force
    assert idx == (max(below) if below else None)


def test_break_away_stops_at_the_first_failure():
    assert break_away_index([True, True, False, True, True]) == 1
    assert break_away_index([False, True]) is None
    assert break_away_index([True] * 4) == 3


def test_kept_fraction_counts_missing_periods_of_an_early_end_as_lost():
    assert kept_fraction(24, 25, 25) == 1.0
    assert kept_fraction(9, 10, 25) == pytest.approx(9 / 24)  # dropped after 10 of 25
    assert kept_fraction(0, 1, 1) == 1.0  # nothing after the first period to count


def _rho_by_hand(x, y):
    """1 - 6 sum d^2 / (n (n^2 - 1)) for distinct values (no ties)."""
    n = len(x)
    rx = np.argsort(np.argsort(x))
    ry = np.argsort(np.argsort(y))
    return 1 - 6 * np.sum((rx - ry) ** 2) / (n * (n * n - 1))


def test_spearman_matches_the_rank_formula_and_ranks_none_lowest():
    x = [0.1, 0.5, 0.3, 0.9, 0.7]
    y = [1.0, 3.0, 4.0, 5.0, 2.0]
    assert spearman(x, y) == pytest.approx(_rho_by_hand(x, y))
    # None (no break-away at all) ranks below every size: like a size of -inf
    assert spearman([0.1, 0.2, 0.3], [None, 1.0, 2.0]) == pytest.approx(1.0)
    assert spearman([0.3, 0.2, 0.1], [None, 1.0, 2.0]) == pytest.approx(-1.0)
    assert spearman([0.1, 0.2], [1.0, 1.0]) is None  # constant: undefined
    assert spearman([0.1], [1.0]) is None


def test_confusion_matrix_against_a_hand_count():
    predicted = [True, True, False, False, True, False, True]
    simulated = [True, False, False, True, True, False, False]
    # by hand: TP at 0, 4; FP at 1, 6; FN at 3; TN at 2, 5
    assert confusion_matrix(predicted, simulated) == {"tp": 2, "fp": 2, "fn": 1, "tn": 2}


# ------------------------------------------------------------------ sweeps
def test_one_sided_sweeps_grow_away_from_the_nominal_value():
    up = parse_perturb("table_friction_scale:1:3")
    assert not up.two_sided
    assert [v for (v,) in up.values(3)] == pytest.approx([1.0, 2.0, 3.0])
    down = parse_perturb("external_force_y:-30:0")  # nominal 0 at HI: grows downward
    assert [v for (v,) in down.values(4)] == pytest.approx([0.0, -10.0, -20.0, -30.0])
    assert down.sizes(4) == pytest.approx([0.0, 10.0, 20.0, 30.0])


def test_two_sided_sweeps_test_both_sides_of_the_nominal_value():
    p = parse_perturb("table_friction_scale:0.5:1.5")
    assert p.two_sided
    assert p.sizes(3) == pytest.approx([0.0, 0.25, 0.5])
    assert p.values(3) == [(1.0,), (0.75, 1.25), (0.5, 1.5)]


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("bogus:0:1", "bogus: unknown perturbation field"),
        ("table_fricton_scale:0:1", "did you mean 'table_friction_scale'"),
        ("gravity:0:1", "gravity: unknown perturbation field"),
        ("table_friction_scale:1.5:0.5", "HI must be > LO"),
        ("table_friction_scale:-1:1", "must be >= 0"),
        ("table_friction_scale:0.2:1.5", "must be symmetric"),
        ("sensor_rotation:0:x", "must be numbers"),
        ("sensor_rotation:0", "expected FIELD:LO:HI"),
    ],
)
def test_bad_perturbations_are_one_line_errors_naming_the_field(text, needle):
    with pytest.raises(RobustnessError) as err:
        parse_perturb(text)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_sensor_rotation_turns_the_wrist_reading_and_leaves_the_torque():
    scene = load_scene("cube-palm")
    turn = 0.3
    readings = []
    for angle in (0.0, turn):
        sim = SharedGraspSim(scene, disturbance=SimDisturbance(sensor_rotation=angle))
        sim.reset()
        for _ in range(50):  # the hand moves down-left into the cube: a nonzero reading
            sim.step((-0.01, -0.01, 0.0))
        readings.append(sim.hand_wrench())
        sim.close()
    f0, f1 = readings
    c, s = math.cos(turn), math.sin(turn)
    assert np.linalg.norm(f0[:2]) > 0.05  # a reading worth turning
    assert f1[:2] == pytest.approx([c * f0[0] - s * f0[1], s * f0[0] + c * f0[1]], abs=1e-9)
    assert f1[2] == pytest.approx(f0[2], abs=1e-12)


# ------------------------------------------------------------------ cases
def test_bundled_cases_load_and_every_entry_solves_its_goal():
    assert {"cube-palm-x-velocity", "finger-slide-positions", "cube-palm-six-modes"} <= set(
        case_names()
    )
    for name in case_names():
        case = load_case(name)
        for e in case.entries:
            c = stamp(e.scene, e.mode, e.goal).candidates[0]
            assert c.status == "solution" and c.psi > 0, (name, e.label)
    six = load_case("cube-palm-six-modes")
    assert len(six.entries) == 6 and len({e.mode for e in six.entries}) == 6


def test_a_case_without_entries_takes_every_mode_that_solves_the_goal():
    case = case_from_dict(
        {"scene": "cube-palm", "goal": X_VELOCITY, "perturb": ["sensor_rotation:0:0.1"]}
    )
    assert sorted(e.mode for e in case.entries) == ["llff", "sfff"]  # the issue's two modes


def test_a_mode_that_does_not_solve_the_goal_is_refused():
    with pytest.raises(RobustnessError, match=r"entries\[0\]: mode: 'ffff' does not solve"):
        case_from_dict(
            {
                "scene": "cube-palm",
                "goal": X_VELOCITY,
                "entries": [{"mode": "ffff"}],
                "perturb": ["sensor_rotation:0:0.1"],
            }
        )


# ------------------------------------------------------------------ physics
@pytest.mark.slow
def test_a_push_along_gravity_beyond_the_force_balance_breaks_the_pivot():
    """sfff (pivot about the sticking left corner, the right corner lifted) on the
    x-velocity goal. Its disturbance margin along gravity -- the largest extra weight for
    which the force balance of the plan still exists, a linear program
    (planner_service/core/disturbance_margin.py), not the simulator -- is ~3.5 N. A
    10 N push, more than 2.5 times that, leaves no balance of the planned mode: the simulated
    mode must break; with no push (size 0) it holds."""
    case = case_from_dict(
        {
            "scene": "cube-palm",
            "goal": X_VELOCITY,
            "entries": [{"mode": "sfff"}],
            "perturb": ["external_force_y:-10:0"],
            "steps": 2,
            "trials": 1,
        }
    )
    result = run_robustness(case)
    (entry,) = result.entries
    assert entry.disturbance_margin is not None and 10.0 > 2.5 * entry.disturbance_margin
    assert entry.holds["external_force_y"] == [True, False]
    assert entry.break_away["external_force_y"] == 0.0
    assert entry.kept["external_force_y"][0][0] >= KEEP_FRACTION
    doc = json.loads(json.dumps(result.to_dict(), allow_nan=False))
    assert set(doc) >= {"scene", "goal", "perturbations", "modes", "spearman"}
    assert set(doc["modes"][0]) >= {
        "mode",
        "psi",
        "phi_g",
        "phi_c",
        "disturbance_margin",
        "break_away",
    }
    goal = Goal(((1.0, 0, 0, 0, 0, 0),), (-0.02,))
    assert doc["modes"][0]["psi"] == pytest.approx(
        stamp(case.scene, "sfff", goal).candidates[0].psi
    )


#: A constant force on the object along −x of W (N): between the newton margins of the
#: rough table's pivot and slide along that direction (docs/robustness.md §3, "Under an
#: external force"), each more than a factor 2 away from it.
PUSH_ALONG_MINUS_X = 8.0


@pytest.mark.slow
def test_a_force_on_the_object_breaks_the_pivot_of_larger_psi_and_not_the_slide():
    """cube-palm-rough, x-velocity goal: the pivot sfff has the larger Ψ, the slide llff
    the larger Φ_g. Along −x the linear program (planner_service/core/disturbance_margin.py,
    not the simulator) balances less than PUSH_ALONG_MINUS_X / 2 on the pivot and more than
    2 x PUSH_ALONG_MINUS_X on the slide. In the simulation the pivot must lose its mode
    under that force and the slide keep it: the order of the newton margins, not of Ψ."""
    scene = load_scene("cube-palm-rough")
    goal = Goal(((1.0, 0, 0, 0, 0, 0),), (-0.02,))
    psi = {m: stamp(scene, m, goal).candidates[0].psi for m in ("llff", "sfff")}
    assert psi["sfff"] > psi["llff"] > 0
    margin = {
        m: disturbance_margin(scene, m, directions=[(-1.0, 0.0, 0.0)], weight_load=True, goal=goal)
        .margins[0]
        .margin
        for m in psi
    }
    assert margin["sfff"] < PUSH_ALONG_MINUS_X / 2 and margin["llff"] > 2 * PUSH_ALONG_MINUS_X
    case = case_from_dict(
        {
            "scene": "cube-palm-rough",
            "goal": X_VELOCITY,
            "entries": [{"mode": "llff"}, {"mode": "sfff"}],
            "perturb": [f"external_force_x:-{PUSH_ALONG_MINUS_X}:0"],
            "steps": 2,
            "trials": 1,
        }
    )
    holds = {e.mode: e.holds["external_force_x"] for e in run_robustness(case).entries}
    assert holds == {"llff": [True, True], "sfff": [True, False]}


def test_box_on_corners_builds_the_box_between_them():
    s = box_on_corners(load_scene("step-crawl"), 0.1, -0.04, height=0.2, mass=0.3)
    assert s.object.size == pytest.approx((0.14, 0.2))
    assert s.object.pose.position == pytest.approx((0.03, 0.1))
    assert s.hand.position == pytest.approx((0.0, 0.2))  # on the top face, same x
    assert s.object.mass == 0.3


@pytest.mark.slow
def test_control_law_map_confusion_counts_its_own_points_and_the_nominal_agrees():
    result = run_control_law_map(
        grid=2, ranges={"env.0.x": (0.05, 0.12), "env.1.x": (-0.05, 0.025)}
    )
    pts = result.points
    c = result.confusion
    assert sum(c.values()) == 4
    hand = sum(bool(p) and bool(s) for p, s in zip(result.predicted, result.simulated, strict=True))
    assert c["tp"] == hand
    assert result.agreement == pytest.approx((c["tp"] + c["tn"]) / 4)
    nominal = int(np.argmin(np.abs(pts - [0.05, -0.05]).sum(axis=1)))
    assert pts[nominal] == pytest.approx([0.05, -0.05])
    # at the scene it was computed for, the fixed control's Ψ is WrenchStamping's own
    assert result.psi[nominal] == pytest.approx(
        stamp(load_scene("step-crawl"), "llf").candidates[0].psi
    )
    assert result.predicted[nominal] and result.simulated[nominal]  # the task succeeds there


# ------------------------------------------------------------------ command
@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["cube-palm", "--perturb", "bogus:0:1"], "bogus: unknown perturbation field"),
        (["cube-palm", "--perturb", "sensor_rotation:0.5:0.1"], "HI must be > LO"),
        (["cube-palm", "--perturb", "table_friction_scale:-2:0"], "must be >= 0"),
        (
            ["cube-palm", "--perturb", "sensor_rotation:0:0.1", "--trials", "0"],
            "trials: must be an integer",
        ),
        (
            ["cube-palm", "--perturb", "sensor_rotation:0:0.1", "--modes", "ffff"],
            "mode: 'ffff' does not solve",
        ),
        (["cube-palm"], "--perturb: missing"),
        (["no-such-case"], "no bundled case"),
        (["cube-palm", "--perturb", "sensor_rotation:0:0.1", "--plot", "x.gif"], "--plot"),
    ],
)
def test_command_bad_input_exits_2_with_one_line(args, needle):
    from sgenv.cli import app

    out = CliRunner().invoke(app, ["robustness", *args])
    assert out.exit_code == 2, out.output
    lines = [ln for ln in out.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and needle in lines[0], out.output


def test_command_json_of_a_small_sweep(tmp_path):
    from sgenv.cli import app

    plot = tmp_path / "b.png"
    out = CliRunner().invoke(
        app,
        [
            "robustness",
            "cube-palm",
            "--goal",
            json.dumps(X_VELOCITY),
            "--modes",
            "llff",
            "--perturb",
            "sensor_rotation:0:0.1",
            "--steps",
            "2",
            "--trials",
            "1",
            "--json",
            "--plot",
            str(plot),
        ],
    )
    assert out.exit_code == 0, out.output
    doc = json.loads(out.output.strip().splitlines()[-1])
    assert doc["perturbations"] == ["sensor_rotation"]
    assert [m["mode"] for m in doc["modes"]] == ["llff"]
    assert doc["modes"][0]["break_away"]["sensor_rotation"] in (None, 0.0, 0.1)
    assert doc["spearman"] == {"sensor_rotation": None}  # one plan: no rank correlation
    assert plot.stat().st_size > 0
