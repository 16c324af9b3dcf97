"""The MuJoCo engine behind SharedGraspSim (sgenv.mujoco_sim): physics by hand, tasks on both engines."""

from __future__ import annotations

import contextlib
import json
import math

import mujoco
import numpy as np
import pytest

from planner_service.core.errors import SettingsError
from planner_service.core.local import LocalPlanner
from planner_service.core.scene import load_scene
from sgenv import mujoco_loop
from sgenv.control import DEFAULT_CONTROL_PERIOD
from sgenv.env import SharedGraspEnv
from sgenv.loop import run_episode
from sgenv.mujoco_sim import CORNER_RADIUS
from sgenv.sim import SharedGraspSim, SimBuildError, SimConfig, SimDisturbance
from sgenv.tasks import task_names

MUJOCO = SimConfig(engine="mujoco")
G = 9.81  # m/s^2, SimConfig's default gravity
# Relative tolerance of a force balance: MuJoCo's soft contacts settle to the static
# solution within solver precision; 1 % leaves room for the residual 2 ms transient.
FORCE_RTOL = 1e-2
# A sticking block must not move more than this in 0.3 s (m): 0.1 mm, 1/20 of the
# 2 mm/s sliding tolerance integrated over the same time.
STICK_TOLERANCE = 1e-4
# A sliding contact's friction force must be mu N within this (the number).
FRICTION_RTOL = 2e-2
# A sliding block's stopping distance (relative): the last step, where the stop falls
# between two steps, moves it by less than a h^2 (3e-6 m), 0.7 % of the 0.4 mm stop at
# 0.05 m/s.
STOP_RTOL = 1e-2
MIN_AGREEMENT = 0.95  # as tests/test_tasks.py: the bundled tasks' planned = realized share


def _settle(sim: SharedGraspSim, seconds: float) -> None:
    for _ in range(int(round(seconds / sim.time_step))):
        sim.step([0.0, 0.0, 0.0])


def test_table_carries_the_weight_at_rest():
    """The block of step-crawl (0.2 kg) on its table: the table's normal forces sum to m g."""
    scene = load_scene("step-crawl")
    with SharedGraspSim(scene, MUJOCO) as sim:
        _settle(sim, 0.3)
        st = sim.state()
    table = [c for c in st.contacts if c.name.startswith("environment")]
    assert sum(c.normal_force for c in table) == pytest.approx(
        scene.object.mass * G, rel=FORCE_RTOL
    )
    assert all(c.mode == "f" for c in table)
    assert st.contacts[-1].normal_force < 1e-2  # the finger only touches
    assert st.max_penetration < 1e-4  # stiff contacts: < 0.1 mm under the weight


@pytest.mark.parametrize("ratio", [0.5, 1.5])
def test_a_push_below_mu_m_g_sticks_and_above_slides(ratio):
    """step-crawl's block (mu = 0.3): a horizontal push F = ratio mu m g at its centre.

    Below the friction limit it stays; above it slides with a = (F - mu m g) / m, so
    x(t) = a t^2 / 2 (the push is at the centre: friction at the bottom tips nothing
    at this size, the moment F h/2 is far below m g w/2). The finger is lifted 1 cm
    first and the push (an impulse wrench) starts after that."""
    scene = load_scene("step-crawl")
    mu, m = scene.environment[0].friction, scene.object.mass
    force = ratio * mu * m * G
    lift, seconds = 0.1, 0.3  # s
    dist = SimDisturbance(
        impulse_wrench=(force, 0.0, 0.0), impulse_start=lift, impulse_duration=seconds
    )
    with SharedGraspSim(scene, MUJOCO, disturbance=dist) as sim:
        for _ in range(int(round(lift / sim.time_step))):
            sim.step([0.0, 0.1, 0.0])
        x0 = sim.state().object_pose[0]
        _settle(sim, seconds)
        st = sim.state()
    dx = st.object_pose[0] - x0
    if ratio < 1:
        assert abs(dx) < STICK_TOLERANCE
        # the table's friction balances the push: -F along x (t_L of the table is -x)
        assert sum(c.tangential_force for c in st.contacts[:2]) == pytest.approx(
            force, rel=FORCE_RTOL
        )
    else:
        a = (force - mu * m * G) / m
        assert dx == pytest.approx(0.5 * a * seconds**2, rel=2e-2)


def _lift_finger(sim: SharedGraspSim) -> None:
    for _ in range(100):  # 1 cm at 0.1 m/s
        sim.step([0.0, 0.1, 0.0])


@pytest.mark.parametrize("speed", [0.05, 0.3])
def test_a_block_coasting_under_a_push_of_mu_m_g_keeps_its_speed(speed):
    """step-crawl's block (finger lifted) set sliding at ``speed`` and pushed with exactly
    mu m g: Coulomb friction mu N balances the push, so x(t) = x0 + v t. The friction the
    displacement implies, f = mu m g - 2 m (dx - v T) / T^2, is mu m g within 2 %.

    Both corners stay on the table and slide in every control period (the realized
    mode of a box sliding flat, which the planner plans), each reads friction mu N,
    and the friction couple loads the leading corner more: the moments about the
    centre, a (N_lead - N_trail) = mu (N_lead + N_trail) h / 2 with a = w/2 - r the
    corner spheres' lever (CORNER_RADIUS r), give N_lead,trail = m g (1 +- mu h / (2 a)) / 2.
    """
    scene = load_scene("step-crawl")
    mu, m = scene.environment[0].friction, scene.object.mass
    w, h = scene.object.size
    lever = w / 2 - CORNER_RADIUS
    seconds = 0.3
    with SharedGraspSim(scene, MUJOCO) as sim:
        _lift_finger(sim)
        world = sim.world
        x0 = sim.state().object_pose[0]
        world.data.qvel[0] = speed  # the object's x joint (engine-specific: a MuJoCo test)
        period = int(round(DEFAULT_CONTROL_PERIOD / sim.time_step))  # a control period's steps
        for k in range(int(round(seconds / sim.time_step))):
            world.push_object(mu * m * G, 0.0, 0.0)
            sim.step([0.0, 0.0, 0.0])
            if k % period == period - 1:
                lead, trail = sim.state().contacts[:2]  # x = +w/2 leads (moving +x)
                assert lead.mode in "lr" and trail.mode in "lr", (k, lead.mode, trail.mode)
                for c in (lead, trail):
                    assert abs(c.tangential_force) == pytest.approx(
                        mu * c.normal_force, rel=FRICTION_RTOL
                    )
        st = sim.state()
        dx = st.object_pose[0] - x0
    friction = mu * m * G - 2.0 * m * (dx - speed * seconds) / seconds**2
    assert friction == pytest.approx(mu * m * G, rel=FRICTION_RTOL)
    lead, trail = st.contacts[:2]
    tilt = mu * h / (2 * lever)
    assert lead.normal_force == pytest.approx(m * G * (1 + tilt) / 2, rel=FORCE_RTOL)
    assert trail.normal_force == pytest.approx(m * G * (1 - tilt) / 2, rel=FORCE_RTOL)


@pytest.mark.parametrize("speed", [0.05, 0.3])
def test_a_sliding_block_stops_after_v2_over_2_mu_g_and_sticks(speed):
    """step-crawl's block (finger lifted) set sliding at ``speed`` with no push: Coulomb
    friction decelerates it at a = mu g, so it stops at t = v / a (17 ms, 0.10 s) after
    v^2 / (2 a) less the semi-implicit Euler integrator's v h / 2 (x advances by h times
    the new speed each step: h sum_k (v - k a h) = v^2 / (2 a) - v h / 2), and sticks."""
    scene = load_scene("step-crawl")
    a = scene.environment[0].friction * G
    with SharedGraspSim(scene, MUJOCO) as sim:
        _lift_finger(sim)
        x0 = sim.state().object_pose[0]
        sim.world.data.qvel[0] = speed
        _settle(sim, 1.5 * speed / a)
        x1 = sim.state().object_pose[0]
        _settle(sim, 0.1)
        st = sim.state()
    stop = speed**2 / (2 * a) - speed * sim.time_step / 2
    assert x1 - x0 == pytest.approx(stop, rel=STOP_RTOL)
    assert abs(st.object_pose[0] - x1) < STICK_TOLERANCE
    assert st.mode[:2] == "ff"


def test_the_corner_sensors_read_the_normal_force_of_their_contacts():
    """The explicit sliding friction takes a table corner's normal force from a contact
    sensor (sensordata); at every step of a block set sliding at 0.3 m/s (condim 3 until it
    slides, 1 while it does, 3 again once it stops) each sensor reads what MuJoCo's contact
    list has for its pair (efc_force at the contact's address), 0 without a contact, and
    the two corners on the table carry the weight once at rest."""
    scene = load_scene("step-crawl")
    with SharedGraspSim(scene, MUJOCO) as sim:
        _lift_finger(sim)
        sim.world.data.qvel[0] = 0.3
        model, data = sim.world.model, sim.world.data
        sensors = {}  # pair name -> sensordata address
        for k in range(model.nsensor):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SENSOR, k)
            sensors[name] = int(model.sensor_adr[k])
        assert sorted(sensors) == [f"table0_object_c{i}" for i in range(4)]
        dims = set()
        for _ in range(150):  # it stops after 15 ms (the test above)
            sim.step([0.0, 0.0, 0.0])
            expected = dict.fromkeys(sensors, 0.0)
            for c in data.contact:
                names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in c.geom]
                key = "_".join(names)
                if key in expected and c.efc_address >= 0:
                    expected[key] = float(data.efc_force[c.efc_address])
                    dims.add(int(c.dim))
            got = {name: float(data.sensordata[adr]) for name, adr in sensors.items()}
            assert got == expected
        assert dims == {1, 3}  # the sliding steps were frictionless, the rest the cone
    assert sum(got.values()) == pytest.approx(scene.object.mass * G, rel=FORCE_RTOL)
    assert sum(v > 0.0 for v in got.values()) == 2


def test_each_pair_has_the_scene_friction_whatever_the_geoms():
    """MuJoCo combines geom frictions by max; the <pair>s set the scene's mu instead."""
    scene = load_scene("finger-slide")
    with SharedGraspSim(scene, MUJOCO) as sim:
        model = sim.world.model
        mus = {}
        for k in range(model.npair):
            names = {
                mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
                for g in (model.pair_geom1[k], model.pair_geom2[k])
            }
            # MuJoCo may order a pair's geoms by type; the object's are the box and its corners
            (obj,) = {n for n in names if n.startswith("object")}
            (other,) = names - {obj}
            mus.setdefault(other, set()).add(
                (float(model.pair_friction[k][0]), float(model.pair_friction[k][1]))
            )
            assert model.pair_dim[k] == 3
            # the table touches the 4 corner spheres, the fingertip the box
            assert (obj == "object") == (other == "hand")
        assert model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
        geom_mu = model.geom_friction[:, 0]
    mu_e, mu_h = scene.environment[0].friction, scene.hand_contacts[0].friction
    assert mus == {"table0": {(mu_e, mu_e)}, "hand": {(mu_h, mu_h)}}
    assert max(geom_mu) != mu_e  # the max rule would have given another mu


def test_the_wrist_reads_the_press_and_its_bias():
    """A 5 mm/s press on cube-palm's cube: the wrist reads -(palm force) = -(table force - m g)
    in H (fy < 0), plus a SimDisturbance sensor bias."""
    scene = load_scene("cube-palm")
    bias = (0.3, -0.2, 0.01)
    with SharedGraspSim(scene, MUJOCO, disturbance=SimDisturbance(sensor_bias=bias)) as sim:
        for _ in range(20):
            sim.step([0.0, -0.005, 0.0])
        _settle(sim, 0.05)
        st = sim.state()
    table = sum(c.normal_force for c in st.contacts[:2])
    palm = sum(c.normal_force for c in st.contacts[2:])
    assert palm > 1.0
    assert table == pytest.approx(palm + scene.object.mass * G, rel=FORCE_RTOL)
    assert st.hand_wrench[1] - bias[1] == pytest.approx(-palm, rel=FORCE_RTOL)
    assert st.hand_wrench[0] - bias[0] == pytest.approx(0.0, abs=0.05)


def test_a_narrow_palm_presses_with_both_ends():
    """cube-palm-narrow's 3 cm palm lies flat on the cube's top face, its right end at
    x = +9 mm mid-face (no corner of the cube there): pressed down, both ends carry
    load, and the table carries the palm's force plus m g."""
    scene = load_scene("cube-palm-narrow")
    with SharedGraspSim(scene, MUJOCO) as sim:
        for _ in range(20):
            sim.step([0.0, -0.005, 0.0])
        _settle(sim, 0.05)
        st = sim.state()
    assert st.mode == "ffff"  # every contact carries more than CONTACT_FORCE_TOLERANCE
    table = sum(c.normal_force for c in st.contacts[:2])
    palm = sum(c.normal_force for c in st.contacts[2:])
    assert palm > 1.0
    assert table == pytest.approx(palm + scene.object.mass * G, rel=FORCE_RTOL)
    assert st.unmodeled_force == 0.0


def test_engine_errors_name_the_field():
    with pytest.raises(SettingsError, match="engine"):
        SimConfig(engine="ode")  # type: ignore[arg-type]
    with pytest.raises(SimBuildError, match="SimConfig.contact_stiffness: PyBullet's"):
        SharedGraspSim(load_scene("cube-palm"), SimConfig(engine="mujoco", contact_stiffness=2e5))
    with SharedGraspSim(load_scene("cube-palm"), MUJOCO) as sim:
        assert sim.engine == "mujoco"
        with pytest.raises(SimBuildError, match="pybullet_ids: only with engine pybullet"):
            _ = sim.pybullet_ids


def test_reset_is_deterministic_on_mujoco():
    with SharedGraspSim(load_scene("cube-palm"), MUJOCO) as sim:
        runs = []
        for _ in range(2):
            sim.reset(seed=0)
            for _ in range(50):
                sim.step([0.0, -0.01, 0.2])
            runs.append(sim.state().object_pose)
    assert np.array_equal(runs[0], runs[1])


@pytest.fixture(scope="module")
def planner():
    return LocalPlanner()


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["pybullet", "mujoco"])
@pytest.mark.parametrize("task", task_names())  # every bundled task
def test_bundled_tasks_succeed_and_agree_on_both_engines(planner, task, engine):
    env = SharedGraspEnv(task=task, sim_config=SimConfig(engine=engine))
    assert env.sim.engine == engine
    result = run_episode(env, planner, seed=0)
    env.close()
    assert result.success, result.reason
    assert all(s["success"] for s in result.summary()["stages"])
    assert not math.isnan(result.agreement())
    assert result.agreement() >= MIN_AGREEMENT


def test_cli_engine_option():
    from typer.testing import CliRunner

    from sgenv.cli import app

    runner = CliRunner()
    res = runner.invoke(
        app,
        [
            "run",
            "finger-pivot",
            "--planner",
            "local",
            "--engine",
            "mujoco",
            "--json",
            "--steps",
            "3",
        ],
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["periods"] == 3
    bad = runner.invoke(app, ["run", "finger-pivot", "--planner", "local", "--engine", "ode"])
    assert bad.exit_code == 2
    assert "--engine: must be pybullet or mujoco, got 'ode'" in bad.output


def test_trials_on_mujoco_draw_what_pybullet_draws():
    # The draw depends on (seed, trial) only, not on the engine; each engine's own
    # trials run to the task's success under the default randomization's first draws.
    from typer.testing import CliRunner

    from sgenv.cli import app

    runner = CliRunner()
    out = {}
    for engine in ("pybullet", "mujoco"):
        res = runner.invoke(
            app, ["trials", "pivot-slide", "--trials", "2", "--engine", engine, "--json"]
        )
        assert res.exit_code == 0, res.output
        out[engine] = json.loads(res.stdout)
    assert [r["perturbation"] for r in out["mujoco"]["rows"]] == [
        r["perturbation"] for r in out["pybullet"]["rows"]
    ]
    assert out["mujoco"]["successes"] == 2
    bad = runner.invoke(app, ["trials", "pivot-slide", "--engine", "ode"])
    assert bad.exit_code == 2
    assert "--engine: must be pybullet or mujoco, got 'ode'" in bad.output


# --------------------------------------------------------------- the fast loop
# SharedGraspSim.hold (MujocoWorld.hold on MuJoCo) must be, to the bit, the loop of
# the public calls it replaces: step(update(command, hand_wrench_tuple())) per step.


def _commands(L: float) -> list:
    """Press the cube onto the table, press and slide it (its table corners slide: the
    explicit friction acts), press while turning, and lift off (a pure velocity)."""
    from sgenv.control import Hfvc

    # force row along the palm's normal into the cube, (0, -1) in H; velocity rows
    # along H's x and the rotation
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    return [
        Hfvc.from_scaled(R, 1, np.array([0.0, 0.0]), np.array([15.0]), L),
        Hfvc.from_scaled(R, 1, np.array([0.1, 0.0]), np.array([15.0]), L),
        Hfvc.from_scaled(R, 1, np.array([-0.05, 0.05]), np.array([12.0]), L),
        Hfvc.velocity([0.0, 0.2, 0.0], L),
    ]


def _more_commands(L: float) -> list:
    """Force rows the cube-palm _commands do not have: two (the palm's normal and
    tangent), three (saturating the force loop: max_force_speed), then one again."""
    from sgenv.control import Hfvc

    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    # rows that mix every axis (R turned by 0.1, 0.2, 0.3 rad about the three axes of
    # the scaled twist space): no entry of R_a is 0, so every one counts
    c1, s1, c2, s2, c3, s3 = (f(t) for t in (0.1, 0.2, 0.3) for f in (math.cos, math.sin))
    mixed = (
        np.array([[c1, -s1, 0.0], [s1, c1, 0.0], [0.0, 0.0, 1.0]])
        @ np.array([[1.0, 0.0, 0.0], [0.0, c2, -s2], [0.0, s2, c2]])
        @ np.array([[c3, 0.0, s3], [0.0, 1.0, 0.0], [-s3, 0.0, c3]])
        @ R
    )
    assert np.all(np.abs(mixed) > 0.05)
    return [
        Hfvc.from_scaled(R, 1, np.array([0.0, 0.0]), np.array([15.0]), L),
        Hfvc.from_scaled(mixed, 2, np.array([0.02]), np.array([15.0, 1.0]), L),
        Hfvc.from_scaled(mixed, 3, np.array([]), np.array([400.0, -300.0, 2.0]), L),
        Hfvc.from_scaled(R, 1, np.array([-0.05, 0.05]), np.array([12.0]), L),
    ]


def _trajectory(
    engine: str,
    fast: bool,
    disturbance: SimDisturbance | None = None,
    commands=_commands,
    periods: int = 8,
    every: int = 0,
) -> list:
    """Per control period the joint states, the wrist reading, the realized modes and
    forces of cube-palm under ``commands``, stepped with hold or with the per-step calls
    (``fast`` and ``every`` > 0: the per-step calls in every ``every``-th period)."""
    from sgenv.control import HybridForceVelocityController

    sim = SharedGraspSim(
        load_scene("cube-palm"), SimConfig(engine=engine), seed=3, disturbance=disturbance
    )
    ctl = HybridForceVelocityController.for_sim(sim)
    sim.reset(seed=3)
    out: list = []
    explicit = 0  # periods that ended with explicit sliding friction (MuJoCo)
    for command in commands(sim.characteristic_length):
        for _ in range(periods):
            readings: list = []  # the reading each step's law got
            if fast and not (every and len(out) % every == every - 1):
                sim.hold(ctl.law(command), 20, readings)
            else:
                for _ in range(20):
                    readings.append(w := sim.hand_wrench_tuple())
                    sim.step(ctl.update(command, w))
            assert len(readings) == 20
            state = sim.state()
            explicit += bool(getattr(sim.world, "_explicit", None))
            out.append(
                (
                    sim.world.joint_states(),
                    state.hand_wrench.tolist(),
                    state.mode,
                    [(c.name, c.mode, c.normal_force, c.tangential_force) for c in state.contacts],
                    sim.hand_reference.tolist(),
                    sim.time,
                    ctl.filtered_wrench.tolist(),
                    readings,
                )
            )
    sim.close()
    out.append(explicit)
    return out


@contextlib.contextmanager
def _loop_tier(tier: str, monkeypatch: pytest.MonkeyPatch):
    """MujocoWorld.hold's Python loop, or its compiled one (sgenv.mujoco_loop) whatever
    PLANNER_SERVICE_JIT says (both must run here)."""
    if tier == "python":
        with mujoco_loop.interpreted():
            assert not mujoco_loop.is_compiled()
            yield
        return
    monkeypatch.delenv("NUMBA_DISABLE_JIT", raising=False)
    monkeypatch.setenv("PLANNER_SERVICE_JIT", "eager")
    assert mujoco_loop.compile_hold()
    assert mujoco_loop.is_compiled()
    yield


@pytest.mark.parametrize("tier", ["python", "compiled"])
@pytest.mark.parametrize("commands", [_commands, _more_commands], ids=["one-row", "more-rows"])
def test_both_mujoco_loops_are_the_per_step_loop_to_the_bit(tier, commands, monkeypatch):
    # the per-step public calls never take either loop: step(update(...)) per step
    slow = _trajectory("mujoco", False, commands=commands, periods=5)
    with _loop_tier(tier, monkeypatch):
        fast = _trajectory("mujoco", True, commands=commands, periods=5)
    assert fast == slow  # every float equal (==, no tolerance)
    modes = "".join(entry[2] for entry in slow[:-1])
    assert "l" in modes or "r" in modes  # a table corner slid
    if commands is _commands:
        assert slow[-1] > 0  # and the explicit sliding friction acted at a period's end
    else:  # the three-row command saturates the force loop:
        from sgenv.control import HybridForceVelocityController  # |u| = max_force_speed

        ctl = HybridForceVelocityController(0.05, MUJOCO.time_step)
        vx, vy, w = ctl.law(_more_commands(0.05)[2])((0.0, 0.0, 0.0))
        assert math.hypot(vx, vy, 0.05 * w) == pytest.approx(ctl.gains.max_force_speed)


@pytest.mark.parametrize("tier", ["python", "compiled"])
def test_both_mujoco_loops_between_per_step_periods_are_the_per_step_loop(tier, monkeypatch):
    # periods of step() in between change the explicit friction's state behind the loops'
    # backs (the compiled loop keeps its arrays from one call to the next otherwise)
    slow = _trajectory("mujoco", False, periods=5)
    with _loop_tier(tier, monkeypatch):
        fast = _trajectory("mujoco", True, periods=5, every=2)
    assert fast == slow
    assert slow[-1] > 0  # the explicit sliding friction acted at a period's end


@pytest.mark.parametrize("tier", ["python", "compiled"])
def test_both_mujoco_loops_stop_at_a_non_finite_reading_like_step(tier, monkeypatch):
    # a wrist sensor that reads NaN (the hand joint's constraint force): the law's twist
    # is NaN at the first step, which is not done, in either loop and in step()
    from sgenv.control import HybridForceVelocityController

    def run(fast: bool) -> tuple:
        sim = SharedGraspSim(load_scene("cube-palm"), MUJOCO)
        ctl = HybridForceVelocityController.for_sim(sim)
        press = _commands(sim.characteristic_length)[0]
        sim.hold(ctl.law(press), 20)  # a period in contact (a finite filter state)
        sim.world.data.qfrc_constraint[3] = math.nan  # the hand's x joint (mujoco_sim)
        with pytest.raises(ValueError, match="hand_twist must be finite"):
            if fast:
                sim.hold(ctl.law(press), 20)
            else:
                for _ in range(20):
                    sim.step(ctl.update(press, sim.hand_wrench_tuple()))
        return sim.time, sim.world.joint_states(), repr(ctl.filtered_wrench.tolist())

    slow = run(False)
    with _loop_tier(tier, monkeypatch):
        fast = run(True)
    assert fast == slow
    assert slow[0] == pytest.approx(20 * MUJOCO.time_step, abs=1e-12)  # no step of it done
    assert "nan" in slow[2]


def test_the_lazy_policy_switches_after_its_python_time(monkeypatch):
    from planner_service.core import _jit

    monkeypatch.delenv("NUMBA_DISABLE_JIT", raising=False)
    monkeypatch.setenv("PLANNER_SERVICE_JIT", "eager")
    assert mujoco_loop.compile_hold()
    loaded = mujoco_loop._loop
    monkeypatch.setattr(mujoco_loop, "_loop", None)
    monkeypatch.setattr(mujoco_loop, "_spent", 0.0)
    monkeypatch.setattr(mujoco_loop, "_load", lambda: loaded)
    monkeypatch.setenv("PLANNER_SERVICE_JIT", "off")
    assert mujoco_loop.compiled_hold(10 * _jit.COMPILE_AFTER_SECONDS) is None
    assert not mujoco_loop.compile_hold()
    monkeypatch.setenv("PLANNER_SERVICE_JIT", "lazy")
    half = _jit.COMPILE_AFTER_SECONDS / 2
    assert mujoco_loop.compiled_hold(half) is None
    assert mujoco_loop.compiled_hold(0.9 * half) is None  # 0.95 of the threshold
    assert mujoco_loop.compiled_hold(0.2 * half) is loaded  # 1.05 of it
    monkeypatch.setattr(mujoco_loop, "_spent", 0.0)
    monkeypatch.setenv("PLANNER_SERVICE_JIT", "eager")
    assert mujoco_loop.compiled_hold() is loaded


@pytest.mark.parametrize("engine", ["mujoco", "pybullet"])
def test_hold_is_the_per_step_loop_to_the_bit(engine):
    fast, slow = _trajectory(engine, True), _trajectory(engine, False)
    assert fast == slow  # every float equal (==, no tolerance)
    modes = "".join(entry[2] for entry in slow[:-1])
    assert "l" in modes or "r" in modes  # the slide was exercised
    if engine == "mujoco":
        assert slow[-1] > 0  # and with it the explicit sliding friction


def test_hold_with_a_biased_sensor_and_a_push_is_the_per_step_loop():
    # the general path of hold (a disturbance: the push and the bias of every step)
    disturbance = SimDisturbance(external_wrench=(0.3, 0.0, 0.0), sensor_bias=(0.5, 0.0, 0.0))
    assert _trajectory("mujoco", True, disturbance) == _trajectory("mujoco", False, disturbance)


def test_hold_stops_at_a_non_finite_twist_like_step():
    sim = SharedGraspSim(load_scene("cube-palm"), MUJOCO)
    calls = []

    def law(wrench):
        calls.append(wrench)
        return (math.nan, 0.0, 0.0) if len(calls) == 4 else (0.0, 0.01, 0.0)

    with pytest.raises(ValueError, match="hand_twist must be finite"):
        sim.hold(law, 20)
    # three steps done, as three calls of step() before the one that raises
    assert sim.time == pytest.approx(3 * sim.time_step, abs=1e-15)
    other = SharedGraspSim(load_scene("cube-palm"), MUJOCO)
    for _ in range(3):
        other.step((0.0, 0.01, 0.0))
    with pytest.raises(ValueError, match="hand_twist must be finite"):
        other.step((math.nan, 0.0, 0.0))
    assert sim.hand_reference.tolist() == other.hand_reference.tolist()
    assert sim.world.joint_states() == other.world.joint_states()
    assert sim.hand_wrench_tuple() == other.hand_wrench_tuple()


def test_compiled_sliding_friction_is_the_python_one_on_random_states(monkeypatch):
    # MujocoWorld._sliding_friction against its compiled twin on made-up states of
    # cube-palm's table corners: object speeds about EXPLICIT_SLIDING_SPEED and above,
    # poses on and off the table, normal forces, and the last step's explicit friction
    # (both signs: the rule that a slip reversed under it sticks), the dims of the step
    # before. Every returned wrench, explicit force, dim and pair dim must be equal.
    from sgenv import _mujoco_kernel
    from sgenv.mujoco_sim import EXPLICIT_SLIDING_SPEED

    with _loop_tier("compiled", monkeypatch):  # loads the compiled module, policy aside
        pass
    world = SharedGraspSim(load_scene("cube-palm"), MUJOCO).world
    n = len(world._corners)
    assert n == 4
    rng = np.random.default_rng(5)
    speed = EXPLICIT_SLIDING_SPEED
    half = load_scene("cube-palm").object.size[1] / 2
    outcomes = set()
    for _ in range(3000):
        q = (rng.normal(0.0, 0.01), half + rng.choice([0.0, 1e-4, 3e-3]), rng.normal(0.0, 0.05))
        v = rng.choice([0.3, 3.0, 30.0]) * speed * rng.normal(size=3)
        sensed = rng.choice([0.0, 0.01, 1.0, 10.0], size=world._sensed.shape)
        previous = {
            j: tuple(rng.choice([-1.0, 1.0], 2) * rng.uniform(0.01, 3.0, 2))
            for j in range(n)
            if rng.random() < 0.4
        }
        dims = [int(rng.choice([1, 3])) for _ in range(n)]

        def set_state(q=q, v=v, sensed=sensed, dims=dims):
            world._object_q[:] = q
            world._object_v[:] = v
            world._sensed[:] = sensed
            for j, pair in enumerate(world._corner_pairs):
                world._pair_dim[pair] = dims[j]

        set_state()
        world._explicit, world._dims = dict(previous), list(dims)
        wrench = world._sliding_friction()
        python = (wrench, world._explicit, world._dims, world._pair_dim.tolist())
        set_state()
        explicit, before, dim_array = world._loop_corners
        explicit[:] = 0.0
        for j, (fx, fy) in previous.items():
            explicit[j] = (1.0, fx, fy)
        before[:] = explicit
        dim_array[:] = dims
        wrench = _mujoco_kernel._sliding_friction(
            world._object_q,
            world._object_v,
            world._sensed,
            world._pair_dim,
            world._loop_table,
            world._loop_pairs,
            world._loop_adrs,
            dim_array,
            explicit,
            before,
            world._reach,
            speed,
        )
        compiled = (
            wrench,
            {j: (r[1], r[2]) for j, r in enumerate(explicit.tolist()) if r[0]},
            dim_array.tolist(),
            world._pair_dim.tolist(),
        )
        assert compiled == python
        outcomes.add((bool(python[1]), tuple(python[2])))
    assert len(outcomes) > 10  # explicit friction on and off, many dims patterns


def _hex(x):
    """Floats by their bits, recursively (lists, tuples)."""
    if isinstance(x, float):
        return x.hex()
    if isinstance(x, (list, tuple)):
        return [_hex(v) for v in x]
    return x


def test_compiled_contact_reading_is_the_python_one(monkeypatch):
    # after each compiled period of cube-palm under commands that press, slide and turn
    # it: MujocoWorld.contact_sums (compiled) against SharedGraspSim._assign (Python, of
    # contact_points) for the contacts of the moment and for made-up ones (moved, more
    # of them, other radii), and the whole state measured either way
    from sgenv.mujoco_sim import CONTACT_TIE_MARGIN
    from sgenv.physics import HAND
    from sgenv.sim import _TINY_WEIGHT

    with _loop_tier("compiled", monkeypatch):
        sim = SharedGraspSim(load_scene("cube-palm"), MUJOCO)
        from sgenv.control import HybridForceVelocityController

        ctl = HybridForceVelocityController.for_sim(sim)
        world, L = sim.world, sim.characteristic_length
        rng = np.random.default_rng(11)
        compared = compiled = 0
        for command in _commands(L) + _more_commands(L):
            for _ in range(4):
                sim.hold(ctl.law(command), 20)
                if world.data.ncon < 2:
                    continue
                state = sim.state()
                sums = sim._contact_sums
                monkeypatch.setattr(sim, "_contact_sums", None)  # the Python loop alone
                # (__getstate__: the fields, its contacts built: sgenv.sim._Measured)
                assert repr(_hex(sim.state().__getstate__())) == repr(_hex(state.__getstate__()))
                monkeypatch.setattr(sim, "_contact_sums", sums)
                pose = (*world._object_q.tolist(),)
                hand = (*world._hand_q.tolist(),)
                named = sim._contact_model.detect(pose, hand, 1e-3)
                near = [(HAND if c.group == "hand" else c.surface, *c.position) for c in named]
                bodies = sim._bodies
                for trial in range(6):
                    made = [
                        (b, x + rng.normal(0, 2e-3), y + rng.normal(0, 2e-3)) for b, x, y in near
                    ]
                    if trial % 2:  # and more of them, on any body
                        made += [
                            (bodies[rng.integers(len(bodies))], *rng.normal(0.0, 0.05, 2))
                            for _ in range(3)
                        ]
                    rng.shuffle(made)
                    made = [(int(b), float(x), float(y)) for b, x, y in made]
                    radius = sim._assign_radius * rng.choice([0.05, 0.3, 1.0, 3.0])
                    fast = world.contact_sums(made, radius, _TINY_WEIGHT)
                    compared += 1
                    if fast is not None:
                        compiled += 1
                        assert _hex(fast) == _hex(list(sim._assign(made, radius)))
        assert compared >= 100 and compiled == compared  # no tie among these
        # a tie: a point halfway between two made-up contacts of its body
        key, px, py = world.contact_points()[0][:3]
        tie = [(key, px, py + 1e-3), (key, px, py - 1e-3)]
        assert abs(math.hypot(0.0, 1e-3) - math.hypot(0.0, -1e-3)) <= CONTACT_TIE_MARGIN
        assert world.contact_sums(tie, 1.0, _TINY_WEIGHT) is None
        world.step()  # a Python step: the explicit friction's arrays are not the world's
        assert world.contact_sums(near, 1.0, _TINY_WEIGHT) is None
        sim.close()
