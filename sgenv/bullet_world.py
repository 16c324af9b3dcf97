"""The PyBullet world of a scene: :class:`sgenv.physics.PhysicsWorld` on PyBullet.

The bodies, their frames, the friction product rule and the compliant contacts are
described in :mod:`sgenv.sim`'s module docstring ("Bodies", "Friction and contact
stiffness"); every PyBullet call goes through :class:`sgenv.bullet.BulletClient`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from sgenv.bullet import BulletClient
from sgenv.physics import HAND, RawContact, WorldSpec

if TYPE_CHECKING:  # sgenv.sim imports this module
    from sgenv.sim import SimConfig

__all__ = ["CHAIN_LINK_MASS", "BulletWorld"]

# Mass (kg) of each of the two massless-in-spirit intermediate links of a planar
# chain (Featherstone needs mass > 0). 1e-5 kg is 2e-4 of the lightest object.
CHAIN_LINK_MASS = 1e-5

# PyBullet joint indices of a planar chain: x slide, y (PyBullet z) slide, angle.
_JOINTS = (0, 1, 2)
_LINK = 2  # the link that carries the shape (object box / hand)

# Direction of the revolute joints in PyBullet coordinates: scene z = PyBullet -y.
_SCENE_Z_AXIS = (0.0, -1.0, 0.0)

# PyBullet velocityGain of the hand motors: track the commanded velocity exactly.
_UNIT_GAINS = [1.0, 1.0, 1.0]


def _pb(point: Sequence[float] | np.ndarray, out_of_plane: float = 0.0) -> list[float]:
    """Scene point (x, y) -> PyBullet (x, out_of_plane, y)."""
    return [float(point[0]), float(out_of_plane), float(point[1])]


def _pb_quat(angle: float) -> list[float]:
    """Quaternion (x, y, z, w) of a scene rotation by ``angle`` (about PyBullet -y)."""
    return [0.0, -math.sin(angle / 2.0), 0.0, math.cos(angle / 2.0)]


class BulletWorld:
    """The scene's object, table slabs and actuated hand in one PyBullet client (DIRECT).

    Parameters
    ----------
    spec : WorldSpec
    config : SimConfig
    """

    engine = "pybullet"

    def __init__(self, spec: WorldSpec, config: SimConfig) -> None:
        self.spec, self.config = spec, config
        self.bullet = BulletClient()
        self._built = False

    # ------------------------------------------------------------------ building

    def _chain(self, mass: float, shape: int, inertia: list[float] | None = None) -> int:
        """Fixed-base planar chain: slide x, slide z (scene y), turn about -y."""
        pb = self.bullet
        body = pb.chain(
            link_masses=[CHAIN_LINK_MASS, CHAIN_LINK_MASS, mass],
            link_shapes=[-1, -1, shape],
            joint_types=[pb.JOINT_PRISMATIC, pb.JOINT_PRISMATIC, pb.JOINT_REVOLUTE],
            joint_axes=[[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], list(_SCENE_Z_AXIS)],
        )
        for link in (-1, *_JOINTS):
            pb.never_sleep_undamped(body, link)
        if inertia is not None:
            pb.set_inertia(body, _LINK, inertia)
        return body

    def _surface_dynamics(self, body: int, link: int, friction: float) -> None:
        cfg = self.config
        self.bullet.set_surface(
            body,
            link,
            friction=friction,
            # per body 2k and d/2: Bullet's series/sum rules give k and d per point
            stiffness=2.0 * cfg.contact_stiffness,
            damping=0.5 * cfg.contact_damping,
            friction_anchor=cfg.friction_anchor,
        )

    def build(self, object_pose: Sequence[float]) -> None:
        """Rebuild every body (``resetSimulation``); the object at ``object_pose``."""
        spec, cfg, pb = self.spec, self.config, self.bullet
        if self._built:
            pb.reset_simulation()
        self._built = True
        pb.set_engine(cfg.time_step, cfg.solver_iterations)
        gx, gy = cfg.gravity
        pb.set_gravity(gx, 0.0, gy)

        # object: box on a passive planar chain
        w, h = spec.object_size
        mass = spec.object_mass
        shape = pb.box_shape([w / 2, cfg.depth / 2, h / 2])
        inertia = [
            mass * (cfg.depth**2 + h * h) / 12.0,
            spec.object_inertia,
            mass * (w * w + cfg.depth**2) / 12.0,
        ]
        self._object = self._chain(mass - 2 * CHAIN_LINK_MASS, shape, inertia)
        pb.free_joints(self._object, _JOINTS)
        self._surface_dynamics(self._object, _LINK, 1.0)
        for j in _JOINTS:
            pb.reset_joint(self._object, j, float(object_pose[j]), 0.0)

        # tables: one static slab per environment surface
        self.tables: list[int] = []
        for slab in spec.tables:
            box = pb.box_shape([cfg.table_half_length, cfg.depth, cfg.table_thickness / 2])
            body = pb.static_body(box, _pb(slab.center), _pb_quat(slab.angle))
            self._surface_dynamics(body, -1, slab.friction)
            self.tables.append(body)

        # hand: palm box or sphere fingertip on an actuated planar chain (link frame = H)
        hand = spec.hand
        if hand.kind == "palm":
            hand_shape = pb.box_shape(
                [hand.half_extents[0], cfg.depth / 2, hand.half_extents[1]],
                frame_position=_pb(hand.center),
                frame_orientation=_pb_quat(hand.angle),
            )
        else:
            hand_shape = pb.sphere_shape(hand.half_extents[0], _pb(hand.center))
        # inertia of a 2 cm disc-like hand about its own origin; it is position
        # controlled, so the value only has to be sane
        i_hand = cfg.hand_mass * 0.02**2 / 2
        self._hand = self._chain(cfg.hand_mass, hand_shape, [i_hand, i_hand, i_hand])
        self._surface_dynamics(self._hand, _LINK, hand.friction)
        for table in self.tables:  # the hand is not part of the contact model
            pb.disable_collision(self._hand, table, _LINK, -1)
        for j in _JOINTS:
            pb.reset_joint(self._hand, j, float(spec.hand_start[j]), 0.0)
        self._motor_forces = [cfg.hand_max_force, cfg.hand_max_force, cfg.hand_max_torque]
        self._motor_kp = [cfg.hand_position_gain] * 3
        self.command_hand(list(spec.hand_start), [0.0, 0.0, 0.0])

        # static weights carried by the x and y (PyBullet z) slides of the hand, for taring
        g = np.array(cfg.gravity, dtype=float)
        self._tare = (
            (2 * CHAIN_LINK_MASS + cfg.hand_mass) * float(g[0]),
            (CHAIN_LINK_MASS + cfg.hand_mass) * float(g[1]),
        )
        self._other_of = {body: k for k, body in enumerate(self.tables)}
        self._other_of[self._hand] = HAND

    @property
    def ids(self) -> dict[str, int | list[int]]:
        """PyBullet ids: ``client``, ``object``, ``hand``, ``tables`` (shapes on link 2)."""
        return {
            "client": self.bullet.id,
            "object": self._object,
            "hand": self._hand,
            "tables": list(self.tables),
        }

    # ------------------------------------------------------------------ stepping

    def command_hand(self, target_pose: Sequence[float], target_velocity: Sequence[float]) -> None:
        """PyBullet's position/velocity motors (``POSITION_CONTROL``) on the hand's joints."""
        self.bullet.position_control(
            self._hand,
            _JOINTS,
            target_pose,
            target_velocity,
            self._motor_forces,
            self._motor_kp,
            _UNIT_GAINS,
        )

    def push_object(self, fx: float, fy: float, tau: float) -> None:
        """``applyExternalForce/Torque`` at the object's centre (cleared by the step)."""
        sx, sy = self.bullet.joint_states(self._object, _JOINTS[:2])
        x, y = sx.position, sy.position
        # scene z (CCW torque) is PyBullet -y (sgenv.sim, "Frames and signs")
        self.bullet.apply_external_wrench(
            self._object, _LINK, (fx, 0.0, fy), (x, 0.0, y), (0.0, -tau, 0.0)
        )

    def step(self) -> None:
        """``stepSimulation``."""
        self.bullet.step()

    # --------------------------------------------------------------- measurement

    def joint_states(self) -> tuple[float, ...]:
        """Hand and object joint positions and velocities (plain floats)."""
        (hx, hvx, *_), (hy, hvy, *_), (ha, hw, *_) = self.bullet.joint_states_raw(
            self._hand, _JOINTS
        )
        (ox, ovx, *_), (oy, ovy, *_), (oa, ow, *_) = self.bullet.joint_states_raw(
            self._object, _JOINTS
        )
        return (hx, hy, ha, hvx, hvy, hw, ox, oy, oa, ovx, ovy, ow)

    def wrist_wrench(self) -> tuple[float, float, float]:
        """The hand motors' generalized forces minus the static weight, in H."""
        # plain tuples (JointState order: position, velocity, reactions, motor force)
        sx, sy, sa = self.bullet.joint_states_raw(self._hand, _JOINTS)
        # motor generalized forces minus the static weight they carry, W axes
        fx, fy, tau = (sx[3] + self._tare[0], sy[3] + self._tare[1], sa[3])
        c, s = math.cos(sa[0]), math.sin(sa[0])
        return (c * fx + s * fy, -s * fx + c * fy, tau)  # R^T f: into H

    def contact_points(self) -> list[RawContact]:
        """The object's PyBullet contact points with a table slab or the hand."""
        # All points in PyBullet's internal pair order: normalOnB points into body A
        # and the friction vector (lf1 d1 + lf2 d2) is the force on body A. A query
        # with the bodies swapped flips the normal but not the friction vector, so
        # read them unfiltered and orient each point by where the object is.
        # Plain tuples in ContactPoint order: flag, body_a, body_b, link_a, link_b,
        # position_on_a, position_on_b, normal_on_b, distance, normal_force,
        # lateral_friction_1, lateral_dir_1, lateral_friction_2, lateral_dir_2.
        obj_body, other_of = self._object, self._other_of
        out: list[RawContact] = []
        for pt in self.bullet.contact_points_raw():
            (_, body_a, body_b, _, _, pa, pb_, nb, distance, normal_force, f1, d1, f2, d2) = pt
            if body_a == obj_body:
                other, sign = body_b, 1.0
            elif body_b == obj_body:
                other, sign = body_a, -1.0
            else:
                continue
            key = other_of.get(other)
            if key is None:
                continue
            out.append(
                (
                    key,
                    0.5 * (pa[0] + pb_[0]),
                    0.5 * (pa[2] + pb_[2]),
                    sign * nb[0],
                    sign * nb[2],
                    normal_force,
                    sign * (f1 * d1[0] + f2 * d2[0]),
                    sign * (f1 * d1[2] + f2 * d2[2]),
                    -distance if distance < 0.0 else 0.0,
                )
            )
        return out

    def close(self) -> None:
        """Disconnect from PyBullet (idempotent)."""
        self.bullet.close()
