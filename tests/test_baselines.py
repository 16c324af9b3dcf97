"""Baselines (sgenv/baselines.py): position control's hand twist, the Φ_g-only choice,
trials under shared seeds, and the command's bad input."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from planner_service.core.planner import select, stamp
from planner_service.core.scene import Goal, load_scene
from sgenv.baselines import (
    BASELINES,
    PhiGOnlyPlanner,
    PositionControlPlanner,
    baseline_planner,
    hand_twist,
    run_baselines,
)


def test_sliding_with_a_sticking_palm_moves_the_hand_with_the_object():
    """llff on the x-velocity goal: both table corners slide on the flat table (the cube
    translates, no turn) and both palm contacts stick, so the hand moves with the object
    point at H's origin: v_H = (-0.02, 0, 0) in H (kinematics, not the planner)."""
    scene = load_scene("cube-palm")
    goal = Goal(((1.0, 0, 0, 0, 0, 0),), (-0.02,))
    c = stamp(scene, "llff", goal).candidates[0]
    assert hand_twist(scene, "llff", c.hfvc) == pytest.approx([-0.02, 0.0, 0.0], abs=1e-9)


def test_pivoting_about_a_corner_turns_the_hand_about_it():
    """sfff pivots the cube about its left corner (-0.02175, 0) at ω; the sticking palm
    turns with it: v_H at H's origin (0, 0.0435) is ω ẑ × (p_H - corner)."""
    scene = load_scene("cube-palm")
    w = 0.5
    goal = Goal(((0, 0, 1.0, 0, 0, 0),), (w,))
    c = stamp(scene, "sfff", goal).candidates[0]
    r = np.array([0.0, 0.0435]) - np.array([-0.02175, 0.0])
    expected = [-w * r[1], w * r[0], w]
    assert hand_twist(scene, "sfff", c.hfvc) == pytest.approx(expected, abs=1e-9)


def test_position_control_commands_that_twist_with_no_force_direction():
    scene = load_scene("cube-palm")
    goal = {"G": [[1, 0, 0, 0, 0, 0]], "b": [-0.02]}
    sel = PositionControlPlanner().plan(scene, goal)
    assert sel.best is not None and sel.best.hfvc.n_af == 0
    assert sel.best.mode == select(scene, Goal(((1.0, 0, 0, 0, 0, 0),), (-0.02,))).best.mode
    assert np.asarray(sel.best.hfvc.omega_av)[:2] == pytest.approx([-0.02, 0.0], abs=1e-9)


def test_phi_g_only_takes_the_solved_mode_of_largest_phi_g():
    scene = load_scene("cube-palm")
    goal = Goal(((1.0, 0, 0, 0, 0, 0),), (-0.02,))
    sel = PhiGOnlyPlanner().plan(scene, goal)
    solved = {c.mode: c.phi_g for c in select(scene, goal).candidates if c.status == "solution"}
    # by hand over the solved modes (llff and sfff): the larger Φ_g
    assert sel.best.mode == max(solved, key=solved.get)


def test_unknown_baseline_is_refused():
    with pytest.raises(ValueError, match="baseline: unknown 'pid'"):
        baseline_planner("pid")


def _wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval by its formula."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return centre - half, centre + half


@pytest.mark.slow
def test_baselines_share_draws_and_report_wilson_intervals():
    result = run_baselines(["finger-pivot"], trials=2, randomization="friction")
    doc = json.loads(json.dumps(result.to_dict(), allow_nan=False))
    assert [r["baseline"] for r in doc["rows"]] == list(BASELINES)
    for r in doc["rows"]:
        assert r["ci95"] == pytest.approx(_wilson(r["successes"], r["trials"]), abs=1e-9)
    # the same (seed, trial) draws the same physics for every baseline
    draws = {b: [row.perturbation for row in s.rows] for _, b, s in result.summaries}
    assert draws["position"] == draws["planner"] == draws["phi_g_only"]
    planner = next(r for r in doc["rows"] if r["baseline"] == "planner")
    assert planner["successes"] == 2  # friction ±50 %: the pivot's Ψ = 0.26 rad holds


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--trials", "0"], "--trials: must be >= 1"),
        (["no-such-task"], "no-such-task"),
        (["--baselines", "pid"], "--baselines: unknown baseline 'pid'"),
        (["--randomize", "nope"], "unknown randomization 'nope'"),
        (["--dask", "tcp://127.0.0.1:1", "--dask-timeout", "0.5", "pivot-slide"], "--dask"),
    ],
)
def test_command_bad_input_exits_2_with_one_line(args, needle):
    from sgenv.cli import app

    out = CliRunner().invoke(app, ["baselines", *args])
    assert out.exit_code == 2, out.output
    lines = [ln for ln in out.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and needle in lines[0], out.output


def test_cube_push_on_the_rough_table_separates_phi_g_from_psi():
    """cube-push runs on cube-palm-rough, mu_e = 0.4: there the x-velocity goal is solved
    by the slide llff (larger Φ_g) and the pivot sfff (larger Ψ), so the Φ_g-only
    baseline and the planner pick different modes; at the scene file's mu_e = 0.25 the
    slide has both the larger Φ_g and the larger Ψ, and they agree."""
    from sgenv.tasks import load_task

    goal = {"G": [[1, 0, 0, 0, 0, 0]], "b": [-0.02]}
    g = Goal(((1.0, 0, 0, 0, 0, 0),), (-0.02,))
    rough = load_scene(load_task("cube-push").scene)
    assert [c.friction for c in rough.environment] == [0.4, 0.4]
    for scene, differ in ((rough, True), (load_scene("cube-palm"), False)):
        solved = [c for c in select(scene, g).candidates if c.status == "solution"]
        assert {c.mode for c in solved} == {"llff", "sfff"}
        by_phi_g = max(solved, key=lambda c: c.phi_g).mode
        by_psi = max(solved, key=lambda c: c.psi).mode
        assert by_phi_g == "llff" and (by_psi == "sfff") == differ
        assert PhiGOnlyPlanner().plan(scene, goal).best.mode == by_phi_g
        assert baseline_planner("planner").plan(scene, goal).best.mode == by_psi


# The palm scenes of the three push tasks, written out from their task files' comments
# (configs/tasks/{cube-push*,tall-box-push}.yaml), not read from the scene files:
# (mu_e, palm contact xs in H, the object's height = H's height above the table).
_PUSH_SCENES = {
    "cube-push": (0.4, (0.02175, -0.02175), 0.0435),
    "cube-push-offset": (0.3, (0.009, -0.021), 0.0435),
    "tall-box-push": (0.25, (0.02175, -0.02175), 0.08),
}
#: Angles below this are one direction (radians; the projections are exact to ~1e-12).
_SAME_ANGLE = 1e-9


def _angle_to_cone(gens: np.ndarray, u: np.ndarray) -> float:
    """Angle from unit ``u`` to cone(gens) in R^1 or R^2 (inf for {0}): 0 inside, else to
    the nearest generator (a planar cone's boundary rays are generators)."""
    nz = [g / np.linalg.norm(g) for g in gens if np.linalg.norm(g) > 1e-10]
    if not nz:
        return math.inf
    if len(u) == 1:
        return 0.0 if any(g[0] * u[0] > 0 for g in nz) else math.pi
    for g in nz:
        if abs(g[0] * u[1] - g[1] * u[0]) <= _SAME_ANGLE and g @ u > 0:
            return 0.0
    for g, h in itertools.combinations(nz, 2):
        A = np.column_stack([g, h])
        if abs(np.linalg.det(A)) > 1e-12 and np.all(np.linalg.solve(A, u) >= -1e-12):
            return 0.0
    return min(math.acos(max(-1.0, min(1.0, float(g @ u)))) for g in nz)


@pytest.mark.parametrize("task", sorted(_PUSH_SCENES))
def test_push_tasks_part_phi_g_and_psi_by_the_oracles(task):
    """At the task's parameters the solved modes of the x-velocity goal are the slide llff
    and the pivot sfff; recomputed by the oracles of tests/oracles.py from the raw
    geometry (Φ_g from the mode cones, Φ_c as the angle from the HFVC's force direction to
    the projections of the modes V-feasible under it, Ψ = min), llff has the larger Φ_g
    and sfff the larger Ψ, so the Φ_g-only baseline and the planner choose differently."""
    import oracles as O

    from sgenv.tasks import load_task

    mu_e, xs, height = _PUSH_SCENES[task]
    env = [((0.02175, 0.0), (0.0, 1.0), mu_e), ((-0.02175, 0.0), (0.0, 1.0), mu_e)]
    hand = [((x, 0.0), (0.0, -1.0), 1.2) for x in xs]
    ref = O.oracle_system(env, hand, (0.0, height, 0.0), L=0.15)
    modes = [
        a + b
        for a in O.brute_force_group_modes(*O.group_rows(ref, "env"))
        for b in O.brute_force_group_modes(*O.group_rows(ref, "hand"))
    ]
    gens = {}
    for m in modes:
        Ge, Gh = O.mode_edges(ref, m)
        if O.lp_f_feasible(Ge, Gh):
            gens[m] = O.intersection_generators(Ge, Gh)
    G = np.array([[1.0, 0, 0, 0, 0, 0]]) @ np.linalg.inv(O.scaling_matrix(ref.L))
    b = np.array([-0.02])
    scene = load_scene(load_task(task).scene)
    assert [c.friction for c in scene.environment] == [mu_e, mu_e]
    assert [c.position[0] for c in scene.hand_contacts] == list(xs)
    assert scene.hand.position == (0.0, height)
    assert scene.goal is not None and scene.goal.G == ((1.0, 0, 0, 0, 0, 0),)
    goal = Goal(((1.0, 0, 0, 0, 0, 0),), (-0.02,))
    solved = {c.mode: c for c in select(scene, goal).candidates if c.status == "solution"}
    assert set(solved) == {"llff", "sfff"}
    phi_g, psi = {}, {}
    for m, c in solved.items():
        N, M = O.mode_constraints(m, ref.normal_rows, ref.tangent_rows)
        assert O.lp_goal_reachable(N, M, G, b)
        phi_g[m] = O.phi_g_oracle(*O.mode_edges(ref, m))
        h = c.hfvc
        R = np.asarray(h.R_a)
        P = R[: h.n_af]
        C = np.hstack([np.zeros((3 - h.n_af, 3)), R[h.n_af :]])
        others = [  # the modes V-feasible under the HFVC (docs/method.md §7 item 3)
            k
            for k in gens
            if k != m
            and O.lp_v_feasible(
                *O.mode_constraints(k, ref.normal_rows, ref.tangent_rows), C, h.omega_av
            )
        ]
        eta = np.asarray(h.eta_af, dtype=float)
        a = -eta / np.linalg.norm(eta)
        phi_c = min((_angle_to_cone(gens[k] @ P.T, a) for k in others), default=math.inf)
        psi[m] = min(phi_g[m], phi_c)
        assert c.phi_g == pytest.approx(phi_g[m], abs=1e-6)
        assert c.psi == pytest.approx(psi[m], abs=1e-6)
    assert max(phi_g, key=phi_g.get) == "llff" and max(psi, key=psi.get) == "sfff"
    goal_doc = {"G": [[1, 0, 0, 0, 0, 0]], "b": [-0.02]}
    assert PhiGOnlyPlanner().plan(scene, goal_doc).best.mode == "llff"
    assert baseline_planner("planner").plan(scene, goal_doc).best.mode == "sfff"
