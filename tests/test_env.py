"""The Gymnasium environment (sgenv.env), its tasks (sgenv.tasks) and the scene of the moment (sgenv.geometry).

Expected values are derived by hand: force balance of the pressed object,
the geometry of a box turned about its corner, the tasks' time limits.
"""

from __future__ import annotations

import math
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sgenv
from planner_service.core.hfvc import Hfvc
from planner_service.core.planner import select
from planner_service.core.scene import load_scene
from sgenv.env import MODE_CODES, SharedGraspEnv, action_from_hfvc, parse_action
from sgenv.geometry import DEFAULT_CONTACT_GAP, current_scene, expand_mode, object_pose_from_hand
from sgenv.tasks import DROP_PENALTY, TASKS, TaskError, task_from_dict

G = 9.81
NOMINAL = 15.0  # N, force_magnitude of the bundled scenes
L = 0.15  # m, their characteristic length


def _press_action(force: float = NOMINAL) -> dict:
    return Hfvc.force(np.array([0.0, -force, 0.0]), L).to_action()


def _velocity_action(twist) -> dict:
    return Hfvc.velocity(np.asarray(twist, dtype=float), L).to_action()


# ------------------------------------------------------------------ gym API


def test_registered_on_import_and_env_checker_passes():
    assert sgenv.ENV_ID in gymnasium.registry
    env = gymnasium.make(sgenv.ENV_ID, scene="cube-palm", task="pivot-slide")
    assert isinstance(env.unwrapped, SharedGraspEnv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # recommendations (unbounded Boxes), not failures
        check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize(
    "scene, n_contacts", [("cube-palm", 4), ("finger-slide", 3), ("finger-pivot", 3)]
)
@pytest.mark.parametrize("preload", [True, False])
def test_spaces_have_fixed_shapes(scene, n_contacts, preload):
    env = SharedGraspEnv(scene, preload=preload)
    a = env.action_space
    assert a["R_a"].shape == (3, 3) and a["omega_av"].shape == (3,) and a["eta_af"].shape == (3,)
    assert a["n_af"].n == 4
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for key in ("contact_normal_force", "contact_tangential_force", "contact_mode"):
        assert obs[key].shape == (n_contacts,)
    # preloaded: every contact pressed and still; else nothing stepped yet: no contact force
    assert info["realized_mode"] == ("f" if preload else "s") * n_contacts
    assert info["planned_mode"] is None and info["time"] == 0.0
    env.close()


@pytest.mark.parametrize("scene", ["cube-palm", "finger-slide", "step-crawl"])
@pytest.mark.parametrize("force_gain", [1e-3, 1e-4])
def test_preload_presses_to_the_nominal_force(scene, force_gain):
    """After reset the wrist pushes K_F along the grasp normal; the table carries K_F + m g."""
    from sgenv.control import ControlGains
    from sgenv.env import PRELOAD_TOLERANCE

    env = SharedGraspEnv(scene, gains=ControlGains(force_gain=force_gain))
    obs, info = env.reset(seed=0)
    tolerance = PRELOAD_TOLERANCE * NOMINAL
    # the bundled hand normals are (0, -1) in H: the force along the grasp normal is -f_y
    assert -obs["hand_wrench"][1] == pytest.approx(NOMINAL, abs=tolerance)
    n_e = env.num_environment
    mass = env.initial_scene.object.mass
    assert obs["contact_normal_force"][n_e:].sum() == pytest.approx(NOMINAL, abs=tolerance)
    assert obs["contact_normal_force"][:n_e].sum() == pytest.approx(
        NOMINAL + mass * G, abs=tolerance
    )
    assert info["preload_reached"] and info["preload_force"] == pytest.approx(
        NOMINAL, abs=tolerance
    )
    # duration: whole control periods, at most the limit; the slow loop needs longer
    periods = info["preload_duration"] / env.control_period
    assert periods == pytest.approx(round(periods)) and 1 <= round(periods)
    assert info["preload_duration"] <= env.preload.max_duration + 1e-9
    # the object did not move while pressed (penetration only: 0.16 mm at K_F, sgenv.sim)
    np.testing.assert_allclose(
        obs["object_pose"][:2], env.initial_scene.object.pose.position, atol=3e-4
    )
    env.close()


def test_preload_slow_loop_takes_longer_and_stops_at_its_limit():
    """The integrating force loop's error decays at k_f k: ten times slower at 1e-4 than at 1e-3."""
    from sgenv.control import ControlGains
    from sgenv.env import Preload

    durations = {}
    for gain in (1e-3, 1e-4):
        env = SharedGraspEnv("finger-slide", gains=ControlGains(force_gain=gain))
        durations[gain] = env.reset(seed=0)[1]["preload_duration"]
        env.close()
    assert durations[1e-4] > 4 * durations[1e-3]
    env = SharedGraspEnv(
        "finger-slide", gains=ControlGains(force_gain=1e-4), preload=Preload(max_duration=0.1)
    )
    _, info = env.reset(seed=0)
    assert info["preload_duration"] == pytest.approx(0.1) and not info["preload_reached"]
    assert 0.0 < info["preload_force"] < NOMINAL * 0.97  # pressing, not there yet
    env.close()
    env = SharedGraspEnv("finger-slide", preload=False)
    obs, info = env.reset(seed=0)
    assert (
        info["preload_duration"] == 0.0
        and info["preload_force"] == 0.0
        and not info["preload_reached"]
    )
    env.close()


def test_press_balances_forces_and_is_deterministic():
    """Pure force command f_H = (0, -15, 0): palm pushes 15 N, table carries 15 N + m g."""
    env = SharedGraspEnv("cube-palm")
    mass = env.initial_scene.object.mass
    runs = []
    for _ in range(2):
        env.reset(seed=3)
        for _ in range(15):  # 0.3 s, the normal-force loop settles in ~0.05 s
            obs, _, terminated, truncated, info = env.step(_press_action())
        runs.append(obs)
        fn = obs["contact_normal_force"]
        assert fn[2:].sum() == pytest.approx(NOMINAL, abs=0.05)
        assert fn[:2].sum() == pytest.approx(NOMINAL + mass * G, abs=0.05)
        assert obs["hand_wrench"][1] == pytest.approx(-NOMINAL, abs=0.05)
        assert info["realized_mode"] == "ffff"
        assert list(obs["contact_mode"]) == [MODE_CODES["f"]] * 4
        assert not terminated and not truncated
        assert abs(info["progress"]) < 1e-3  # nothing turned
    for key in runs[0]:
        np.testing.assert_array_equal(runs[0][key], runs[1][key])
    env.close()


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda a: a.update(R_a=np.eye(2)), "action.R_a"),
        (lambda a: a.update(R_a=np.zeros((3, 3))), "action.R_a"),
        (lambda a: a["omega_av"].__setitem__(0, np.nan), "action.omega_av"),
        (lambda a: a["eta_af"].__setitem__(1, np.inf), "action.eta_af"),
        (lambda a: a.update(eta_af=np.zeros(2)), "action.eta_af"),
        (lambda a: a.update(n_af=5), "action.n_af"),
        (lambda a: a.update(n_af=1.5), "action.n_af"),
        (lambda a: a.pop("eta_af"), "action.eta_af"),
        (lambda a: a.update(extra=1), "action.extra"),
        (lambda a: a.update(eta_af=np.array([-500.0, 0.0, 0.0])), "action.eta_af"),
    ],
)
def test_bad_actions_name_the_field(edit, field):
    action = _press_action()
    edit(action)
    with pytest.raises(ValueError) as info:
        parse_action(action, L)
    message = str(info.value)
    assert message.startswith(field) and "\n" not in message
    env = SharedGraspEnv("finger-slide")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        env.step(action)
    env.close()


def _same_hfvc(a: Hfvc, b: Hfvc) -> bool:
    return a.n_af == b.n_af and all(
        np.array_equal(getattr(a, f), getattr(b, f)) and getattr(a, f).dtype == getattr(b, f).dtype
        for f in ("R_a", "velocity_rows", "omega_av", "force_rows", "eta_af")
    )


@pytest.mark.parametrize("n_af", [0, 1, 2, 3])
def test_an_action_as_lists_parses_to_the_same_hfvc_as_its_arrays(n_af):
    # to_action's float64 arrays take parse_action's plain-float checks, the same action
    # as lists (or a float n_af) the array checks: the same HFVC to the bit
    theta = 0.3 + n_af
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])[
        [2, 0, 1] if n_af == 2 else [0, 1, 2]
    ]
    targets = np.array([0.07, -0.02, 0.03])
    hfvc = Hfvc.from_scaled(R, n_af, targets[: 3 - n_af], 9.0 * targets[:n_af] / 0.07, L)
    action = hfvc.to_action()
    as_lists = {
        k: (v.tolist() if isinstance(v, np.ndarray) else float(v)) for k, v in action.items()
    }
    assert _same_hfvc(parse_action(action, L), parse_action(as_lists, L))
    # the bounds are the same in both: |eta| = MAX_FORCE passes, one ulp more fails
    from sgenv.env import MAX_FORCE

    if n_af:
        action["eta_af"][0] = as_lists["eta_af"][0] = -MAX_FORCE
        assert _same_hfvc(parse_action(action, L), parse_action(as_lists, L))
        action["eta_af"][0] = as_lists["eta_af"][0] = -math.nextafter(MAX_FORCE, math.inf)
        for form in (action, as_lists):
            with pytest.raises(ValueError, match=r"^action\.eta_af: "):
                parse_action(form, L)


def test_planner_hfvc_round_trips_through_the_padded_action():
    best = select(load_scene("cube-palm")).best
    action = action_from_hfvc(best.hfvc)
    n_af = best.hfvc.n_af
    assert action["n_af"] == n_af and action["omega_av"][3 - n_af :].tolist() == [0.0] * n_af
    cmd = parse_action(action, L)
    np.testing.assert_allclose(cmd.R_a, best.hfvc.R_a, atol=1e-12)  # already orthonormal: kept
    np.testing.assert_array_equal(cmd.omega_av, best.hfvc.omega_av)
    np.testing.assert_array_equal(cmd.eta_af, best.hfvc.eta_af)
    # rows in original units as the planner's: R_a[n_af:] diag(1, 1, L), R_a[:n_af] diag(1, 1, 1/L)
    np.testing.assert_allclose(cmd.velocity_rows, best.hfvc.velocity_rows, atol=1e-12)
    np.testing.assert_allclose(cmd.force_rows, best.hfvc.force_rows, atol=1e-12)
    # the JSON dict gives the same action
    for key, value in action_from_hfvc(best.hfvc.to_dict()).items():
        np.testing.assert_array_equal(value, action[key])
    # a non-orthonormal but full-rank R_a is replaced by its polar factor
    noisy = dict(action, R_a=np.clip(action["R_a"] * 0.9, -1, 1))
    np.testing.assert_allclose(parse_action(noisy, L).R_a, best.hfvc.R_a, atol=1e-9)


def test_set_plan_reaches_info():
    env = SharedGraspEnv("finger-slide")
    env.reset(seed=0)
    env.set_plan("fff", 0.2)
    _, _, _, _, info = env.step(_press_action())
    assert info["planned_mode"] == "fff" and info["psi"] == 0.2
    assert info["agrees"] is (info["realized_mode"] == "fff")
    _, _, _, _, info = env.step(_press_action())  # a plan applies to one step only
    assert info["planned_mode"] is None and info["agrees"] is None
    with pytest.raises(ValueError, match="planned_mode"):
        env.set_plan("ff")
    env.close()


# -------------------------------------------------------------------- tasks


def test_unknown_task_and_mismatched_scene():
    with pytest.raises(TaskError, match="unknown task 'nope'"):
        gymnasium.make(sgenv.ENV_ID, scene="cube-palm", task="nope")
    # a goal row at the palm's second contact does not fit the one-finger scene
    task = task_from_dict(
        {
            "name": "t",
            "scene": "cube-palm",
            "stages": [
                {
                    "goal": [{"object_velocity": -0.1, "direction": [1, 0], "point": "hand[1]"}],
                    "duration": 1.0,
                }
            ],
        },
        source="t.yaml",
    )
    SharedGraspEnv("cube-palm", task=task).close()
    with pytest.raises(TaskError) as err:
        SharedGraspEnv("finger-slide", task=task)
    assert str(err.value).startswith(
        "t.yaml: stages[0].goal[0].point: 'hand[1]' needs hand contact 1"
    )
    assert {"pivot-slide", "finger-slide", "finger-pivot", "step-crawl"} <= set(TASKS)


def test_the_env_plans_on_the_stage_goal_of_the_moment():
    """A world-frame row turns with the hand: direction x_W is (cos a, -sin a) in an H turned by a."""
    task = task_from_dict(
        {
            "name": "t",
            "scene": "cube-palm",
            "stages": [
                {
                    "goal": [
                        {"object_velocity": -0.1, "direction": [1, 0], "frame": "world"},
                        {"object_rotation": 0.5},
                    ],
                    "duration": 1.0,
                }
            ],
        }
    )
    env = SharedGraspEnv("cube-palm", task=task, preload=False)
    env.reset(seed=0)
    goal = env.current_scene().scene.goal
    assert goal == env.stage_goal()
    # W's origin is 0.0435 m below H (the scene's hand position): lever arm p x d = 0.0435
    np.testing.assert_allclose(goal.G, [[1, 0, 0.0435, 0, 0, 0], [0, 0, 1, 0, 0, 0]], atol=1e-15)
    env.step(_velocity_action((0.0, 0.0, 0.2)))  # turn the hand at 0.2 rad/s for a period
    angle = env.state.hand_pose[2]
    assert angle > 1e-3
    x, y = env.state.hand_pose[:2]
    G = np.array(env.current_scene().scene.goal.G)
    # velocity of the object point at W's origin: p_H = R^T (0 - p_WH); row [d_H, p_H x d_H]
    d = np.array([math.cos(angle), -math.sin(angle)])
    p = _rot(angle).T @ -np.array([x, y])
    np.testing.assert_allclose(G[0], [d[0], d[1], p[0] * d[1] - p[1] * d[0], 0, 0, 0], atol=1e-12)
    assert env.current_scene().scene.goal.b == (-0.1, 0.5)
    env.close()


def test_truncation_at_the_time_limit():
    """Holding still never progresses: truncated after 2 x (5 cm / 0.1 m/s) = 1 s = 50 periods."""
    env = SharedGraspEnv("finger-slide")
    env.reset(seed=0)
    for k in range(1, 60):  # noqa: B007 - k is read after the loop
        _, _, terminated, truncated, info = env.step(_press_action())
        if terminated or truncated:
            break
    assert (k, truncated, terminated) == (50, True, False)
    assert "time limit" in info["reason"] and not info["success"]
    env.close()


def test_lifting_the_hand_drops_the_object():
    """The finger leaves the block: no hand contact for 3 periods = dropped, with the penalty."""
    env = SharedGraspEnv("finger-slide")
    env.reset(seed=0)
    env.step(_press_action())
    rewards = []
    for k in range(1, 10):  # noqa: B007 - k is read after the loop
        _, reward, terminated, _, info = env.step(_velocity_action((0.0, 0.1, 0.0)))
        rewards.append(reward)
        if terminated:
            break
    assert k == env.task.drop_periods and info["dropped"] and not info["success"]
    assert info["realized_mode"][-1] == "s"
    # the block barely moved, so the last reward is the penalty (plus a negligible increment)
    assert rewards[-1] == pytest.approx(-DROP_PENALTY, abs=0.05)
    env.close()


# ------------------------------------------------------- scene of the moment


def _rot(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def test_current_scene_of_the_cube_turned_about_its_left_corner():
    """Cube (side 2a) turned by theta about its left corner, palm stuck to it."""
    scene = load_scene("cube-palm")
    a = scene.object.size[0] / 2
    theta = 0.1
    corner = np.array([-a, 0.0])
    centre = corner + _rot(theta) @ np.array([a, a])
    hand = corner + _rot(theta) @ np.array([a, 2 * a])  # H sits at the middle of the top face
    now = current_scene(
        scene, np.array([*centre, theta]), np.array([*hand, theta]), finger_radius=0.005
    )
    # the right corner is 2a sin(theta) = 4.3 mm up: omitted; the left one stays
    assert now.environment_indices == (1,)
    np.testing.assert_allclose(now.scene.environment[0].position, corner, atol=1e-12)
    np.testing.assert_allclose(now.scene.environment[0].normal, (0.0, 1.0))
    # palm contacts in the current H: unchanged (the grasp did not move)
    for c, c0 in zip(now.scene.hand_contacts, scene.hand_contacts, strict=True):
        np.testing.assert_allclose(c.position, c0.position, atol=1e-12)
        np.testing.assert_allclose(c.normal, c0.normal, atol=1e-12)
    assert now.scene.hand.angle == theta
    assert expand_mode("lff", now.environment_indices, 2) == "slff"
    # a lift below the gap keeps the corner: theta with 2a sin(theta) = gap / 2
    small = math.asin(DEFAULT_CONTACT_GAP / 2 / (2 * a))
    centre = corner + _rot(small) @ np.array([a, a])
    assert current_scene(
        scene, np.array([*centre, small]), np.array([*hand, small]), finger_radius=0.005
    ).environment_indices == (0, 1)


def test_current_scene_of_a_turned_fingertip():
    """The hand turns by phi over a still block: the contact normal in H turns by -phi."""
    scene = load_scene("finger-slide")
    r, phi = 0.005, 0.2
    obj = np.array([0.0, 0.05, 0.0])
    now = current_scene(scene, obj, np.array([0.0, 0.1, phi]), finger_radius=r)
    n = np.array(now.scene.hand_contacts[0].normal)
    np.testing.assert_allclose(n, _rot(-phi) @ np.array([0.0, -1.0]), atol=1e-12)
    # contact = sphere centre (0, r) in H plus r along the normal
    np.testing.assert_allclose(
        now.scene.hand_contacts[0].position, np.array([0.0, r]) + r * n, atol=1e-12
    )
    assert now.environment_indices == (0, 1)


def test_object_pose_from_hand():
    scene = load_scene("cube-palm")
    start = np.array([*scene.hand.position, scene.hand.angle])
    np.testing.assert_allclose(
        object_pose_from_hand(scene, start), [*scene.object.pose.position, 0.0], atol=1e-12
    )
    # turn the hand by 0.2 about its own origin: the centre (a below H) swings by 0.2
    a = scene.object.size[1] / 2
    pose = object_pose_from_hand(scene, start + np.array([0.0, 0.0, 0.2]))
    np.testing.assert_allclose(pose[:2], start[:2] + _rot(0.2) @ np.array([0.0, -a]), atol=1e-12)
    assert pose[2] == pytest.approx(0.2)


# ------------------------------------------------------------------ settings


def test_settings_file_round_trip_and_errors(tmp_path):
    from pathlib import Path

    from sgenv.config import ConfigError, load_settings
    from sgenv.control import ControlGains
    from sgenv.sim import SimConfig

    shipped = load_settings(Path(__file__).parent.parent / "configs" / "env.yaml")
    assert (
        shipped.sim == SimConfig() and shipped.gains == ControlGains()
    )  # the file documents the defaults
    assert shipped.control_period == 0.02
    custom = tmp_path / "env.yaml"
    custom.write_text("control_period: 0.01\nsim: {solver_iterations: 20}\n")
    env = SharedGraspEnv("finger-slide", **load_settings(custom).env_kwargs())
    assert env.control_period == 0.01 and env.sim.config.solver_iterations == 20
    env.close()
    for text, field in (
        ("sim: {iterations: 3}\n", "sim.iterations"),
        ("bogus: 1\n", "bogus"),
        ("control_period: -1\n", "control_period"),
        ("gains: {force_gain: -1}\n", "gains"),
    ):
        custom.write_text(text)
        with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
            load_settings(custom)


def test_cli_rejects_a_scene_the_simulator_cannot_build(tmp_path):
    import yaml
    from typer.testing import CliRunner

    from planner_service.core.scene import scene_to_dict
    from sgenv.cli import app

    data = scene_to_dict(load_scene("finger-slide"))
    data["contacts"]["hand"][0]["position"] = [0.0, 0.02]  # 2 cm above the block's top face
    bad = tmp_path / "floating.yaml"
    bad.write_text(yaml.safe_dump(data))
    res = CliRunner().invoke(app, ["run", str(bad), "--task", "finger-slide", "--planner", "local"])
    assert res.exit_code == 2
    assert "cannot simulate" in res.stderr and "contacts.hand[0]" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
