"""The per-control-period fast paths of sgenv (issue 12): the same values as the plain forms.

Each fast path is checked against an oracle that does not use it: the dataclass
constructors for the objects made by their ``__dict__``, numpy's ``R @ R.T`` for the
plain-float orthonormality test, a freshly built simulator or environment for what a
reset reuses from the previous one, numpy's own generator for the lazily made noise
generator, and the documented mode-string order for the detection's ordering.
Values are compared bit for bit (floats by ``float.hex``, arrays by dtype, shape and bytes).
"""

from __future__ import annotations

import dataclasses
import math
import pickle

import gymnasium
import numpy as np
import pytest
from gymnasium.utils import seeding

from planner_service.core.hfvc import Hfvc
from planner_service.core.scene import (
    BoxObject,
    Contact,
    Goal,
    Pose,
    Scene,
    load_scene,
    scene_from_dict,
    scene_to_dict,
)
from sgenv import env as env_module
from sgenv import geometry, sim, tasks
from sgenv.env import MODE_CODES, SharedGraspEnv, parse_action
from sgenv.geometry import ContactModel, CurrentScene, NamedContact
from sgenv.sim import ContactState, SharedGraspSim, SimConfig, SimState
from sgenv.tasks import TaskStatus

L = 0.15  # m, the bundled scenes' characteristic length
ENGINES = ("pybullet", "mujoco")


def _bits(x):
    """A canonical form that two values share only if they are the same to the bit."""
    if isinstance(x, bool) or x is None or isinstance(x, str):
        return (type(x).__name__, x)
    if isinstance(x, (float, np.floating)):
        return (type(x).__name__, float(x).hex())
    if isinstance(x, (int, np.integer)):
        return (type(x).__name__, int(x))
    if isinstance(x, np.ndarray):
        return ("ndarray", str(x.dtype), x.shape, x.tobytes())
    if isinstance(x, dict):
        return ("dict", tuple((k, _bits(v)) for k, v in x.items()))
    if isinstance(x, (list, tuple)):
        return (type(x).__name__, tuple(_bits(v) for v in x))
    if dataclasses.is_dataclass(x):
        fields = dataclasses.fields(x)
        return (type(x).__name__, tuple((f.name, _bits(getattr(x, f.name))) for f in fields))
    raise TypeError(type(x))


def _rebuilt(obj):
    """The same dataclass instance made by its constructor (the oracle of a fast path)."""
    return type(obj)(**{f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)})


def _same_instance(fast, oracle) -> None:
    assert type(fast) is type(oracle)
    assert _bits(fast) == _bits(oracle)
    assert list(vars(fast)) == list(vars(oracle))  # the same attributes, in field order
    assert repr(fast) == repr(oracle)
    assert _bits(pickle.loads(pickle.dumps(fast))) == _bits(oracle)
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.name = "changed"


# --------------------------------------------------- objects made by their __dict__


def test_contact_and_state_objects_are_the_constructors_instances():
    for cls in (ContactState, NamedContact, TaskStatus, SimState):
        assert not hasattr(cls, "__post_init__")  # a constructor would run it
    fields = {
        "name": "hand[0]",
        "mode": "l",
        "normal_force": 3.5,
        "tangential_force": -0.0,
        "sliding_speed": 0.01,
        "position": np.array([0.1, 0.2]),
        "normal": np.array([0.0, -1.0]),
        "penetration": 1e-4,
        "num_points": 2,
    }
    _same_instance(sim._contact_state(dict(fields)), ContactState(**fields))
    args = ("table:box.c0", "environment", "table", (0.0, 0.0), (0.0, 1.0), 0.5, -1e-5, 0)
    _same_instance(geometry._named_contact(*args), NamedContact(*args))
    palm = geometry._named_contact("palm:box.c2", "hand", "palm", (0.1, 0.2), (0.0, -1.0), 0.8, 0.0)
    assert palm.surface == -1 == NamedContact("a", "hand", "palm", (0, 0), (0, 1), 1, 0).surface
    status = tasks._running(0.125, -0.25, 1)
    assert _bits(status) == _bits(TaskStatus(0.125, -0.25, False, False, False, "", 1, False))
    with pytest.raises(dataclasses.FrozenInstanceError):
        status.reward = 1.0


@pytest.mark.parametrize("engine", ENGINES)
def test_measured_states_are_the_constructors_instances(engine):
    s = SharedGraspSim(load_scene("cube-palm"), SimConfig(engine=engine))
    s.reset(seed=0)
    for _ in range(30):  # pivot: the bottom-right corner lifts (a separated scene contact)
        s.step((-0.05, 0.0, 0.5))
    st = s.state()
    assert "s" in st.mode and st.named_contacts
    assert _bits(st) == _bits(_rebuilt(st)) and list(vars(st)) == list(vars(_rebuilt(st)))
    for c in st.contacts + st.named_contacts:
        _same_instance(c, _rebuilt(c))
    s.close()


# ------------------------------------------------------------ parsing actions


def _near_orthonormal(rng: np.random.Generator, err: float) -> np.ndarray:
    """A rotation whose R R^T - I has largest entry about ``err`` (a scaled first row)."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q[0] *= np.sqrt(1.0 + err)  # (R R^T)[0, 0] = 1 + err
    return q


def test_orthonormality_test_decides_as_numpy_does():
    rng = np.random.default_rng(5)
    bound = env_module._ORTHONORMAL_AS_IS
    decided = set()
    for k in range(3000):
        # errors spread over [0, 3 bound], many within round-off of the bound
        err = bound * (rng.uniform(0.0, 3.0) if k % 2 else 1.0 + rng.uniform(-1e-3, 1e-3))
        R = _near_orthonormal(rng, err)
        numpy_says = float(np.abs(R @ R.T - np.eye(3)).max()) <= bound
        rows = tuple(R.tolist())
        assert env_module._orthonormal_as_is(R, rows) is numpy_says
        assert env_module._orthonormal_as_is(R) is numpy_says
        decided.add(numpy_says)
    assert decided == {True, False}


def _terms_of(hfvc: Hfvc, controller) -> tuple:
    """The law's terms written out from the Hfvc's arrays (sgenv.mujoco_loop.LAW's layout)."""
    g = controller.gains
    return (
        *(float(v) for v in hfvc.R_a.flat),
        *(float(v) for v in hfvc.eta_af),
        *(float(v) for v in hfvc.omega_av),
        float(hfvc.n_af),
        controller.L,
        controller._alpha,
        float(g.force_gain),
        float(g.max_force_speed),
    )


def test_the_law_of_a_command_is_the_law_of_its_plain_floats():
    from sgenv.control import HybridForceVelocityController

    rng = np.random.default_rng(5)
    for n_af in range(4):
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        omega, eta = rng.uniform(-0.1, 0.1, 3 - n_af), rng.uniform(-20.0, 20.0, n_af)
        command = Hfvc.from_scaled(R, n_af, omega, eta, L)
        by_hfvc, by_floats = (HybridForceVelocityController(L, 0.001) for _ in range(2))
        law = by_hfvc.law(command)
        plain = by_floats.law_of(R.tolist(), n_af, omega.tolist(), eta.tolist())
        assert _bits(law.terms) == _bits(plain.terms) == _bits(_terms_of(command, by_hfvc))
        for reading in rng.normal(0.0, 10.0, (5, 3)).tolist():  # the low-pass state too
            assert _bits(law(reading)) == _bits(plain(reading))
        assert _bits(by_hfvc._filtered) == _bits(by_floats._filtered)


def test_a_step_runs_the_law_of_the_parsed_action_and_reuses_it_only_for_the_same_bits():
    env = SharedGraspEnv("cube-palm", "pivot-slide")
    env.reset(seed=0)
    ctl = env.controller

    def same_law(action) -> tuple:  # env._law's terms and those of parse_action's Hfvc
        law = env._law(action)
        assert _bits(law.terms) == _bits(_terms_of(parse_action(action, L), ctl))
        return law.terms

    action = Hfvc.from_scaled(np.eye(3), 1, np.array([0.05, 0.0]), np.array([15.0]), L).to_action()
    same_law(action)
    first = env._last_command
    same_law(action)
    assert env._last_command is first  # a held plan: the same dict again
    copied = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in action.items()}
    same_law(copied)
    assert env._last_command is first  # the same bits
    action["omega_av"][1] = -0.0  # equal as floats, other bits: parsed again
    terms = same_law(action)
    assert env._last_command is not first and np.signbit(terms[11])  # [eta; omega]: omega[1]
    action["omega_av"][0] = 0.06
    assert same_law(action)[10] == 0.06
    shrunk = dict(action, R_a=np.eye(3) * 0.999)  # not orthonormal: its polar factor, I
    assert np.allclose(same_law(shrunk)[:9], np.eye(3).ravel(), rtol=0.0, atol=1e-15)
    with pytest.raises(ValueError, match=r"action\.eta_af"):
        env._law(dict(action, eta_af=np.array([500.0, 0.0, 0.0])))
    with pytest.raises(ValueError, match=r"action\.omega_av"):
        env._law(dict(action, omega_av=np.array([np.nan, 0.0, 0.0])))
    env.close()


# ------------------------------------------------------------ resets and measurement


@pytest.mark.parametrize("engine", ENGINES)
def test_a_reused_simulator_resets_as_a_new_one(engine):
    cfg = SimConfig(engine=engine, object_pose_noise=(0.001, 0.0, 0.01))
    reused = SharedGraspSim(load_scene("cube-palm"), cfg)
    for seed in (1, 2, 1):
        fresh = SharedGraspSim(load_scene("cube-palm"), cfg, seed=seed)
        expected = fresh.reset(seed=seed)
        reused.restart(seed=seed)
        assert _bits(reused.state()) == _bits(expected)
        for s in (fresh, reused):
            for _ in range(5):
                s.step((0.0, -0.01, 0.0))
        assert _bits(reused.state()) == _bits(fresh.state())
        fresh.close()
    reused.close()


def test_sensor_noise_is_numpys_stream_of_the_seed():
    noise = (0.5, 0.25, 0.01)
    noisy = SharedGraspSim(load_scene("cube-palm"), SimConfig(sensor_noise=noise), seed=3)
    exact = SharedGraspSim(load_scene("cube-palm"))
    rng = np.random.default_rng(3)  # the oracle: the seed's generator, one draw per step
    for k in range(8):
        if k == 4:  # a reset without a seed continues the stream
            noisy.reset()
            exact.reset()
        for s in (noisy, exact):
            s.step((0.0, -0.02, 0.0))
        f, n = exact.hand_wrench_tuple(), rng.normal(0.0, 1.0, 3) * np.asarray(noise)
        expected = tuple(f[i] + float(n[i]) for i in range(3))
        assert [v.hex() for v in noisy.hand_wrench_tuple()] == [v.hex() for v in expected]
    noisy.close()
    exact.close()


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("preload", [True, False])
def test_a_reused_env_resets_as_a_new_one(engine, preload):
    def make():
        cfg = SimConfig(engine=engine)
        return SharedGraspEnv("cube-palm", "pivot-slide", sim_config=cfg, preload=preload)

    reused = make()
    press = Hfvc.force(np.array([0.0, -15.0, 0.0]), L).to_action()
    for seed in (0, 7):
        fresh = make()
        expected = fresh.reset(seed=seed)
        assert _bits(reused.reset(seed=seed)) == _bits(expected)
        for _ in range(3):
            assert _bits(reused.step(press)) == _bits(fresh.step(press))
        fresh.close()
    reused.close()


def test_mode_codes_of_the_observation():
    env = SharedGraspEnv("cube-palm", "pivot-slide")
    obs, info = env.reset(seed=0)
    seen = set()
    action = Hfvc.from_scaled(np.eye(3), 1, np.array([-0.05, 0.5]), np.array([15.0]), L).to_action()
    for _ in range(12):
        codes = obs["contact_mode"]
        assert codes.dtype == np.int64
        assert codes.tolist() == [MODE_CODES[c] for c in info["realized_mode"]]
        seen.add(info["realized_mode"])
        codes[:] = 3  # the caller's copy: the next observation of that mode is unchanged
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert len(seen) >= 2
    env.close()


def _documented_order(model: ContactModel, contacts) -> list[str]:
    """Mode-string order (sgenv.geometry): initial contacts in scene order, then the rest by name."""
    initial = [n for n in model.initial_names if n in {c.name for c in contacts}]
    return initial + sorted(c.name for c in contacts if c.name not in model.initial_names)


@pytest.mark.parametrize(
    "scene, palm_width", [("cube-palm", None), ("cube-palm", 0.2), ("finger-pivot", None)]
)
def test_detection_order_is_the_documented_one(scene, palm_width):
    sc = load_scene(scene)
    model = ContactModel.of(sc, 0.005, palm_width)
    rng = np.random.default_rng(11)
    obj = np.array([*sc.object.pose.position, sc.object.pose.angle])
    hand = np.array([*sc.hand.position, sc.hand.angle])
    extra = 0
    for _ in range(300):  # poses about the scene's: turned, lifted and shifted
        o = obj + rng.normal(0.0, [0.005, 0.002, 1.0])
        h = hand + rng.normal(0.0, [0.005, 0.002, 0.3])
        found = model.detect(o, h, 4 * geometry.DEFAULT_CONTACT_GAP)
        env = [c for c in found if c.group == "environment"]
        hands = [c for c in found if c.group == "hand"]
        assert found == tuple(env + hands)
        assert [c.name for c in env] == _documented_order(model, env)
        assert [c.name for c in hands] == _documented_order(model, hands)
        extra += sum(c.name not in model.initial_names for c in found)
    assert extra > 0  # the rule's second half was exercised


def test_np_random_is_gymnasiums_generator_of_the_reset_seed():
    env = SharedGraspEnv("cube-palm", "pivot-slide")
    env.reset(seed=5)
    oracle, oracle_seed = seeding.np_random(5)  # what gymnasium's Env.reset(seed=5) makes
    assert env.np_random_seed == oracle_seed == 5
    drawn = env.np_random.integers(1 << 30, size=4)
    assert drawn.tolist() == oracle.integers(1 << 30, size=4).tolist()
    env.reset()  # no seed: the same generator continues
    assert env.np_random.integers(1 << 30) == oracle.integers(1 << 30)
    env.reset(seed=5)  # a seed again: a new generator of that seed
    assert env.np_random.bit_generator.state == seeding.np_random(5)[0].bit_generator.state
    for bad in (-1, 1.5):
        with pytest.raises(gymnasium.error.Error, match="Seed must be"):
            env.reset(seed=bad)
    env.close()


# ------------------------------------------------------ the scene of the moment


def _poses_about(sc, rng, n):
    """``n`` (object, hand) poses about the scene's: turned, lifted and shifted."""
    obj = np.array([*sc.object.pose.position, sc.object.pose.angle])
    hand = np.array([*sc.hand.position, sc.hand.angle])
    for k in range(n):  # alternately near the scene's contacts and far turned
        scale = 0.2 if k % 2 else 1.0
        yield (
            obj + rng.normal(0.0, [0.003 * scale, 0.001 * scale, 0.3 * scale / 3]),
            hand + rng.normal(0.0, [0.003 * scale, 0.001 * scale, 0.2 * scale / 2]),
        )


@pytest.mark.parametrize(
    "scene, palm_width",
    [("cube-palm", None), ("cube-palm", 0.2), ("finger-pivot", None), ("step-crawl", None)],
)
def test_scene_of_the_moment_is_made_of_the_constructors_instances(scene, palm_width):
    """Every object of current_scene (made by its __dict__) is its constructor's, with the
    contacts turned into H as numpy turns them, and the goal of ``goal_at`` at its own poses."""
    for cls in (Scene, Contact, Pose, BoxObject, CurrentScene):
        assert not hasattr(cls, "__post_init__")  # a constructor would run it
    sc = load_scene(scene)
    model = ContactModel.of(sc, 0.005, palm_width)
    rng = np.random.default_rng(3)
    seen: set[tuple[str, ...]] = set()
    asked: list[tuple[Pose, Pose]] = []
    other = Goal(G=((0.0, 0.0, 1.0, 0.0, 0.0, 0.0),), b=(0.25,))

    def goal_at(hand, obj):
        asked.append((hand, obj))
        return other

    for o, h in _poses_about(sc, rng, 60):
        plain = geometry.current_scene(sc, o, h, finger_radius=0.005, palm_width=palm_width)
        now = geometry.current_scene(
            sc, o, h, finger_radius=0.005, palm_width=palm_width, goal_at=goal_at
        )
        s = now.scene
        for x in (now, s, s.hand, s.object, s.object.pose, *s.environment, *s.hand_contacts):
            _same_instance(x, _rebuilt(x))
        # the poses as given, the box of the scene file at the object's pose
        assert _bits(s.hand) == _bits(Pose((float(h[0]), float(h[1])), float(h[2])))
        assert _bits(s.object) == _bits(
            BoxObject(sc.object.size, sc.object.mass, Pose((float(o[0]), float(o[1])), float(o[2])))
        )
        assert (s.name, s.characteristic_length, s.force_magnitude) == (
            sc.name,
            sc.characteristic_length,
            sc.force_magnitude,
        )
        # goal: the initial scene's without goal_at, else goal_at's at the scene's own poses
        assert plain.scene.goal is sc.goal and s.goal is other
        assert asked[-1][0] is s.hand and asked[-1][1] is s.object.pose
        assert _bits(plain) == _bits(
            dataclasses.replace(now, scene=dataclasses.replace(s, goal=sc.goal))
        )
        # the contacts: the detection's, environment in W, hand in the current H
        found = model.detect(o, h, geometry.DEFAULT_CONTACT_GAP)
        assert now.contacts == found and now.names == tuple(c.name for c in found)
        assert now.initial_names == model.initial_names
        env = [c for c in found if c.group == "environment"]
        hands = [c for c in found if c.group == "hand"]
        assert [(c.position, c.normal, c.friction, c.name) for c in s.environment] == [
            (c.position, c.normal, c.friction, c.name) for c in env
        ]
        r = np.array([[math.cos(h[2]), -math.sin(h[2])], [math.sin(h[2]), math.cos(h[2])]])
        assert len(s.hand_contacts) == len(hands)
        for c, named in zip(s.hand_contacts, hands, strict=True):
            assert c.name == named.name and c.friction == named.friction
            np.testing.assert_allclose(
                c.position, r.T @ (np.array(named.position) - h[:2]), atol=1e-15
            )
            np.testing.assert_allclose(c.normal, r.T @ np.array(named.normal), atol=1e-15)
            assert math.isclose(math.hypot(*c.normal), 1.0, rel_tol=1e-15)
            if named.name.startswith("palm:"):
                assert c.normal == model.hand_normal
        initial_env = list(model.initial_names[: model.num_environment])
        assert now.environment_indices == tuple(
            initial_env.index(c.name) for c in env if c.name in initial_env
        )
        seen.add(now.names)
    assert len(seen) >= 5  # contacts made and broken (of the initial scene's and others)


def test_contact_model_of_a_scene_is_the_cached_model_of_its_parameters():
    """The last model is remembered by the scene's identity: asking for another scene,
    radius or palm width (and back) gives that one's model, as the per-value cache does."""
    a, b = load_scene("cube-palm"), load_scene("finger-pivot")
    a_copy = dataclasses.replace(a)  # equal, not the same object
    assert a_copy == a and a_copy is not a
    cases = [
        (a, 0.005, None),
        (a, 0.005, 0.2),
        (b, 0.005, None),
        (b, 0.01, None),
        (a_copy, 0.005, None),
    ]
    for scene, radius, width in cases + cases[::-1] + cases:
        model = ContactModel.of(scene, radius, width)
        assert model is ContactModel.of(scene, radius, width)  # asked again: the same
        assert model is geometry._model(scene, float(radius), width)
        assert model.scene_name == scene.name and model.finger_radius == radius
    # palm width only changes a palm's ends (0.2 m about the contacts' midpoint)
    ends = ContactModel.of(a, 0.005, 0.2).palm_ends
    assert math.isclose(math.dist(*ends), 0.2, rel_tol=1e-12)


@pytest.mark.parametrize("engine", ENGINES)
def test_env_scene_of_the_moment_has_the_stage_goal(engine):
    """SharedGraspEnv.current_scene = geometry.current_scene with the stage goal built at its
    poses; pivot-slide's goal by hand: the bottom face's centre (0, -0.0435) in H along x_H at
    -0.1 m/s, [1, 0, p_x d_y - p_y d_x] = [1, 0, 0.0435], and the rotation rate 0.5 rad/s."""
    env = SharedGraspEnv("cube-palm", "pivot-slide", sim_config=SimConfig(engine=engine))
    env.reset(seed=0)
    by_hand = Goal(
        G=((1.0, 0.0, 0.0435, 0.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0, 0.0, 0.0)), b=(-0.1, 0.5)
    )
    # push down on the palm's normal, turn and slide: the corners of the moment change
    action = Hfvc.from_scaled(np.eye(3), 1, np.array([-0.05, 0.5]), np.array([15.0]), L).to_action()
    for k in range(12):
        now = env.current_scene()
        cfg = env.sim.config
        plain = geometry.current_scene(
            env.initial_scene,
            env.state.object_pose,
            env.state.hand_pose,
            finger_radius=cfg.finger_radius,
            contact_gap=env.contact_gap,
            palm_width=cfg.palm_width,
        )
        assert _bits(now) == _bits(
            dataclasses.replace(plain, scene=dataclasses.replace(plain.scene, goal=by_hand))
        )
        estimate = env.state.object_pose + np.array([1e-4, -2e-4, 0.01 * k])
        moved = env.current_scene(estimate)
        assert moved.scene.object.pose == Pose(
            (float(estimate[0]), float(estimate[1])), float(estimate[2])
        )
        assert moved.scene.goal == by_hand
        if any(env.step(action)[2:4]):
            break
    assert k >= 5  # periods at different poses
    env.close()


def _scene_with(name: str):
    """Bundled scenes and two variants: cube-palm with a wall at the box's left face (a
    second table surface, through corner c3), finger-slide on two points off its corners."""
    if name == "cube-palm-wall":
        data = scene_to_dict(load_scene("cube-palm"))
        wall = {"position": [-0.02175, 0.0435], "normal": [1.0, 0.0], "friction": 0.3}
        data["contacts"]["environment"].append(wall)
        return scene_from_dict(data, source="test")
    if name == "finger-points":
        data = scene_to_dict(load_scene("finger-slide"))
        data["contacts"]["environment"][0]["position"] = [0.02, 0.0]
        data["contacts"]["environment"][1]["position"] = [-0.02, 0.0]
        return scene_from_dict(data, source="test")
    return load_scene(name)


def _turn(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


@pytest.mark.parametrize("name", ["cube-palm", "cube-palm-wall", "finger-points", "finger-pivot"])
def test_detection_is_the_geometry_feature_by_feature(name):
    """Brute force with numpy: every table feature (box corner, or the scene file's point, in
    W) within the gap of its surface's line, and every box corner on the palm's face (signed
    distance along the palm normal, extent along the palm), are the contacts detected."""
    sc = _scene_with(name)
    model = ContactModel.of(sc, 0.005, None)
    w, h_ = sc.object.size
    signs = {"c0": (-1, -1), "c1": (1, -1), "c2": (1, 1), "c3": (-1, 1)}  # the docstring's
    rng = np.random.default_rng(8)
    surfaces_seen, made = set(), 0
    for o, h in _poses_about(sc, rng, 80):
        for gap in (geometry.DEFAULT_CONTACT_GAP, geometry.MEASURE_GAP):
            found = model.detect(o, h, gap)
            env = [c for c in found if c.group == "environment"]
            expected = {}
            for k, surf in enumerate(model.surfaces):
                if surf.points:
                    feats = [(f"{surf.name}:box.p{i}", np.array(p)) for i, p in surf.points]
                else:
                    feats = [
                        (f"{surf.name}:box.{c}", np.array([sx * w / 2, sy * h_ / 2]))
                        for c, (sx, sy) in signs.items()
                    ]
                for feature, local in feats:
                    p = _turn(o[2]) @ local + o[:2]
                    d = (p - np.array(surf.point)) @ np.array(surf.normal)
                    assert abs(d - gap) > 1e-12  # no pose on the boundary, where round-off decides
                    if d <= gap:
                        expected[feature] = (p, d, k, surf)
            assert {c.name for c in env} == set(expected)
            for c in env:
                p, d, k, surf = expected[c.name]
                np.testing.assert_allclose(c.position, p, atol=1e-15)
                assert math.isclose(c.distance, d, rel_tol=0.0, abs_tol=1e-15)
                assert (c.normal, c.friction, c.surface, c.body) == (
                    surf.normal,
                    surf.friction,
                    k,
                    "table",
                )
                surfaces_seen.add(k)
            assert [c.name for c in env] == _documented_order(model, env)
            if model.hand_kind == "palm":
                turn = _turn(h[2])
                e0, e1 = (turn @ np.array(e) + h[:2] for e in model.palm_ends)
                n = turn @ np.array(model.hand_normal)
                along = (e1 - e0) / np.linalg.norm(e1 - e0)
                on_palm = set()
                for c, (sx, sy) in signs.items():
                    r = _turn(o[2]) @ np.array([sx * w / 2, sy * h_ / 2]) + o[:2] - e0
                    if -geometry.PENETRATION_LIMIT <= r @ n <= gap and (
                        -geometry.EXTENT_TOLERANCE
                        <= r @ along
                        <= np.linalg.norm(e1 - e0) + geometry.EXTENT_TOLERANCE
                    ):
                        on_palm.add(f"palm:box.{c}")
                assert {c.name for c in found if c.name.startswith("palm:")} == on_palm
            made += len(found)
    assert surfaces_seen == set(range(len(model.surfaces))) and made > 0


def test_modes_agree_is_the_comparison_over_every_named_contact():
    """modes_agree against its definition: over the union of the names, a missing one ``s``."""
    rng = np.random.default_rng(2)
    names = [f"n{i}" for i in range(6)]
    outcomes = set()
    for _ in range(3000):
        planned, realized = (
            {
                n: str(rng.choice(list("sflr"), p=[0.4, 0.4, 0.1, 0.1]))
                for n in names
                if rng.random() < 0.6
            }
            for _ in range(2)
        )
        union = set(planned) | set(realized)
        expected = all(planned.get(n, "s") == realized.get(n, "s") for n in union)
        assert geometry.modes_agree(planned, realized) is expected
        outcomes.add(expected)
    assert outcomes == {True, False}
    assert geometry.modes_agree({"a": "f", "b": "s"}, {"a": "f", "c": "s"})  # absent = s
    assert not geometry.modes_agree({"a": "f"}, {"a": "f", "c": "l"})
    assert not geometry.modes_agree({"a": "f", "b": "f"}, {"a": "f"})
