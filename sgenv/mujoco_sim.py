"""The MuJoCo world of a scene: :class:`sgenv.physics.PhysicsWorld` on MuJoCo (``engine: mujoco``).

An MJCF model is written from the :class:`sgenv.physics.WorldSpec` (the same box,
table slabs and palm or fingertip PyBullet builds, in the same frames: the scene
plane (x, y) is MuJoCo's (x, z) plane, scene angles turn about MuJoCo -y):

* **Object** -- a free planar body: slide x, slide z, hinge about (0, -1, 0) at its
  centre, so its three joint positions are the pose (x, y, angle); the scene's mass
  and a box's inertia; a sphere of ``CORNER_RADIUS`` inside each corner carries the
  contacts with the table and the palm (one point per corner, as the scene's), the box
  the fingertip's.
* **Table** -- a static plane per table surface, through its contacts.
* **Hand** -- the palm box (with a sphere of ``CORNER_RADIUS`` inside each corner,
  which carries its edges' contacts with the object's faces) or the fingertip sphere
  on a planar body with the same three joints. It is a stiff position-controlled
  robot like PyBullet's motors: before every step its joint velocities are set to the
  commanded rate plus ``hand_position_gain`` of the pose error per step (what
  PyBullet's ``POSITION_CONTROL`` motor with velocityGain 1 asks its constraint), and it
  weighs ``HAND_MASS`` (gravity compensated) so the contacts do not deflect it
  within a step. The wrist sensor is Newton's law of the real hand
  (``SimConfig.hand_mass``): ``f = m a - (contact wrench on the hand)`` at H's
  origin, tared, in H -- the contact wrench is MuJoCo's ``qfrc_constraint`` of the
  hand's joints (their axes are W's x, y and scene z through H's origin).

Contacts (docs/engines.md): only the scene's body pairs collide, ``<pair>``s of each
table slab and the palm with the object's corner spheres, of the palm's corner
spheres or the fingertip with the object's box, each with the scene's mu (so MuJoCo's
max-rule of combining geom frictions never applies), ``condim`` 3 (planar
sliding friction; 1 for mu = 0), elliptic friction cones, stiff contacts
(``SOLREF``, ``SOLIMP``), stiff sticking friction (``IMPRATIO``) and the noslip
solver (``NOSLIP_ITERATIONS``), which remove the slow creep of soft sticking
contacts; ``SUBSTEPS`` MuJoCo steps per simulation step. A table corner that slides
is a frictionless contact with its Coulomb friction ``mu N`` applied as a force
(``EXPLICIT_SLIDING_SPEED``): MuJoCo's friction cone would lift a sliding box off
its table. A contact sensor per table-corner pair puts its normal force ``N`` in
``sensordata`` (read once per step, no per-contact Python).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from planner_service.core.planar import SERIES_ANGLE
from sgenv.mujoco_loop import STATE_SIZE, compiled_contacts, compiled_hold, pack_law
from sgenv.physics import HAND, RawContact, WorldSpec

if TYPE_CHECKING:  # sgenv.sim imports this module
    from sgenv.sim import SimConfig

__all__ = [
    "CORNER_RADIUS",
    "EXPLICIT_SLIDING_SPEED",
    "HAND_INERTIA",
    "HAND_MASS",
    "IMPRATIO",
    "NOSLIP_ITERATIONS",
    "SOLIMP",
    "SOLREF",
    "SUBSTEPS",
    "MujocoWorld",
    "mjcf",
]

# Contact reference (MuJoCo solref: time constant s, damping ratio): 2 ms, critically
# damped -- MuJoCo's stable minimum of two time steps at the default 1 ms step (a
# larger SimConfig.time_step raises it to 2 steps).
SOLREF_TIME_CONSTANT = 0.002  # s
SOLREF = (SOLREF_TIME_CONSTANT, 1.0)

# Contact impedance (solimp: d0, d_width, width m, midpoint, power), constant 0.8. With
# the 2 ms reference this makes the normal stiffness the hand feels about PyBullet's
# (measured by a slow press: cube-palm 1.9e5 N/m vs PyBullet's 2.1e5; the finger on the
# 0.2 kg block 3e5 vs 0.8e5), which is what sgenv.control's force gain is tuned for
# (k_f k dt = 0.2..0.3 per step); impedance 0.99 would be 20x stiffer and the force
# loop unstable. The penetration stays small: ~0.05 mm under the nominal 15 N.
SOLIMP = (0.8, 0.8, 0.001, 0.5, 2.0)

# Noslip solver iterations after the main solver: sticking contacts stick (no drift
# of a contact holding a tangential load below mu N), the job Bullet's friction
# anchors do; without it the soft friction creeps and the fixed contacts of a plan are
# realized as sliding (agreement 0 in the bundled tasks).
NOSLIP_ITERATIONS = 20

# Reference of the friction dimensions (solreffriction; None: as SOLREF). A softer one
# lessens the lift of sliding contacts (EXPLICIT_SLIDING_SPEED) but makes friction
# viscous, weaker than mu N: MuJoCo's friction asks a deceleration b v_t of a slip, b
# the reference's damping, and a soft b asks less than mu N gives. Measured on
# step-crawl's block (docs/engines.md): with (0.5, 1) a block set sliding at 0.3 m/s
# slides 2.1x the Coulomb stopping distance and still moves at 0.14 m/s after 1.5x the
# Coulomb stopping time; with (0.02, 1) the box still hops. So it is not used.
SOLREF_FRICTION: tuple[float, float] | None = None

# Sliding table contacts get their Coulomb friction as an explicit force (a stick-slip
# split: the constraint sticks, Coulomb's law slides; docs/engines.md "Sliding
# friction"): a table corner whose slip at the start of a step is faster than this
# (m/s) and than one step of its own friction would stop (mu N h w_t) is a
# frictionless contact (condim 1) for that step, and mu N of its normal force of the
# step before acts at it against the slip. Every other contact keeps MuJoCo's friction
# cone, which sticks. Why: MuJoCo's convex elliptic cone ties a sliding contact's
# normal residual to mu times its friction residual b v_t, which lifts a sliding box
# off its table (its corners hop: agreement 0 in finger-slide); a frictionless normal
# constraint has no such term. 1 mm/s is half of SLIDING_SPEED_TOLERANCE, and there the
# cone's lift mu b v_t is 0.4 m/s^2, far below a corner's support; a slip a step of
# friction stops keeps the cone too (a sticking pivot stays a constraint), where the
# lift mu b v_t < mu^2 (b h) N w_t is at most mu^2 b h (0.11 at the bundled mu 0.3) of
# the support.
EXPLICIT_SLIDING_SPEED = 1e-3

# A corner sphere farther than this above its table (m) cannot touch it within a step
# (1 mm in 1 ms is 1 m/s, 10x the bundled speeds): its slip is not looked at.
_NEAR_TABLE = 1e-3

# Ratio of frictional to normal impedance (MuJoCo's default 1). 30 makes a sticking
# contact's friction 30x stiffer in the main solver: with impratio 1 (or 10) cube-flip's
# pivot corner creeps ~1.5 mm/s at a tangential load 0.15 mu N under the palm's squeeze
# and the cube rolls off it (agreement 0.57; 0.94 at 10); at 30 it holds (0.97, as
# PyBullet). A sliding contact still feels exactly mu N (tests/test_mujoco.py).
IMPRATIO = 30.0

# Radius of the spheres at the box's four corners (m) that carry the box's contacts
# with the table and the palm (the box itself only touches the fingertip): one contact
# point per corner, as the scene's point contacts, instead of MuJoCo's box-plane and
# box-box manifolds, which drop and re-add points while the box tilts (cube-flip's palm
# lost one of its two corners at 30 deg). 1 mm is 10x the largest penetration (~0.1 mm)
# and rounds a corner by less than a rolling contact notices: at 0.1 rad/s the contact
# point moves r w = 0.1 mm/s, 1/20 of SLIDING_SPEED_TOLERANCE. The spheres sit inside the
# box (their outside at its faces), so the box keeps its size.
CORNER_RADIUS = 1e-3

# MuJoCo steps per simulation step (each SimConfig.time_step / SUBSTEPS). Without the
# explicit sliding friction 4 cut the rocking of a box sliding at 0.3 m/s from 1.6 to
# 0.3 rad/s rms but did not make finger-slide or step-crawl agree (docs/engines.md),
# and they slow the env-only pivot-slide episode from 45x to 28x real time; so 1.
SUBSTEPS = 1

# The hand's simulated mass (kg) and rotational inertia (kg m^2) seen by the contact
# solver: 1000 kg is 5000x the heaviest bundled object (0.2 kg), so the 15 N of the
# nominal force changes the hand's speed by 1.5e-5 m/s within a step, before its
# joint velocities are set again (a stiff position-controlled robot). 10 kg m^2 = a
# 0.1 m radius of gyration: 0.75 N m turns it by < 1e-4 rad/s per step.
HAND_MASS = 1000.0
HAND_INERTIA = 10.0

# Torsional and rolling friction of a contact pair (unused at condim 3, MuJoCo wants 5).
_PAIR_SPIN_ROLL = "0 0 0"

_ZERO = (0.0, 0.0, 0.0)
_NO_BODY = -2  # a geom that touches the object with no body of the scene's (contact_sums)
# m: the compiled contact reading's math.hypot is the C library's, CPython's can differ
# from it in the last place (~1e-17 m at the scenes' 0.1 m); a point whose nearest
# contact is within this of a tie (with another contact or the assignment radius) is
# left to the Python loop. 1e-12 m is 1e5 such places, and a tie that close never
# happens in practice.
CONTACT_TIE_MARGIN = 1e-12
_NO_TRACE = np.empty((0, 3))  # the compiled loop's readings when nobody asked for them

# qpos / qvel addresses: the object's three joints first, then the hand's
_OBJECT, _HAND = 0, 3

# a table corner of MujocoWorld._sliding_friction: index, pair id, mu, the sphere's
# centre in the object's frame (2), the table's normal (2), the contact point's offset
# from the centre (2), the height bound, mu h / m, mu h / I, its sensordata address
_Corner = tuple[int, int, float, float, float, float, float, float, float, float, float, float, int]


def _f(values: Sequence[float]) -> str:
    return " ".join(repr(float(v)) for v in values)


def _quat(angle: float) -> str:
    """MuJoCo quaternion (w, x, y, z) of a scene rotation by ``angle`` (about -y)."""
    return _f((math.cos(angle / 2.0), 0.0, -math.sin(angle / 2.0), 0.0))


def _planar_joints(prefix: str) -> str:
    return (
        f'<joint name="{prefix}_x" type="slide" axis="1 0 0"/>'
        f'<joint name="{prefix}_y" type="slide" axis="0 0 1"/>'
        f'<joint name="{prefix}_angle" type="hinge" axis="0 -1 0"/>'
    )


def mjcf(spec: WorldSpec, config: SimConfig) -> str:
    """The MJCF model of a world (bodies at the origin: joint positions are poses)."""
    cfg = config
    w, h = spec.object_size
    m = spec.object_mass
    depth = cfg.depth
    gx, gy = cfg.gravity
    dt = cfg.time_step / SUBSTEPS  # MuJoCo's time step
    timeconst = max(SOLREF_TIME_CONSTANT, 2.0 * dt)  # MuJoCo's stable minimum
    solref, solimp = _f((timeconst, SOLREF[1])), _f(SOLIMP)
    off = 'contype="0" conaffinity="0"'  # only the <pair>s below collide
    # each table surface a plane through its contacts, its +z the surface normal (the
    # slab's frame turned by pi), touching the object's corner spheres (CORNER_RADIUS).
    # A plane is infinite, a slab of PyBullet is table_half_length long.
    tables = "".join(
        f'<geom name="table{k}" type="plane" {off} '
        f'size="{_f((cfg.table_half_length, depth, cfg.table_thickness / 2))}" '
        f'pos="{_f((t.point[0], 0.0, t.point[1]))}" quat="{_quat(t.angle + math.pi)}"/>'
        for k, t in enumerate(spec.tables)
    )
    hand = spec.hand
    r = CORNER_RADIUS
    if hand.kind == "palm":
        hx, hz = hand.half_extents
        hand_geom = (
            f'<geom name="hand" type="box" {off} '
            f'size="{_f((hx, depth / 2, hz))}" '
            f'pos="{_f((hand.center[0], 0.0, hand.center[1]))}" quat="{_quat(hand.angle)}"/>'
        )
        # a sphere inside each of the palm's corners: its edges against the object's faces
        ca, sa = math.cos(hand.angle), math.sin(hand.angle)
        for i, (sx, sz) in enumerate(((1, -1), (-1, -1), (-1, 1), (1, 1))):
            lx, lz = sx * (hx - r), sz * (hz - r)
            px, pz = hand.center[0] + ca * lx - sa * lz, hand.center[1] + sa * lx + ca * lz
            hand_geom += (
                f'<geom name="hand_c{i}" type="sphere" {off} size="{r!r}" '
                f'pos="{_f((px, 0.0, pz))}"/>'
            )
    else:
        hand_geom = (
            f'<geom name="hand" type="sphere" {off} size="{_f((hand.half_extents[0],))}" '
            f'pos="{_f((hand.center[0], 0.0, hand.center[1]))}"/>'
        )
    inertia = (m * (depth**2 + h * h) / 12.0, spec.object_inertia, m * (w * w + depth**2) / 12.0)

    corner_geoms = "".join(
        f'<geom name="object_c{i}" type="sphere" {off} size="{r!r}" '
        f'pos="{_f((sx * (w / 2 - r), 0.0, sz * (h / 2 - r)))}"/>'
        for i, (sx, sz) in enumerate(((1, -1), (-1, -1), (-1, 1), (1, 1)))
    )
    solreffriction = f' solreffriction="{_f(SOLREF_FRICTION)}"' if SOLREF_FRICTION else ""

    def pair(geom: str, mu: float, corners: bool) -> str:
        """The scene's mu on ``geom`` against the object's corners (or the box)."""
        condim = 3 if mu > 0.0 else 1
        return "".join(
            f'<pair name="{geom}_{obj}" geom1="{geom}" geom2="{obj}" condim="{condim}" '
            f'friction="{_f((mu, mu))} {_PAIR_SPIN_ROLL}" solref="{solref}" solimp="{solimp}"'
            f"{solreffriction}/>"
            for obj in ([f"object_c{i}" for i in range(4)] if corners else ["object"])
        )

    pairs = "".join(pair(f"table{k}", t.friction, True) for k, t in enumerate(spec.tables))
    pairs += pair("hand", hand.friction, hand.kind == "palm")  # a palm meets corners
    if hand.kind == "palm":  # and the palm's corners the box
        pairs += "".join(pair(f"hand_c{i}", hand.friction, False) for i in range(4))
    # the contact force of each table-corner pair with friction, the normal force its
    # explicit sliding friction needs (MujocoWorld._sliding_friction): a sensor reads it
    # into sensordata in C (mj_contactForce: efc_force as is, the cone being elliptic),
    # cheaper than looking the contact up from Python; sensors do not act on the physics
    sensors = "".join(
        f'<contact name="table{k}_object_c{i}" geom1="table{k}" geom2="object_c{i}" '
        'num="1" data="force"/>'
        for k, t in enumerate(spec.tables)
        if t.friction > 0.0
        for i in range(4)
    )
    return (
        '<mujoco model="sharedgrasp">'
        '<compiler angle="radian" autolimits="true"/>'
        f'<option timestep="{dt!r}" gravity="{_f((gx, 0.0, gy))}" integrator="Euler" '
        f'cone="elliptic" solver="Newton" iterations="{int(cfg.solver_iterations)}" '
        f'noslip_iterations="{NOSLIP_ITERATIONS}" impratio="{IMPRATIO!r}"/>'
        f"<worldbody>{tables}"
        f'<body name="object">{_planar_joints("object")}'
        f'<inertial pos="0 0 0" mass="{m!r}" diaginertia="{_f(inertia)}"/>'
        f'<geom name="object" type="box" {off} size="{_f((w / 2, depth / 2, h / 2))}"/>'
        f"{corner_geoms}</body>"
        f'<body name="hand" gravcomp="1">{_planar_joints("hand")}'
        f'<inertial pos="0 0 0" mass="{HAND_MASS!r}" diaginertia="{_f((HAND_INERTIA,) * 3)}"/>'
        f"{hand_geom}</body>"
        f"</worldbody><contact>{pairs}</contact>"
        f"{f'<sensor>{sensors}</sensor>' if sensors else ''}</mujoco>"
    )


class MujocoWorld:
    """The scene's object, table slabs and position-controlled hand in one MuJoCo model.

    Parameters
    ----------
    spec : WorldSpec
    config : SimConfig
    """

    engine = "mujoco"

    def __init__(self, spec: WorldSpec, config: SimConfig) -> None:
        self.spec, self.config = spec, config
        self.xml = mjcf(spec, config)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        model = self.model
        self._object_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
        # the box and its corner spheres
        self._object_geoms = frozenset(
            g for g in range(model.ngeom) if model.geom_bodyid[g] == self._object_body
        )
        self._other_of = {
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"table{k}"): k
            for k in range(len(spec.tables))
        }
        hand_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "hand")
        for g in range(model.ngeom):  # the palm or fingertip and the palm's corner spheres
            if model.geom_bodyid[g] == hand_body:
                self._other_of[g] = HAND
        # the robot's hand (Newton's law of the wrist sensor), as PyBullet's
        self._hand_mass = config.hand_mass
        self._hand_inertia = config.hand_mass * 0.02**2 / 2
        self._kp_rate = config.hand_position_gain / config.time_step
        self._dt = config.time_step
        # persistent views into MjData
        self._qpos, self._qvel = self.data.qpos, self.data.qvel
        self._qfrc = self.data.qfrc_constraint
        self._xfrc = self.data.xfrc_applied
        self._hand_q = self._qpos[_HAND : _HAND + 3]
        self._hand_v = self._qvel[_HAND : _HAND + 3]
        self._hand_f = self._qfrc[_HAND : _HAND + 3]
        self._object_q = self._qpos[_OBJECT : _OBJECT + 3]
        self._object_v = self._qvel[_OBJECT : _OBJECT + 3]
        self._object_xfrc = self._xfrc[self._object_body]  # its row (fx, fy, fz, tx, ty, tz)
        self._sensed = self.data.sensordata  # the table corners' contact forces (mjcf)
        self._mj_step = mujoco.mj_step
        # the table-corner pairs with friction (condim 3), whose sliding friction is
        # explicit (EXPLICIT_SLIDING_SPEED): (table geom, corner geom) -> corner index j,
        # and per corner (j, pair id, mu, the sphere's centre in the object's frame, the
        # table's normal into the object, ...). A plane is always a contact's geom1.
        self._table_pairs: dict[tuple[int, int], int] = {}
        self._corners: list[_Corner] = []
        h = config.time_step / SUBSTEPS
        for k in range(model.npair):
            g1, g2 = int(model.pair_geom1[k]), int(model.pair_geom2[k])
            table = self._other_of.get(g1)
            if table is None or table == HAND or g2 not in self._object_geoms:
                continue
            if model.pair_dim[k] != 3:  # mu = 0: no friction to make explicit
                continue
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_PAIR, k)
            sensor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
            assert sensor >= 0, name  # mjcf writes one per table-corner pair with friction
            self._table_pairs[(g1, g2)] = len(self._corners)
            local = model.geom_pos[g2]  # MuJoCo (x, 0, z) = scene (x, y)
            t = spec.tables[table]
            nx, ny = t.normal
            mu = float(model.pair_friction[k][0])
            # j, pair, mu, the centre in the object's frame, the normal, the contact
            # point from the centre (CORNER_RADIUS along -n), the centre's height p.n
            # above which it cannot touch, mu h / m and mu h / I (the slip a step of
            # friction mu N stops is N (mu h / m + arm^2 mu h / I)), and the sensordata
            # address of its normal force (the contact frame's first axis)
            near = t.point[0] * nx + t.point[1] * ny + CORNER_RADIUS + _NEAR_TABLE
            w_m, w_i = mu * h / spec.object_mass, mu * h / spec.object_inertia
            corner = (len(self._corners), k, mu, float(local[0]), float(local[2]), nx, ny)
            offset = (CORNER_RADIUS * nx, CORNER_RADIUS * ny)
            adr = int(model.sensor_adr[sensor])
            self._corners.append((*corner, *offset, near, w_m, w_i, adr))
        self._corner_pairs = [corner[1] for corner in self._corners]
        # the compiled loop's arrays (sgenv.mujoco_loop): per corner (mu, the centre,
        # the normal, the point's offset, the height bound, mu h / m, mu h / I), its
        # pair and sensordata address, and (flag, fx, fy) of its explicit friction now
        # and in the step before; the constants of a step; the state carried in and out
        self._model_address, self._data_address = self.model._address, self.data._address
        self._loop_table = np.array([c[2:12] for c in self._corners], dtype=np.float64)
        self._loop_table = self._loop_table.reshape(len(self._corners), 10)
        self._loop_pairs = np.array([c[1] for c in self._corners], dtype=np.int64)
        self._loop_adrs = np.array([c[12] for c in self._corners], dtype=np.int64)
        n = len(self._corners)
        self._loop_corners = (
            np.zeros((n, 3)),
            np.zeros((n, 3)),
            np.full(n, 3, dtype=np.int64),
        )
        self._loop_motion = np.array(
            [
                self._kp_rate,
                self._hand_mass,
                self._hand_inertia,
                self._dt,
                SERIES_ANGLE,
                0.0,  # the reach, below
                EXPLICIT_SLIDING_SPEED,
                self._dt,
            ]
        )
        self._loop_state = np.zeros(STATE_SIZE)
        # the compiled contact reading's lookups (contact_sums): the object's geoms, the
        # body each other geom touches it with (_NO_BODY: none) and the corner of a pair
        ngeom = model.ngeom
        self._loop_object = np.zeros(ngeom, dtype=np.bool_)
        self._loop_object[sorted(self._object_geoms)] = True
        self._loop_body = np.full(ngeom, _NO_BODY, dtype=np.int64)
        for g, key in self._other_of.items():
            self._loop_body[g] = key
        self._loop_corner = np.full((ngeom, ngeom), -1, dtype=np.int64)
        for (g1, g2), j in self._table_pairs.items():
            self._loop_corner[g1, g2] = j
        self._loop_bad = np.zeros(4)
        self._pair_dim = model.pair_dim
        # pair_dim of the corners, as Python ints (_dims; the compiled loop's array after
        # one ran, read from it when Python reads it: _from_loop)
        self._dims_now = [3] * len(self._corners)
        # whether _loop_corners hold _explicit and _dims (a compiled loop ran last)
        self._loop_synced = False
        # whether _explicit and _dims are still to be read from _loop_corners (a compiled
        # loop ran since Python last read them)
        self._from_loop = False
        # the farthest point of a corner sphere from the object's centre (m)
        self._reach = math.hypot(*spec.object_size) / 2.0
        self._loop_motion[5] = self._reach
        # explicit friction of the last step per corner j: (fx, fy) on the object, W
        # (_explicit; as _dims_now)
        self._explicit_now: dict[int, tuple[float, float]] = {}
        self._push = (0.0, 0.0, 0.0)
        self._wrench = (0.0, 0.0, 0.0)  # xfrc_applied of the object: fx, fz, ty (MuJoCo)
        self._target: tuple[float, ...] = (0.0,) * 6
        self._rate = (0.0, 0.0, 0.0)
        self._last_rate = (0.0, 0.0, 0.0)

    def _read_loop(self) -> None:
        """:attr:`_explicit` and :attr:`_dims` from the compiled loop's arrays."""
        explicit, _, dims = self._loop_corners
        self._explicit_now = {j: (r[1], r[2]) for j, r in enumerate(explicit.tolist()) if r[0]}
        self._dims_now = dims.tolist()
        self._from_loop = False

    @property
    def _explicit(self) -> dict[int, tuple[float, float]]:
        """Explicit friction of the last step per table corner j: (fx, fy) on the object, W."""
        if self._from_loop:
            self._read_loop()
        return self._explicit_now

    @_explicit.setter
    def _explicit(self, value: dict[int, tuple[float, float]]) -> None:
        if self._from_loop:
            self._read_loop()
        self._explicit_now = value

    @property
    def _dims(self) -> list[int]:
        """``pair_dim`` of the table corners (1: explicit friction, 3: MuJoCo's cone)."""
        if self._from_loop:
            self._read_loop()
        return self._dims_now

    @_dims.setter
    def _dims(self, value: list[int]) -> None:
        if self._from_loop:
            self._read_loop()
        self._dims_now = value

    def build(self, object_pose: Sequence[float]) -> None:
        """Reset the data: object at ``object_pose``, hand at its start, all at rest."""
        mujoco.mj_resetData(self.model, self.data)
        q = self._qpos
        q[_OBJECT : _OBJECT + 3] = [float(v) for v in object_pose]
        q[_HAND : _HAND + 3] = list(self.spec.hand_start)
        mujoco.mj_forward(self.model, self.data)
        self._push = (0.0, 0.0, 0.0)
        self._wrench = (0.0, 0.0, 0.0)
        for pair in self._corner_pairs:
            self._pair_dim[pair] = 3
        self._dims = [3] * len(self._corners)
        self._explicit = {}
        self._loop_synced = False
        self.command_hand(self.spec.hand_start, (0.0, 0.0, 0.0))
        self._rate = self._last_rate = (0.0, 0.0, 0.0)

    def command_hand(self, target_pose: Sequence[float], target_velocity: Sequence[float]) -> None:
        """The reference the hand's velocity servo tracks from the next step on."""
        # one tuple, no conversions (this runs every step; SharedGraspSim passes floats)
        self._target = (*target_pose, *target_velocity)

    def push_object(self, fx: float, fy: float, tau: float) -> None:
        """``xfrc_applied`` at the object's centre for the next step (scene z = MuJoCo -y)."""
        self._push = (fx, fy, tau)

    def _sliding_friction(self) -> tuple[float, float, float]:
        """Explicit Coulomb friction of the table corners that slide (``EXPLICIT_SLIDING_SPEED``).

        A table corner near its table (``_NEAR_TABLE``) whose contact point (the point
        of its sphere nearest the table) slips faster than the speed and than a step
        of its own friction would stop it (``mu N h w_t``, ``w_t`` the object's inverse
        mass at the point along the tangent) is frictionless (condim 1) in the next
        step and, if it touched the table in the last step with normal force ``N``, gets
        ``-mu N sign(v_t) t`` there. The others get MuJoCo's friction cone -- also a
        corner whose slip reversed under the last step's explicit friction, so that a
        stop ends in sticking. Returns the wrench of the explicit forces at the
        object's centre (W axes). Plain floats: this runs every step.
        """
        ovx, ovy, ow = self._object_v.tolist()
        dims, previous = self._dims, self._explicit
        if abs(ovx) + abs(ovy) + abs(ow) * self._reach <= EXPLICIT_SLIDING_SPEED:
            if previous or 1 in dims:  # no point of the object slips: all cones
                self._explicit = {}
                for j, pair in enumerate(self._corner_pairs):
                    dims[j] = 3
                    self._pair_dim[pair] = 3
            return 0.0, 0.0, 0.0
        ox, oy, oa = self._object_q.tolist()
        c, s = math.cos(oa), math.sin(oa)
        # the last step's contact forces (0 without a contact), read once when needed
        sensed: list[float] | None = None
        explicit: dict[int, tuple[float, float]] = {}
        fx_sum = fy_sum = tau_sum = 0.0
        speed = EXPLICIT_SLIDING_SPEED
        for j, pair, mu, lx, ly, nx, ny, rnx, rny, pn, w_m, w_i, adr in self._corners:
            ux, uy = c * lx - s * ly, s * lx + c * ly  # the sphere's centre from the object's
            if (ox + ux) * nx + (oy + uy) * ny > pn:
                continue  # too far to touch the table this step (its condim does not matter)
            rx, ry = ux - rnx, uy - rny  # the contact point
            slip = (ovy + ow * rx) * nx - (ovx - ow * ry) * ny  # along t = (-ny, nx)
            sliding = slip > speed or slip < -speed
            fn = 0.0
            if sliding:
                if sensed is None:
                    sensed = self._sensed.tolist()
                fn = sensed[adr]
                arm = ry * ny + rx * nx  # r x t
                stop = fn * (w_m + arm * arm * w_i)  # a step of mu N: mu h (1/m + arm^2/I) N
                if -stop <= slip <= stop:
                    sliding = False  # a step of friction stops it: the cone's
                else:
                    last = previous.get(j)
                    if last is not None and (nx * last[1] - ny * last[0]) * slip > 0.0:
                        sliding = False  # it reversed under the last step's friction: a stop
            dim = 1 if sliding else 3
            if dims[j] != dim:
                dims[j] = dim
                self._pair_dim[pair] = dim
            if not sliding or fn <= 0.0:
                continue
            f = -mu * fn if slip > 0.0 else mu * fn
            fx, fy = -f * ny, f * nx
            explicit[j] = (fx, fy)
            fx_sum += fx
            fy_sum += fy
            tau_sum += rx * fy - ry * fx
        self._explicit = explicit
        return fx_sum, fy_sum, tau_sum

    def step(self) -> None:
        """Set the hand's joint velocities from its reference, then ``SUBSTEPS`` x ``mj_step``."""
        self._loop_synced = False  # _sliding_friction changes _explicit and _dims
        px, py, pa, vx, vy, w = self._target
        hx, hy, ha = self._hand_q.tolist()
        k = self._kp_rate
        r0, r1, r2 = rate = (vx + k * (px - hx), vy + k * (py - hy), w + k * (pa - ha))
        self._last_rate, self._rate = self._rate, rate
        hand_v, model, data = self._hand_v, self.model, self.data
        push_x, push_y, push_tau = self._push
        row, corners = self._object_xfrc, self._corners
        for _ in range(SUBSTEPS):
            # item by item: half the cost of a slice assignment from a tuple
            hand_v[0], hand_v[1], hand_v[2] = r0, r1, r2
            fx, fy, tau = self._sliding_friction() if corners else (0.0, 0.0, 0.0)
            # the push and the explicit friction, at the object's centre (scene z = -y);
            # the row's other entries stay 0 (mj_resetData)
            wrench = (push_x + fx, push_y + fy, -(push_tau + tau))
            if wrench != self._wrench:
                self._wrench = wrench
                row[0], row[2], row[4] = wrench
            self._mj_step(model, data)
        self._push = (0.0, 0.0, 0.0)

    def hold(
        self,
        law: Callable[[tuple[float, float, float]], Sequence[float]],
        reference: list[float],
        dt: float,
        steps: int,
        reading: tuple[float, float, float] | None,
        readings: list[tuple[float, float, float]] | None = None,
    ) -> tuple[int, tuple[float, float, float] | None]:
        """``steps`` control steps in one loop (:meth:`sgenv.sim.SharedGraspSim.hold`).

        Each step is, with the same arithmetic, the simulator's: ``law`` of the wrist
        reading (:meth:`wrist_wrench`; ``reading`` for the first step if given), the
        hand reference ``reference`` (x, y, angle; updated in place) moved by the
        twist for ``dt`` (:func:`planner_service.core.planar.integrate_body_twist`,
        written out), :meth:`command_hand` of it and :meth:`step`. The bindings and
        constants are read once: this loop is the env's hot path
        (tests/test_mujoco.py checks it against those calls, to the bit). A law of
        :meth:`sgenv.control.HybridForceVelocityController.law` runs in the compiled
        loop of :mod:`sgenv.mujoco_loop` once the process has compiled it (its
        ``PLANNER_SERVICE_JIT`` policy), to the same bits.

        Returns
        -------
        tuple
            The steps done and None, or, when ``law`` returned a twist that is not
            finite (that step not done), the steps before it and that twist.
        """
        terms = getattr(law, "terms", None)
        if terms is None:
            return self._hold_python(law, reference, dt, steps, reading, readings)
        loop = compiled_hold()
        if loop is not None:
            return self._hold_compiled(loop, law, terms, reference, dt, steps, reading, readings)
        t0 = time.perf_counter()
        try:
            return self._hold_python(law, reference, dt, steps, reading, readings)
        finally:
            compiled_hold(time.perf_counter() - t0)  # toward the lazy policy's switch

    def _hold_compiled(
        self,
        loop: Callable[..., int],
        law: Callable[[tuple[float, float, float]], Sequence[float]],
        terms: tuple[float, ...],
        reference: list[float],
        dt: float,
        steps: int,
        reading: tuple[float, float, float] | None,
        readings: list[tuple[float, float, float]] | None = None,
    ) -> tuple[int, tuple[float, float, float] | None]:
        """:meth:`hold` in the compiled loop: this world's state in and out of its arrays.

        The corners' arrays keep their values between two compiled loops (the last
        one left them as it left :attr:`_explicit` and :attr:`_dims`): they are
        loaded from those only after Python changed them (:attr:`_loop_synced`).
        """
        controller = law.controller  # type: ignore[attr-defined]
        flt = controller._filtered
        state, (explicit, previous, dims) = self._loop_state, self._loop_corners
        state[:23] = (
            *reference,
            *self._rate,
            *self._last_rate,
            *self._wrench,
            *self._push,
            0.0 if reading is None else 1.0,
            *(reading or _ZERO),
            0.0 if flt is None else 1.0,
            *(flt or _ZERO),
        )
        state[23] = 0.0
        n = len(self._corners)
        if n and not self._loop_synced:
            current = self._explicit  # (first: it may be read from these arrays)
            explicit[:, 0] = 0.0
            for j, (fx, fy) in current.items():
                explicit[j] = (1.0, fx, fy)
            previous[:] = explicit
            dims[:] = self._dims
        self._loop_motion[7] = dt
        bad = self._loop_bad
        packed = getattr(law, "packed", None)  # the law's terms as the loop's array, once
        if packed is None:
            packed = law.packed = pack_law(terms)  # type: ignore[attr-defined]
        trace = _NO_TRACE if readings is None else np.empty((steps, 3))
        done = loop(
            self._model_address,
            self._data_address,
            steps,
            self._hand_q,
            self._hand_f,
            self._hand_v,
            self._object_q,
            self._object_v,
            self._object_xfrc,
            self._sensed,
            self._pair_dim,
            self._loop_table,
            self._loop_pairs,
            self._loop_adrs,
            dims,
            explicit,
            previous,
            self._loop_motion,
            packed,
            state,
            bad,
            trace,
        )
        if readings is not None:  # the reading of each step begun (a bad one's too)
            readings.extend(map(tuple, trace[: done + (1 if bad[0] else 0)].tolist()))
        v = state.tolist()
        reference[0], reference[1], reference[2] = v[0], v[1], v[2]
        self._rate, self._last_rate, self._wrench = (
            (v[3], v[4], v[5]),
            (v[6], v[7], v[8]),
            (v[9], v[10], v[11]),
        )
        if v[23]:  # a step was done: its command_hand and push
            self._target, self._push = tuple(v[24:30]), (v[12], v[13], v[14])
        if v[19]:
            controller._filtered = [v[20], v[21], v[22]]
        # the arrays hold _explicit and _dims now (read from them when Python reads them)
        self._from_loop = n > 0
        self._loop_synced = True
        if bad[0]:
            b = bad.tolist()
            return done, (b[1], b[2], b[3])
        return done, None

    def _hold_python(
        self,
        law: Callable[[tuple[float, float, float]], Sequence[float]],
        reference: list[float],
        dt: float,
        steps: int,
        reading: tuple[float, float, float] | None,
        readings: list[tuple[float, float, float]] | None = None,
    ) -> tuple[int, tuple[float, float, float] | None]:
        """:meth:`hold` in Python (any ``law``)."""
        self._loop_synced = False  # _sliding_friction changes _explicit and _dims
        x, y, a = reference
        hand_q, hand_f, hand_v = self._hand_q, self._hand_f, self._hand_v
        k, m, inertia, wdt = self._kp_rate, self._hand_mass, self._hand_inertia, self._dt
        model, data, mj_step = self.model, self.data, self._mj_step
        row, sliding = self._object_xfrc, self._sliding_friction if self._corners else None
        rate, last, applied, push = self._rate, self._last_rate, self._wrench, self._push
        cos, sin, series = math.cos, math.sin, SERIES_ANGLE
        bad: tuple[float, float, float] | None = None
        target: tuple[float, ...] | None = None
        done = 0
        for done in range(steps):  # noqa: B007 (done counts the steps on the way out)
            hx, hy, ha = hand_q.tolist()
            if reading is None:  # wrist_wrench()
                fcx, fcy, tcz = hand_f.tolist()
                (r0, r1, r2), (l0, l1, l2) = rate, last
                fx = m * (r0 - l0) / wdt - fcx
                fy = m * (r1 - l1) / wdt - fcy
                tau = inertia * (r2 - l2) / wdt - tcz
                c, s = cos(ha), sin(ha)
                reading = (c * fx + s * fy, -s * fx + c * fy, tau)
            if readings is not None:
                readings.append(reading)
            vx, vy, w = law(reading)
            if (vx - vx) + (vy - vy) + (w - w) != 0.0:  # NaN or inf (finite: 0.0)
                bad = (vx, vy, w)
                break
            # integrate_body_twist(x, y, a, vx, vy, w, dt), term for term
            phi = w * dt
            if abs(phi) < series:
                p, q = dt * (1.0 - phi * phi / 6.0), dt * phi / 2.0
            else:
                p, q = sin(phi) / w, (1.0 - cos(phi)) / w
            lx, ly = p * vx - q * vy, q * vx + p * vy
            c, s = cos(a), sin(a)
            nx, ny, na = x + c * lx - s * ly, y + s * lx + c * ly, a + phi
            # command_hand((x, y, a), twist rate) and step()
            tvx, tvy, tw = (nx - x) / dt, (ny - y) / dt, (na - a) / dt
            r0, r1, r2 = new = (tvx + k * (x - hx), tvy + k * (y - hy), tw + k * (a - ha))
            last, rate = rate, new
            push_x, push_y, push_tau = push
            for _ in range(SUBSTEPS):
                hand_v[0], hand_v[1], hand_v[2] = r0, r1, r2
                fx, fy, tau = sliding() if sliding is not None else (0.0, 0.0, 0.0)
                wrench = (push_x + fx, push_y + fy, -(push_tau + tau))
                if wrench != applied:
                    applied = wrench
                    row[0], row[2], row[4] = wrench
                mj_step(model, data)
            push = (0.0, 0.0, 0.0)  # push_object acts for one step
            target = (x, y, a, tvx, tvy, tw)
            x, y, a = nx, ny, na
            reading = None
        else:
            done = steps
        if target is not None:  # the last step's command_hand and push
            self._target, self._push = target, push
        self._rate, self._last_rate, self._wrench = rate, last, applied
        reference[0], reference[1], reference[2] = x, y, a
        return done, bad

    def joint_states(self) -> tuple[float, ...]:
        """Hand and object joint positions and velocities (plain floats)."""
        q, v = self._qpos.tolist(), self._qvel.tolist()
        return (*q[_HAND : _HAND + 3], *v[_HAND : _HAND + 3], *q[:3], *v[:3])

    def wrist_wrench(self) -> tuple[float, float, float]:
        """``m a - (contact wrench on the hand)`` at H's origin (tared), in H."""
        fcx, fcy, tcz = self._hand_f.tolist()
        (r0, r1, r2), (l0, l1, l2) = self._rate, self._last_rate
        m, dt = self._hand_mass, self._dt
        fx = m * (r0 - l0) / dt - fcx
        fy = m * (r1 - l1) / dt - fcy
        tau = self._hand_inertia * (r2 - l2) / dt - tcz
        a = self._hand_q.item(2)
        c, s = math.cos(a), math.sin(a)
        return (c * fx + s * fy, -s * fx + c * fy, tau)  # R^T f: into H

    def contact_points(self) -> list[RawContact]:
        """The object's contacts of the last step, from ``d.contact`` and ``efc_force``."""
        d = self.data
        if not d.ncon:
            return []
        # each field of all contacts in one binding call, efc_force as floats in one
        con = d.contact
        geoms, pos, frame = con.geom.tolist(), con.pos.tolist(), con.frame.tolist()
        dist, adr, dim = con.dist.tolist(), con.efc_address.tolist(), con.dim.tolist()
        efc = d.efc_force.tolist()
        objs, other_of = self._object_geoms, self._other_of
        explicit, pairs = self._explicit, self._table_pairs
        out: list[RawContact] = []
        fields = zip(geoms, adr, frame, pos, dist, dim, strict=True)  # one per contact
        for (g1, g2), a, fr, p, depth, dim_i in fields:
            if a < 0:  # not a constraint of this step
                continue
            # the contact frame's first axis points from geom1 to geom2 and its force
            # (normal, tangent 1, tangent 2) acts on geom2
            if g2 in objs:
                other, sign = g1, 1.0
            elif g1 in objs:
                other, sign = g2, -1.0
            else:
                continue
            key = other_of.get(other)
            if key is None:
                continue
            fn = efc[a]
            fx = fy = 0.0
            if dim_i >= 3:
                f1, f2 = efc[a + 1], efc[a + 2]
                fx = f1 * fr[3] + f2 * fr[6]
                fy = f1 * fr[5] + f2 * fr[8]
            elif explicit:  # a sliding table corner (geom2, sign 1): its explicit friction
                j = pairs.get((g1, g2))
                if j is not None and j in explicit:
                    fx, fy = explicit[j]
            out.append(
                (
                    key,
                    p[0],
                    p[2],
                    sign * fr[0],
                    sign * fr[2],
                    fn,
                    sign * fx,
                    sign * fy,
                    -depth if depth < 0.0 else 0.0,
                )
            )
        return out

    def contact_sums(
        self, near: list[tuple[int, float, float]], radius: float, tiny: float
    ) -> tuple[Any, ...] | None:
        """:meth:`contact_points` given to the nearest contacts of the moment, compiled.

        The loop of :meth:`sgenv.sim.SharedGraspSim.state` that sums each engine point
        into the contact of the moment nearest to it, with the same arithmetic
        (:func:`sgenv._mujoco_kernel.contact_sums`), right after a compiled
        :meth:`hold` (whose arrays hold the explicit friction); else None, and near a
        tie (:data:`CONTACT_TIE_MARGIN`) too: the caller's Python loop decides.

        Parameters
        ----------
        near : list of (body, x, y)
            Per contact of the moment the body it touches the object with (a table
            slab's index or :data:`sgenv.physics.HAND`) and its location (W).
        radius : float
            m: a point farther than this from every contact of its body is unmodeled.
        tiny : float
            Added to each point's normal force for its weight in the location and normal.

        Returns
        -------
        tuple or None
            What :meth:`sgenv.sim.SharedGraspSim._assign` returns (lists of the
            contacts' sums and point counts, the unmodeled force, the deepest
            penetration); None as said.
        """
        d = self.data
        if not self._loop_synced or d.ncon < 2:  # (0 or 1 contact: other array layouts)
            return None
        kernel = compiled_contacts()
        con = d.contact
        n = len(near)
        sums, counts = np.zeros((n, 9)), np.zeros(n, dtype=np.int64)
        unmodeled, max_pen, tie = kernel(
            con.geom,
            con.pos,
            con.frame,
            con.dist,
            con.efc_address,
            con.dim,
            d.efc_force,
            self._loop_object,
            self._loop_body,
            self._loop_corner,
            self._loop_corners[0],
            np.array(near, dtype=np.float64).reshape(n, 3),
            radius,
            tiny,
            CONTACT_TIE_MARGIN,
            sums,
            counts,
        )
        if tie:
            return None
        return (*sums.T.tolist(), counts.tolist(), unmodeled, max_pen)

    def close(self) -> None:
        """Nothing to release (the model and data are freed with this object)."""
