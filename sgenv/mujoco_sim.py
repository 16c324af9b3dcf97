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
* **Hand** -- the palm box or the fingertip sphere on a planar body with the same
  three joints. It is a stiff position-controlled robot like PyBullet's motors:
  before every step its joint velocities are set to the commanded rate plus
  ``hand_position_gain`` of the pose error per step (what PyBullet's
  ``POSITION_CONTROL`` motor with velocityGain 1 asks its constraint), and it
  weighs ``HAND_MASS`` (gravity compensated) so the contacts do not deflect it
  within a step. The wrist sensor is Newton's law of the real hand
  (``SimConfig.hand_mass``): ``f = m a - (contact wrench on the hand)`` at H's
  origin, tared, in H -- the contact wrench is MuJoCo's ``qfrc_constraint`` of the
  hand's joints (their axes are W's x, y and scene z through H's origin).

Contacts (docs/engines.md): only the scene's body pairs collide, one ``<pair>``
per table slab and one for the hand, each with the scene's mu (so MuJoCo's
max-rule of combining geom frictions never applies), ``condim`` 3 (planar
sliding friction; 1 for mu = 0), elliptic friction cones, stiff contacts
(``SOLREF``, ``SOLIMP``), stiff sticking friction (``IMPRATIO``) and the noslip
solver (``NOSLIP_ITERATIONS``), which remove the slow creep of soft sticking
contacts; ``SUBSTEPS`` MuJoCo steps per simulation step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import mujoco

from sgenv.physics import HAND, RawContact, WorldSpec

if TYPE_CHECKING:  # sgenv.sim imports this module
    from sgenv.sim import SimConfig

__all__ = [
    "CORNER_RADIUS",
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
# damps the rocking of sliding boxes (docs/engines.md) but makes friction weaker than
# mu N: measured with a block coasting under a push of exactly mu m g (0.2 kg, mu 0.3),
# (0.02, 1) gives 0.93 mu N at 0.05 and 0.3 m/s and (0.005, 1) 0.98 mu N at 0.01 m/s,
# also when it is applied only to contacts that slide; so it is not used.
SOLREF_FRICTION: tuple[float, float] | None = None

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

# MuJoCo steps per simulation step (each SimConfig.time_step / SUBSTEPS). 4 cut the
# rocking of a box sliding at 0.3 m/s from 1.6 to 0.3 rad/s rms (friction stays mu N)
# but do not make finger-slide or step-crawl agree (docs/engines.md) and slow the
# env-only pivot-slide episode from 45x to 28x real time; so 1.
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

# qpos / qvel addresses: the object's three joints first, then the hand's
_OBJECT, _HAND = 0, 3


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
    if hand.kind == "palm":
        hand_geom = (
            f'<geom name="hand" type="box" {off} '
            f'size="{_f((hand.half_extents[0], depth / 2, hand.half_extents[1]))}" '
            f'pos="{_f((hand.center[0], 0.0, hand.center[1]))}" quat="{_quat(hand.angle)}"/>'
        )
    else:
        hand_geom = (
            f'<geom name="hand" type="sphere" {off} size="{_f((hand.half_extents[0],))}" '
            f'pos="{_f((hand.center[0], 0.0, hand.center[1]))}"/>'
        )
    inertia = (m * (depth**2 + h * h) / 12.0, spec.object_inertia, m * (w * w + depth**2) / 12.0)

    r = CORNER_RADIUS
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
            f'<pair geom1="{geom}" geom2="{obj}" condim="{condim}" '
            f'friction="{_f((mu, mu))} {_PAIR_SPIN_ROLL}" solref="{solref}" solimp="{solimp}"'
            f"{solreffriction}/>"
            for obj in ([f"object_c{i}" for i in range(4)] if corners else ["object"])
        )

    pairs = "".join(pair(f"table{k}", t.friction, True) for k, t in enumerate(spec.tables))
    pairs += pair("hand", hand.friction, hand.kind == "palm")  # a palm meets corners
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
        f"</worldbody><contact>{pairs}</contact></mujoco>"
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
        self._other_of[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "hand")] = HAND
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
        self._mj_step = mujoco.mj_step
        self._pushed = False
        self._target: tuple[float, ...] = (0.0,) * 6
        self._rate = (0.0, 0.0, 0.0)
        self._last_rate = (0.0, 0.0, 0.0)

    def build(self, object_pose: Sequence[float]) -> None:
        """Reset the data: object at ``object_pose``, hand at its start, all at rest."""
        mujoco.mj_resetData(self.model, self.data)
        q = self._qpos
        q[_OBJECT : _OBJECT + 3] = [float(v) for v in object_pose]
        q[_HAND : _HAND + 3] = list(self.spec.hand_start)
        mujoco.mj_forward(self.model, self.data)
        self._pushed = False
        self.command_hand(self.spec.hand_start, (0.0, 0.0, 0.0))
        self._rate = self._last_rate = (0.0, 0.0, 0.0)

    def command_hand(self, target_pose: Sequence[float], target_velocity: Sequence[float]) -> None:
        """The reference the hand's velocity servo tracks from the next step on."""
        # one tuple, no conversions (this runs every step; SharedGraspSim passes floats)
        self._target = (*target_pose, *target_velocity)

    def push_object(self, fx: float, fy: float, tau: float) -> None:
        """``xfrc_applied`` at the object's centre for the next step (scene z = MuJoCo -y)."""
        self._xfrc[self._object_body] = (fx, 0.0, fy, 0.0, -tau, 0.0)
        self._pushed = True

    def step(self) -> None:
        """Set the hand's joint velocities from its reference, then ``SUBSTEPS`` x ``mj_step``."""
        px, py, pa, vx, vy, w = self._target
        hx, hy, ha = self._hand_q.tolist()
        k = self._kp_rate
        r0, r1, r2 = rate = (vx + k * (px - hx), vy + k * (py - hy), w + k * (pa - ha))
        self._last_rate, self._rate = self._rate, rate
        hand_v, model, data = self._hand_v, self.model, self.data
        for _ in range(SUBSTEPS):
            # item by item: half the cost of a slice assignment from a tuple
            hand_v[0], hand_v[1], hand_v[2] = r0, r1, r2
            self._mj_step(model, data)
        if self._pushed:
            self._xfrc[self._object_body] = 0.0
            self._pushed = False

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
        con = d.contact
        geom1, geom2 = con.geom1.tolist(), con.geom2.tolist()
        pos, frame = con.pos.tolist(), con.frame.tolist()
        dist, adr, dim = con.dist.tolist(), con.efc_address.tolist(), con.dim.tolist()
        efc = d.efc_force
        objs, other_of = self._object_geoms, self._other_of
        out: list[RawContact] = []
        for i in range(len(geom1)):
            if adr[i] < 0:  # not a constraint of this step
                continue
            # the contact frame's first axis points from geom1 to geom2 and its force
            # (normal, tangent 1, tangent 2) acts on geom2
            if geom2[i] in objs:
                other, sign = geom1[i], 1.0
            elif geom1[i] in objs:
                other, sign = geom2[i], -1.0
            else:
                continue
            key = other_of.get(other)
            if key is None:
                continue
            a = adr[i]
            fr = frame[i]
            fn = float(efc[a])
            fx = fy = 0.0
            if dim[i] >= 3:
                f1, f2 = float(efc[a + 1]), float(efc[a + 2])
                fx = f1 * fr[3] + f2 * fr[6]
                fy = f1 * fr[5] + f2 * fr[8]
            p = pos[i]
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
                    -dist[i] if dist[i] < 0.0 else 0.0,
                )
            )
        return out

    def close(self) -> None:
        """Nothing to release (the model and data are freed with this object)."""
