"""Scene files: loading, validation and the scene dataclasses.

A scene describes one planar shared-grasping system (docs/method.md §1): the pose
of the hand frame H in the world frame W, the environment contacts (in W), the
hand contacts (in H), optionally the box object and the goal ``G V = b``.

Scenes come from YAML files (bundled examples resolve by name) or from plain
dicts, e.g. JSON sent to the planner service. Every problem is reported as a
:class:`SceneError` with one line ``"<source>: <field.path>: <problem>"``::

    cube-palm.yaml: contacts.hand[1].normal: must be a nonzero 2-vector, got [0, 0]

The dataclasses hold tuples of floats, so scenes are immutable, hashable and
compare by value. Construct them through :func:`scene_from_dict` or
:func:`load_scene`; direct construction is not validated.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from planner_service.core.errors import (
    ABSENT,
    FLOAT_MAX,
    SceneError,
    YamlFileError,
    field_problem,
    join_field,
    show,
    value_at,
)
from planner_service.core.planar import rotation
from planner_service.core.yaml_files import parse_yaml

__all__ = [
    "CONTACT_NORMAL_TOLERANCE",
    "CONTACT_POSITION_TOLERANCE",
    "DEFAULT_CHARACTERISTIC_LENGTH",
    "DEFAULT_FORCE_MAGNITUDE",
    "MAX_CHARACTERISTIC_LENGTH",
    "MAX_CONTACTS",
    "MAX_CONTACTS_PER_GROUP",
    "MAX_FORCE_MAGNITUDE",
    "MAX_GOAL_ROWS",
    "MIN_CHARACTERISTIC_LENGTH",
    "BoxObject",
    "Contact",
    "Goal",
    "Pose",
    "Scene",
    "SceneDoc",
    "SceneError",
    "check_contacts_on_object",
    "example_names",
    "example_path",
    "load_scene",
    "scene_from_dict",
    "scene_from_doc",
    "scene_to_dict",
]

DEFAULT_CHARACTERISTIC_LENGTH = 0.15  # m, L of docs/method.md §4
DEFAULT_FORCE_MAGNITUDE = 15.0  # N, K_F of docs/method.md §7

# L scales torques to forces (tau / L) and angular to linear speeds (L omega). Below
# 0.1 mm or above 100 m the scaled rows differ from the unscaled ones by more than six
# orders of magnitude for any object of the bundled mm-to-dm size, and the cones and
# margins lose their meaning (5e-324 made the LP solver fail: an "internal" error).
MIN_CHARACTERISTIC_LENGTH = 1e-4  # m
MAX_CHARACTERISTIC_LENGTH = 1e2  # m
# K_F is the magnitude of the commanded force (N): a robot hand pushes with at most a
# few hundred newtons; 1e4 N leaves two orders of magnitude of room and keeps eta
# (K_F times unit rows) far from any overflow.
MAX_FORCE_MAGNITUDE = 1e4  # N

# Contacts per group (environment, hand) and in total. The mode enumeration visits
# every subset of a group's contacts (2**k, with a (2**k * (8k + 2), k) work array) and
# Algorithm 1 stamps every mode of the product of the groups. Measured on this machine
# (2 cores, compiled kernels warm), scenes with every contact on its own line: 8 + 4
# contacts plan in ~15 ms with ~0.2 MB traced, 8 + 8 in ~20 ms (195 modes); 24
# contacts in one group ran out of memory and 63 overflowed the 64-bit subset masks.
# The bounds keep the worst case two orders of magnitude below a 1 s budget. Checked
# by the declaration, before the planner allocates anything (core.modes guards its
# kernels with the same per-group limit).
MAX_CONTACTS_PER_GROUP = 8
MAX_CONTACTS = 12
MAX_GOAL_ROWS = 6  # G is k x 6: at most 6 independent rows on V = [v_O; v_H]
TWIST_DIM = 6

# A contact lies on a face when it is within this distance (m) of it. Scene files
# are written by hand with about six decimals (rounding moves a point by at most
# 5e-7 m) and the hand pose transform adds ~1e-17 m of round-off; a real
# misplacement on a mm-to-dm object is orders of magnitude larger.
CONTACT_POSITION_TOLERANCE = 1e-6

# A contact normal matches a face's inward normal within this angle (rad). Six
# written decimals of cos/sin change the direction by < 1e-6 rad; the smallest
# friction cone of interest (mu = 0.01) is 1e-2 rad wide, so 1e-5 rad never hides
# a wrong normal.
CONTACT_NORMAL_TOLERANCE = 1e-5

# Normals within this distance of unit length are kept bit-for-bit instead of
# being divided by their norm again: normalization must be idempotent so that
# scene_from_dict(scene_to_dict(s)) == s (re-dividing can change the last bit).
_UNIT_NORM_TOLERANCE = 1e-15

_ROOT = "(top level)"
_EXAMPLES_PACKAGE = "planner_service.scenes"
_SCENE_SUFFIXES = (".yaml", ".yml")


# --------------------------------------------------------------------------- data


@dataclass(frozen=True)
class Pose:
    """Planar pose: ``position`` (m) and ``angle`` (rad, counter-clockwise).

    As the pose of a frame B in W it maps B coordinates to W:
    ``p_W = position + rotation @ p_B``.
    """

    position: tuple[float, float]
    angle: float

    @property
    def rotation(self) -> np.ndarray:
        """The 2x2 rotation matrix of ``angle`` (a fresh array)."""
        return rotation(self.angle)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points of shape ``(n, 2)`` (or ``(2,)``) from this frame to W."""
        return np.asarray(points, dtype=float) @ self.rotation.T + np.asarray(self.position)


@dataclass(frozen=True)
class Contact:
    """A point contact: ``normal`` is a unit vector into the object, ``friction`` >= 0.

    ``name`` (optional) is a stable label of the touching features, e.g.
    ``table:box.c0`` in a simulator's scene of the moment (sgenv.geometry); the
    method does not use it.
    """

    position: tuple[float, float]
    normal: tuple[float, float]
    friction: float
    name: str | None = None


@dataclass(frozen=True)
class BoxObject:
    """A box of ``size`` (width, height) in m and ``mass`` in kg; ``pose`` of its centre in W."""

    size: tuple[float, float]
    mass: float
    pose: Pose
    shape: str = "box"


@dataclass(frozen=True)
class Goal:
    """Goal ``G V = b`` with ``G`` k x 6 and ``V = [v_O; v_H]`` in H (docs/method.md §1)."""

    G: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]

    @property
    def G_array(self) -> np.ndarray:
        """``G`` as a fresh ``(k, 6)`` float array."""
        return np.array(self.G, dtype=float).reshape(len(self.G), 6)

    @property
    def b_array(self) -> np.ndarray:
        """``b`` as a fresh ``(k,)`` float array."""
        return np.array(self.b, dtype=float)


def _positions(contacts: tuple[Contact, ...]) -> np.ndarray:
    return np.array([c.position for c in contacts], dtype=float).reshape(-1, 2)


def _normals(contacts: tuple[Contact, ...]) -> np.ndarray:
    return np.array([c.normal for c in contacts], dtype=float).reshape(-1, 2)


def _frictions(contacts: tuple[Contact, ...]) -> np.ndarray:
    return np.array([c.friction for c in contacts], dtype=float)


@dataclass(frozen=True)
class Scene:
    """A planar shared-grasping system.

    Attributes
    ----------
    name : str
    hand : Pose
        Pose of the hand frame H in W.
    environment : tuple of Contact
        Environment contacts in W (at least one).
    hand_contacts : tuple of Contact
        Hand contacts in H (at least one).
    goal : Goal or None
    object : BoxObject or None
    characteristic_length : float
        L in m (docs/method.md §4).
    force_magnitude : float
        K_F in N (docs/method.md §7).
    """

    name: str
    hand: Pose
    environment: tuple[Contact, ...]
    hand_contacts: tuple[Contact, ...]
    goal: Goal | None
    object: BoxObject | None
    characteristic_length: float = DEFAULT_CHARACTERISTIC_LENGTH
    force_magnitude: float = DEFAULT_FORCE_MAGNITUDE

    @property
    def environment_positions(self) -> np.ndarray:
        """Environment contact positions in W, ``(n_e, 2)``."""
        return _positions(self.environment)

    @property
    def environment_normals(self) -> np.ndarray:
        """Environment contact unit normals in W, ``(n_e, 2)``."""
        return _normals(self.environment)

    @property
    def environment_friction(self) -> np.ndarray:
        """Environment friction coefficients, ``(n_e,)``."""
        return _frictions(self.environment)

    @property
    def hand_positions(self) -> np.ndarray:
        """Hand contact positions in H, ``(n_h, 2)``."""
        return _positions(self.hand_contacts)

    @property
    def hand_normals(self) -> np.ndarray:
        """Hand contact unit normals in H, ``(n_h, 2)``."""
        return _normals(self.hand_contacts)

    @property
    def hand_friction(self) -> np.ndarray:
        """Hand friction coefficients, ``(n_h,)``."""
        return _frictions(self.hand_contacts)


# -------------------------------------------------------------- the declaration
# The scene format, declared once: scene files (YAML) and the ``scene`` field of the
# planner's requests are both checked against SceneDoc (msgspec), then converted into
# the Scene dataclasses by _scene_of. Values arrive as plain data (dicts, lists).


def _non_empty_text(value: Any) -> str:
    return f"must be a non-empty string, got {show(value)}"


Finite = Annotated[float, msgspec.Meta(ge=-FLOAT_MAX, le=FLOAT_MAX)]  # NaN fails both bounds
Positive = Annotated[float, msgspec.Meta(gt=0.0, le=FLOAT_MAX)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0, le=FLOAT_MAX)]
Vec2 = Annotated[
    list[Finite], msgspec.Meta(min_length=2, max_length=2, extra={"what": "a 2-vector [x, y]"})
]
Name = Annotated[
    str,
    msgspec.Meta(
        min_length=1,
        pattern=r"\S",
        extra={"what": "a non-empty string", "explain": _non_empty_text},
    ),
]
CharacteristicLength = Annotated[
    float,
    msgspec.Meta(
        ge=MIN_CHARACTERISTIC_LENGTH,
        le=MAX_CHARACTERISTIC_LENGTH,
        description="m, L (docs/method.md §4)",
    ),
]
ForceMagnitude = Annotated[
    float, msgspec.Meta(gt=0.0, le=MAX_FORCE_MAGNITUDE, description="N, K_F (docs/method.md §7)")
]


class Doc(
    msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True, omit_defaults=True
):
    """Base of the declared file/wire forms: unknown keys rejected, immutable."""


class PoseDoc(Doc, frozen=True):
    """Planar pose: position (m) and angle (rad)."""

    position: Annotated[Vec2, msgspec.Meta(description="m, (x, y)")]
    angle: Annotated[Finite, msgspec.Meta(description="rad")]


class ContactDoc(Doc, frozen=True):
    """A point contact."""

    position: Annotated[Vec2, msgspec.Meta(description="m")]
    normal: Annotated[Vec2, msgspec.Meta(description="unit vector into the object")]
    friction: Annotated[NonNegative, msgspec.Meta(description="friction coefficient mu")]
    name: Annotated[
        Name | None,
        msgspec.Meta(
            description="optional stable label of the contact, e.g. table:box.c0; unique in the scene"
        ),
    ] = None


def _contact_list(where: str) -> Any:
    return Annotated[
        list[ContactDoc],
        msgspec.Meta(
            min_length=1,
            max_length=MAX_CONTACTS_PER_GROUP,
            description=where,
            extra={
                "what": "a list of contacts",
                "too_few": "needs at least one contact, got an empty list",
                "too_many": "has {got} contacts; at most {limit} per group are supported "
                "(MAX_CONTACTS_PER_GROUP)",
            },
        ),
    ]


class ContactsDoc(Doc, frozen=True):
    """The contacts, per group."""

    environment: _contact_list("in W")  # type: ignore[valid-type]
    hand: _contact_list("in H")  # type: ignore[valid-type]

    def __post_init__(self) -> None:
        total = len(self.environment) + len(self.hand)
        if total > MAX_CONTACTS:
            raise ValueError(
                f"{len(self.environment)} environment + {len(self.hand)} hand = {total} "
                f"contacts; at most {MAX_CONTACTS} in total are supported (MAX_CONTACTS)"
            )
        seen: dict[str, str] = {}
        for group, docs in (("environment", self.environment), ("hand", self.hand)):
            for i, c in enumerate(docs):
                if c.name is not None:
                    if c.name in seen:
                        raise ValueError(
                            f"{group}[{i}].name: {c.name!r} is already the name of {seen[c.name]}"
                        )
                    seen[c.name] = f"{group}[{i}]"


class BoxDoc(Doc, frozen=True):
    """The box object."""

    shape: Literal["box"]
    size: Annotated[
        list[Positive],
        msgspec.Meta(
            min_length=2,
            max_length=2,
            description="m, (width, height)",
            extra={"what": "a 2-vector [width, height]"},
        ),
    ]
    mass: Annotated[Positive, msgspec.Meta(description="kg")]
    pose: Annotated[PoseDoc, msgspec.Meta(description="pose of the box centre in W")]


class GoalDoc(Doc, frozen=True):
    """Goal G V = b."""

    G: Annotated[
        list[Annotated[list[Finite], msgspec.Meta(min_length=TWIST_DIM, max_length=TWIST_DIM)]],
        msgspec.Meta(
            min_length=1,
            max_length=MAX_GOAL_ROWS,
            description="k x 6 goal matrix, G V = b, V = [v_O; v_H] in H",
            extra={
                "what": "a k x 6 matrix (list of rows)",
                "too_few": "must be a k x 6 matrix with k >= 1, got an empty list",
                "too_many": "has {got} rows; at most {limit} (MAX_GOAL_ROWS)",
            },
        ),
    ]
    b: Annotated[
        list[Finite],
        msgspec.Meta(
            min_length=1,
            max_length=MAX_GOAL_ROWS,
            description="k",
            extra={"what": "a list of numbers (one per row of G)"},
        ),
    ]

    def __post_init__(self) -> None:
        if len(self.b) != len(self.G):
            raise ValueError(
                f"b: must have {len(self.G)} entries (one per row of G), got {len(self.b)}"
            )


class SceneDoc(Doc, kw_only=True, frozen=True):
    """A scene as in a scene file (planner_service.core.scene.scene_to_dict)."""

    name: Name
    characteristic_length: CharacteristicLength | None = None
    force_magnitude: ForceMagnitude | None = None
    hand: Annotated[PoseDoc, msgspec.Meta(description="pose of H in W")]
    object: BoxDoc | None = None
    contacts: ContactsDoc
    goal: GoalDoc | None = None


def _plain(value: Any) -> Any:
    """Numpy arrays and tuples as lists, numpy scalars as Python numbers, mappings as
    dicts (inputs built in Python)."""
    if isinstance(value, (np.ndarray, np.generic)):
        return value.tolist()
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _kind(value: Any) -> str:
    return "null" if value is None else type(value).__name__


def _fail(source: str, exc: Exception, data: Any) -> SceneError:
    path, problem = field_problem(exc, SceneDoc, data)
    return SceneError(source, join_field(*path) or _ROOT, problem)


def scene_doc(data: Any, *, source: str = "scene") -> SceneDoc:
    """Check plain scene data against the declaration; return the :class:`SceneDoc`.

    Raises
    ------
    SceneError
        ``"<source>: <field.path>: <problem>"`` for the first problem found.
    """
    if isinstance(data, SceneDoc):
        return data
    if not isinstance(data, Mapping):
        raise SceneError(source, _ROOT, f"must be a mapping, got {_kind(data)}")
    try:
        return msgspec.convert(data, SceneDoc)
    except (msgspec.ValidationError, ValueError, TypeError) as first:
        exc: Exception = first
        # numpy arrays and scalars, tuples: accepted as lists and Python numbers (a
        # numpy scalar compares equal to its float, so convert rather than compare)
        plain = _plain(data)
        try:
            return msgspec.convert(plain, SceneDoc)
        except (msgspec.ValidationError, ValueError, TypeError) as again:
            exc = again
        raise _fail(source, exc, plain) from None


def _unit_normal(v: list[float], path: str, source: str, data: Any) -> tuple[float, float]:
    nx, ny = v
    if abs(math.hypot(nx, ny) - 1.0) <= _UNIT_NORM_TOLERANCE:
        return (nx, ny)
    scale = max(abs(nx), abs(ny))  # pre-scaling keeps hypot from overflowing
    if scale == 0.0:
        raw = value_at(data, [p for p in _split(path)])
        raise SceneError(
            source, path, f"must be a nonzero 2-vector, got {show(v if raw is ABSENT else raw)}"
        )
    nx, ny = nx / scale, ny / scale
    norm = math.hypot(nx, ny)
    return (nx / norm, ny / norm)


def _split(path: str) -> list[str | int]:
    out: list[str | int] = []
    for part in path.replace("]", "").split("."):
        name, *idx = part.split("[")
        out.append(name)
        out.extend(int(i) for i in idx)
    return out


def _pose(d: PoseDoc) -> Pose:
    return Pose(position=(d.position[0], d.position[1]), angle=d.angle)


def _contacts(docs: list[ContactDoc], group: str, source: str, data: Any) -> tuple[Contact, ...]:
    return tuple(
        Contact(
            position=(c.position[0], c.position[1]),
            normal=_unit_normal(c.normal, f"contacts.{group}[{i}].normal", source, data),
            friction=c.friction,
            name=c.name,
        )
        for i, c in enumerate(docs)
    )


def _scene_of(doc: SceneDoc, source: str, data: Any = ABSENT) -> Scene:
    """The :class:`Scene` of a checked :class:`SceneDoc` (normals normalized)."""
    try:
        doc.name.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise SceneError(
            source, "name", f"not valid Unicode text (lone surrogate at character {exc.start})"
        ) from None
    box = None
    if doc.object is not None:
        o = doc.object
        box = BoxObject(size=(o.size[0], o.size[1]), mass=o.mass, pose=_pose(o.pose))
    goal = None
    if doc.goal is not None:
        goal = Goal(G=tuple(tuple(row) for row in doc.goal.G), b=tuple(doc.goal.b))
    return Scene(
        name=doc.name,
        hand=_pose(doc.hand),
        environment=_contacts(doc.contacts.environment, "environment", source, data),
        hand_contacts=_contacts(doc.contacts.hand, "hand", source, data),
        goal=goal,
        object=box,
        characteristic_length=(
            DEFAULT_CHARACTERISTIC_LENGTH
            if doc.characteristic_length is None
            else doc.characteristic_length
        ),
        force_magnitude=(
            DEFAULT_FORCE_MAGNITUDE if doc.force_magnitude is None else doc.force_magnitude
        ),
    )


def scene_from_doc(doc: SceneDoc, data: Any = ABSENT, *, source: str = "scene") -> Scene:
    """The :class:`Scene` of a :class:`SceneDoc` already checked (what
    :func:`scene_from_dict` builds after :func:`scene_doc`), e.g. the scene of a
    request whose document was checked while it was decoded; ``data``, the plain data
    it was checked from, locates a problem found only now (a zero normal).

    Raises
    ------
    SceneError
        ``"<source>: <field.path>: <problem>"``.
    """
    return _scene_of(doc, source, data)


def scene_from_dict(data: Any, *, source: str = "scene") -> Scene:
    """Validate a scene given as plain data (parsed YAML or JSON).

    Parameters
    ----------
    data : mapping
        Keys as in the scene file format (:class:`SceneDoc`); extra keys are rejected
        at every level, optional keys (``characteristic_length``, ``force_magnitude``,
        ``object``, ``goal``) may be absent or null. Sequences may be lists or tuples.
    source : str, optional
        Prefix of error messages, e.g. a file name or ``"request.scene"``.

    Returns
    -------
    Scene
        With unit normals (normalized here) and float tuples.

    Raises
    ------
    SceneError
        ``"<source>: <field.path>: <problem>"`` for the first problem found.
    """
    return _scene_of(scene_doc(data, source=source), source, data)


def _contact_to_dict(contact: Contact) -> dict[str, Any]:
    out: dict[str, Any] = {
        "position": list(contact.position),
        "normal": list(contact.normal),
        "friction": contact.friction,
    }
    if contact.name is not None:
        out["name"] = contact.name
    return out


def _pose_to_dict(pose: Pose) -> dict[str, Any]:
    return {"position": list(pose.position), "angle": pose.angle}


def scene_to_dict(scene: Scene) -> dict[str, Any]:
    """Plain, JSON/YAML-ready dict of ``scene``; the inverse of :func:`scene_from_dict`.

    ``object`` and ``goal`` are left out when they are None.
    """
    data: dict[str, Any] = {
        "name": scene.name,
        "characteristic_length": scene.characteristic_length,
        "force_magnitude": scene.force_magnitude,
        "hand": _pose_to_dict(scene.hand),
    }
    if scene.object is not None:
        data["object"] = {
            "shape": scene.object.shape,
            "size": list(scene.object.size),
            "mass": scene.object.mass,
            "pose": _pose_to_dict(scene.object.pose),
        }
    data["contacts"] = {
        "environment": [_contact_to_dict(c) for c in scene.environment],
        "hand": [_contact_to_dict(c) for c in scene.hand_contacts],
    }
    if scene.goal is not None:
        data["goal"] = {"G": [list(row) for row in scene.goal.G], "b": list(scene.goal.b)}
    return data


# -------------------------------------------------------------------- YAML files


def _parse_yaml(text: str, source: str) -> Any:
    try:
        return parse_yaml(text, source)
    except YamlFileError as exc:
        raise SceneError(source, exc.where, exc.problem) from None


def _scene_from_text(text: str, source: str) -> Scene:
    data = _parse_yaml(text, source)
    if not isinstance(data, Mapping):
        what = "an empty document" if data is None else _kind(data)
        raise SceneError(source, _ROOT, f"must be a mapping of scene fields, got {what}")
    return scene_from_dict(data, source=source)


def example_names() -> list[str]:
    """Names of the bundled example scenes, sorted (file names without ``.yaml``)."""
    folder = files(_EXAMPLES_PACKAGE)
    return sorted(
        entry.name[: -len(".yaml")]
        for entry in folder.iterdir()
        if entry.name.endswith(".yaml") and entry.is_file()
    )


def _unknown_example(name: str) -> SceneError:
    known = ", ".join(example_names())
    return SceneError(
        name, "example", f"unknown example name (and not a scene file); known examples: {known}"
    )


def example_path(name: str) -> Path:
    """File path of the bundled example ``name``.

    Raises
    ------
    SceneError
        If there is no such example; the message lists the known ones.
    """
    if name not in example_names():
        raise _unknown_example(name)
    # setuptools installs (regular and editable) are plain directories, so the
    # resource is a real file; os.fspath fails loudly for zipped installs.
    return Path(os.fspath(files(_EXAMPLES_PACKAGE) / f"{name}.yaml"))  # type: ignore[call-overload]


def load_scene(path_or_name: str | os.PathLike[str]) -> Scene:
    """Load and validate a scene from a YAML file or a bundled example name.

    A :class:`os.PathLike`, or a string containing a path separator or ending in
    ``.yaml``/``.yml``, is a file path. Another string is an example name
    (:func:`example_names`); failing that, an existing file of that name.

    Raises
    ------
    SceneError
        Unreadable file, YAML syntax error, a document that is not a mapping,
        an unknown example name, or any validation problem. Errors in a file
        are prefixed with the path as given (bundled examples: the file name).
    """
    if not isinstance(path_or_name, (str, os.PathLike)):
        raise SceneError(
            show(path_or_name), "path_or_name", "must be a file path or an example name"
        )
    text_arg = os.fspath(path_or_name)
    is_path = (
        isinstance(path_or_name, os.PathLike)
        or os.sep in text_arg
        or (os.altsep is not None and os.altsep in text_arg)
        or text_arg.lower().endswith(_SCENE_SUFFIXES)
    )
    if not is_path and text_arg in example_names():
        resource = files(_EXAMPLES_PACKAGE) / f"{text_arg}.yaml"
        return _scene_from_text(resource.read_text(encoding="utf-8"), f"{text_arg}.yaml")
    path = Path(text_arg)
    if not is_path and not path.is_file():
        raise _unknown_example(text_arg)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise SceneError(text_arg, "file", f"cannot read: {reason}") from None
    return _scene_from_text(text, text_arg)


# ----------------------------------------------------------------- contact check

# Object-frame faces of a box: (label, axis, side); the inward normal is -side * e_axis.
_FACES = (("+x", 0, 1.0), ("-x", 0, -1.0), ("+y", 1, 1.0), ("-y", 1, -1.0))


def _fmt(v: np.ndarray | tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{float(x):.6g}" for x in v) + ")"


def check_contacts_on_object(
    scene: Scene,
    tolerance: float = CONTACT_POSITION_TOLERANCE,
    *,
    angle_tolerance: float = CONTACT_NORMAL_TOLERANCE,
) -> None:
    """Check that every contact lies on the box with the box's inward normal.

    Environment contacts are given in W; hand contacts in H and are mapped to W
    with ``scene.hand``. A contact is on a face when it is within ``tolerance``
    of it. On a face's interior the normal must be that face's inward normal
    (within ``angle_tolerance``). At a corner (on two faces) the normal may be
    any direction between the two faces' inward normals, inclusive: a box corner
    pressed against a flat surface gets that surface's normal, which can point
    anywhere inside the corner (e.g. a tilted box standing on a table).

    Parameters
    ----------
    scene : Scene
    tolerance : float, optional
        Distance tolerance in m (see ``CONTACT_POSITION_TOLERANCE``).
    angle_tolerance : float, optional
        Normal direction tolerance in rad (see ``CONTACT_NORMAL_TOLERANCE``).

    Raises
    ------
    SceneError
        Prefixed with the scene name, naming the contact, e.g.
        ``"cube-palm: contacts.environment[0]: position ... is not on the object ..."``,
        or naming ``object`` when the scene has none.
    ValueError
        If a tolerance is negative or not finite.
    """
    for label, tol in (("tolerance", tolerance), ("angle_tolerance", angle_tolerance)):
        if not (math.isfinite(tol) and tol >= 0.0):
            raise ValueError(f"{label} must be finite and >= 0, got {tol!r}")
    box = scene.object
    if box is None:
        raise SceneError(scene.name, "object", "missing: the contact check needs the box object")
    half = np.asarray(box.size, dtype=float) / 2.0
    rot_o, p_o = box.pose.rotation, np.asarray(box.pose.position, dtype=float)
    groups = (
        ("contacts.environment", scene.environment, None),
        ("contacts.hand", scene.hand_contacts, scene.hand),
    )
    for group, contacts, frame in groups:
        for i, contact in enumerate(contacts):
            path = f"{group}[{i}]"
            p_w = np.asarray(contact.position, dtype=float)
            n_w = np.asarray(contact.normal, dtype=float)
            if frame is not None:
                p_w, n_w = frame.apply(p_w), frame.rotation @ n_w
            q = rot_o.T @ (p_w - p_o)  # object frame
            n = rot_o.T @ n_w
            n = n / np.linalg.norm(n)
            faces = [
                (label, axis, side)
                for label, axis, side in _FACES
                if abs(q[axis] - side * half[axis]) <= tolerance
                and abs(q[1 - axis]) <= half[1 - axis] + tolerance
            ]
            where = f"{_fmt(p_w)} in W" + (
                f" (from {_fmt(contact.position)} in H)" if frame else ""
            )
            if not faces:
                outside = np.maximum(np.abs(q) - half, 0.0)
                dist = np.linalg.norm(outside) if outside.any() else float(np.min(half - np.abs(q)))
                raise SceneError(
                    scene.name,
                    path,
                    f"position {where} is not on the object's boundary: {dist:.3g} m away "
                    f"(tolerance {tolerance:g} m)",
                )
            inward = [np.eye(2)[axis] * -side for _, axis, side in faces]
            if len(faces) == 1:
                a = inward[0]
                angle = math.atan2(abs(a[0] * n[1] - a[1] * n[0]), float(a @ n))
                if angle > angle_tolerance:
                    raise SceneError(
                        scene.name,
                        path,
                        f"normal {_fmt(n_w)} in W at {where} is not the inward normal "
                        f"{_fmt(rot_o @ a)} of the object's {faces[0][0]} face (object frame): "
                        f"off by {angle:.3g} rad (tolerance {angle_tolerance:g} rad)",
                    )
            elif min(float(a @ n) for a in inward) < -math.sin(angle_tolerance):
                labels = " and ".join(label for label, _, _ in faces)
                normals = " and ".join(_fmt(rot_o @ a) for a in inward)
                raise SceneError(
                    scene.name,
                    path,
                    f"normal {_fmt(n_w)} in W at corner {where} (faces {labels}, object frame) "
                    f"is not between the faces' inward normals {normals}",
                )
