"""The fidelity metrics of ``benchmarks/speed_fidelity.py`` compute what they say.

Hand-checkable cases: the wrench that balances hand contacts, the tracking errors of an
HFVC's goals, the physical checks of the bundled tasks on ideal motions built from the
tasks' geometry (and on motions spoiled by a known amount), the fidelity criterion
against its stated margins, the speed-up ratios. One physics cross-check: at rest after
the preload, the contact wrench equals the tared wrist sensor of the simulator.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from benchmark_scripts import load_benchmark

from planner_service.core.hfvc import Hfvc
from sgenv.sim import ContactState

# N: the contact wrench and the tared sensor differ by the hand's (0.1 kg) and the
# chain links' dynamics only, ~1e-3 N at rest (10 % of CONTACT_FORCE_TOLERANCE's scale).
REST_WRENCH_TOLERANCE = 1e-2


sf = load_benchmark("speed_fidelity")


def _contact(name, position, normal, fn, ft):
    return ContactState(
        name=name,
        mode="f",
        normal_force=fn,
        tangential_force=ft,
        sliding_speed=0.0,
        position=np.array(position, dtype=float),
        normal=np.array(normal, dtype=float),
        penetration=0.0,
        num_points=2,
    )


def test_contact_wrench_by_hand():
    """A palm corner pressing down with 10 N and pushing 2 N along t_L = (1, 0)."""
    palm = _contact("palm:box.c3", (0.1, 0.2), (0.0, -1.0), 10.0, 2.0)
    table = _contact("table:box.c0", (0.0, 0.0), (0.0, 1.0), 99.0, 5.0)  # not the hand's
    # force on the object (2, -10) at r = (0.1, 0) from H: tau = 0.1 * -10 = -1
    np.testing.assert_allclose(sf.contact_wrench([palm, table], (0.0, 0.2, 0.0)), [2, -10, -1])
    # H turned by +90°: W (2, -10) is (-10, -2) in H; the torque does not change
    np.testing.assert_allclose(
        sf.contact_wrench([palm], (0.0, 0.2, math.pi / 2)), [-10, -2, -1], atol=1e-12
    )
    # two opposite pushes a lever arm 0.05 m either side: no force, a pure couple
    left = _contact("palm:box.c2", (-0.05, 0.0), (0.0, -1.0), 4.0, 0.0)
    right = _contact("palm:box.c3", (0.05, 0.0), (0.0, 1.0), 4.0, 0.0)
    np.testing.assert_allclose(
        sf.contact_wrench([left, right], (0.0, 0.0, 0.0)), [0, 0, 0.4], atol=1e-12
    )


@pytest.mark.parametrize("scene, task", [("cube-palm", "pivot-slide"), ("step-crawl", "step-crawl")])  # fmt: skip
def test_contact_wrench_is_the_tared_sensor_at_rest(scene, task):
    """Physics cross-check: after the preload the robot's wrench balances the hand contacts."""
    from sgenv.env import SharedGraspEnv

    env = SharedGraspEnv(scene, task)
    try:
        env.reset(seed=0)
        st = env.state
        from_contacts = sf.contact_wrench(st.named_contacts, st.hand_pose)
    finally:
        env.close()
    assert from_contacts[1] == pytest.approx(-15.0, abs=0.75)  # K_F pressed down (5 % preload)
    np.testing.assert_allclose(from_contacts, st.hand_wrench, atol=REST_WRENCH_TOLERANCE)


def test_tracking_errors_by_hand():
    L = 0.15
    rows = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    cmd = Hfvc.from_scaled(rows, 1, np.array([0.02, 0.0]), np.array([-15.0]), L)
    ef, ev = sf.tracking_errors(cmd, (1.0, -14.0, 0.3), (-0.03, 0.5, 0.1))
    np.testing.assert_allclose(ef, [1.0])  # fy - (-15)
    np.testing.assert_allclose(ev, [0.03 - 0.02, L * 0.1])  # -vx - 0.02, L w - 0
    pure = Hfvc.force(np.array([0.0, -15.0, 0.3]), L)
    ef, ev = sf.tracking_errors(pure, (0.0, -15.0, 0.15), (1.0, 1.0, 1.0))
    np.testing.assert_allclose(ef, [0.0, 0.0, -0.15 / L])  # torque error scaled by 1/L
    assert ev.shape == (0,)
    assert sf.rms([3.0, 4.0]) == pytest.approx(math.sqrt(12.5)) and sf.rms([]) == 0.0


def _rot(a):
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def _pivot_slide(theta: float, lift: float = 0.0):
    """The ideal pivot-slide from the goal: left corner on the table, slid by (v/w) ln(sec + tan)."""
    a = 0.0435 / 2
    o0, h0 = np.array([0.0, a, 0.0]), np.array([0.0, 2 * a, 0.0])
    corner = np.array([-a - (0.1 / 0.5) * math.log(1 / math.cos(theta) + math.tan(theta)), lift])
    centre = corner + _rot(theta) @ np.array([a, a])
    hand = centre + _rot(theta) @ np.array([0.0, a])  # the palm stuck on the top face
    return (o0, h0), (np.array([*centre, theta]), np.array([*hand, theta])), theta / 0.5


def test_pivot_slide_checks_pass_on_the_ideal_motion_and_see_a_lift():
    start, end, t = _pivot_slide(0.3)
    checks = sf.physical_checks("pivot-slide", (0.0435, 0.0435), start, end, t)
    assert len(checks) == 6 and all(c.passed for c in checks)
    assert max(c.value for c in checks) < 1e-12
    start, end, t = _pivot_slide(0.3, lift=1e-3)  # the whole cube 1 mm above the table
    checks = sf.physical_checks("pivot-slide", (0.0435,) * 2, start, end, t)
    failed = {c.name: c.value for c in checks if not c.passed}
    assert set(failed) == {"left corner height (m)", "right corner height (m)"}
    assert failed["left corner height (m)"] == pytest.approx(1e-3)


def test_finger_slide_checks_see_a_slipping_finger():
    o0, h0 = np.array([0.0, 0.025, 0.0]), np.array([0.0, 0.05, 0.0])
    t = 0.5
    o1 = o0 + np.array([-0.05, 0.0, 0.0])
    ideal = sf.physical_checks("finger-slide", (0.1, 0.05), (o0, h0), (o1, h0 + o1 - o0), t)
    assert all(c.passed for c in ideal)
    slipped = sf.physical_checks(
        "finger-slide", (0.1, 0.05), (o0, h0), (o1, h0 + o1 - o0 + [0.002, 0, 0]), t
    )
    assert [c.name for c in slipped if not c.passed] == ["hand slip (m)"]
    assert slipped[-1].value == pytest.approx(0.002)
    slow = sf.physical_checks("finger-slide", (0.1, 0.05), (o0, h0), (o1, h0 + o1 - o0), t / 0.9)
    assert slow[0].value == pytest.approx(0.1)  # 10 % slower than 0.1 m/s


def test_finger_pivot_checks_on_a_turn_about_the_left_corner():
    w, h = 0.1, 0.05
    o0, h0 = np.array([0.0, h / 2, 0.0]), np.array([0.0, h, 0.0])
    pivot = np.array([-w / 2, 0.0])
    th = 0.1
    centre = pivot + _rot(th) @ np.array([w / 2, h / 2])
    hand = centre + _rot(th) @ np.array([0.0, h / 2])
    checks = sf.physical_checks(
        "finger-pivot", (w, h), (o0, h0), (np.array([*centre, th]), np.array([*hand, th])), 1.0
    )
    assert all(c.passed for c in checks) and max(c.value for c in checks) < 1e-12


def test_cube_flip_checks_on_a_quarter_turn_about_corner_c1():
    a = 0.0435 / 2
    o0, h0 = np.array([0.0, a, 0.0]), np.array([0.0, 2 * a, 0.0])
    # -90° about c1 = (a, 0): the centre (0, a) goes to (2a, a)
    end = np.array([2 * a, a, -math.pi / 2])
    checks = sf.physical_checks("cube-flip", (2 * a, 2 * a), (o0, h0), (end, h0), 30.0)
    assert all(c.passed for c in checks) and max(c.value for c in checks) < 1e-12
    short = sf.physical_checks("cube-flip", (2 * a, 2 * a), (o0, h0), (end + [0, 0, 0.1], h0), 30.0)
    assert short[0].value == pytest.approx(0.1) and not short[0].passed  # 5.7° > 3°
    with pytest.raises(ValueError, match="task: 'nope'"):
        sf.physical_checks("nope", (1, 1), (o0, h0), (o0, h0), 1.0)


def _row(**kw):
    base = dict(
        task="pivot-slide", setting="1ms/50it", seeds=3, successes=3, agreement=0.98,
        force_error=0.5, velocity_error=1e-4, max_penetration=1e-4, checks_failed=(),
        worst_check=("-", 0.0),
        rtf=10.0, env_rtf=15.0, physics_rtf=16.0, wall_rtf=5.0, env_wall_rtf=8.0,
        speedup=1.0, env_speedup=1.0,
    )  # fmt: skip
    return sf.Row(**{**base, **kw})


@pytest.mark.parametrize(
    "change, kept",
    [
        ({}, True),
        ({"agreement": 0.965}, True),  # 1.5 points below: within the 2 allowed
        ({"agreement": 0.955}, False),  # 2.5 points below
        ({"force_error": 0.99}, True),  # +0.49 N
        ({"force_error": 1.01}, False),  # +0.51 N
        ({"max_penetration": 4.9e-4}, True),
        ({"max_penetration": 5.1e-4}, False),
        ({"successes": 2}, False),
        ({"checks_failed": ("hand slip (m)",)}, False),
    ],
)
def test_fidelity_criterion_margins(change, kept):
    reasons = sf.keeps_fidelity(_row(setting="4ms/20it", **change), _row())
    assert (reasons == []) is kept, reasons


def test_a_check_the_baseline_fails_too_is_not_held_against_a_setting():
    base = _row(checks_failed=("turn rate (rel)",))
    assert sf.keeps_fidelity(_row(checks_failed=("turn rate (rel)",)), base) == []


def _episode(setting, seed, cpu, env_cpu):
    return sf.Episode(
        task="finger-slide", setting=setting, seed=seed, success=True, reason="", periods=26,
        agreement=1.0, force_error=0.1, velocity_error=0.0, max_penetration=1e-4, checks=(),
        sim_s=2.0, wall_s=2 * cpu, cpu_s=cpu, env_wall_s=2 * env_cpu, env_cpu_s=env_cpu,
        physics_sim_s=0.5, physics_wall_s=0.05, physics_cpu_s=0.025,
    )  # fmt: skip


def test_speedups_are_per_seed_ratios_against_the_baseline():
    eps = [
        _episode("1ms/50it", 0, 1.0, 0.5),  # 2x, 4x real time
        _episode("1ms/50it", 1, 2.0, 1.0),  # a slower moment of the machine: 1x, 2x
        _episode("4ms/50it", 0, 0.5, 0.125),  # 2x and 4x faster than seed 0's baseline
        _episode("4ms/50it", 1, 1.0, 0.25),
    ]
    rows = {r.setting: r for r in sf.summarize(eps)}
    assert rows["4ms/50it"].speedup == pytest.approx(2.0)
    assert rows["4ms/50it"].env_speedup == pytest.approx(4.0)
    assert rows["4ms/50it"].rtf == pytest.approx(3.0)  # median of 4x and 2x real time
    assert rows["4ms/50it"].wall_rtf == pytest.approx(1.5)  # wall: twice the CPU seconds
    assert rows["1ms/50it"].physics_rtf == pytest.approx(20.0)  # 0.5 s in 0.025 CPU s


def test_settings_parse_and_bad_ones_name_the_option():
    s = sf.parse_setting("4ms/20it/kp0.4")
    assert (s.time_step, s.solver_iterations, s.hand_position_gain) == (0.004, 20, 0.4)
    assert sf.parse_setting("2ms/50it").hand_position_gain == 0.1
    for bad in ("4ms", "4 ms/20it", "0.001ms/50it", "4ms/0it"):
        with pytest.raises(ValueError, match=r"^--setting: "):
            sf.parse_setting(bad)


@pytest.mark.parametrize(
    "argv, field",
    [(["--seeds", "0"], "--seeds"), (["--task", "nope"], "--task"), (["--setting", "x"], "--setting"),
     (["--noise", "nan"], "--noise")],
)  # fmt: skip
def test_cli_bad_input_exits_2_with_one_line(argv, field, capsys):
    assert sf.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"speed_fidelity: {field}")
