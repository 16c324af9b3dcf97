"""The physics-engine interface of the simulator: one small protocol, one world per engine.

:class:`sgenv.sim.SharedGraspSim` keeps everything that does not depend on the
engine -- the scene checks, the hand reference and its integration, the realized
contact modes (docs/method.md §2), the wrist sensor's disturbances and noise, the
observation -- and talks to the physics only through a :class:`PhysicsWorld`:

* :class:`sgenv.bullet_world.BulletWorld` -- PyBullet (the default, ``engine: pybullet``),
* :class:`sgenv.mujoco_sim.MujocoWorld` -- MuJoCo (``engine: mujoco``, the ``mujoco`` extra).

A world is built from a :class:`WorldSpec` (the scene's box, table slabs and hand
shape in scene coordinates, derived once by :mod:`sgenv.sim`), and reports

* the joint states of the hand's and the object's planar chains (pose in W and its
  time derivative, :meth:`PhysicsWorld.joint_states`),
* the wrist wrench (the robot's wrench on the hand at H's origin, tared, in H),
* the contact points between the object and a table or the hand, each a
  :data:`RawContact` with its location, its normal into the object, its normal
  force and its friction force on the object (W) and its penetration.

Relative velocities at a contact follow from the two bodies' twists (the shared
code computes them, docs/method.md §2), so both engines are measured alike.
Frames are the same for every engine: the scene plane (x, y) is the engine's
(x, z) plane and scene angles turn about the engine's -y (module docstring of
:mod:`sgenv.sim`, "Frames and signs").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

__all__ = [
    "ENGINES",
    "HAND",
    "Engine",
    "HandShape",
    "PhysicsWorld",
    "RawContact",
    "TableSlab",
    "WorldSpec",
]

#: The engines behind :class:`PhysicsWorld` (``SimConfig.engine``, ``--engine``).
Engine = Literal["pybullet", "mujoco"]
ENGINES: tuple[str, ...] = ("pybullet", "mujoco")

#: ``other`` of a :data:`RawContact` on the hand (table slabs are 0, 1, ...).
HAND = -1

#: One contact point of the object: ``(other, px, py, nx, ny, normal_force, fx, fy,
#: depth)`` -- the other body (:data:`HAND` or a table slab's index), the location in
#: W, the unit normal into the object, the normal force (N, >= 0), the friction force
#: on the object in W (N) and the penetration (m, >= 0). Plain floats: the measurement
#: reads every point of every control period.
RawContact = tuple[int, float, float, float, float, float, float, float, float]


@dataclass(frozen=True)
class TableSlab:
    """A static table slab: its surface is the line through ``point`` with ``normal``.

    Attributes
    ----------
    center : tuple of float
        Centre of the slab (scene coordinates, m): ``point - normal * thickness / 2``.
    point : tuple of float
        A point of the surface line (the centroid of its contacts, m).
    angle : float
        rad: direction of the surface's tangent t = (-n_y, n_x).
    normal : tuple of float
        The surface normal into the object (unit, W).
    friction : float
        The scene's mu of the contacts on this surface.
    """

    center: tuple[float, float]
    point: tuple[float, float]
    angle: float
    normal: tuple[float, float]
    friction: float


@dataclass(frozen=True)
class HandShape:
    """The hand's collision shape in its frame H.

    Attributes
    ----------
    kind : str
        ``"palm"`` (a box whose contact face spans the two hand contacts) or
        ``"finger"`` (a sphere touching the single hand contact).
    center : tuple of float
        Centre of the box or sphere in H (m).
    angle : float
        rad: direction of the palm's face in H (0 for a finger).
    half_extents : tuple of float
        Palm: (half face length, half thickness); finger: (radius, radius).
    friction : float
        The scene's mu of the hand contacts.
    """

    kind: str
    center: tuple[float, float]
    angle: float
    half_extents: tuple[float, float]
    friction: float


@dataclass(frozen=True)
class WorldSpec:
    """What an engine builds: the scene's bodies in scene coordinates (SI units).

    Attributes
    ----------
    object_size : tuple of float
        The box's width and height (m).
    object_mass : float
        kg.
    object_inertia : float
        The box's inertia about scene z through its centre (kg m^2).
    tables : tuple of TableSlab
    hand : HandShape
    hand_start : tuple of float
        The hand's initial pose (x, y, angle) in W.
    """

    object_size: tuple[float, float]
    object_mass: float
    object_inertia: float
    tables: tuple[TableSlab, ...]
    hand: HandShape
    hand_start: tuple[float, float, float]


class PhysicsWorld(Protocol):
    """One engine's world of a scene (see the module docstring).

    The hand is a stiff, position-controlled robot: :meth:`command_hand` sets the
    reference it tracks (pose and velocity in W); the object is free in the plane.

    A world may also have a ``hold`` method that runs a whole control period of
    controller, hand reference and steps in one loop, to the bit what the calls above
    give (:meth:`sgenv.mujoco_sim.MujocoWorld.hold`, used by
    :meth:`sgenv.sim.SharedGraspSim.hold`); without one the simulator makes the calls.
    """

    engine: str

    def build(self, object_pose: Sequence[float]) -> None:
        """(Re)build the world at rest: the object at ``object_pose``, the hand at its start."""
        ...

    def command_hand(self, target_pose: Sequence[float], target_velocity: Sequence[float]) -> None:
        """The hand's joint reference (x, y, angle) and its rate, held until the next command."""
        ...

    def push_object(self, fx: float, fy: float, tau: float) -> None:
        """A wrench (W axes, at the object's centre) acting during the next step only."""
        ...

    def step(self) -> None:
        """Advance one time step."""
        ...

    def joint_states(self) -> tuple[float, ...]:
        """``(hx, hy, ha, hvx, hvy, hw, ox, oy, oa, ovx, ovy, ow)``: hand and object pose and rate."""
        ...

    def wrist_wrench(self) -> tuple[float, float, float]:
        """The robot's wrench on the hand during the last step, tared, in H (fx, fy, tau)."""
        ...

    def contact_points(self) -> Sequence[RawContact]:
        """The object's contact points of the last step (with a table slab or the hand)."""
        ...

    def close(self) -> None:
        """Release the engine (idempotent)."""
        ...
