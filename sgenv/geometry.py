"""The scene of the moment: which features of box, table and hand touch now, by stable names.

Each control period the planner needs the contacts as they are NOW, in the
CURRENT hand frame (docs/method.md §1): environment contacts in W, hand contacts in
H. They are detected here from the exact geometry of the bodies -- the box
(the scene's object), the table surfaces and the hand (a palm segment or a sphere
fingertip, as :mod:`sgenv.sim` builds them) -- at the current object and hand
poses, so the scene of the moment is deterministic and testable. Contacts are
added and dropped as features make and break contact.

Contact names
-------------
``<other body>[.<its feature>]:box.<box feature>``. Box features are named in the
box's own frame, so a name stays the same while the box turns: the corners
counter-clockwise from the bottom left, ``c0`` (-w/2, -h/2), ``c1`` (+w/2, -h/2),
``c2`` (+w/2, +h/2), ``c3`` (-w/2, +h/2); the faces ``bottom`` (-y), ``right``
(+x), ``top`` (+y), ``left`` (-x).

=====================  ==========================================  ===========================
name                   what touches                                normal (into the object)
=====================  ==========================================  ===========================
``table:box.c1``       box corner on a table surface               the table's
``palm:box.c3``        box corner on the palm's face               the PALM's
``palm.e0:box.top``    palm end ``e0`` (hand contact 0's end of    the box face's
                       the palm segment) on a box face
``finger:box.top``     fingertip on a box face                     the box face's
``finger:box.c2``      fingertip on a box corner                   sphere centre -> corner
``table:box.p1``       environment contact 1 of the scene file     the table's
                       that is not at a box corner (see below)
=====================  ==========================================  ===========================

Table surfaces are the lines through the scene's environment contacts, grouped by
normal as :mod:`sgenv.sim` builds its slabs: the first is ``table``, further ones
``table1``, ``table2``, ... A surface whose scene contacts are not all at box
corners keeps those contacts as fixed points of the box (``table:box.p<i>``,
touching while within the gap of the surface) instead of the box's corners: the
scene file chose its points for that face.

A feature touches when its signed distance to the other body's surface is at
most the gap (``contact_gap``, default :data:`DEFAULT_CONTACT_GAP`) and no deeper
than :data:`PENETRATION_LIMIT` (hand features); a box corner must also lie on the
palm segment (within :data:`EXTENT_TOLERANCE`) and a palm end on a box face. The
palm segment runs between the scene's two hand contacts, or is ``palm_width`` long
about their midpoint (``SimConfig.palm_width``, the same palm the simulator builds). A palm
end within :data:`MERGE_RADIUS` + gap of a box corner that touches the palm is that
corner's contact (the palm flat on a face of its own size: two corner contacts,
not four).

Mode-string order
-----------------
Environment contacts, then hand contacts; in each group first the initial
scene's contacts that touch (in scene order), then the others sorted by name. For
the bundled scenes this is the scene file's order, so their modes read as before
(cube-palm ``slff``: ``table:box.c1`` s, ``table:box.c0`` l, ``palm:box.c2`` f,
``palm:box.c3`` f). :meth:`CurrentScene.by_name` turns a mode of the moment into
``{name: letter}``; :func:`modes_agree` compares a planned and a realized mode
by name (a contact absent from one is ``s`` there).

Object pose without vision
--------------------------
:func:`object_pose_from_hand` (the grasp transform: valid while the hand contacts
stick) and :func:`propagate_object_pose` / :class:`HandPoseEstimator`: the object's
motion implied by the hand's measured motion and the planned contact mode
(``N_m V = 0`` solved for ``v_O`` in the least-squares sense), integrated period
by period, so its error accumulates as on a robot without object tracking --
except that :class:`HandPoseEstimator` settles the estimate every period on the
contacts the plan says are made (:meth:`HandPoseEstimator.settle`: each back onto
the surface it touches), which bounds the error in the directions they pin.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from planner_service.core.contacts import ContactSystem
from planner_service.core.fields import from_fields
from planner_service.core.modes import MODE_LETTERS
from planner_service.core.planar import rotation
from planner_service.core.scene import BoxObject, Contact, Goal, Pose, Scene

__all__ = [
    "CORNER_NAMES",
    "DEFAULT_CONTACT_GAP",
    "EXTENT_TOLERANCE",
    "FACE_NAMES",
    "MEASURE_GAP",
    "MERGE_RADIUS",
    "PENETRATION_LIMIT",
    "SETTLE_RANGE",
    "ContactModel",
    "CurrentScene",
    "HandPoseEstimator",
    "ModeArgumentError",
    "NamedContact",
    "current_scene",
    "expand_mode",
    "modes_agree",
    "object_pose_from_hand",
    "parse_mode_argument",
    "pose_error",
    "propagate_object_pose",
]

# A feature at most this far (m) from the surface it faces is touching it. 0.5 mm:
# more than 3x the penetration at the nominal force (0.16 mm, sgenv.sim) and far less
# than the corners' lift-off in one period of the bundled tasks (the cube's right
# corner rises 0.2 mm per 0.02 s in the first period and faster afterwards).
DEFAULT_CONTACT_GAP = 5e-4

# The simulator reports the contacts of the moment with this wider gap (m), so a
# contact the planner saw (within DEFAULT_CONTACT_GAP) that opens during one period
# is still measured -- as 's' -- instead of vanishing: 4x the planner's gap, still
# well below the 4.35 mm the cube's corner rises during the pivot-slide task.
MEASURE_GAP = 4 * DEFAULT_CONTACT_GAP

# A hand feature deeper than this (m) inside the other body is not a contact but the
# far side of it (e.g. a box corner behind the palm's end). 3 mm: 20x the penetration
# at the nominal force (0.16 mm) and 3x the 1 mm the simulator's tests allow, yet a
# third of the palm's 1 cm thickness.
PENETRATION_LIMIT = 3e-3

# A box corner this far (m) beyond an end of the palm segment, or a palm end this far
# beyond the end of a box face, still touches it: the same 0.5 mm as the gap, so the
# hand-over between "corner on the palm" and "palm end on the face" is seamless.
EXTENT_TOLERANCE = 5e-4

# A palm end within this distance (m) PLUS the gap of a box corner that touches the
# palm is that corner's contact, not a second one. Both touch within the gap and their
# extents overlap within EXTENT_TOLERANCE, so they are at most
# sqrt(EXTENT_TOLERANCE^2 + gap^2) < EXTENT_TOLERANCE + gap apart; 1 mm > 0.5 mm leaves margin.
MERGE_RADIUS = 1e-3

# A scene contact at most this far (m) from a box corner of the initial pose is that
# corner (planner_service.core.scene's CONTACT_POSITION_TOLERANCE is 1e-6; 1e-5
# leaves room for six written decimals of rotated boxes).
_CORNER_MATCH = 1e-5

# Two contact normals within this (|cross|, unit vectors) share a table surface, as in
# sgenv.sim's slab grouping.
_SAME_NORMAL = 1e-5

# Relative singular-value cut-off of the least-squares object twist: directions the
# planned mode constrains more weakly than this are treated as unconstrained
# (minimum-norm: no motion). 1e-9 is far above round-off (1e-16) and far below any
# real constraint row (entries ~ 1 in scaled units).
_LSTSQ_RCOND = 1e-9

# HandPoseEstimator's settling step (:meth:`HandPoseEstimator.settle`): a contact the plan
# says is made is looked for this far (m) from its surface at the estimate -- the
# simulator's MEASURE_GAP, 4x the planner's gap: an estimate that has drifted more
# than that is not corrected by that contact.
SETTLE_RANGE = MEASURE_GAP
# ... the signed distances are differentiated with this step (m, and m / L in angle):
# far above round-off, far below the 0.1 mm the corrections are.
_SETTLE_STEP = 1e-7
# ... and the linearised, damped correction (below) is repeated up to this many times:
# each leaves lambda^2 / (sigma^2 + lambda^2) <= 0.11 of a residual on a direction
# constrained with sigma >= 0.29 (the palm flat on a face), so 8 leave < 1e-7 of it
# (the distances are linear in position and nearly so in angle).
_SETTLE_ITERATIONS = 8
# ... a made contact counts as touching (no correction) while its signed distance is in
# [-SETTLE_DEPTH, 0]: the simulated contacts are elastic (0.16 mm at the nominal force,
# sgenv.sim) and the estimate must not fight over that; 0.3 mm is twice that and below
# the planner's 0.5 mm gap, so a settled contact is always in the planner's scene.
SETTLE_DEPTH = 3e-4
# ... and the correction is damped least squares, (J^T J + lambda^2 I) x = -J^T r in the
# planner's scaled units (rows of J ~ 1): a pose direction the contacts constrain with a
# singular value sigma << lambda (a palm nearly parallel to the table hardly fixes the
# cube's position along them) is corrected by sigma / lambda^2 per unit residual instead
# of 1 / sigma, smoothly (no jump when sigma crosses a cut-off); a well-constrained one
# (sigma ~ 1, or the palm flat on a face: a / L = 0.29) almost fully (92 % at 0.29).
_SETTLE_DAMPING = 0.1

# Below this rotation angle (rad) the SE(2) exponential/logarithm use their series.
_SERIES_ANGLE = 1e-6

#: Corner names and their (x, y) signs in the box frame (counter-clockwise from bottom left).
CORNER_NAMES = ("c0", "c1", "c2", "c3")
_CORNER_SIGNS = ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0))
#: Face names and their outward normals in the box frame.
FACE_NAMES = ("bottom", "right", "top", "left")
_FACE_OUTWARD = ((0.0, -1.0), (1.0, 0.0), (0.0, 1.0), (-1.0, 0.0))
_PALM_CORNERS = tuple(f"palm:box.{c}" for c in CORNER_NAMES)  # their contacts' names

ENVIRONMENT = "environment"
HAND = "hand"

#: A planar pose (x, y, angle) or displacement: a sequence of floats or an array.
PoseLike = Sequence[float] | np.ndarray


class ModeArgumentError(ValueError):
    """A fixed mode given by contact names that does not fit the scene (one line)."""


# --------------------------------------------------------------------- the bodies


@dataclass(frozen=True)
class _Surface:
    """One table surface: the line through ``point`` with unit ``normal`` (into the object)."""

    name: str
    point: tuple[float, float]
    normal: tuple[float, float]
    friction: float
    points: tuple[
        tuple[int, tuple[float, float]], ...
    ] = ()  # legacy: (scene index, point in the box frame)


@dataclass(frozen=True)
class NamedContact:
    """One touching feature pair at the current poses.

    Attributes
    ----------
    name : str
        Stable name (see the module docstring).
    group : {"environment", "hand"}
    body : {"table", "palm", "finger"}
        The body the object touches there.
    position : tuple of float
        Contact point in W (m): the box corner, the palm end, or the fingertip's
        point along the normal.
    normal : tuple of float
        Unit normal into the object, in W.
    friction : float
    distance : float
        Signed distance of the feature to the surface it touches (m; < 0: penetrating).
    surface : int
        Index of the table surface (``group`` environment), else -1.
    """

    name: str
    group: str
    body: str
    position: tuple[float, float]
    normal: tuple[float, float]
    friction: float
    distance: float
    surface: int = -1


# NamedContact's fields in field order: name, group, body, position, normal, friction,
# distance, surface (ContactModel.detect_fields)
_Fields = tuple[str, str, str, tuple[float, float], tuple[float, float], float, float, int]


def _named_contact(
    name: str,
    group: str,
    body: str,
    position: tuple[float, float],
    normal: tuple[float, float],
    friction: float,
    distance: float,
    surface: int = -1,
) -> NamedContact:
    """``NamedContact(...)``, made as ``copy.copy`` makes one: its ``__dict__`` at once.

    The frozen dataclass's ``__init__`` sets each field by ``object.__setattr__``; a
    detection makes a few per control period. The same instance (``NamedContact`` has
    no ``__post_init__``; tests/test_period_fast_paths.py).
    """
    return from_fields(
        NamedContact,
        {
            "name": name,
            "group": group,
            "body": body,
            "position": position,
            "normal": normal,
            "friction": friction,
            "distance": distance,
            "surface": surface,
        },
    )


@dataclass(frozen=True)
class ContactModel:
    """The touchable features of one scene's bodies (built once per scene, :meth:`of`).

    Attributes
    ----------
    half_size : tuple of float
        Half width and half height of the box (m).
    surfaces : tuple
        The table surfaces.
    hand_kind : {"palm", "finger"}
    palm_ends : tuple of two points in H (palm) -- the ends of the palm's face: the
        scene's two hand contacts, or, for a wider palm (``palm_width``, as
        ``SimConfig.palm_width``), the points ``palm_width / 2`` either side of their
        midpoint on the line through them (end j on contact j's side).
    hand_normal : tuple of float
        Palm normal (into the object) in H; for a finger the initial contact normal.
    finger_centre : tuple of float
        Fingertip centre in H (finger).
    finger_radius : float
    hand_friction : float
    initial_names : tuple of str
        Names of the initial scene's contacts, environment then hand, scene order.
    num_environment : int
        Number of environment contacts of the initial scene.
    names : frozenset of str
        Every name this scene can produce (for validating a mode given by names).
    """

    scene_name: str
    half_size: tuple[float, float]
    surfaces: tuple[_Surface, ...]
    hand_kind: str
    palm_ends: tuple[tuple[float, float], ...]
    hand_normal: tuple[float, float]
    finger_centre: tuple[float, float]
    finger_radius: float
    hand_friction: float
    initial_names: tuple[str, ...]
    num_environment: int
    names: frozenset[str] = field(default_factory=frozenset)

    @staticmethod
    def of(scene: Scene, finger_radius: float, palm_width: float | None = None) -> ContactModel:
        """The model of ``scene`` (cached per scene, radius and palm width).

        ``palm_width`` (m, as ``SimConfig.palm_width``): the palm's face length
        about the midpoint of the two hand contacts; None or less than their span =
        the span. Every box corner within the face's extent is a palm contact.

        Raises
        ------
        ValueError
            If the scene has no object or its hand is neither a fingertip (1
            contact) nor a palm (2 contacts).
        """
        global _last_model
        radius, width = float(finger_radius), None if palm_width is None else float(palm_width)
        last = _last_model  # the model asked for last: by the scene's identity (no hash of it)
        if last is not None and last[0] is scene and last[1] == radius and last[2] == width:
            return last[3]
        model = _model(scene, radius, width)
        _last_model = (scene, radius, width, model)  # one tuple, replaced at once
        return model

    # -------------------------------------------------------------- detection
    def detect(
        self, object_pose: PoseLike, hand_pose: PoseLike, gap: float = DEFAULT_CONTACT_GAP
    ) -> tuple[NamedContact, ...]:
        """The touching features at these poses (x, y, angle in W), in mode-string order."""
        return tuple([_named_contact(*f) for f in self.detect_fields(object_pose, hand_pose, gap)])

    def detect_fields(
        self, object_pose: PoseLike, hand_pose: PoseLike, gap: float = DEFAULT_CONTACT_GAP
    ) -> list[_Fields]:
        """:meth:`detect`'s contacts as tuples of :class:`NamedContact`'s fields, in field
        order (what a measurement reads of them, without making the objects)."""
        # plain unpacking and floats (a detection per control period)
        ox, oy, oa = object_pose[:3]
        hx, hy, ha = hand_pose[:3]
        ox, oy, oa, hx, hy, ha = float(ox), float(oy), float(oa), float(hx), float(hy), float(ha)
        oc, os_ = math.cos(oa), math.sin(oa)
        hc, hs = math.cos(ha), math.sin(ha)
        # (ox + oc * (sx * a) - ...: the same products as oc * sx * a, a sign being exact)
        corners = [
            (ox + oc * ca - os_ * cb, oy + os_ * ca + oc * cb) for ca, cb in self._corner_offsets
        ]
        # the table features, already in mode-string order (_environment_features)
        found: list[_Fields] = []
        for name, k, qx, qy, nx, ny, normal, mu, corner, px, py in self._environment_features:
            if corner >= 0:
                wx, wy = corners[corner]
            else:
                wx, wy = ox + oc * px - os_ * py, oy + os_ * px + oc * py
            d = (wx - qx) * nx + (wy - qy) * ny
            if d <= gap:
                found.append((name, ENVIRONMENT, "table", (wx, wy), normal, mu, d, k))
        hand = (
            self._palm(corners, ox, oy, oc, os_, hx, hy, hc, hs, gap)
            if self.hand_kind == "palm"
            else self._finger(ox, oy, oc, os_, hx, hy, hc, hs, gap)
        )
        if len(hand) > 1:
            order = self._order
            hand.sort(key=lambda c: order[c[0]])
        found.extend(hand)
        return found

    @functools.cached_property
    def _order(self) -> dict[str, int]:
        """Each name's place in mode-string order: the initial scene's contacts in scene
        order, then every other name this model can produce by name (module docstring)."""
        order = {name: i for i, name in enumerate(self.initial_names)}
        for name in sorted(self.names - set(order)):
            order[name] = len(order)
        return order

    @functools.cached_property
    def _corner_offsets(self) -> tuple[tuple[float, float], ...]:
        """The box corners in the box frame, (sx * w / 2, sy * h / 2) counter-clockwise."""
        a, b = self.half_size
        return tuple((sx * a, sy * b) for sx, sy in _CORNER_SIGNS)

    @functools.cached_property
    def _environment_features(self) -> tuple[tuple, ...]:
        """The table features in mode-string order (:attr:`_order`), each as (name, surface
        index, the surface's point x, y and normal x, y, its normal, its friction, the box
        corner (-1: a point of the scene file), that point in the box frame (x, y))."""
        features = []
        for k, surf in enumerate(self.surfaces):
            (qx, qy), (nx, ny) = surf.point, surf.normal
            head = (k, qx, qy, nx, ny, surf.normal, surf.friction)
            if surf.points:
                for i, (px, py) in surf.points:
                    features.append((f"{surf.name}:box.p{i}", *head, -1, px, py))
            else:
                for corner, c in enumerate(CORNER_NAMES):
                    features.append((f"{surf.name}:box.{c}", *head, corner, 0.0, 0.0))
        order = self._order
        return tuple(sorted(features, key=lambda f: order[f[0]]))

    @functools.cached_property
    def _environment_rank(self) -> dict[str, int]:
        """Each initial environment contact's index in the initial scene (read by every
        :func:`current_scene`)."""
        return {name: i for i, name in enumerate(self.initial_names[: self.num_environment])}

    def _palm(self, corners, ox, oy, oc, os_, hx, hy, hc, hs, gap) -> list[_Fields]:
        (e0x, e0y), (e1x, e1y) = self.palm_ends
        sx, sy = hx + hc * e0x - hs * e0y, hy + hs * e0x + hc * e0y  # the palm's ends in W
        tx, ty = hx + hc * e1x - hs * e1y, hy + hs * e1x + hc * e1y
        ends = ((sx, sy), (tx, ty))
        nhx, nhy = self.hand_normal
        nx, ny = hc * nhx - hs * nhy, hs * nhx + hc * nhy  # palm normal in W
        normal = (nx, ny)
        ux, uy = tx - sx, ty - sy
        length = math.hypot(ux, uy)
        ux, uy = ux / length, uy / length
        beyond = length + EXTENT_TOLERANCE
        mu = self.hand_friction
        on_palm: list[_Fields] = []  # box corners on the palm's face
        for i, (cx, cy) in enumerate(corners):
            rx, ry = cx - sx, cy - sy
            d = rx * nx + ry * ny
            if -PENETRATION_LIMIT <= d <= gap and -EXTENT_TOLERANCE <= rx * ux + ry * uy <= beyond:
                on_palm.append((_PALM_CORNERS[i], HAND, "palm", (cx, cy), normal, mu, d, -1))
        out = list(on_palm)
        a, b = self.half_size
        merge = MERGE_RADIUS + gap
        hypot = math.hypot
        for j, (ex, ey) in enumerate(ends):  # palm ends on box faces
            merged = False
            for c in on_palm:
                if hypot(ex - c[3][0], ey - c[3][1]) <= merge:
                    merged = True  # that corner's contact
                    break
            if merged:
                continue
            face = _face_of_point(ex - ox, ey - oy, oc, os_, a, b)
            if face is None:
                continue
            f, d = face
            if -PENETRATION_LIMIT <= d <= gap:
                mx, my = _FACE_OUTWARD[f]
                inward = (-(oc * mx - os_ * my), -(os_ * mx + oc * my))
                out.append(
                    (f"palm.e{j}:box.{FACE_NAMES[f]}", HAND, "palm", (ex, ey), inward, mu, d, -1)
                )
        return out

    def _finger(self, ox, oy, oc, os_, hx, hy, hc, hs, gap) -> list[_Fields]:
        fx0, fy0 = self.finger_centre
        fx, fy = hx + hc * fx0 - hs * fy0, hy + hs * fx0 + hc * fy0  # centre in W
        rx, ry = fx - ox, fy - oy
        lx, ly = oc * rx + os_ * ry, -os_ * rx + oc * ry  # centre in the box frame
        a, b = self.half_size
        qx, qy = min(max(lx, -a), a), min(max(ly, -b), b)
        dx, dy = qx - lx, qy - ly
        dist = math.hypot(dx, dy)
        r = self.finger_radius
        if dist == 0.0 or not (-PENETRATION_LIMIT <= dist - r <= gap):
            return []  # apart, or the centre inside the box (no meaningful contact)
        x_out, y_out = abs(lx) > a, abs(ly) > b
        if x_out and y_out:
            corner = _CORNER_SIGNS.index((math.copysign(1.0, lx), math.copysign(1.0, ly)))
            name = f"finger:box.{CORNER_NAMES[corner]}"
            nlx, nly = dx / dist, dy / dist
        else:
            f = (1 if lx > 0 else 3) if x_out else (2 if ly > 0 else 0)
            name = f"finger:box.{FACE_NAMES[f]}"
            nlx, nly = -_FACE_OUTWARD[f][0], -_FACE_OUTWARD[f][1]
        nx, ny = oc * nlx - os_ * nly, os_ * nlx + oc * nly
        return [
            (
                name,
                HAND,
                "finger",
                (fx + r * nx, fy + r * ny),
                (nx, ny),
                self.hand_friction,
                dist - r,
                -1,
            )
        ]


def _face_of_point(
    rx: float, ry: float, oc: float, os_: float, a: float, b: float
) -> tuple[int, float] | None:
    """The box face a point (offset from the box centre, W) lies on or off: (face, signed distance).

    The face whose outward distance is largest among those whose extent (within
    ``EXTENT_TOLERANCE``) contains the point's projection; None if none does.
    """
    lx, ly = oc * rx + os_ * ry, -os_ * rx + oc * ry
    best: tuple[int, float] | None = None
    for f, (mx, my) in enumerate(_FACE_OUTWARD):
        along, across = (lx * mx + ly * my), (ly if mx else lx)
        half, half_across = (a, b) if mx else (b, a)
        if abs(across) > half_across + EXTENT_TOLERANCE:
            continue
        d = along - half
        if best is None or d > best[1]:
            best = (f, d)
    return best


def _same_direction(n: tuple[float, float], m: tuple[float, float]) -> bool:
    return abs(n[0] * m[1] - n[1] * m[0]) <= _SAME_NORMAL and n[0] * m[0] + n[1] * m[1] > 0.0


#: (scene, finger radius, palm width, model) of the last :meth:`ContactModel.of` (a scene is
#: immutable: the same object is the same scene; hashing one costs ~1.3 us, a detection ~8).
_last_model: tuple[Scene, float, float | None, ContactModel] | None = None


@functools.lru_cache(maxsize=64)
def _model(scene: Scene, finger_radius: float, palm_width: float | None = None) -> ContactModel:
    box = scene.object
    if box is None:
        raise ValueError(f"{scene.name}: object: the scene has no object to track")
    a, b = box.size[0] / 2, box.size[1] / 2
    corners0 = box.pose.apply(np.array([[sx * a, sy * b] for sx, sy in _CORNER_SIGNS]))
    r0 = box.pose.rotation
    p0 = np.asarray(box.pose.position, dtype=float)

    def corner_of(p_w: np.ndarray) -> int | None:
        d = np.linalg.norm(corners0 - p_w, axis=1)
        k = int(np.argmin(d))
        return k if d[k] <= _CORNER_MATCH else None

    # table surfaces: environment contacts grouped by normal (first appearance order, as sgenv.sim)
    groups: list[list[int]] = []
    for i, c in enumerate(scene.environment):
        for g in groups:
            if _same_direction(scene.environment[g[0]].normal, c.normal):
                g.append(i)
                break
        else:
            groups.append([i])
    surfaces: list[_Surface] = []
    env_names: dict[int, str] = {}
    names: set[str] = set()
    for k, g in enumerate(groups):
        label = "table" if k == 0 else f"table{k}"
        first = scene.environment[g[0]]
        at_corner = {
            i: corner_of(np.asarray(scene.environment[i].position, dtype=float)) for i in g
        }
        points: tuple[tuple[int, tuple[float, float]], ...] = ()
        if any(v is None for v in at_corner.values()):
            pts = []
            for i in g:
                local = r0.T @ (np.asarray(scene.environment[i].position, dtype=float) - p0)
                pts.append((i, (float(local[0]), float(local[1]))))
                env_names[i] = f"{label}:box.p{i}"
            points = tuple(pts)
        else:
            for i in g:
                corner = at_corner[i]
                assert corner is not None
                env_names[i] = f"{label}:box.{CORNER_NAMES[corner]}"
        if points:
            names.update(f"{label}:box.p{i}" for i, _ in points)
        else:
            names.update(f"{label}:box.{c}" for c in CORNER_NAMES)
        surfaces.append(
            _Surface(
                label,
                (float(first.position[0]), float(first.position[1])),
                (float(first.normal[0]), float(first.normal[1])),
                float(first.friction),
                points,
            )
        )

    # the hand: a palm segment between the two hand contacts, or a sphere fingertip
    hc = scene.hand_contacts
    h_pose = scene.hand
    hand_names: list[str] = []
    if len(hc) == 2:
        kind = "palm"
        ends = tuple((float(c.position[0]), float(c.position[1])) for c in hc)
        span = math.dist(ends[0], ends[1])
        if (
            palm_width is not None and palm_width > span > 0.0
        ):  # a wider palm: same midpoint and line
            mx, my = (ends[0][0] + ends[1][0]) / 2, (ends[0][1] + ends[1][1]) / 2
            scale = palm_width / span
            ends = tuple((mx + scale * (ex - mx), my + scale * (ey - my)) for ex, ey in ends)
        normal = (float(hc[0].normal[0]), float(hc[0].normal[1]))
        centre = (0.0, 0.0)
        for j, c in enumerate(hc):
            at = corner_of(h_pose.apply(np.asarray(c.position, dtype=float)))
            if at is not None:
                hand_names.append(f"palm:box.{CORNER_NAMES[at]}")
            else:
                p_w = h_pose.apply(np.asarray(c.position, dtype=float))
                face = _face_of_point(
                    float(p_w[0] - p0[0]),
                    float(p_w[1] - p0[1]),
                    math.cos(box.pose.angle),
                    math.sin(box.pose.angle),
                    a,
                    b,
                )
                hand_names.append(f"palm.e{j}:box.{FACE_NAMES[face[0] if face else 2]}")
        names.update(f"palm:box.{c}" for c in CORNER_NAMES)
        names.update(f"palm.e{j}:box.{f}" for j in (0, 1) for f in FACE_NAMES)
    elif len(hc) == 1:
        kind = "finger"
        ends = ()
        normal = (float(hc[0].normal[0]), float(hc[0].normal[1]))
        centre = (
            float(hc[0].position[0] - finger_radius * normal[0]),
            float(hc[0].position[1] - finger_radius * normal[1]),
        )
        n_w = h_pose.rotation @ np.asarray(normal)
        n_box = r0.T @ n_w  # into the object, box frame: minus the face's outward normal
        f = int(np.argmax([-(n_box[0] * mx + n_box[1] * my) for mx, my in _FACE_OUTWARD]))
        hand_names.append(f"finger:box.{FACE_NAMES[f]}")
        names.update(f"finger:box.{x}" for x in CORNER_NAMES + FACE_NAMES)
    else:
        raise ValueError(
            f"{scene.name}: contacts.hand: the hand needs 1 contact (finger) or 2 (palm), "
            f"the scene has {len(hc)}"
        )
    initial = tuple(env_names[i] for i in range(len(scene.environment))) + tuple(hand_names)
    return ContactModel(
        scene_name=scene.name,
        half_size=(a, b),
        surfaces=tuple(surfaces),
        hand_kind=kind,
        palm_ends=ends,
        hand_normal=normal,
        finger_centre=centre,
        finger_radius=finger_radius,
        hand_friction=float(hc[0].friction),
        initial_names=initial,
        num_environment=len(scene.environment),
        names=frozenset(names | set(initial)),
    )


# ----------------------------------------------------------- the scene of the moment


@dataclass(frozen=True)
class CurrentScene:
    """A scene of the moment and its contacts by name.

    Attributes
    ----------
    scene : Scene
        Hand pose = current hand pose; touching environment contacts in W and hand
        contacts in the current H, each :class:`Contact` carrying its ``name``; the
        object at its current (or estimated) pose.
    names : tuple of str
        The contacts' names in mode-string order (environment, then hand).
    initial_names : tuple of str
        Names of the initial scene's contacts (scene order, environment then hand).
    contacts : tuple of NamedContact
        The same contacts with their geometry in W.
    environment_indices : tuple of int
        For each environment contact of ``scene`` that is one of the initial scene's,
        its index there (the form :func:`expand_mode` takes).
    """

    scene: Scene
    names: tuple[str, ...]
    initial_names: tuple[str, ...]
    contacts: tuple[NamedContact, ...] = ()
    environment_indices: tuple[int, ...] = ()

    def by_name(self, mode: str) -> dict[str, str]:
        """``{name: letter}`` of a mode string of this scene.

        Raises
        ------
        ValueError
            If the mode's length is not the number of contacts.
        """
        if len(mode) != len(self.names):
            raise ValueError(
                f"mode: {mode!r} has {len(mode)} letters for the {len(self.names)} contacts "
                f"of the moment ({', '.join(self.names)})"
            )
        return dict(zip(self.names, mode, strict=True))

    def initial_mode(self, mode: str) -> str:
        """A mode of this scene written over the INITIAL scene's contacts (absent ones ``s``).

        Contacts of the moment that are not the initial scene's are left out (they
        appear in :meth:`by_name` only).
        """
        letters = self.by_name(mode)
        return "".join(letters.get(name, "s") for name in self.initial_names)

    def mode_of(self, letters: Mapping[str, str], default: str = "s") -> str:
        """The mode string of this scene for letters given by name (contacts not named: ``default``)."""
        return "".join(letters.get(name, default) for name in self.names)


def current_scene(
    initial: Scene,
    object_pose: np.ndarray,
    hand_pose: np.ndarray,
    *,
    finger_radius: float,
    contact_gap: float = DEFAULT_CONTACT_GAP,
    palm_width: float | None = None,
    goal_at: Callable[[Pose, Pose], Goal | None] | None = None,
) -> CurrentScene:
    """The scene of the moment (see the module docstring).

    Parameters
    ----------
    initial : Scene
        The scene as loaded (its object, contacts and goal).
    object_pose, hand_pose : array (3,)
        Current poses (x, y, angle) in W of the object's centre and of H.
    finger_radius : float
        Radius of the sphere fingertip (m), used when the hand has one contact.
    contact_gap : float
        Distance (m) within which a feature touches the surface it faces.
    palm_width : float or None
        The palm's face length (m, ``SimConfig.palm_width``; see :meth:`ContactModel.of`).
    goal_at : callable, optional
        The scene's goal at its hand pose and object pose (:class:`Pose` in W, those of
        the returned scene), e.g. a task stage's goal of the moment; None: ``initial.goal``.

    Raises
    ------
    ValueError
        If the initial scene has no object.
    """
    model = ContactModel.of(initial, finger_radius, palm_width)
    box = initial.object
    assert box is not None
    # plain floats (= [float(v) for v in ...]: tolist gives the same Python floats)
    op = np.asarray(object_pose, dtype=float)[:3].tolist()
    hp = np.asarray(hand_pose, dtype=float)[:3].tolist()
    found = model.detect(op, hp, contact_gap)
    hx, hy = hp[0], hp[1]
    hc, hs = math.cos(hp[2]), math.sin(hp[2])
    hand_normal = model.hand_normal
    env: list[Contact] = []
    hand: list[Contact] = []
    for c in found:
        if c.group == ENVIRONMENT:
            env.append(_contact(c.position, c.normal, c.friction, c.name))
            continue
        rx, ry = c.position[0] - hx, c.position[1] - hy
        p_h = (hc * rx + hs * ry, -hs * rx + hc * ry)
        if c.name.startswith("palm:"):
            n_h = hand_normal  # the palm's own normal, exactly
        else:
            n_h = (hc * c.normal[0] + hs * c.normal[1], -hs * c.normal[0] + hc * c.normal[1])
            norm = math.hypot(*n_h)
            n_h = (n_h[0] / norm, n_h[1] / norm)
        hand.append(_contact(p_h, n_h, c.friction, c.name))
    hand_frame = from_fields(Pose, {"position": (hx, hy), "angle": hp[2]})
    object_frame = from_fields(Pose, {"position": (op[0], op[1]), "angle": op[2]})
    rank = model._environment_rank
    environment = tuple(env)
    obj = {"size": box.size, "mass": box.mass, "pose": object_frame, "shape": box.shape}
    scene = from_fields(
        Scene,
        {
            "name": initial.name,
            "hand": hand_frame,
            "environment": environment,
            "hand_contacts": tuple(hand),
            "goal": initial.goal if goal_at is None else goal_at(hand_frame, object_frame),
            "object": from_fields(BoxObject, obj),
            "characteristic_length": initial.characteristic_length,
            "force_magnitude": initial.force_magnitude,
        },
    )
    return from_fields(
        CurrentScene,
        {
            "scene": scene,
            "names": tuple(c.name for c in found),
            "initial_names": model.initial_names,
            "contacts": found,
            "environment_indices": tuple(rank[c.name] for c in environment if c.name in rank),
        },
    )


def _contact(
    position: tuple[float, float], normal: tuple[float, float], friction: float, name: str
) -> Contact:
    """``Contact(position, normal, friction, name=name)`` (:func:`from_fields`; the scene of
    the moment is made of a dozen such objects every control period)."""
    return from_fields(
        Contact, {"position": position, "normal": normal, "friction": friction, "name": name}
    )


def expand_mode(mode: str, environment_indices: tuple[int, ...], num_environment: int) -> str:
    """Map a mode of a :class:`CurrentScene` onto all contacts of the initial scene (legacy form).

    Omitted environment contacts are ``s``; e.g. ``"lff"`` with indices ``(1,)`` of
    2 environment contacts becomes ``"slff"``. Valid only when the scene of the
    moment has no contacts beyond the initial scene's and all its hand contacts;
    :meth:`CurrentScene.initial_mode` maps by name in general.

    Raises
    ------
    ValueError
        If the mode's length does not match the current scene's contacts.
    """
    n_kept = len(environment_indices)
    if len(mode) < n_kept:
        raise ValueError(f"mode: {mode!r} is shorter than the {n_kept} environment contacts")
    letters = ["s"] * num_environment
    for letter, i in zip(mode[:n_kept], environment_indices, strict=True):
        letters[i] = letter
    return "".join(letters) + mode[n_kept:]


def modes_agree(planned: Mapping[str, str], realized: Mapping[str, str]) -> bool:
    """Whether a realized mode is the planned one, contact by contact name.

    A contact named in only one of them is ``s`` (separating) in the other: a planned
    contact that left its surface realized ``s``; a contact the plan did not know of
    agrees only while it carries no force.
    """
    # = all(planned.get(n, "s") == realized.get(n, "s") for n in set(planned) | set(realized)),
    # without the sets (twice per control period)
    for name, letter in planned.items():
        if realized.get(name, "s") != letter:
            return False
    for name, letter in realized.items():
        if letter != "s" and name not in planned:
            return False
    return True


def parse_mode_argument(text: str, model: ContactModel, *, field: str = "--mode") -> dict[str, str]:
    """A fixed mode by contact names: ``"table:box.c0=f,palm:box.c2=f"`` or a mode string.

    A plain mode string (e.g. ``"slff"``) is read over the initial scene's contacts
    (:attr:`ContactModel.initial_names`, scene order).

    Raises
    ------
    ModeArgumentError
        ``"<field>: <problem>"``: an unknown contact name (listing the known ones),
        a bad letter, a repeated name, or a mode string of the wrong length.
    """
    text = text.strip()
    letters = set(MODE_LETTERS)
    if "=" not in text:
        if len(text) != len(model.initial_names) or not set(text) <= letters:
            raise ModeArgumentError(
                f"{field}: {text!r} is neither NAME=LETTER,... nor a mode string of {len(model.initial_names)} "
                f"letters ({MODE_LETTERS}) over the starting contacts {', '.join(model.initial_names)}"
            )
        return dict(zip(model.initial_names, text, strict=True))
    out: dict[str, str] = {}
    for item in text.split(","):
        name, sep, letter = (part.strip() for part in item.partition("="))
        if not sep or not name:
            raise ModeArgumentError(f"{field}: {item.strip()!r} is not NAME=LETTER")
        if name not in model.names:
            raise ModeArgumentError(
                f"{field}: unknown contact name {name!r} for scene {model.scene_name} "
                f"(known: {', '.join(sorted(model.names))})"
            )
        if len(letter) != 1 or letter not in letters:
            raise ModeArgumentError(
                f"{field}: {name}: letter must be one of {', '.join(MODE_LETTERS)}, got {letter!r}"
            )
        if name in out:
            raise ModeArgumentError(f"{field}: {name} is given twice")
        out[name] = letter
    return out


# ------------------------------------------------------------- pose without vision


def object_pose_from_hand(initial: Scene, hand_pose: np.ndarray) -> np.ndarray:
    """The object pose implied by the hand pose if the grasp has not moved (hand contacts fixed).

    For a robot without object tracking: T_WO = T_WH * (T_WH0^-1 T_WO0).
    """
    box = initial.object
    if box is None:
        raise ValueError(f"{initial.name}: object: the scene has no object")
    hp = np.asarray(hand_pose, dtype=float)
    r0 = initial.hand.rotation
    rel_p = r0.T @ (
        np.asarray(box.pose.position, dtype=float) - np.asarray(initial.hand.position, dtype=float)
    )
    rel_a = box.pose.angle - initial.hand.angle
    p = rotation(float(hp[2])) @ rel_p + hp[:2]
    return np.array([p[0], p[1], hp[2] + rel_a])


def _se2_log(start: PoseLike, end: PoseLike) -> np.ndarray:
    """The body displacement ``(ux, uy, phi)`` taking pose ``start`` to ``end`` in unit time."""
    c, s = math.cos(start[2]), math.sin(start[2])
    dx, dy = end[0] - start[0], end[1] - start[1]
    lx, ly = c * dx + s * dy, -s * dx + c * dy  # displacement in the start frame
    phi = float(end[2] - start[2])
    if abs(phi) < _SERIES_ANGLE:
        p, q = 1.0 - phi * phi / 6.0, phi / 2.0
    else:
        p, q = math.sin(phi) / phi, (1.0 - math.cos(phi)) / phi
    det = p * p + q * q  # [[p, -q], [q, p]] (ux, uy) = (lx, ly)
    return np.array([(p * lx + q * ly) / det, (-q * lx + p * ly) / det, phi])


def _se2_exp(u: PoseLike) -> tuple[float, float, float]:
    """The rigid motion (x, y, angle) of the body displacement ``u`` applied for unit time."""
    ux, uy, phi = (float(v) for v in u)
    if abs(phi) < _SERIES_ANGLE:
        p, q = 1.0 - phi * phi / 6.0, phi / 2.0
    else:
        p, q = math.sin(phi) / phi, (1.0 - math.cos(phi)) / phi
    return p * ux - q * uy, q * ux + p * uy, phi


def _mode_rows(system: ContactSystem, mode: str) -> np.ndarray:
    """Rows ``N_m`` (k, 6) on the scaled ``V = [v_O; v_H]``: each non-separating contact's
    normal row, and its tangent row when fixed (docs/method.md §2-3)."""
    normal, tangent = system.rows_6d()
    rows = [normal[i] for i, m in enumerate(mode) if m != "s"]
    rows += [tangent[i] for i, m in enumerate(mode) if m == "f"]
    return np.array(rows, dtype=float).reshape(-1, 6)


def propagate_object_pose(
    now: CurrentScene,
    mode: Mapping[str, str] | None,
    hand_start: PoseLike,
    hand_end: PoseLike,
) -> np.ndarray:
    """The object pose after the hand moved from ``hand_start`` to ``hand_end`` under a contact mode.

    The object's twist in H is the least-squares solution ``v_O`` of
    ``N_m [v_O; v_H] = 0`` for the hand's measured displacement ``v_H`` (the body
    displacement of H over the period, SE(2) logarithm), in scaled units
    (docs/method.md §4); directions the mode leaves free do not move (minimum norm).
    The object then moves by ``exp(v_O)`` in the frame H at the period's start:
    ``T_WO' = T_WH exp(v_O) T_WH^-1 T_WO``. When every hand contact is fixed this
    is exactly the grasp transform (the object's pose in H does not change).

    Parameters
    ----------
    now : CurrentScene
        The scene of the moment at the period's start (at the estimated object pose
        and ``hand_start``).
    mode : mapping name -> letter, or None
        The planned mode by contact name (contacts of ``now`` not named: ``s``).
        None (no plan): the hand contacts are taken as fixed (grasp transform).
    hand_start, hand_end : sequence of 3 floats
        Measured hand poses (x, y, angle) in W at the period's start and end.
    """
    scene = now.scene
    box = scene.object
    assert box is not None
    L = scene.characteristic_length
    u_h = _se2_log(hand_start, hand_end)
    if mode is None:
        u_o = u_h  # no plan: the hand contacts are taken as stuck (the grasp transform)
    else:
        rows = _mode_rows(ContactSystem.from_scene(scene), now.mode_of(mode))
        if rows.shape[0] == 0:
            u_o = np.zeros(3)
        else:
            u_h_scaled = np.array([u_h[0], u_h[1], L * u_h[2]])
            x, *_ = np.linalg.lstsq(rows[:, :3], -rows[:, 3:] @ u_h_scaled, rcond=_LSTSQ_RCOND)
            u_o = np.array([x[0], x[1], x[2] / L])
    # object pose in H at the start, moved by exp(u_o) in H, back to W
    hx, hy, ha = (float(v) for v in hand_start[:3])
    c, s = math.cos(ha), math.sin(ha)
    ox, oy, oa = box.pose.position[0], box.pose.position[1], box.pose.angle
    qx, qy = c * (ox - hx) + s * (oy - hy), -s * (ox - hx) + c * (oy - hy)
    gx, gy, gphi = _se2_exp(u_o)
    cg, sg = math.cos(gphi), math.sin(gphi)
    px, py = cg * qx - sg * qy + gx, sg * qx + cg * qy + gy
    return np.array([hx + c * px - s * py, hy + s * px + c * py, oa + gphi])


def pose_error(estimate: PoseLike, truth: PoseLike) -> tuple[float, float]:
    """(position error m, angle error rad) of a pose estimate (angle difference wrapped to [-pi, pi])."""
    e = float(math.hypot(estimate[0] - truth[0], estimate[1] - truth[1]))
    d = float(estimate[2] - truth[2])
    return e, abs(math.atan2(math.sin(d), math.cos(d)))


class HandPoseEstimator:
    """The object's pose from the hand's motion and the planned modes (``pose_source: hand``).

    Starts from the scene file's object pose -- a robot without vision knows where
    the object was put, not where it lies (``SimConfig.object_pose_noise`` is then an
    initial error) -- and advances it every period with
    :func:`propagate_object_pose` on the scene of the moment at the estimate, then
    **settles** it (:meth:`settle`, ``settle=True``): the smallest correction (in the
    planner's scaled units, docs/method.md §4) that puts every contact the period's
    plan says is made (letter ``f``, ``l`` or ``r``) exactly on the surface it
    touches. The motion propagation drifts wherever the real contacts are not the
    planned ones (e.g. while a face lands on the palm during a step planned with one
    palm corner); once the plan includes the new contact, the settling puts it back
    on the palm (the face flat on the palm fixes the object's angle to the palm's).

    What it uses -- what a robot without vision has: the measured hand poses, the
    planned modes (by contact name), the object's size and starting pose, the table
    planes and the palm's geometry in H (the scene file, ``palm_width``). Never the
    simulator's object pose.

    Parameters
    ----------
    initial : Scene
    finger_radius, contact_gap : float
    palm_width : float or None
        As for :func:`current_scene`.
    settle : bool
        Settle the estimate on the planned contacts every period (default True);
        False: motion propagation only.
    """

    def __init__(
        self,
        initial: Scene,
        *,
        finger_radius: float,
        contact_gap: float = DEFAULT_CONTACT_GAP,
        palm_width: float | None = None,
        settle: bool = True,
    ) -> None:
        if initial.object is None:
            raise ValueError(f"{initial.name}: object: the scene has no object")
        self.initial = initial
        self.finger_radius = float(finger_radius)
        self.contact_gap = float(contact_gap)
        self.palm_width = None if palm_width is None else float(palm_width)
        self.settling = bool(settle)
        self.model = ContactModel.of(initial, self.finger_radius, self.palm_width)
        self.pose = self._start()

    def _start(self) -> np.ndarray:
        box = self.initial.object
        assert box is not None
        return np.array([*box.pose.position, box.pose.angle], dtype=float)

    def reset(self) -> np.ndarray:
        """Back to the scene file's object pose; returns it."""
        self.pose = self._start()
        return self.pose.copy()

    def scene(self, hand_pose: PoseLike) -> CurrentScene:
        """The scene of the moment at the estimated object pose and this hand pose."""
        return current_scene(
            self.initial,
            self.pose,
            np.asarray(hand_pose, dtype=float),
            finger_radius=self.finger_radius,
            contact_gap=self.contact_gap,
            palm_width=self.palm_width,
        )

    def update(
        self, mode: Mapping[str, str] | None, hand_start: PoseLike, hand_end: PoseLike
    ) -> np.ndarray:
        """Advance the estimate over one period (:func:`propagate_object_pose`, then
        :meth:`settle` on ``mode``); returns it."""
        self.pose = propagate_object_pose(self.scene(hand_start), mode, hand_start, hand_end)
        if self.settling and mode is not None:
            self.pose = self.settle(mode, hand_end)
        return self.pose.copy()

    def settle(self, mode: Mapping[str, str], hand_pose: PoseLike) -> np.ndarray:
        """The estimate corrected so that the contacts ``mode`` says are made touch.

        Each made contact (by name, :meth:`ContactModel.detect` within
        :data:`SETTLE_RANGE`) whose signed distance lies outside the elastic band
        ``[-SETTLE_DEPTH, 0]`` is brought back to it by the damped least-squares
        correction ``(dx, dy, L dtheta)`` (:data:`_SETTLE_DAMPING`), linearised by
        finite differences and repeated up to :data:`_SETTLE_ITERATIONS` times. Contacts not found within the range are left out; with
        none the estimate is returned unchanged. Does not change :attr:`pose`.
        """
        made = {name for name, letter in mode.items() if letter != "s"}
        hp = [float(v) for v in hand_pose[:3]]
        L = self.initial.characteristic_length
        pose = self.pose.astype(float).copy()
        steps = np.array([_SETTLE_STEP, _SETTLE_STEP, _SETTLE_STEP / L])

        def distances(p: np.ndarray) -> dict[str, float]:
            return {
                c.name: c.distance for c in self.model.detect(p, hp, SETTLE_RANGE) if c.name in made
            }

        for _ in range(_SETTLE_ITERATIONS):
            d0 = distances(pose)
            # residual: how far outside [-SETTLE_DEPTH, 0] (touching) each made contact is
            residual = {
                n: d if d > 0.0 else d + SETTLE_DEPTH
                for n, d in d0.items()
                if not -SETTLE_DEPTH <= d <= 0.0
            }
            if not residual:
                break
            shifted = [distances(pose + h * np.eye(3)[i]) for i, h in enumerate(steps)]
            names = [n for n in residual if all(n in d for d in shifted)]
            if not names:
                break
            r = np.array([residual[n] for n in names])
            J = np.array(
                [[(shifted[i][n] - d0[n]) / _SETTLE_STEP for i in range(3)] for n in names]
            )
            x = np.linalg.solve(J.T @ J + _SETTLE_DAMPING**2 * np.eye(3), -J.T @ r)  # scaled units
            pose = pose + x * np.array([1.0, 1.0, 1.0 / L])
        return pose
