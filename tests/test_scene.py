"""Tests for planner_service.core.scene: loading, validation, round trips, contact check."""

from __future__ import annotations

import copy
import json
import math
import pickle
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from planner_service.core.scene import (
    CONTACT_POSITION_TOLERANCE,
    DEFAULT_CHARACTERISTIC_LENGTH,
    DEFAULT_FORCE_MAGNITUDE,
    MAX_CHARACTERISTIC_LENGTH,
    MIN_CHARACTERISTIC_LENGTH,
    Contact,
    Pose,
    Scene,
    SceneError,
    check_contacts_on_object,
    example_names,
    example_path,
    load_scene,
    scene_from_dict,
    scene_to_dict,
)

SCENE_DIR = Path(__file__).resolve().parents[1] / "configs" / "scenes"
EXPECTED_EXAMPLES = [
    "cube-palm",
    "cube-palm-narrow",
    "cube-palm-rough",
    "finger-pivot",
    "finger-slide",
    "step-crawl",
    "tall-box",
]


def cube_dict() -> dict:
    """A fresh, mutable dict of the cube-palm scene."""
    return copy.deepcopy(scene_to_dict(load_scene("cube-palm")))


# ------------------------------------------------------------------ bundled files


def test_example_names_equal_the_bundled_files():
    on_disk = sorted(p.stem for p in SCENE_DIR.glob("*.yaml"))
    assert example_names() == on_disk == EXPECTED_EXAMPLES


@pytest.mark.parametrize("name", EXPECTED_EXAMPLES)
def test_example_loads_by_name_and_by_path(name):
    by_name = load_scene(name)
    assert by_name.name == name
    assert example_path(name).is_file()
    # The installed copy (or the source file itself, in a checkout) of configs/scenes/.
    assert example_path(name).read_bytes() == (SCENE_DIR / f"{name}.yaml").read_bytes()
    assert load_scene(example_path(name)) == by_name
    assert load_scene(str(SCENE_DIR / f"{name}.yaml")) == by_name
    assert by_name.object is not None and by_name.goal is not None


def test_cli_examples_lists_the_bundled_files():
    from typer.testing import CliRunner

    from planner_service.cli import app

    result = CliRunner().invoke(app, ["examples"])
    assert result.exit_code == 0, result.output
    for name in example_names():
        assert name in result.output


def test_cube_palm_values_match_the_paper():
    s = load_scene("cube-palm")
    assert s.hand == Pose(position=(0.0, 0.0435), angle=0.0)
    np.testing.assert_array_equal(s.environment_positions, [[0.02175, 0.0], [-0.02175, 0.0]])
    np.testing.assert_array_equal(s.environment_normals, [[0.0, 1.0], [0.0, 1.0]])
    np.testing.assert_array_equal(s.environment_friction, [0.25, 0.25])
    np.testing.assert_array_equal(s.hand_positions, [[0.02175, 0.0], [-0.02175, 0.0]])
    np.testing.assert_array_equal(s.hand_normals, [[0.0, -1.0], [0.0, -1.0]])
    np.testing.assert_array_equal(s.hand_friction, [1.2, 1.2])
    np.testing.assert_array_equal(s.goal.G_array, [[1, 0, 0.0435, 0, 0, 0], [0, 0, 1, 0, 0, 0]])
    np.testing.assert_array_equal(s.goal.b_array, [-0.1, 0.5])
    assert s.object.size == (0.0435, 0.0435)
    assert (s.characteristic_length, s.force_magnitude) == (0.15, 15.0)


@pytest.mark.parametrize(
    "name, mu_e, finger_x, G, b",
    [
        ("finger-slide", 0.3, 0.0, [[1, 0, 0, 0, 0, 0]], [-0.1]),
        ("finger-pivot", 0.8, 0.0, [[0, 0, 1, 0, 0, 0]], [0.1]),
        ("step-crawl", 0.3, 0.03, [[1, 0, 0, 0, 0, 0]], [-0.1]),
    ],
)
def test_finger_examples_match_the_issue(name, mu_e, finger_x, G, b):
    s = load_scene(name)
    assert s.hand.position == (0.0, 0.1)
    assert s.environment_positions.tolist() == [[0.05, 0.0], [-0.05, 0.0]]
    assert s.environment_friction.tolist() == [mu_e, mu_e]
    assert s.hand_contacts == (Contact(position=(finger_x, 0.0), normal=(0.0, -1.0), friction=1.0),)
    assert s.goal.G_array.tolist() == G and s.goal.b_array.tolist() == b


# ------------------------------------------------------------- values and arrays


def test_normals_are_normalized_by_hand_computation():
    d = cube_dict()
    d["contacts"]["environment"][0]["normal"] = [0, 2]
    d["contacts"]["environment"][1]["normal"] = [3, -4]
    d["contacts"]["hand"][0]["normal"] = [1.5e308, 1.5e308]  # plain hypot overflows to inf
    s = scene_from_dict(d)
    assert s.environment[0].normal == (0.0, 1.0)
    assert s.environment[1].normal == pytest.approx((0.6, -0.8), abs=1e-16)
    assert s.hand_contacts[0].normal == pytest.approx((math.sqrt(0.5),) * 2, abs=2e-16)
    assert all(isinstance(x, float) for x in s.environment[0].normal)


def test_defaults_and_optional_blocks():
    d = cube_dict()
    for key in ("characteristic_length", "force_magnitude", "object", "goal"):
        del d[key]
    s = scene_from_dict(d)
    assert s.characteristic_length == DEFAULT_CHARACTERISTIC_LENGTH == 0.15
    assert s.force_magnitude == DEFAULT_FORCE_MAGNITUDE == 15.0
    assert s.object is None and s.goal is None
    # null means absent, as JSON clients may send it
    d.update(object=None, goal=None, characteristic_length=None, force_magnitude=None)
    assert scene_from_dict(d) == s
    assert "object" not in scene_to_dict(s) and "goal" not in scene_to_dict(s)


def test_scenes_are_hashable_and_compare_by_value():
    a, b = load_scene("cube-palm"), load_scene("cube-palm")
    assert a == b and hash(a) == hash(b) and a is not b
    assert len({a, b, load_scene("finger-slide")}) == 2
    with pytest.raises(AttributeError):
        a.name = "other"  # type: ignore[misc]


def test_array_properties_are_fresh_copies():
    s = load_scene("cube-palm")
    arr = s.environment_positions
    arr[0, 0] = 99.0
    G = s.goal.G_array
    G[0, 0] = 99.0
    assert s.environment_positions[0, 0] == 0.02175
    assert s.goal.G_array[0, 0] == 1.0
    assert s.hand_normals.shape == (2, 2) and s.hand_friction.shape == (2,)
    assert s.goal.G_array.shape == (2, 6) and s.goal.b_array.shape == (2,)


def test_pose_apply_maps_to_world():
    pose = Pose(position=(1.0, 2.0), angle=math.pi / 2)
    np.testing.assert_allclose(pose.apply([1.0, 0.0]), [1.0, 3.0], atol=1e-15)
    np.testing.assert_allclose(pose.apply([[0.0, 1.0]]), [[0.0, 2.0]], atol=1e-15)


# -------------------------------------------------------------------- round trips


@pytest.mark.parametrize("name", EXPECTED_EXAMPLES)
def test_round_trip_bundled(name, tmp_path):
    s = load_scene(name)
    d = scene_to_dict(s)
    assert scene_from_dict(d) == s
    assert scene_from_dict(json.loads(json.dumps(d)), source="request") == s
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    assert load_scene(path) == s


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
positive = st.floats(min_value=1e-9, max_value=1e6)
vec2 = st.lists(finite, min_size=2, max_size=2)
nonzero2 = vec2.filter(lambda v: math.hypot(*v) > 1e-300)
contact = st.fixed_dictionaries(
    {"position": vec2, "normal": nonzero2, "friction": st.floats(min_value=0, max_value=10)}
)
pose = st.fixed_dictionaries({"position": vec2, "angle": finite})


@st.composite
def scene_dicts(draw):
    d = {
        "name": draw(st.text(min_size=1, max_size=8).filter(str.strip)),
        "hand": draw(pose),
        "contacts": {
            "environment": draw(st.lists(contact, min_size=1, max_size=4)),
            "hand": draw(st.lists(contact, min_size=1, max_size=4)),
        },
    }
    if draw(st.booleans()):
        d["characteristic_length"] = draw(
            st.floats(MIN_CHARACTERISTIC_LENGTH, MAX_CHARACTERISTIC_LENGTH)
        )
    if draw(st.booleans()):
        d["object"] = {
            "shape": "box",
            "size": draw(st.lists(positive, min_size=2, max_size=2)),
            "mass": draw(positive),
            "pose": draw(pose),
        }
    if draw(st.booleans()):
        k = draw(st.integers(1, 4))
        d["goal"] = {
            "G": draw(st.lists(st.lists(finite, min_size=6, max_size=6), min_size=k, max_size=k)),
            "b": draw(st.lists(finite, min_size=k, max_size=k)),
        }
    return d


@settings(max_examples=200, deadline=None)
@given(scene_dicts())
def test_round_trip_random(d):
    s = scene_from_dict(d)
    out = scene_to_dict(s)
    assert scene_from_dict(out) == s
    assert scene_from_dict(json.loads(json.dumps(out))) == s
    assert json.loads(json.dumps(out)) == out  # plain JSON types only
    for c in s.environment + s.hand_contacts:
        assert abs(math.hypot(*c.normal) - 1.0) < 1e-15


# ---------------------------------------------------------------------- bad input


def _set(path: str, value):
    """Return a mutation that sets (or with value=DELETE, deletes) a dotted path."""

    def mutate(d):
        keys = re.findall(r"[^.\[\]]+", path)
        target = d
        for key in keys[:-1]:
            target = target[int(key)] if key.isdigit() else target[key]
        last = int(keys[-1]) if keys[-1].isdigit() else keys[-1]
        if value is DELETE:
            del target[last]
        else:
            target[last] = value

    return mutate


DELETE = object()

BAD_CASES = [
    # extra keys, at every level
    ("colour", "red", r"colour: unknown field (allowed: "),
    (
        "hand.anlge",
        0.0,
        r"hand.anlge: unknown field (allowed: angle, position); did you mean 'angle'?",
    ),
    ("contacts.table", [], r"contacts.table: unknown field"),
    ("contacts.environment[1].mu", 0.3, r"contacts.environment[1].mu: unknown field"),
    ("object.color", "red", r"object.color: unknown field"),
    ("object.pose.z", 0.0, r"object.pose.z: unknown field"),
    ("goal.c", [1], r"goal.c: unknown field"),
    # missing required keys
    ("name", DELETE, r"name: missing required field"),
    ("hand", DELETE, r"hand: missing required field"),
    ("hand.angle", DELETE, r"hand.angle: missing required field"),
    ("contacts.hand", DELETE, r"contacts.hand: missing required field"),
    ("contacts.environment[0].friction", DELETE, r"contacts.environment[0].friction: missing"),
    ("object.mass", DELETE, r"object.mass: missing required field"),
    ("goal.b", DELETE, r"goal.b: missing required field"),
    # wrong types
    ("name", "", r"name: must be a non-empty string"),
    ("name", 3, r"name: must be a non-empty string, got 3"),
    ("hand", [0, 0, 0], r"hand: expected an object, got an array"),
    ("contacts", None, r"contacts: expected an object, got null"),
    ("contacts.hand", {"position": [0, 0]}, r"contacts.hand: must be a list of contacts"),
    ("hand.position", [0.0], r"hand.position: must be a 2-vector [x, y], got [0.0]"),
    ("hand.position", "0, 0", r"hand.position: must be a 2-vector [x, y], got '0, 0'"),
    ("object.shape", "sphere", r"object.shape: must be 'box'"),
    # every number finite; bool is not a number
    ("hand.position[0]", float("inf"), r"hand.position[0]: must be a finite number, got inf"),
    (
        "contacts.environment[1].friction",
        float("nan"),
        r"contacts.environment[1].friction: must be a finite number, got nan",
    ),
    ("hand.angle", True, r"hand.angle: must be a finite number, got True"),
    ("object.pose.angle", "0", r"object.pose.angle: must be a finite number, got '0'"),
    ("goal.G[1][2]", "x", r"goal.G[1][2]: must be a finite number, got 'x'"),
    ("goal.b[0]", None, r"goal.b[0]: must be a finite number, got None"),
    ("characteristic_length", float("-inf"), r"characteristic_length: must be a finite number"),
    # positives where physics needs them
    ("object.size[1]", 0.0, r"object.size[1]: must be > 0, got 0.0"),
    ("object.size[0]", -0.1, r"object.size[0]: must be > 0, got -0.1"),
    ("object.mass", 0, r"object.mass: must be > 0, got 0"),
    ("characteristic_length", -0.15, r"characteristic_length: must be >= 0.0001, got -0.15"),
    ("force_magnitude", 0.0, r"force_magnitude: must be > 0, got 0.0"),
    ("contacts.hand[0].friction", -0.1, r"contacts.hand[0].friction: must be >= 0, got -0.1"),
    # normals
    (
        "contacts.hand[1].normal",
        [0, 0],
        r"contacts.hand[1].normal: must be a nonzero 2-vector, got [0, 0]",
    ),
    (
        "contacts.environment[0].normal",
        [0, 1, 0],
        r"contacts.environment[0].normal: must be a 2-vector",
    ),
    # at least one contact per group
    (
        "contacts.environment",
        [],
        r"contacts.environment: needs at least one contact, got an empty list",
    ),
    ("contacts.hand", [], r"contacts.hand: needs at least one contact, got an empty list"),
    # goal shape
    ("goal.G", [], r"goal.G: must be a k x 6 matrix with k >= 1, got an empty list"),
    ("goal.G", [1, 0, 0, 0, 0, 0], r"goal.G[0]: expected an array, got a number"),
    ("goal.G[0]", [1, 0, 0, 0, 0], r"goal.G[0]: expected 6 items, got 5"),
    ("goal.G", "identity", r"goal.G: must be a k x 6 matrix (list of rows), got 'identity'"),
    ("goal.b", [0.5], r"goal.b: must have 2 entries (one per row of G), got 1"),
    ("goal.b", 0.5, r"goal.b: must be a list of numbers (one per row of G), got 0.5"),
]


@pytest.mark.parametrize(
    "path, value, message", BAD_CASES, ids=[c[0] + ":" + c[2][:30] for c in BAD_CASES]
)
def test_bad_input_names_the_field(path, value, message):
    d = cube_dict()
    _set(path, value)(d)
    with pytest.raises(SceneError, match="^" + re.escape("req: " + message)) as info:
        scene_from_dict(d, source="req")
    text = str(info.value)
    assert "\n" not in text
    assert isinstance(info.value, ValueError)
    assert info.value.source == "req"


def test_not_a_mapping():
    for data, got in ([1, 2], "list"), (None, "null"), ("cube", "str"):
        with pytest.raises(
            SceneError, match=re.escape(f"s: (top level): must be a mapping, got {got}")
        ):
            scene_from_dict(data, source="s")


def test_bad_file_is_prefixed_with_its_path(tmp_path):
    d = cube_dict()
    d["contacts"]["hand"][1]["normal"] = [0, 0]
    path = tmp_path / "cube-palm.yaml"
    path.write_text(yaml.safe_dump(d))
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert (
        str(info.value)
        == f"{path}: contacts.hand[1].normal: must be a nonzero 2-vector, got [0, 0]"
    )


def test_yaml_syntax_error_names_the_line(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("name: broken\nhand: {position: [0, 0], angle: 0\ncontacts: x\n")
    with pytest.raises(
        SceneError, match=re.escape(f"{path}: line ") + r"\d+, column \d+: invalid YAML: "
    ):
        load_scene(path)


@pytest.mark.parametrize(
    "text, got", [("", "an empty document"), ("- 1\n- 2\n", "list"), ("42\n", "int")]
)
def test_file_that_is_not_a_mapping(tmp_path, text, got):
    path = tmp_path / "s.yaml"
    path.write_text(text)
    with pytest.raises(
        SceneError,
        match=re.escape(f"{path}: (top level): must be a mapping of scene fields, got {got}"),
    ):
        load_scene(path)


def test_duplicate_yaml_key_is_rejected(tmp_path):
    path = tmp_path / "dup.yaml"
    path.write_text(example_path("cube-palm").read_text() + "name: again\n")
    with pytest.raises(SceneError, match=re.escape(f"{path}: line ") + r".*duplicate key 'name'"):
        load_scene(path)


def test_exponent_without_dot_is_a_number(tmp_path):
    d = cube_dict()
    text = yaml.safe_dump(d).replace("friction: 0.25", "friction: 25e-2")
    assert "25e-2" in text
    path = tmp_path / "exp.yaml"
    path.write_text(text)
    assert load_scene(path).environment_friction.tolist() == [0.25, 0.25]


def test_unknown_example_lists_the_known_ones():
    with pytest.raises(SceneError) as info:
        load_scene("cube-plam")
    text = str(info.value)
    assert text.startswith("cube-plam: example: unknown example name")
    assert text.endswith("known examples: " + ", ".join(EXPECTED_EXAMPLES))
    with pytest.raises(SceneError, match="^nope: example: .*cube-palm"):
        example_path("nope")


def test_missing_file(tmp_path):
    path = tmp_path / "missing.yaml"
    with pytest.raises(SceneError, match=re.escape(f"{path}: file: cannot read")):
        load_scene(path)


def test_scene_error_pickles_and_is_one_line():
    err = SceneError("a\nb", "x", "multi\nline")
    assert str(err) == "a b: x: multi line"
    back = pickle.loads(pickle.dumps(err))
    assert str(back) == str(err) and back.path == "x"


# ------------------------------------------------------------------ contact check


@pytest.mark.parametrize("name", EXPECTED_EXAMPLES)
def test_bundled_contacts_lie_on_the_object(name):
    check_contacts_on_object(load_scene(name))


def test_shifted_environment_contact_fails():
    d = cube_dict()
    d["contacts"]["environment"][0]["position"] = [0.03, 0.0]
    with pytest.raises(
        SceneError,
        match=r"^cube-palm: contacts\.environment\[0\]: position .* not on the object's boundary",
    ):
        check_contacts_on_object(scene_from_dict(d))


def test_shift_beyond_tolerance_fails_and_within_passes():
    d = cube_dict()
    d["contacts"]["hand"][1]["position"] = [-0.01, 0.5 * CONTACT_POSITION_TOLERANCE]
    check_contacts_on_object(scene_from_dict(d))
    d["contacts"]["hand"][1]["position"] = [-0.01, 2 * CONTACT_POSITION_TOLERANCE]
    with pytest.raises(
        SceneError, match=r"^cube-palm: contacts\.hand\[1\]: position .*from \(-0\.01, 2e-06\) in H"
    ):
        check_contacts_on_object(scene_from_dict(d))


def test_face_normal_must_be_inward():
    d = cube_dict()
    d["contacts"]["hand"][0]["position"] = [0.0, 0.0]  # middle of the top face
    check_contacts_on_object(scene_from_dict(d))
    d["contacts"]["hand"][0]["normal"] = [0.1, -1.0]
    with pytest.raises(
        SceneError,
        match=r"^cube-palm: contacts\.hand\[0\]: normal .* not the inward normal \(0, -1\) of the object's \+y face",
    ):
        check_contacts_on_object(scene_from_dict(d))


def test_corner_normal_may_lie_between_the_faces():
    d = cube_dict()
    d["contacts"]["environment"][0]["normal"] = [
        -0.6,
        0.8,
    ]  # right-bottom corner: between (0,1) and (-1,0)
    d["contacts"]["environment"][1]["normal"] = [
        1.0,
        0.0,
    ]  # left-bottom corner, the -x face's normal
    check_contacts_on_object(scene_from_dict(d))
    d["contacts"]["environment"][0]["normal"] = [0.6, 0.8]  # points out of the corner
    with pytest.raises(
        SceneError, match=r"^cube-palm: contacts\.environment\[0\]: normal .* corner .* not between"
    ):
        check_contacts_on_object(scene_from_dict(d))


def test_tilted_box_on_its_corner():
    theta, h = 0.3, 0.05
    centre = (0.0, h * (math.sin(theta) + math.cos(theta)))
    corner = Pose(position=centre, angle=theta).apply([-h, -h])
    d = cube_dict()
    d["object"] = {
        "shape": "box",
        "size": [2 * h, 2 * h],
        "mass": 0.1,
        "pose": {"position": list(centre), "angle": theta},
    }
    d["contacts"]["environment"] = [
        {"position": corner.tolist(), "normal": [0, 1], "friction": 0.3}
    ]
    top_mid = Pose(position=centre, angle=theta).apply([0.0, h])
    d["hand"] = {"position": top_mid.tolist(), "angle": theta}
    d["contacts"]["hand"] = [{"position": [0, 0], "normal": [0, -1], "friction": 1.0}]
    check_contacts_on_object(scene_from_dict(d))


def test_contact_check_needs_an_object():
    d = cube_dict()
    del d["object"]
    with pytest.raises(SceneError, match=r"^cube-palm: object: missing"):
        check_contacts_on_object(scene_from_dict(d))


def test_contact_check_rejects_bad_tolerance():
    with pytest.raises(ValueError, match="tolerance"):
        check_contacts_on_object(load_scene("cube-palm"), tolerance=-1.0)


def _moved(scene: Scene, angle: float, shift: tuple[float, float]) -> Scene:
    """The whole scene under a rigid motion of W (hand contacts stay in H)."""
    motion = Pose(position=shift, angle=angle)
    d = scene_to_dict(scene)
    for c in d["contacts"]["environment"]:
        c["position"] = motion.apply(c["position"]).tolist()
        c["normal"] = (motion.rotation @ c["normal"]).tolist()
    for body in (d["hand"], d["object"]["pose"]):
        body["position"] = motion.apply(body["position"]).tolist()
        body["angle"] += angle
    return scene_from_dict(d)


@settings(max_examples=100, deadline=None)
@given(
    name=st.sampled_from(EXPECTED_EXAMPLES),
    angle=st.floats(-math.pi, math.pi),
    shift=st.tuples(st.floats(-1, 1), st.floats(-1, 1)),
)
def test_contact_check_is_invariant_under_rigid_motion(name, angle, shift):
    check_contacts_on_object(_moved(load_scene(name), angle, shift))


def test_hand_rotation_is_used_to_map_hand_contacts():
    s = load_scene("cube-palm")
    d = scene_to_dict(s)
    d["hand"]["angle"] = 0.2  # hand turned but its contacts not re-expressed
    with pytest.raises(SceneError, match=r"^cube-palm: contacts\.hand\[0\]"):
        check_contacts_on_object(scene_from_dict(d))


def test_numpy_values_are_accepted_as_numbers():
    # scenes built in Python (sgenv's scene of the moment, the symmetry tests) carry
    # numpy arrays and numpy scalars; they mean the same numbers as plain lists
    plain = scene_to_dict(load_scene("cube-palm"))
    mixed = scene_to_dict(load_scene("cube-palm"))
    mixed["hand"]["position"] = [np.float64(x) for x in plain["hand"]["position"]]
    mixed["hand"]["angle"] = np.float32(plain["hand"]["angle"])
    mixed["contacts"]["environment"][0]["normal"] = np.array(
        plain["contacts"]["environment"][0]["normal"]
    )
    mixed["contacts"]["hand"][1]["friction"] = np.float64(plain["contacts"]["hand"][1]["friction"])
    assert scene_from_dict(mixed) == scene_from_dict(plain)
    mixed["hand"]["angle"] = np.float64("nan")
    with pytest.raises(SceneError, match="hand.angle"):
        scene_from_dict(mixed)
