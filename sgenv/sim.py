"""Simulation of a planar shared-grasp scene (hand, box object, table).

The world is built from a :class:`planner_service.core.scene.Scene` and runs with a
fixed time step in one of two physics engines behind :class:`sgenv.physics.PhysicsWorld`
(``SimConfig.engine``): PyBullet in DIRECT mode (the default,
:class:`sgenv.bullet_world.BulletWorld`; every PyBullet call goes through
:class:`sgenv.bullet.BulletClient`) or MuJoCo (:mod:`sgenv.mujoco_sim`, docs/engines.md).
This module keeps what both share: the scene checks, the hand reference, the wrist
sensor's disturbances, the contacts of the moment and their realized modes. Everything
is planar; the planar formulas are :mod:`planner_service.core.planar`'s. The sections
below describe the PyBullet world; MuJoCo's builds the same bodies in the same frames.

Frames and signs
----------------
The scene plane (x, y) is PyBullet's (x, z) plane: a scene point (x, y) is the
PyBullet point (x, 0, y). Scene z (out of the plane, the axis of counter-clockwise
angles) is therefore PyBullet **-y** (x_pb cross z_pb = -y_pb). Every revolute
joint below turns about PyBullet (0, -1, 0), so its joint angle *is* the scene
angle (CCW positive) and its joint torque is the scene torque about scene z.
Gravity is given in scene coordinates (default (0, -9.81): along -y of the
scene, i.e. PyBullet -z).

Bodies
------
* **Object** -- the scene's box (size = width x height, ``SimConfig.depth`` deep
  along PyBullet y), mass and pose from the scene. It hangs on a passive planar
  chain (prismatic x, prismatic z, revolute about -y) from a fixed massless base,
  so it moves in the plane only: x, y and the angle are the three joint
  positions. The chain's two intermediate links weigh ``CHAIN_LINK_MASS`` each;
  the box link is lighter by the same amount so the translational mass is exactly
  the scene's.
* **Table** -- for each group of environment contacts that share a normal
  (bundled scenes: one group, normal (0, 1), the flat table at y = 0) a static
  slab whose surface is the line through the contacts with that normal.
* **Hand** -- an actuated planar chain (prismatic x, prismatic z, revolute) whose
  last link is the hand frame H: a palm box whose contact face spans the two
  hand contacts, or a sphere fingertip of radius ``SimConfig.finger_radius``
  touching the single hand contact. Each joint runs PyBullet's position/velocity
  motor (``POSITION_CONTROL``): a stiff, force-limited robot that tracks a
  commanded hand body twist, like the paper's position-controlled arms. The
  hand's centre of mass is at the origin of H (no gravity torque on the wrist).

Friction and contact stiffness
------------------------------
Bullet combines two bodies' lateral friction coefficients as the **product**
``mu = mu_a * mu_b`` (clamped to ``BULLET_MAX_FRICTION``). The object has
coefficient 1; each table slab has its contacts' mu_e and the hand its contacts'
mu_h, so every scene contact gets exactly the scene's mu. Rolling and spinning
friction and restitution are zero.

Contacts are compliant springs (Bullet's ``contactStiffness``/``contactDamping``,
an implicit spring-damper per contact point). Bullet combines stiffness in series
(1/k = 1/k_a + 1/k_b) and damping as a sum, so every colliding body gets
``2 k`` and ``d / 2`` and each contact *point* has stiffness ``k`` and damping
``d`` (``SimConfig.contact_stiffness`` / ``contact_damping``). Penetration is
about ``F / k`` per point, plus Bullet's ~1e-5 m contact offset: 0.16 mm for the
whole nominal force on one point at the defaults.

Known artefact: without friction anchors (see ``SimConfig.friction_anchor``) a
sticking contact holding a small tangential load that nothing else balances can
keep it and creep slowly (0.25 N and 0.25 mm/s in the cube-palm under a pure
force command) -- far below the sliding tolerance of the mode detection.

Measurements
------------
:meth:`SharedGraspSim.state` returns a :class:`SimState`: hand and object pose,
pose rate in W and twist in H (docs/method.md §1), the simulated wrist
force/torque sensor, and per scene contact the normal force, the tangential force
along t_L and the realized contact mode letter (docs/method.md §2).

The wrist force/torque sensor reads the generalized forces of the hand chain's
three motors: with (near-)massless intermediate links these are exactly the
robot's force along W x and y and its torque about the hand joint, i.e. the
robot's wrench on the hand at H's origin. The static weight of the hand and the
chain links is removed ("tared", as one does with an ATI sensor), so at rest the
sensor reads ``f_H = -(wrench of the contacts on the hand)``, expressed in H as
(fx, fy, tau) like the planner's ``f_H``.

The contacts of the moment are detected from the exact geometry of box, tables
and hand at the measured poses (:class:`sgenv.geometry.ContactModel`, with the
wider gap ``sgenv.geometry.MEASURE_GAP``), each with its stable name (e.g.
``table:box.c0``, ``palm:box.c3``); each PyBullet contact point is attributed to
the nearest of them on its body pair. ``SimState.named_contacts`` /
``realized_by_name`` give their states and realized letters by name;
``SimState.contacts`` keeps the initial scene's contacts in scene order (a
feature no longer touching is ``s`` there). A point farther than a quarter of the
box's smaller side from every contact of the moment is unmodeled
(``SimState.unmodeled_force``). Modes use ``CONTACT_FORCE_TOLERANCE`` and
``SLIDING_SPEED_TOLERANCE``.

Typical use (what a Gymnasium env does)::

    sim = SharedGraspSim.from_name("cube-palm")     # or SharedGraspSim(scene)
    ctl = HybridForceVelocityController.for_sim(sim)  # sgenv.control
    state = sim.reset(seed=0); ctl.reset()
    state = execute(sim, ctl, selection.best.hfvc)     # an Hfvc, held 0.02 s
    obs = state.as_dict()
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from planner_service.core.errors import SettingsError, check_dataclass
from planner_service.core.fields import from_fields
from planner_service.core.planar import cross, integrate_body_twist, rotation
from planner_service.core.scene import Scene, SceneError, check_contacts_on_object, load_scene
from sgenv.bullet import BulletClient
from sgenv.bullet_world import _LINK as _LINK  # re-exported: sgenv.render
from sgenv.bullet_world import CHAIN_LINK_MASS as CHAIN_LINK_MASS  # re-exported (documented above)
from sgenv.bullet_world import BulletWorld
from sgenv.bullet_world import _pb as _pb  # re-exported: sgenv.episode_log
from sgenv.bullet_world import _pb_quat as _pb_quat  # re-exported: sgenv.episode_log
from sgenv.geometry import MEASURE_GAP, ContactModel
from sgenv.physics import HAND, HandShape, PhysicsWorld, TableSlab, WorldSpec

__all__ = [
    "BULLET_MAX_FRICTION",
    "CONTACT_FORCE_TOLERANCE",
    "SLIDING_SPEED_TOLERANCE",
    "ContactState",
    "SharedGraspSim",
    "SimBuildError",
    "SimConfig",
    "SimDisturbance",
    "SimState",
]

# ---------------------------------------------------------------- named constants

# Bullet clamps the combined friction coefficient to +-10 (btManifoldResult's
# MAX_FRICTION); a scene mu above it cannot be simulated.
BULLET_MAX_FRICTION = 10.0

# A scene contact is active (not 's') when the normal forces of its PyBullet contact
# points sum to more than this (N). 0.01 N is 2 % of the lightest bundled object's
# weight (0.05 kg cube, 0.49 N) and well above solver noise (~1e-9 N).
CONTACT_FORCE_TOLERANCE = 1e-2

# An active contact is sliding ('l'/'r') when the tangential speed of the object
# relative to the other body at the contact exceeds this (m/s), else fixed ('f').
# 2 mm/s is 2 % of the bundled goal speeds (0.1 m/s); a sticking contact of the
# soft-contact model creeps at < 1e-4 m/s.
SLIDING_SPEED_TOLERANCE = 2e-3

# Geometry tolerances for the checks of what the simulator can build (m, rad).
# Same scale as planner_service.core.scene's contact tolerances.
_COLLINEAR_TOLERANCE = 1e-6
_NORMAL_TOLERANCE = 1e-5

# Weight of a point with zero normal force when averaging contact locations/normals.
_TINY_WEIGHT = 1e-12


class SimBuildError(ValueError):
    """The simulator cannot build this scene; the message is one line.

    Format: ``"<scene>: cannot simulate: <reason>"``.
    """


@dataclass(frozen=True)
class SimConfig:
    """Simulation parameters (SI units). All fields have documented defaults.

    Attributes
    ----------
    time_step : float
        Physics time step (s). Default 1/1000.
    gravity : tuple of float
        Gravity in scene coordinates (m/s^2), default (0, -9.81) = PyBullet -z.
    contact_stiffness : float
        Normal stiffness of one contact point (N/m). 1e5 N/m: the whole nominal
        force (15 N) on one point penetrates 0.15 mm, well below the 1 mm limit,
        while the force loop of :mod:`sgenv.control` stays fast and stable.
    contact_damping : float
        Normal damping of one contact point (N s/m). 100 N s/m is about critical
        for the bundled objects on their four table points (2 sqrt(k m / 4)
        = 70..140) and gives Bullet's ERP = dt k / (dt k + d) = 0.5.
    solver_iterations : int
        PyBullet solver iterations per step (default 50, PyBullet's own default).
    friction_anchor : bool
        Bullet friction anchors (default off). With anchors a sticking contact
        keeps its anchor point and friction corrects tangential drift; that
        removes the sticking artefact below, but anchors are re-created every
        few mm of sliding, which makes sliding contacts chatter (normal force
        ripple of 2-8 N, a corner briefly losing contact) -- far worse for mode
        tracking. Without anchors, sticking friction is a velocity constraint
        solved by a finite number of iterations: a tangential load well below
        the friction limit that nothing else holds can persist and let the
        contact creep slowly (cube-palm pure force command: 0.25 N locked in,
        creep 0.25 mm/s at 50 iterations, 0.04 N at 100, < 1e-3 N at 200).
    depth : float
        Extent of object and hand along PyBullet y, out of the plane (m). Only
        affects how many contact points Bullet reports (two per planar contact).
    palm_thickness : float
        Thickness of the palm box behind its contact face (m).
    palm_width : float or None
        Length of the palm's contact face (m), centred on the midpoint of the
        scene's two hand contacts; None (default) = exactly the contacts' span.
        A value below the span is raised to it (the scene's contacts stay on the
        palm). The contact geometry (:mod:`sgenv.geometry`) uses the same segment.
        A palm wider than the object can reach faces the object turns onto (the
        cube flip, ``configs/tasks/cube-flip.yaml``: 4 side lengths); it does not
        touch the table (the hand never collides with it).
    finger_radius : float
        Radius of the sphere fingertip (m).
    hand_mass : float
        Mass of the hand link (kg); its centre of mass is at H's origin.
    hand_max_force, hand_max_torque : float
        Force (N) and torque (N m) limits of the hand motors: the position-controlled
        robot is much stronger than any contact force of the scenes.
    hand_position_gain : float
        Fraction of the hand's pose error (to the integrated reference) corrected
        per step, PyBullet's ``positionGain`` (velocityGain is 1: the commanded
        velocity is tracked exactly within the force limits). 0.1 = 10 ms time
        constant at 1 kHz.
    table_half_length, table_thickness : float
        Size of each table slab along its surface and behind it (m).
    sensor_noise : tuple of float
        Standard deviation of white noise on the wrist sensor (fx, fy, tau) in H
        (N, N, N m); default none. Drawn from the seeded generator.
    object_pose_noise : tuple of float
        Standard deviation of a perturbation (x, y, angle) (m, m, rad) of the
        object's initial pose at every reset; default none. Seeded. The
        perturbation is not checked against the table or hand (keep it small).
    engine : str
        The physics engine: ``"pybullet"`` (default) or ``"mujoco"`` (the ``mujoco``
        extra, :mod:`sgenv.mujoco_sim`; docs/engines.md). ``contact_stiffness``,
        ``contact_damping`` and ``friction_anchor`` describe PyBullet's contact
        model: MuJoCo has its own (documented) contact parameters, so a
        non-default stiffness or damping with ``engine: mujoco`` is an error;
        ``friction_anchor`` is MuJoCo's noslip solver there (sticking contacts do
        not creep) and ``solver_iterations`` its main solver's iterations.
    """

    # Declared bounds (checked by __post_init__ and by sgenv.config for settings files).
    # Each upper bound is far beyond any sensible value but keeps a run finite: e.g.
    # time_step >= 1e-5 s (at most 1e5 steps per simulated second) and at most 1000
    # solver iterations (1e8 ran for ever).
    time_step: Annotated[float, msgspec.Meta(ge=1e-5, le=1e-2)] = 1.0 / 1000.0  # s
    gravity: tuple[
        Annotated[float, msgspec.Meta(ge=-100.0, le=100.0)],
        Annotated[float, msgspec.Meta(ge=-100.0, le=100.0)],
    ] = (0.0, -9.81)  # m/s^2
    contact_stiffness: Annotated[float, msgspec.Meta(gt=0.0, le=1e8)] = 1.0e5  # N/m
    contact_damping: Annotated[float, msgspec.Meta(ge=0.0, le=1e6)] = 100.0  # N s/m
    solver_iterations: Annotated[int, msgspec.Meta(ge=1, le=1000)] = 50
    friction_anchor: bool = False
    depth: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.05  # m
    palm_thickness: Annotated[float, msgspec.Meta(gt=0.0, le=0.1)] = 0.01  # m
    palm_width: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] | None = (
        None  # m; None: the contacts' span
    )
    finger_radius: Annotated[float, msgspec.Meta(gt=0.0, le=0.1)] = 0.005  # m
    hand_mass: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] = 0.1  # kg
    hand_max_force: Annotated[float, msgspec.Meta(gt=0.0, le=1e5)] = 500.0  # N
    hand_max_torque: Annotated[float, msgspec.Meta(gt=0.0, le=1e4)] = 50.0  # N m
    hand_position_gain: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.1  # fraction per step
    table_half_length: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] = 1.0  # m
    table_thickness: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.05  # m
    sensor_noise: tuple[
        Annotated[float, msgspec.Meta(ge=0.0, le=100.0)],
        Annotated[float, msgspec.Meta(ge=0.0, le=100.0)],
        Annotated[float, msgspec.Meta(ge=0.0, le=10.0)],
    ] = (0.0, 0.0, 0.0)
    object_pose_noise: tuple[
        Annotated[float, msgspec.Meta(ge=0.0, le=0.1)],
        Annotated[float, msgspec.Meta(ge=0.0, le=0.1)],
        Annotated[float, msgspec.Meta(ge=0.0, le=1.0)],
    ] = (0.0, 0.0, 0.0)
    engine: Literal["pybullet", "mujoco"] = "pybullet"

    def __post_init__(self) -> None:
        check_dataclass(self, SettingsError, "SimConfig.")


@dataclass(frozen=True)
class SimDisturbance:
    """What acts on the simulated system beyond its scene and :class:`SimConfig`.

    Built by :meth:`sgenv.perturbation.SimPerturbation.apply` (the robustness
    experiments); the default disturbs nothing. Wrenches are on the object, in W
    (scene axes), at the object's centre of mass; the wrist sensor's bias is in H.

    Attributes
    ----------
    external_wrench : tuple of float
        (fx, fy, tau) (N, N, N m) acting on the object at every step from reset.
    impulse_wrench : tuple of float
        (fx, fy, tau) added during the steps whose disturbance time (s since
        :meth:`SharedGraspSim.start_disturbance_clock`, i.e. the task start in
        :class:`sgenv.env.SharedGraspEnv`) is in ``[impulse_start, impulse_start +
        impulse_duration)``, both rounded to whole steps. The impulse is the wrench
        times the duration (N s).
    impulse_start, impulse_duration : float
        s; a duration of 0 applies no impulse. The clock starts at reset, or at
        :meth:`SharedGraspSim.start_disturbance_clock` after ``reset(disturbance_clock=False)``.
    sensor_bias : tuple of float
        (fx, fy, tau) added to every wrist reading, in H (N, N, N m).
    sensor_delay_steps : int
        The wrist sensor reports the reading of this many physics steps ago (zeros
        before the first).
    sensor_rotation : float
        rad: the sensor's force axes are turned by this angle (counter-clockwise) from
        H's, a misaligned mount; it reports ``R(angle) (f_x, f_y)`` (torque unchanged),
        so the force loop applies its force target turned by ``-angle``.
    """

    # bounds: an order of magnitude beyond the bundled forces (K_F = 15 N), so a run
    # stays physical; the delay at most 1000 steps (1 s at 1 kHz).
    external_wrench: tuple[
        Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)],
        Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)],
        Annotated[float, msgspec.Meta(ge=-1e2, le=1e2)],
    ] = (0.0, 0.0, 0.0)
    impulse_wrench: tuple[
        Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)],
        Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)],
        Annotated[float, msgspec.Meta(ge=-1e2, le=1e2)],
    ] = (0.0, 0.0, 0.0)
    impulse_start: Annotated[float, msgspec.Meta(ge=0.0, le=1e3)] = 0.0  # s
    impulse_duration: Annotated[float, msgspec.Meta(ge=0.0, le=1e3)] = 0.0  # s
    sensor_bias: tuple[
        Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)],
        Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)],
        Annotated[float, msgspec.Meta(ge=-1e2, le=1e2)],
    ] = (0.0, 0.0, 0.0)
    sensor_delay_steps: Annotated[int, msgspec.Meta(ge=0, le=1000)] = 0
    sensor_rotation: Annotated[float, msgspec.Meta(ge=-math.pi, le=math.pi)] = 0.0  # rad

    def __post_init__(self) -> None:
        check_dataclass(self, SettingsError, "SimDisturbance.")


@dataclass(frozen=True)
class ContactState:
    """Measured state of one scene contact.

    Attributes
    ----------
    name : str
        ``"environment[i]"`` or ``"hand[i]"`` (scene order).
    mode : str
        Realized mode letter, docs/method.md §2: ``s`` separating (total normal force
        <= ``CONTACT_FORCE_TOLERANCE``), else ``f`` fixed (|tangential speed| <=
        ``SLIDING_SPEED_TOLERANCE``), ``l`` sliding left (object moves along
        t_L = (-n_y, n_x) relative to the other body), ``r`` sliding right.
    normal_force : float
        Normal force on the object (N, >= 0), summed over the contact's PyBullet
        points.
    tangential_force : float
        Friction force on the object along t_L (N, signed).
    sliding_speed : float
        Object's velocity relative to the other body along t_L at the contact (m/s).
    position : numpy.ndarray
        Contact location in W (2,), force-weighted mean of the points (else the
        predicted location of the contact feature).
    normal : numpy.ndarray
        Contact normal into the object in W (2,).
    penetration : float
        Deepest penetration of the contact's points (m, >= 0).
    num_points : int
        Number of PyBullet contact points assigned to this contact.
    """

    name: str
    mode: str
    normal_force: float
    tangential_force: float
    sliding_speed: float
    position: np.ndarray
    normal: np.ndarray
    penetration: float
    num_points: int


@dataclass(frozen=True)
class SimState:
    """One measurement of the simulated system (all arrays are fresh copies).

    Poses are (x, y, angle) in W. ``*_velocity`` is the time derivative of the pose
    (velocity of the frame origin in W axes, angular rate). Twists follow design
    docs/method.md §1: ``hand_twist`` is the hand's body twist v_H in H, ``object_twist``
    is v_O, the object's twist in H (velocity of the object point at H's origin
    in H axes, and its angular rate). ``V = [v_O; v_H]`` is the planner's
    generalized velocity, so the goal residual is ``G @ V - b``.

    Attributes
    ----------
    time : float
        Simulated time since reset (s).
    hand_pose, hand_velocity, hand_twist : numpy.ndarray
        (3,) each.
    hand_wrench : numpy.ndarray
        (3,) wrist sensor: the robot's wrench on the hand f_H = (fx, fy, tau) in H,
        torque about H's origin (N, N, N m); tared, with ``sensor_noise`` (and the
        bias and delay of a :class:`SimDisturbance`).
    object_pose, object_velocity, object_twist : numpy.ndarray
        (3,) each.
    contacts : tuple of ContactState
        Environment contacts in scene order, then hand contacts.
    mode : str
        The contact letters joined, e.g. ``"llf"`` (planner mode-string order).
    unmodeled_force : float
        Normal force (N) of PyBullet contact points not attributed to any scene
        contact (e.g. another corner of a tipped object touching the table).
    max_penetration : float
        Deepest penetration over all contact points (m).

    Notes
    -----
    A state measured by :meth:`SharedGraspSim.state` builds ``contacts`` and
    ``named_contacts`` when they are first read (:class:`_Measured`; the same values
    and the same instance as made at once); :meth:`loads`, :attr:`realized_by_name`
    and :attr:`mode` read the forces, names and letters without building them.
    """

    time: float
    hand_pose: np.ndarray
    hand_velocity: np.ndarray
    hand_twist: np.ndarray
    hand_wrench: np.ndarray
    object_pose: np.ndarray
    object_velocity: np.ndarray
    object_twist: np.ndarray
    contacts: tuple[ContactState, ...]
    mode: str
    unmodeled_force: float
    max_penetration: float
    named_contacts: tuple[ContactState, ...] = ()

    @property
    def realized_by_name(self) -> dict[str, str]:
        """The realized mode of the contacts of the moment, ``{contact name: letter}``
        (:attr:`named_contacts`; sgenv.geometry names)."""
        measured = self.__dict__.get("_measured")
        if measured is not None:  # not built yet: the same names and letters
            return {row[0]: row[1] for row in measured.rows}
        return {c.name: c.mode for c in self.named_contacts}

    def loads(self) -> tuple[list[tuple[str, float]], list[float], list[float]]:
        """The normal force of each contact of the moment, ``[(name, N)]``
        (:attr:`named_contacts`), and the normal and tangential force of every scene
        contact (:attr:`contacts`), as plain floats, without building the contacts of
        a measured state (what the env reads every control period)."""
        measured = self.__dict__.get("_measured")
        if measured is not None:
            return [(row[0], row[2]) for row in measured.rows], measured.normal, measured.tangential
        contacts = self.contacts
        return (
            [(c.name, c.normal_force) for c in self.named_contacts],
            [c.normal_force for c in contacts],
            [c.tangential_force for c in contacts],
        )

    def __getstate__(self) -> dict[str, Any]:
        """Its fields (built first: see :class:`_Measured`), for pickle and copy."""
        if "_measured" in self.__dict__:
            self.__dict__["_measured"].build(self)
        return self.__dict__

    @property
    def V(self) -> np.ndarray:
        """Generalized velocity ``[v_O; v_H]`` (6,) in H (docs/method.md §1)."""
        return np.concatenate([self.object_twist, self.hand_twist])

    @property
    def contact_normal_forces(self) -> np.ndarray:
        """Normal force of every scene contact, (n_contacts,)."""
        return np.array(self.loads()[1])

    @property
    def contact_tangential_forces(self) -> np.ndarray:
        """Tangential force (along t_L) of every scene contact, (n_contacts,)."""
        return np.array(self.loads()[2])

    def as_dict(self) -> dict[str, Any]:
        """Flat dict of arrays and the mode string (e.g. for a Gymnasium observation)."""
        return {
            "time": np.array([self.time]),
            "hand_pose": self.hand_pose.copy(),
            "hand_velocity": self.hand_velocity.copy(),
            "hand_twist": self.hand_twist.copy(),
            "hand_wrench": self.hand_wrench.copy(),
            "object_pose": self.object_pose.copy(),
            "object_velocity": self.object_velocity.copy(),
            "object_twist": self.object_twist.copy(),
            "contact_normal_force": self.contact_normal_forces,
            "contact_tangential_force": self.contact_tangential_forces,
            "contact_sliding_speed": np.array([c.sliding_speed for c in self.contacts]),
            "mode": self.mode,
        }


class _Measured:
    """What :meth:`SharedGraspSim.state` measured of the contacts, from which a state's
    :attr:`SimState.contacts` and :attr:`SimState.named_contacts` are built when first
    read (:class:`_BuiltOnRead`).

    A control period reads only the forces, the letters and the names
    (:meth:`SimState.loads`, :attr:`SimState.realized_by_name`, :attr:`SimState.mode`):
    the contact states, their position and normal arrays and a separated scene
    contact's sliding speed (numpy's products) are made only for a state whose
    contacts are read, with the same arithmetic as when they were made at once. The
    built state is the constructor's instance (its ``__dict__`` the fields in field
    order; tests/test_period_fast_paths.py).
    """

    __slots__ = ("rows", "normal", "tangential", "specs", "surfaces", "hand_normals", "q")

    def __init__(
        self,
        rows: list[tuple[Any, ...]],
        normal: list[float],
        tangential: list[float],
        specs: tuple[tuple[_ContactSpec, str, str], ...],
        surfaces: list[_Surface],
        hand_normals: np.ndarray,
        q: tuple[float, ...],
    ) -> None:
        # per contact of the moment (name, mode, normal force, tangential force, sliding
        # speed, x, y, normal x, y, penetration, points); per scene contact the normal
        # and tangential force; the scene contacts' features and
        # names, the table slabs, the hand contacts' normals (in H); the joints
        # (hx, hy, ha, hvx, hvy, hw, ox, oy, oa, ovx, ovy, ow)
        self.rows, self.normal, self.tangential = rows, normal, tangential
        self.specs, self.surfaces, self.hand_normals, self.q = specs, surfaces, hand_normals, q

    def build(self, state: SimState) -> None:
        """Set ``state``'s contacts and named contacts (its ``__dict__`` made again, in
        field order, without this measurement)."""
        hx, hy, ha, hvx, hvy, hw, ox, oy, oa, ovx, ovy, ow = self.q
        moment = []
        by_name: dict[str, dict[str, Any]] = {}  # the fields of the contacts of the moment
        for name, mode, fn, ft, slide, cx, cy, nx, ny, pen, count in self.rows:
            fields = {
                "name": name,
                "mode": mode,
                "normal_force": fn,
                "tangential_force": ft,
                "sliding_speed": slide,
                "position": np.array([cx, cy]),
                "normal": np.array([nx, ny]),
                "penetration": pen,
                "num_points": count,
            }
            moment.append(_contact_state(fields))
            by_name[name] = fields
        # the initial scene's contacts (fixed order and length): their features' states, or
        # separated at the feature's predicted location once it left the contact of the moment
        contacts = []
        for spec, spec_name, name in self.specs:
            found = by_name.get(name)
            if found is not None:  # that contact's state under the scene's name
                contacts.append(_contact_state({**found, "name": spec_name}))
                continue
            # = _Pose2(x, y, angle).apply(spec.local) of the body that carries the feature
            # (spec.local is a float array: np.asarray(spec.local, dtype=float) is itself)
            x, y, angle = (hx, hy, ha) if spec.on_hand else (ox, oy, oa)
            position = rotation(angle) @ spec.local + np.array([x, y])
            # its nominal normal: the table's, or the hand contact's turned into W
            normal = (
                self.surfaces[spec.surface].normal.copy()
                if spec.pair == "table"
                else rotation(ha) @ self.hand_normals[spec.index]
            )
            (px, py), (nx, ny) = position.tolist(), normal.tolist()
            t_l = np.array([-ny, nx])
            # v_obj - v_other: odq[:2] + z_cross(position - oq[:2], odq[2]) minus the hand
            # point's (or zeros), z_cross's products as floats; the dot with t_l numpy's
            dvx, dvy = ovx + -ow * (py - oy), ovy + ow * (px - ox)
            if spec.pair == "hand":
                dvx, dvy = dvx - (hvx + -hw * (py - hy)), dvy - (hvy + hw * (px - hx))
            contacts.append(
                _contact_state(
                    {
                        "name": spec_name,
                        "mode": "s",
                        "normal_force": 0.0,
                        "tangential_force": 0.0,
                        "sliding_speed": float(np.array([dvx, dvy]) @ t_l),
                        "position": position,
                        "normal": normal,
                        "penetration": 0.0,
                        "num_points": 0,
                    }
                )
            )
        old = state.__dict__
        built = {}
        for key, value in old.items():  # the fields in field order, these two in their place
            if key == "_measured":
                continue
            if key == "mode":
                built["contacts"] = tuple(contacts)
            built[key] = value
        built["named_contacts"] = tuple(moment)
        object.__setattr__(state, "__dict__", built)


class _BuiltOnRead:
    """A contacts field of a measured :class:`SimState`, built on first read
    (:class:`_Measured`); a state made by its constructor holds it in its ``__dict__``,
    which takes precedence over this (non-data) descriptor."""

    def __init__(self, name: str, default: Any) -> None:
        self.name, self.default = name, default

    def __get__(self, state: SimState | None, owner: type | None = None) -> Any:
        if state is None:  # the class's attribute: the field's default, as before
            if self.default is _NO_DEFAULT:
                raise AttributeError(self.name)
            return self.default
        measured = state.__dict__.get("_measured")
        if measured is None:
            raise AttributeError(self.name)
        measured.build(state)
        return state.__dict__[self.name]


_NO_DEFAULT = object()
SimState.contacts = _BuiltOnRead("contacts", _NO_DEFAULT)  # type: ignore[assignment]
SimState.named_contacts = _BuiltOnRead("named_contacts", ())  # type: ignore[assignment]


# ------------------------------------------------------------------ scene checking


@dataclass(frozen=True)
class _Surface:
    """A table slab: the line through environment contacts with one normal."""

    normal: np.ndarray  # into the object, W
    point: np.ndarray  # a point of the surface line (contact centroid), W
    friction: float
    contact_indices: tuple[int, ...]


def _contact_state(fields: dict[str, Any]) -> ContactState:
    """``ContactState(**fields)``, made as ``copy.copy`` makes one: its ``__dict__`` at once.

    The frozen dataclass's ``__init__`` sets each field by ``object.__setattr__``; a
    measurement makes ~8 contact states per control period. ``fields`` has every field
    (``ContactState`` has no defaults and no ``__post_init__``): the same instance
    (tests/test_period_fast_paths.py).
    """
    return from_fields(ContactState, fields)


def _fail(scene: Scene, reason: str) -> SimBuildError:
    return SimBuildError(f"{scene.name}: cannot simulate: {' '.join(reason.split())}")


def _same_direction(a: np.ndarray, b: np.ndarray) -> bool:
    return abs(float(cross(a, b))) <= _NORMAL_TOLERANCE and float(a @ b) > 0.0


def _check_scene(scene: Scene, engine: str = "pybullet") -> tuple[list[_Surface], int]:
    """Validate what the simulator can build; return the table surfaces and n_h."""
    max_friction = BULLET_MAX_FRICTION if engine == "pybullet" else math.inf
    if scene.object is None:
        raise _fail(scene, "the scene has no object (a box is required)")
    try:
        check_contacts_on_object(scene)
    except SceneError as exc:
        raise _fail(scene, f"contacts not on the object's faces: {exc}") from None
    box = scene.object
    corners = box.pose.apply(
        np.array([[sx * box.size[0] / 2, sy * box.size[1] / 2] for sx in (-1, 1) for sy in (-1, 1)])
    )
    # environment: group by normal; each group one flat slab
    surfaces: list[_Surface] = []
    groups: list[list[int]] = []
    normals = scene.environment_normals
    for i, n in enumerate(normals):
        for group in groups:
            if _same_direction(normals[group[0]], n):
                group.append(i)
                break
        else:
            groups.append([i])
    for group in groups:
        n = normals[group[0]]
        pts = scene.environment_positions[group]
        mus = {scene.environment[i].friction for i in group}
        names = ", ".join(f"contacts.environment[{i}]" for i in group)
        if np.max(np.abs((pts - pts[0]) @ n)) > _COLLINEAR_TOLERANCE:
            raise _fail(scene, f"{names} share a normal but do not lie on one flat surface")
        if len(mus) > 1:
            raise _fail(
                scene, f"{names} lie on one table surface but have different friction {sorted(mus)}"
            )
        mu = mus.pop()
        if mu > max_friction:
            raise _fail(
                scene, f"{names}: friction {mu:g} exceeds Bullet's maximum {BULLET_MAX_FRICTION:g}"
            )
        depth = (corners - pts[0]) @ n
        if depth.min() < -_COLLINEAR_TOLERANCE:
            raise _fail(scene, f"the table surface through {names} cuts through the object")
        surfaces.append(_Surface(n.copy(), pts.mean(axis=0), mu, tuple(group)))
    # hand: a fingertip (1 contact) or a palm (2 contacts on one face)
    n_h = len(scene.hand_contacts)
    if n_h not in (1, 2):
        raise _fail(scene, f"the hand needs 1 contact (finger) or 2 (palm), the scene has {n_h}")
    mus = {c.friction for c in scene.hand_contacts}
    if len(mus) > 1:
        raise _fail(scene, f"the palm's two contacts have different friction {sorted(mus)}")
    if max(mus) > max_friction:
        raise _fail(
            scene, f"hand friction {max(mus):g} exceeds Bullet's maximum {BULLET_MAX_FRICTION:g}"
        )
    if n_h == 2:
        (p1, p2), (n1, n2) = scene.hand_positions, scene.hand_normals
        if not _same_direction(n1, n2):
            raise _fail(scene, "the palm's two contacts must have the same normal (one flat face)")
        if abs(float((p2 - p1) @ n1)) > _COLLINEAR_TOLERANCE:
            raise _fail(scene, "the palm's two contacts must lie on one line across their normal")
        if np.linalg.norm(p2 - p1) <= _COLLINEAR_TOLERANCE:
            raise _fail(scene, "the palm's two contacts coincide")
    return surfaces, n_h


# ------------------------------------------------------------------ the engines


def _world_spec(scene: Scene, cfg: SimConfig, surfaces: list[_Surface]) -> WorldSpec:
    """The bodies every engine builds, from the checked scene (scene coordinates)."""
    box = scene.object
    assert box is not None
    w, h = box.size
    tables = []
    for surf in surfaces:
        t = np.array([-surf.normal[1], surf.normal[0]])
        center = surf.point - surf.normal * (cfg.table_thickness / 2)
        tables.append(
            TableSlab(
                center=(float(center[0]), float(center[1])),
                point=(float(surf.point[0]), float(surf.point[1])),
                angle=math.atan2(t[1], t[0]),
                normal=(float(surf.normal[0]), float(surf.normal[1])),
                friction=surf.friction,
            )
        )
    pos_h, nrm_h = scene.hand_positions, scene.hand_normals
    mu_h = scene.hand_contacts[0].friction
    if len(pos_h) == 2:
        p1, p2 = pos_h
        n = nrm_h[0]
        span = p2 - p1
        center = (p1 + p2) / 2 - n * (cfg.palm_thickness / 2)
        # the contacts stay on the palm
        width = max(float(np.linalg.norm(span)), cfg.palm_width or 0.0)
        hand = HandShape(
            "palm",
            (float(center[0]), float(center[1])),
            math.atan2(span[1], span[0]),
            (width / 2, cfg.palm_thickness / 2),
            mu_h,
        )
    else:
        center = pos_h[0] - nrm_h[0] * cfg.finger_radius
        r = cfg.finger_radius
        hand = HandShape("finger", (float(center[0]), float(center[1])), 0.0, (r, r), mu_h)
    return WorldSpec(
        object_size=(float(w), float(h)),
        object_mass=float(box.mass),
        object_inertia=box.mass * (w * w + h * h) / 12.0,  # planar inertia about scene z
        tables=tuple(tables),
        hand=hand,
        hand_start=(
            float(scene.hand.position[0]),
            float(scene.hand.position[1]),
            float(scene.hand.angle),
        ),
    )


def _make_world(scene: Scene, cfg: SimConfig, spec: WorldSpec) -> PhysicsWorld:
    """The world of ``cfg.engine`` (:class:`SimBuildError` if it cannot run this config)."""
    if cfg.engine == "pybullet":
        return BulletWorld(spec, cfg)
    for name in ("contact_stiffness", "contact_damping"):
        if getattr(cfg, name) != getattr(SimConfig, name):
            raise _fail(
                scene,
                f"SimConfig.{name}: PyBullet's contact model only; engine mujoco uses its own "
                "contact parameters (docs/engines.md)",
            )
    try:
        from sgenv.mujoco_sim import MujocoWorld
    except ImportError as exc:
        raise _fail(
            scene,
            f"SimConfig.engine: mujoco needs the mujoco package (pip install 'sharedgrasp[mujoco]'): {exc}",
        ) from None
    return MujocoWorld(spec, cfg)


# ---------------------------------------------------------------------- simulator


@dataclass
class _ContactSpec:
    index: int  # the contact's index in its scene group (environment[index] or hand[index])
    pair: str  # "table" (an environment contact) or "hand"
    surface: int  # table slab index (pair "table")
    local: np.ndarray  # feature point in the frame of the body that carries it
    on_hand: bool  # feature carried by the hand (fingertip) instead of the object

    @property
    def name(self) -> str:
        """``"environment[i]"`` or ``"hand[i]"``, as in :class:`ContactState`."""
        return f"{'environment' if self.pair == 'table' else 'hand'}[{self.index}]"


class SharedGraspSim:
    """A simulated world of one scene: object, table and an actuated planar hand.

    The physics runs in the engine of ``SimConfig.engine`` (PyBullet by default,
    or MuJoCo, :mod:`sgenv.physics`); everything else -- the hand reference, the
    wrist sensor's disturbances, the contact modes and the observation -- is shared.

    Parameters
    ----------
    scene : Scene
        The scene; must have a box object whose faces carry all contacts.
    config : SimConfig, optional
    seed : int, optional
        Seed of the generator behind ``SimConfig`` noise (no noise by default).
    disturbance : SimDisturbance, optional
        External wrenches on the object and wrist-sensor bias and delay (none by default).

    Raises
    ------
    SimBuildError
        One line, when the simulator cannot build the scene (no object, contacts
        not on the object's faces, a palm that is not one flat face, ...), or the
        engine cannot run the config (e.g. ``engine: mujoco`` without the
        ``mujoco`` package).

    Notes
    -----
    Use :meth:`step` to advance one physics step with a commanded hand body twist
    and :meth:`state` to measure. :meth:`reset` rebuilds the world from scratch,
    so the same seed and the same commands give bit-identical trajectories.
    """

    _clock0: int | None  # step at which the disturbance clock started (None: not yet)
    # made by _make_constants (once per scene, config and disturbance)
    _specs_for: bytes | None  # the start pose of _specs
    _initial_names: tuple[str, ...]
    _delay: int

    def __init__(
        self,
        scene: Scene,
        config: SimConfig | None = None,
        seed: int | None = None,
        *,
        disturbance: SimDisturbance | None = None,
    ) -> None:
        self.scene = scene
        self.config = config or SimConfig()
        self.disturbance = disturbance or SimDisturbance()
        self._surfaces, self._n_hand = _check_scene(scene, self.config.engine)
        self._world = _make_world(
            scene, self.config, _world_spec(scene, self.config, self._surfaces)
        )
        # the world's compiled form of _assign, if it has one (MujocoWorld.contact_sums)
        self._contact_sums = getattr(self._world, "contact_sums", None)
        self._seed(seed)
        self._made_for: tuple[Scene, SimConfig, SimDisturbance] | None = None
        self._build()

    @classmethod
    def from_name(
        cls, name: str, config: SimConfig | None = None, seed: int | None = None
    ) -> SharedGraspSim:
        """Build from a bundled scene name or scene file path (``load_scene``)."""
        return cls(load_scene(name), config=config, seed=seed)

    # ------------------------------------------------------------------ lifecycle

    @property
    def engine(self) -> str:
        """The physics engine: ``"pybullet"`` or ``"mujoco"`` (``SimConfig.engine``)."""
        return self._world.engine

    @property
    def world(self) -> PhysicsWorld:
        """The engine's world (:class:`sgenv.physics.PhysicsWorld`); changing it voids determinism."""
        return self._world

    @property
    def time_step(self) -> float:
        """Physics time step (s)."""
        return self.config.time_step

    @property
    def time(self) -> float:
        """Simulated time since the last reset (s)."""
        return self._steps * self.config.time_step

    @property
    def characteristic_length(self) -> float:
        """The scene's L (m), docs/method.md §4."""
        return self.scene.characteristic_length

    def _bullet_world(self, what: str) -> BulletWorld:
        if not isinstance(self._world, BulletWorld):
            raise SimBuildError(
                f"{self.scene.name}: {what}: only with engine pybullet, this simulator runs {self.engine}"
            )
        return self._world

    @property
    def pybullet_ids(self) -> dict[str, Any]:
        """PyBullet ids for inspection: ``client``, ``object``, ``hand``, ``tables``.

        The object's and the hand's shapes are on link ``2`` of their bodies.
        Changing the world through these ids voids determinism and the measurements.
        Engine pybullet only (:class:`SimBuildError` otherwise).
        """
        return self._bullet_world("pybullet_ids").ids

    @property
    def bullet(self) -> BulletClient:
        """The PyBullet client, for pictures (:mod:`sgenv.render`); same caveat as ``pybullet_ids``."""
        return self._bullet_world("bullet").bullet

    def reset(self, seed: int | None = None, *, disturbance_clock: bool = True) -> SimState:
        """Rebuild the world in the scene's initial state and return its state.

        Parameters
        ----------
        seed : int, optional
            Reseed the noise generator (else it continues its stream).
        disturbance_clock : bool
            Start the clock of the disturbance's impulse now (default); False: no
            impulse until :meth:`start_disturbance_clock` (the env: at the task start).
        """
        self.restart(seed, disturbance_clock=disturbance_clock)
        return self.state()

    def restart(self, seed: int | None = None, *, disturbance_clock: bool = True) -> None:
        """:meth:`reset` without measuring the state (one :meth:`state` less when the
        caller acts before it measures, as the env's preload does)."""
        if seed is not None:
            self._seed(seed)
        self._build()
        if not disturbance_clock:
            self._clock0 = None

    def _seed(self, seed: int | None) -> None:
        """Seed the noise generator; it is made when first drawn from (most runs draw nothing)."""
        self._rng: np.random.Generator | None = None
        self._rng_seed = seed

    def _generator(self) -> np.random.Generator:
        """The seeded noise generator (``np.random.default_rng(seed)`` at its first use)."""
        if self._rng is None:
            self._rng = np.random.default_rng(self._rng_seed)
        return self._rng

    def close(self) -> None:
        """Release the engine (idempotent)."""
        world = getattr(self, "_world", None)
        if world is not None:
            world.close()

    def __enter__(self) -> SharedGraspSim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass

    # -------------------------------------------------------------------- building

    def _build(self) -> None:
        scene, cfg = self.scene, self.config
        box = scene.object
        assert box is not None
        self._steps = 0
        made = self._made_for
        if (
            made is None
            or made[0] is not scene
            or made[1] is not cfg
            or made[2] is not self.disturbance
        ):
            self._make_constants()  # once per scene, config and disturbance, not every reset
            self._made_for = (scene, cfg, self.disturbance)
        pose0 = self._pose0
        if self._pose_noisy:
            pose0 = pose0 + self._generator().normal(0.0, 1.0, 3) * self._pose_noise
        self._object_start = pose0
        self._world.build(pose0.tolist())  # plain floats
        self._reference = list(self._hand0)
        start = pose0.tobytes()
        if self._specs_for != start:  # the features in the bodies' frames, at this start
            self._specs = self._contact_specs(pose0)
            self._specs_for = start
            # each with its ContactState name and its geometry name (sgenv.geometry)
            self._named_specs = tuple(
                zip(self._specs, [s.name for s in self._specs], self._initial_names, strict=True)
            )
        self._wrench, self._wrench_step = (0.0, 0.0, 0.0), -1
        self._clock0 = 0  # step at which the disturbance clock started (None: not yet)
        self._history: collections.deque[tuple[float, float, float]] = collections.deque(
            [(0.0, 0.0, 0.0)] * (self._delay + 1), maxlen=self._delay + 1
        )

    def _make_constants(self) -> None:
        """What :meth:`_build` needs of the scene, config and disturbance alone."""
        scene, cfg = self.scene, self.config
        box = scene.object
        assert box is not None
        self._pose0 = np.array([*box.pose.position, box.pose.angle], dtype=float)
        self._pose0.flags.writeable = False  # shared by the resets without pose noise
        self._pose_noise = np.asarray(cfg.object_pose_noise, dtype=float)
        self._pose_noisy = bool(self._pose_noise.any())
        hand0 = np.array([*scene.hand.position, scene.hand.angle], dtype=float)
        self._hand0 = tuple(float(v) for v in hand0)
        self._specs_for = None
        # the contacts of the moment are detected from the exact geometry (sgenv.geometry)
        self._contact_model = ContactModel.of(scene, cfg.finger_radius, cfg.palm_width)
        self._initial_names = self._contact_model.initial_names
        # the nominal normal (W) of each hand contact in H, for a separated one
        self._hand_normals = scene.hand_normals
        # the bodies a point of the engine can touch the object with: table slabs, the hand
        self._bodies = (*range(len(self._surfaces)), HAND)
        # an engine's point farther than this from every contact of the moment is unmodeled
        self._assign_radius = 0.25 * min(box.size)
        self._noise = np.asarray(cfg.sensor_noise, dtype=float)
        self._noisy = bool(self._noise.any())
        # the disturbance (SimDisturbance): wrenches on the object, sensor bias and delay
        dist = self.disturbance
        self._push = any(dist.external_wrench) or (
            any(dist.impulse_wrench) and dist.impulse_duration > 0
        )
        self._impulse_steps = (
            int(round(dist.impulse_start / cfg.time_step)),
            int(round(dist.impulse_duration / cfg.time_step)),
        )
        self._bias = tuple(float(v) for v in dist.sensor_bias)
        self._biased = any(self._bias)
        self._turn = (math.cos(dist.sensor_rotation), math.sin(dist.sensor_rotation))
        self._turned = dist.sensor_rotation != 0.0
        self._delay = int(dist.sensor_delay_steps)

    def _contact_specs(self, obj_pose: np.ndarray) -> list[_ContactSpec]:
        """The initial scene's contact features, carried by the object (table contacts,
        palm contacts at the box's corners/faces) or by the hand (the fingertip)."""
        scene = self.scene
        pos_h = scene.hand_positions
        hand_pose = _Pose2(*self._hand0)
        specs: list[_ContactSpec] = []
        for k, surf in enumerate(self._surfaces):
            for i in surf.contact_indices:
                p_w = scene.environment_positions[i]
                specs.append(_ContactSpec(i, "table", k, _to_local(obj_pose, p_w), False))
        specs.sort(key=lambda s: s.index)
        for i in range(self._n_hand):
            p_h = pos_h[i]
            if self._n_hand == 1:
                specs.append(_ContactSpec(i, "hand", -1, p_h.copy(), True))
            else:
                p_w = hand_pose.apply(p_h)
                specs.append(_ContactSpec(i, "hand", -1, _to_local(obj_pose, p_w), False))
        return specs

    def start_disturbance_clock(self) -> None:
        """Count the impulse's time (:attr:`SimDisturbance.impulse_start`) from now."""
        self._clock0 = self._steps

    def _apply_disturbance(self) -> None:
        """The external wrench of this step on the object (at its centre, W axes)."""
        dist = self.disturbance
        fx, fy, tau = dist.external_wrench
        start, count = self._impulse_steps
        if self._clock0 is not None and start <= self._steps - self._clock0 < start + count:
            ix, iy, itau = dist.impulse_wrench
            fx, fy, tau = fx + ix, fy + iy, tau + itau
        if fx or fy or tau:
            self._world.push_object(fx, fy, tau)

    # -------------------------------------------------------------------- stepping

    def _command_hand(self, target_pose: list[float], target_velocity: list[float]) -> None:
        self._world.command_hand(target_pose, target_velocity)

    def step(self, hand_twist: Sequence[float]) -> None:
        """Advance one physics step with the commanded hand body twist v_H (in H).

        The hand reference pose integrates the twist exactly on SE(2); the motors
        track the reference's velocity and correct ``hand_position_gain`` of the
        pose error per step, within the force limits.

        Parameters
        ----------
        hand_twist : sequence of 3 floats
            (vx, vy, omega) in H, m/s and rad/s.

        Raises
        ------
        ValueError
            If the twist does not have 3 finite entries.
        """
        try:  # plain unpacking: this runs every physics step
            vx, vy, w = hand_twist
            vx, vy, w = float(vx), float(vy), float(w)
        except (TypeError, ValueError):
            raise ValueError(f"hand_twist must be 3 numbers, got {hand_twist!r}") from None
        if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(w)):
            raise ValueError(f"hand_twist must be finite, got {[vx, vy, w]}")
        dt = self.config.time_step
        x, y, a = self._reference
        nx, ny, na = integrate_body_twist(x, y, a, vx, vy, w, dt)
        self._world.command_hand(self._reference, [(nx - x) / dt, (ny - y) / dt, (na - a) / dt])
        self._reference = [nx, ny, na]
        if self._push:
            self._apply_disturbance()
        self._world.step()
        self._steps += 1
        if self._delay:  # every step's true reading, for the delayed sensor
            self._history.append(self._true_wrench())

    def hold(
        self,
        law: Callable[[tuple[float, float, float]], Sequence[float]],
        steps: int,
        readings: list[tuple[float, float, float]] | None = None,
    ) -> None:
        """``steps`` times ``step(law(hand_wrench_tuple()))`` (:func:`sgenv.control.execute`).

        The same arithmetic as those calls, so the same trajectory to the bit. Without
        a disturbance, noise or a turned, biased or delayed sensor a reading is the
        world's wrist wrench of the step (0 before the first step), and a world with
        a ``hold`` method of its own (:meth:`sgenv.mujoco_sim.MujocoWorld.hold`) runs
        the whole loop.

        Parameters
        ----------
        readings : list, optional
            If given, the wrist reading each step's ``law`` got is appended to it.

        Raises
        ------
        ValueError
            As :meth:`step`, if ``law`` returns a twist that is not finite.
        """
        world_hold = getattr(self._world, "hold", None)
        if (
            world_hold is None
            or self._push
            or self._delay
            or self._turned
            or self._biased
            or self._noisy
        ):
            step, wrench = self.step, self.hand_wrench_tuple
            if readings is None:
                for _ in range(steps):
                    step(law(wrench()))
            else:
                for _ in range(steps):
                    readings.append(w := wrench())
                    step(law(w))
            return
        n = self._steps
        # the reading of this step (hand_wrench_tuple's): cached, 0 before the first step
        reading = self._wrench if self._wrench_step == n else (0.0, 0.0, 0.0) if not n else None
        done, bad = world_hold(
            law, self._reference, self.config.time_step, steps, reading, readings
        )
        self._steps = n + done
        self._wrench_step = -1  # the next reading is the world's of the step
        if bad is not None:
            raise ValueError(f"hand_twist must be finite, got {list(bad)}")

    @property
    def hand_reference(self) -> np.ndarray:
        """The commanded (integrated) hand pose (x, y, angle) in W."""
        return np.array(self._reference)

    # ----------------------------------------------------------------- measurement

    def hand_wrench(self) -> np.ndarray:
        """Wrist sensor f_H (fx, fy, tau) in H: the robot's wrench on the hand (tared).

        Cheap (one PyBullet query, plain floats); meant for controllers that run
        every physics step. See :meth:`hand_wrench_tuple` for the allocation-free form.
        """
        return np.array(self.hand_wrench_tuple())

    def hand_wrench_tuple(self) -> tuple[float, float, float]:
        """:meth:`hand_wrench` as a tuple of floats (one reading per physics step)."""
        if self._wrench_step != self._steps:  # one reading (one noise draw) per step
            self._wrench_step = self._steps
            if not self._steps:  # the motors have not acted yet: nothing is measured
                self._wrench = (0.0, 0.0, 0.0)
                return self._wrench
            # the reading of sensor_delay_steps ago (SimDisturbance), else of this step
            f = self._history[0] if self._delay else self._true_wrench()
            if self._turned:  # a misaligned sensor mount (SimDisturbance.sensor_rotation)
                c, s = self._turn
                f = (c * f[0] - s * f[1], s * f[0] + c * f[1], f[2])
            if self._biased:
                b = self._bias
                f = (f[0] + b[0], f[1] + b[1], f[2] + b[2])
            if self._noisy:
                n = self._generator().normal(0.0, 1.0, 3) * self._noise
                f = (f[0] + float(n[0]), f[1] + float(n[1]), f[2] + float(n[2]))
            self._wrench = f
        return self._wrench

    def _true_wrench(self) -> tuple[float, float, float]:
        """The undisturbed wrist reading of this step (tared, in H), without noise."""
        return self._world.wrist_wrench()

    def _assign(self, near: list[tuple[int, float, float]], radius: float) -> tuple[Any, ...]:
        """The world's contact points summed into the nearest contact of the moment
        (:meth:`state`; the form of :meth:`sgenv.mujoco_sim.MujocoWorld.contact_sums`).

        ``near`` is (body, x, y) per contact of the moment; a point farther than
        ``radius`` from every contact of its body is unmodeled. Returns per contact the
        lists of the normal force, the friction force (x, y, W), the force-weighted
        location (x, y) and normal (x, y) sums, the weights, the deepest penetration
        and the number of points, then the unmodeled normal force and the deepest
        penetration of all points.
        """
        n_c = len(near)
        # per body, (index, predicted x, predicted y) of its contacts
        candidates_of: dict[int, list[tuple[int, float, float]]] = {k: [] for k in self._bodies}
        for i, (body, qx, qy) in enumerate(near):
            candidates_of[body].append((i, qx, qy))
        # accumulate the engine's points per contact (plain floats: this loop is hot)
        force = [0.0] * n_c
        tan_x, tan_y = [0.0] * n_c, [0.0] * n_c  # friction force on the object, W
        pos_x, pos_y = [0.0] * n_c, [0.0] * n_c  # force-weighted location sums
        nrm_x, nrm_y = [0.0] * n_c, [0.0] * n_c  # force-weighted normal sums (into the object)
        wsum = [0.0] * n_c
        pen = [0.0] * n_c
        count = [0] * n_c
        unmodeled = 0.0
        max_pen = 0.0
        hypot = math.hypot
        # RawContact: other body, location, normal into the object, normal force,
        # friction force on the object (W), penetration (sgenv.physics)
        for other, px, py, pnx, pny, normal_force, ffx, ffy, depth in self._world.contact_points():
            candidates = candidates_of.get(other)
            if candidates is None:
                continue
            if depth > max_pen:
                max_pen = depth
            best, best_d = -1, radius
            for i, qx, qy in candidates:
                d = hypot(px - qx, py - qy)
                if d <= best_d:
                    best, best_d = i, d
            if best < 0:
                unmodeled += normal_force
                continue
            i = best
            force[i] += normal_force
            tan_x[i] += ffx
            tan_y[i] += ffy
            weight = normal_force + _TINY_WEIGHT
            pos_x[i] += weight * px
            pos_y[i] += weight * py
            nrm_x[i] += weight * pnx
            nrm_y[i] += weight * pny
            wsum[i] += weight
            if depth > pen[i]:
                pen[i] = depth
            count[i] += 1
        return force, tan_x, tan_y, pos_x, pos_y, nrm_x, nrm_y, wsum, pen, count, unmodeled, max_pen

    def state(self) -> SimState:
        """Measure the current state (after the last step); its contact states are built
        when first read (:class:`_Measured`)."""
        # plain floats on this hot path (a state per control period); every formula
        # is the one of its numpy form (R(a)^T v, z_cross, dot) term for term
        hx, hy, ha, hvx, hvy, hw, ox, oy, oa, ovx, ovy, ow = self._world.joint_states()
        hq, hdq = np.array([hx, hy, ha]), np.array([hvx, hvy, hw])
        oq, odq = np.array([ox, oy, oa]), np.array([ovx, ovy, ow])
        wrench = np.array(self.hand_wrench_tuple())  # = hand_wrench()
        c_h, s_h = math.cos(ha), math.sin(ha)
        hand_twist = np.array([c_h * hvx + s_h * hvy, -s_h * hvx + c_h * hvy, hw])
        # object point at H's origin, in H axes
        vhx, vhy = ovx + -ow * (hy - oy), ovy + ow * (hx - ox)
        object_twist = np.array([c_h * vhx + s_h * vhy, -s_h * vhx + c_h * vhy, ow])

        # the contacts of the moment from the exact geometry (sgenv.geometry, MEASURE_GAP):
        # every point of the engine goes to the nearest of them on its body pair
        # (NamedContact's fields: name, group, body, position, normal, friction, distance,
        # surface; ContactModel.detect_fields)
        named = self._contact_model.detect_fields((ox, oy, oa), (hx, hy, ha), MEASURE_GAP)
        # every point of a table slab or the hand goes to the nearest contact of the moment
        # on that body: per contact (body, predicted x, predicted y)
        near = [(HAND if c[1] == "hand" else c[7], *c[3]) for c in named]
        radius = self._assign_radius
        summed = self._contact_sums(near, radius, _TINY_WEIGHT) if self._contact_sums else None
        if summed is None:  # no compiled form of the world's at the moment
            summed = self._assign(near, radius)
        force, tan_x, tan_y, pos_x, pos_y, nrm_x, nrm_y, wsum, pen, count, unmodeled, max_pen = (
            summed
        )
        hypot = math.hypot
        rows = []  # the fields of the contacts of the moment (_Measured), by name too
        by_name: dict[str, tuple[Any, ...]] = {}
        for i, (name, group, _, position, normal, _, _, _) in enumerate(named):
            norm = hypot(nrm_x[i], nrm_y[i])
            if count[i] and norm > 0.0:
                cx, cy = pos_x[i] / wsum[i], pos_y[i] / wsum[i]
                nx, ny = nrm_x[i] / norm, nrm_y[i] / norm
            else:
                cx, cy = float(position[0]), float(position[1])
                nx, ny = float(normal[0]), float(normal[1])
            tx, ty = -ny, nx  # t_L
            dvx, dvy = ovx + -ow * (cy - oy), ovy + ow * (cx - ox)  # object point velocity
            if group == "hand":  # minus the hand point's
                dvx, dvy = dvx - (hvx + -hw * (cy - hy)), dvy - (hvy + hw * (cx - hx))
            slide = dvx * tx + dvy * ty
            if force[i] <= CONTACT_FORCE_TOLERANCE:
                mode = "s"
            elif abs(slide) <= SLIDING_SPEED_TOLERANCE:
                mode = "f"
            else:
                mode = "l" if slide > 0 else "r"
            row = (
                name,
                mode,
                force[i],
                tan_x[i] * tx + tan_y[i] * ty,
                slide,
                cx,
                cy,
                nx,
                ny,
                pen[i],
                count[i],
            )
            rows.append(row)
            by_name[name] = row
        # the initial scene's contacts (fixed order and length): their features' letters
        # and forces, or separated once a feature left the contact of the moment
        letters: list[str] = []
        normal_forces: list[float] = []
        tangential_forces: list[float] = []
        for _, _, name in self._named_specs:
            found = by_name.get(name)
            if found is None:
                letters.append("s")
                normal_forces.append(0.0)
                tangential_forces.append(0.0)
            else:
                letters.append(found[1])
                normal_forces.append(found[2])
                tangential_forces.append(found[3])
        measured = _Measured(
            rows,
            normal_forces,
            tangential_forces,
            self._named_specs,
            self._surfaces,
            self._hand_normals,
            (hx, hy, ha, hvx, hvy, hw, ox, oy, oa, ovx, ovy, ow),
        )
        # = SimState(**fields), as _contact_state makes one, its contacts and named
        # contacts built when first read (_Measured)
        return from_fields(
            SimState,
            {
                "time": self._steps * self.config.time_step,  # = self.time
                "hand_pose": hq,  # made above for this state alone (only read there): no copies
                "hand_velocity": hdq,
                "hand_twist": hand_twist,
                "hand_wrench": wrench,
                "object_pose": oq,
                "object_velocity": odq,
                "object_twist": object_twist,
                "mode": "".join(letters),
                "unmodeled_force": float(unmodeled),
                "max_penetration": float(max_pen),
                "_measured": measured,
            },
        )


@dataclass(frozen=True)
class _Pose2:
    """Minimal planar pose helper (x, y, angle)."""

    x: float
    y: float
    angle: float

    def apply(self, p: np.ndarray) -> np.ndarray:
        return rotation(self.angle) @ np.asarray(p, dtype=float) + np.array([self.x, self.y])


def _to_local(pose: np.ndarray, p_w: np.ndarray) -> np.ndarray:
    return rotation(float(pose[2])).T @ (
        np.asarray(p_w, dtype=float) - np.asarray(pose[:2], dtype=float)
    )
