"""sgenv.perturbation: perturbations change the simulated physics (hand-calculated
outcomes), the planner keeps the nominal scene, draws are deterministic per (seed,
trial), and bad randomization files are one-line errors naming the field."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner_service.core.errors import SettingsError
from planner_service.core.hfvc import Hfvc
from planner_service.core.scene import load_scene
from sgenv.env import SharedGraspEnv
from sgenv.perturbation import (
    FIELDS,
    RandomizationError,
    SimPerturbation,
    load_randomization,
    randomization_from_dict,
    randomization_names,
    trial_seed,
)
from sgenv.sim import SharedGraspSim

G = 9.81  # m/s^2, SimConfig's default gravity
BLOCK_MASS = 0.2  # kg, configs/scenes/finger-pivot.yaml
K_F = 15.0  # N, the scenes' force_magnitude
# Static balance of the block read from contact forces and the wrist sensor: the
# soft-contact solver leaves ~1e-3 N of residual at rest; 0.02 N is 1 % of m g.
FORCE_BALANCE_TOL = 0.02


def _hold_force(env: SharedGraspEnv) -> dict:
    """The preload's command: K_F along the grasp normal, tangent and rotation held still."""
    n = env.grasp_normal
    R = np.array([[n[0], n[1], 0.0], [-n[1], n[0], 0.0], [0.0, 0.0, 1.0]])
    L = env.initial_scene.characteristic_length
    return Hfvc.from_scaled(R, 1, np.zeros(2), np.array([K_F]), L).to_action()


def _settled(perturbation: SimPerturbation | None, periods: int = 10, scene: str = "finger-pivot"):
    """The env after its preload and ``periods`` control periods of holding K_F."""
    env = SharedGraspEnv(scene, perturbation=perturbation)
    env.reset(seed=0)
    action = _hold_force(env)
    for _ in range(periods):
        env.step(action)
    return env


def _table_minus_finger(env: SharedGraspEnv) -> float:
    """Sum of the table's normal forces minus the finger's push (true wrench: no bias here).

    The wrist reads the robot's wrench on the hand = the hand's force on the block
    (fy < 0 pushes down), so the block's vertical balance is N_table = F_finger + m g cos(tilt) - F_ext,y.
    """
    state = env.state
    n_e = env.num_environment
    table = sum(c.normal_force for c in state.contacts[:n_e])
    return table - (-state.hand_wrench[1])


# ------------------------------------------------------------ physics changes
@pytest.mark.parametrize(
    ("perturbation", "expected"),
    [
        (None, BLOCK_MASS * G),  # the block's weight rests on the table
        (SimPerturbation(external_force_y=BLOCK_MASS * G), 0.0),  # m g upward cancels it
        (SimPerturbation(gravity=False), 0.0),
        (SimPerturbation(object_mass_scale=2.0), 2 * BLOCK_MASS * G),
        (SimPerturbation(table_tilt=0.2), BLOCK_MASS * G * math.cos(0.2)),
    ],
    ids=["nominal", "upward-mg", "no-gravity", "double-mass", "tilt-0.2"],
)
def test_weight_on_the_table_follows_gravity_mass_tilt_and_external_force(perturbation, expected):
    env = _settled(perturbation)
    try:
        assert _table_minus_finger(env) == pytest.approx(expected, abs=FORCE_BALANCE_TOL)
    finally:
        env.close()


def test_external_torque_is_carried_by_the_table_corners():
    # frictionless, so only normal forces act; about the block's centre c the corners
    # (N_i up at x_i) and the finger (F down at x_f) balance tau:
    # sum (x_i - c_x) N_i - (x_f - c_x) F + tau = 0, i.e. N_left - N_right ~ tau / 0.05 m
    tau = 0.1
    p = SimPerturbation(external_torque=tau, table_friction_scale=0.0, hand_friction_scale=0.0)
    env = _settled(p)
    try:
        state = env.state
        cx = state.object_pose[0]
        table = state.contacts[:2]
        finger = state.contacts[-1]
        moment = sum((c.position[0] - cx) * c.normal_force for c in table)
        moment -= (finger.position[0] - cx) * (-state.hand_wrench[1])
        assert moment + tau == pytest.approx(0.0, abs=FORCE_BALANCE_TOL * 0.05)
        right, left = (c.normal_force for c in table)  # scene order: +x, -x
        assert left - right == pytest.approx(tau / 0.05, rel=0.05)
    finally:
        env.close()


def test_sensor_bias_shifts_the_true_force_of_the_force_loop():
    # the loop drives the READING along the grasp normal (0, -1) to K_F: with a bias b on
    # fy the reading is -(f_y + b) = K_F, so the finger truly pushes K_F + b
    bias = 3.0
    env = _settled(SimPerturbation(sensor_bias_y=bias), periods=15)
    try:
        table = sum(c.normal_force for c in env.state.contacts[: env.num_environment])
        assert table == pytest.approx(BLOCK_MASS * G + K_F + bias, abs=0.05)
        assert -env.state.hand_wrench[1] == pytest.approx(K_F, abs=0.05)  # what the robot reads
    finally:
        env.close()


def test_frictionless_block_slides_under_an_impulse_held_block_does_not():
    # 1 N along +x for 0.1 s from the task start on the 0.2 kg block: a = 5 m/s^2; with
    # semi-implicit Euler over 100 steps of 1 ms x = a dt^2 n (n + 1) / 2 = 0.02525 m
    push = dict(impulse_force_x=1.0, impulse_time=0.0, impulse_duration=0.1)
    free = _settled(
        SimPerturbation(table_friction_scale=0.0, hand_friction_scale=0.0, **push), periods=0
    )
    held = _settled(SimPerturbation(**push), periods=0)
    try:
        x0_free, x0_held = free.state.object_pose[0], held.state.object_pose[0]
        for env in (free, held):
            action = _hold_force(env)
            for _ in range(5):  # 5 periods of 20 ms = the impulse's 0.1 s
                env.step(action)
        a = 1.0 / BLOCK_MASS
        assert free.state.object_pose[0] - x0_free == pytest.approx(
            a * 1e-6 * 100 * 101 / 2, rel=0.03
        )
        # friction (mu 0.8 on ~17 N, mu 1.0 on 15 N) holds 1 N: it barely creeps
        assert abs(held.state.object_pose[0] - x0_held) < 1e-4
    finally:
        free.close()
        held.close()


def test_fingertip_offset_moves_the_contact_not_the_hand():
    d = 0.02
    env = _settled(SimPerturbation(hand_contact_offset=d), periods=2)
    try:
        finger = env.state.contacts[-1]
        assert finger.normal_force > 1.0
        # t_L of the finger's normal (0, -1) is (1, 0): the contact is d to the right of H
        assert finger.position[0] - env.state.hand_pose[0] == pytest.approx(d, abs=2e-4)
        assert env.sim.scene.hand.position == env.initial_scene.hand.position
    finally:
        env.close()


def test_object_size_scales_about_its_table_contacts():
    # finger-pivot's 0.1 m block standing on y = 0 scaled to 0.12 x 0.11: centre at
    # y = 0.055, table corners at x = +-0.06, the finger on top at y = 0.11
    p = SimPerturbation(object_width_scale=1.2, object_height_scale=1.1)
    scene, *_ = p.apply(load_scene("finger-pivot"))
    assert scene.object.size == pytest.approx((0.12, 0.11))
    assert scene.object.pose.position == pytest.approx((0.0, 0.055))
    assert [c.position for c in scene.environment] == [
        pytest.approx((0.06, 0.0)),
        pytest.approx((-0.06, 0.0)),
    ]
    assert scene.hand.position == pytest.approx((0.0, 0.11))
    with SharedGraspSim(scene) as sim:  # buildable, and the block rests on the table
        state = sim.reset()
        assert state.object_pose[1] == pytest.approx(0.055, abs=1e-3)


def test_the_planner_keeps_the_nominal_scene():
    p = SimPerturbation(
        table_friction_scale=0.5,
        hand_friction_scale=0.5,
        object_mass_scale=3.0,
        force_gain_scale=0.5,
    )
    env = SharedGraspEnv("cube-palm", perturbation=p)
    try:
        env.reset(seed=0)
        nominal = load_scene("cube-palm")
        assert env.initial_scene == nominal
        planned = env.current_scene().scene
        assert [c.friction for c in planned.environment] == [0.25, 0.25]  # the scene file's mu_e
        assert [c.friction for c in env.sim.scene.environment] == [0.125, 0.125]  # the sim's
        assert env.sim.scene.object.mass == pytest.approx(0.15)
        assert env.controller.gains.force_gain == pytest.approx(0.5e-3)
    finally:
        env.close()


def test_sensor_delay_reports_the_reading_of_k_steps_ago_and_bias_adds():
    scene = load_scene("finger-pivot")
    k = 5
    _, cfg, _, delayed = SimPerturbation(sensor_delay=k * 1e-3).apply(scene)
    _, _, _, biased = SimPerturbation(
        sensor_bias_x=0.5, sensor_bias_y=-2.0, sensor_bias_torque=0.01
    ).apply(scene)
    sims = [
        SharedGraspSim(scene, cfg),
        SharedGraspSim(scene, cfg, disturbance=delayed),
        SharedGraspSim(scene, cfg, disturbance=biased),
    ]
    readings: list[list[tuple[float, float, float]]] = [[], [], []]
    try:
        for _ in range(40):  # the finger moves down into the block: a changing force
            for sim, out in zip(sims, readings, strict=True):
                out.append(sim.hand_wrench_tuple())
                sim.step((0.0, -0.01, 0.0))
        plain, late, off = (np.array(r) for r in readings)
        assert np.abs(plain).max() > 1.0  # something to delay
        np.testing.assert_array_equal(late[k:], plain[:-k])
        np.testing.assert_array_equal(late[:k], 0.0)
        np.testing.assert_allclose(off[1:], plain[1:] + [0.5, -2.0, 0.01], rtol=0, atol=1e-12)
    finally:
        for sim in sims:
            sim.close()


# ------------------------------------------------------------------- draws
def _file(tmp_path, text: str):
    path = tmp_path / "r.yaml"
    path.write_text(text)
    return path


def test_draws_are_deterministic_per_seed_and_trial_and_independent_of_order():
    r = load_randomization("default")
    forward = [r.draw(3, k) for k in range(10)]
    backward = [r.draw(3, k) for k in reversed(range(10))][::-1]
    assert forward == backward
    assert r.draw(3, 4) == forward[4]
    assert len({p.table_friction_scale for p in forward}) == 10  # trials differ
    assert r.draw(4, 0) != forward[0]  # so do seeds
    assert trial_seed(3, 4) == trial_seed(3, 4) != trial_seed(3, 5)


def test_a_fields_draws_do_not_depend_on_the_other_fields(tmp_path):
    one = randomization_from_dict({"table_friction_scale": {"lo": 0.5, "hi": 1.5}})
    two = randomization_from_dict(
        {
            "object_mass_scale": {"lo": 0.5, "hi": 2.0},
            "table_friction_scale": {"lo": 0.5, "hi": 1.5},
        }
    )
    for k in range(5):
        assert one.draw(0, k).table_friction_scale == two.draw(0, k).table_friction_scale


def test_distributions_draw_what_they_say():
    r = randomization_from_dict(
        {
            "table_friction_scale": {"lo": 0.5, "hi": 1.5},
            "sensor_bias_y": {"mean": 1.0, "std": 2.0, "lo": -1.0, "hi": 10.0},
            "sensor_delay": {"choice": [0.0, 0.002]},
            "gravity": {"choice": [True, False]},
            "external_torque": 0.25,
        }
    )
    draws = [r.draw(0, k) for k in range(2000)]
    mu = np.array([p.table_friction_scale for p in draws])
    assert mu.min() >= 0.5 and mu.max() <= 1.5
    # uniform on [0.5, 1.5]: mean 1, sd 1/sqrt(12) = 0.289; 4 standard errors of 2000 draws
    assert abs(mu.mean() - 1.0) < 4 * 0.289 / math.sqrt(2000)
    bias = np.array([p.sensor_bias_y for p in draws])
    assert bias.min() == -1.0  # clipped: P(N(1, 2) < -1) = 16 %
    assert {p.sensor_delay for p in draws} == {0.0, 0.002}
    assert {p.gravity for p in draws} == {True, False}
    assert {p.external_torque for p in draws} == {0.25}


def test_bundled_randomizations_load_and_stay_in_bounds():
    assert {"default", "none", "friction"} <= set(randomization_names())
    assert load_randomization("none").fields == ()
    for name in randomization_names():
        r = load_randomization(name)
        for k in range(20):
            r.draw(0, k)  # a SimPerturbation: checked against its bounds


@pytest.mark.parametrize(
    ("name", "extra"),
    [
        ("force-direction", {"force_direction_error"}),
        ("external-force", {"external_force_x", "external_force_y"}),
    ],
)
def test_files_that_extend_the_default_keep_its_distributions(name, extra):
    # docs/robustness.md §3 compares these files with the default one: the same
    # modelling errors, plus the named fields only.
    default = dict(load_randomization("default").fields)
    fields = dict(load_randomization(name).fields)
    assert set(fields) - set(default) == extra
    assert {k: v for k, v in fields.items() if k not in extra} == default


def test_external_force_file_draws_forces_within_its_range():
    r = load_randomization("external-force")
    forces = [(p.external_force_x, p.external_force_y) for p in (r.draw(3, k) for k in range(200))]
    xs, ys = np.array(forces).T
    assert np.all(np.abs(xs) <= 8.0) and np.all(np.abs(ys) <= 8.0)
    # uniform on [-8, 8]: 200 draws reach both signs and beyond 6 N on each axis
    assert xs.min() < -6 and xs.max() > 6 and ys.min() < -6 and ys.max() > 6


# --------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("text", "field", "problem"),
    [
        (
            "table_fricton_scale: 1.0\n",
            "table_fricton_scale",
            "did you mean 'table_friction_scale'?",
        ),
        (
            "table_friction_scale: {lo: 1.2, hi: 0.8}\n",
            "table_friction_scale.hi",
            "must be >= lo (1.2), got 0.8",
        ),
        ("hand_friction_scale: {lo: -0.1, hi: 1.0}\n", "hand_friction_scale.lo", "must be >= 0"),
        ("object_mass_scale: -1\n", "object_mass_scale", "must be >= 0.01"),
        ("sensor_bias_x: {mean: 0, std: -1}\n", "sensor_bias_x.std", "must be >= 0"),
        ("sensor_bias_x: {mean: 0}\n", "sensor_bias_x.std", "missing"),
        ("table_tilt: {lo: 0.1}\n", "table_tilt.hi", "missing"),
        ("table_tilt: {low: 0.1, hi: 0.2}\n", "table_tilt.low", "unknown field"),
        ("gravity: {lo: 0, hi: 1}\n", "gravity", "a boolean field"),
        ("gravity: 1\n", "gravity", "must be true, false"),
        ("sensor_delay: {choice: []}\n", "sensor_delay.choice", "at least one"),
        ("sensor_delay: {choice: [0.0, 0.5]}\n", "sensor_delay.choice[1]", "must be <= 0.1"),
        ("table_tilt: true\n", "table_tilt", "must be a number"),
        ("- table_tilt\n", "(top level)", "expected a mapping"),
    ],
)
def test_bad_randomization_files_name_the_field(tmp_path, text, field, problem):
    path = _file(tmp_path, text)
    with pytest.raises(RandomizationError) as info:
        load_randomization(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: {field}: "), message
    assert problem in message


def test_unknown_bundled_name_and_out_of_bounds_perturbation():
    with pytest.raises(RandomizationError, match="unknown randomization 'nope'"):
        load_randomization("nope")
    with pytest.raises(
        SettingsError, match=r"^SimPerturbation\.table_friction_scale: must be >= 0, got -1"
    ):
        SimPerturbation(table_friction_scale=-1.0)
    assert "gravity" in FIELDS and "sensor_delay" in FIELDS


def test_force_direction_error_turns_the_force_target_in_the_force_plane():
    # llf-like split: force rows f_y and -tau/L, velocity row -v_x. With a zero reading the
    # loop commands u_f = k_f * eta turned by theta (hand rotation in the (row 1, row 2)
    # plane), so the twist is R_a^T [u_f; omega_av], its rotation unscaled by L
    from sgenv.control import ControlGains, HybridForceVelocityController

    L, k_f, theta = 0.15, 1.0e-3, 0.3
    R = [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]
    eta, omega = (-15.0, 3.0), 0.02
    turned = (
        math.cos(theta) * eta[0] - math.sin(theta) * eta[1],
        math.sin(theta) * eta[0] + math.cos(theta) * eta[1],
    )
    u1, u2 = k_f * turned[0], k_f * turned[1]
    expected = (-omega, u1, -u2 / L)
    hfvc = Hfvc.from_scaled(R, 2, [omega], list(eta), L)
    gains = SimPerturbation(force_direction_error=theta).apply(load_scene("cube-palm"))[2]
    assert gains.force_direction_error == theta
    ctl = HybridForceVelocityController(L, 1e-3, gains)
    assert ctl.update(hfvc, (0.0, 0.0, 0.0)) == pytest.approx(expected, abs=1e-12)
    # a 1-D force target has no direction to turn: the error changes nothing
    one = Hfvc.from_scaled(R, 1, [0.0, omega], [eta[0]], L)
    plain = HybridForceVelocityController(L, 1e-3, ControlGains())
    turned_ctl = HybridForceVelocityController(L, 1e-3, gains)
    reading = (0.3, -4.0, 0.01)
    assert turned_ctl.update(one, reading) == plain.update(one, reading)
    with pytest.raises(SettingsError, match="force_direction_error"):
        SimPerturbation(force_direction_error=4.0)
