"""Wire messages of the robot bridge and of the episode logs (JSON, versioned).

Declared with the mechanism of :mod:`planner_service.service.messages` (one msgspec
declaration per message drives validation and the JSON Schema attached to MCAP channels), so
they decode with :func:`planner_service.service.messages.decode` like the planner's own.

* :class:`HfvcCommand` (``sharedgrasp.hfvc_command.v1``) -- to the robot: one
  hybrid force-velocity command, held for ``duration_s``.
* :class:`RobotState` (``sharedgrasp.robot_state.v1``) -- from the robot: hand
  pose, body twist, measured wrist wrench, stamp; a simulator adds ground truth
  (object pose/twist, per-contact forces and modes) in optional fields.
* :class:`EnvStep` (``sharedgrasp.env_step.v1``) -- one control period of an
  episode: planned and realized modes, margins, forces, reward.
* :class:`EpisodeInfo` (``sharedgrasp.episode.v1``) -- the episode's header
  (scene, task, seed) and, at the end, its outcome.

Frames and units are those of docs/method.md §1 and §4: poses (x, y, angle) of H
and of the object in W; twists and wrenches (x, y, z-component) in H; ``R_a`` in
scaled units (twist (vx, vy, L w), wrench (fx, fy, tau/L)).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from planner_service.core.errors import shadow_struct
from planner_service.core.hfvc import ORTHONORMAL_TOLERANCE, Hfvc
from planner_service.core.modes import ModeLetter
from planner_service.core.scene import Doc, Finite, NonNegative, Positive, SceneDoc
from planner_service.service.messages import (
    PLANAR_DIM,
    Message,
    Mode,
    Vec3,
    Wire,
    message,
)
from sgenv.perturbation import SimPerturbation

POSE3 = Annotated[Vec3, msgspec.Meta(description="(x, y, angle): m, m, rad, in W")]
STAMP = Annotated[int, msgspec.Meta(ge=0)]  # ns since the UNIX epoch (or since the robot's start)
SEQUENCE = Annotated[int, msgspec.Meta(ge=0)]
ROBOT_NAME = Annotated[str, msgspec.Meta(min_length=1, max_length=64)]
CONTACT_NAME = Annotated[
    str, msgspec.Meta(min_length=1, max_length=64)
]  # e.g. table:box.c0 (sgenv.geometry)
MODE_LETTER = Annotated[ModeLetter, msgspec.Meta(description="contact mode letter")]


def _check_command(c: Any) -> None:
    """lengths: omega_av 3 - n_af, eta_af n_af; R_a orthonormal within 1e-6"""
    n_af = c.n_af
    if len(c.omega_av) != PLANAR_DIM - n_af:
        raise ValueError(
            f"omega_av: expected {PLANAR_DIM - n_af} items (3 - n_af), got {len(c.omega_av)}"
        )
    if len(c.eta_af) != n_af:
        raise ValueError(f"eta_af: expected {n_af} items (n_af), got {len(c.eta_af)}")
    R = np.array(c.R_a, dtype=float)
    err = float(np.max(np.abs(R @ R.T - np.eye(PLANAR_DIM))))
    if err > ORTHONORMAL_TOLERANCE:
        raise ValueError(f"R_a: must be orthonormal (|R R^T - I| = {err:.3g})")


@message("hfvc_command", check=_check_command)
class HfvcCommand(Message):
    """One hybrid force-velocity command for the robot (docs/method.md §6-7)."""

    sequence: Annotated[
        SEQUENCE,
        msgspec.Meta(description="increasing per sender; a robot ignores a sequence it has seen"),
    ]
    stamp_ns: Annotated[STAMP, msgspec.Meta(description="sender's clock when sent")]
    n_af: Annotated[
        Annotated[int, msgspec.Meta(ge=0, le=PLANAR_DIM)],
        msgspec.Meta(description="force-controlled directions"),
    ]
    R_a: Annotated[
        Annotated[list[Vec3], msgspec.Meta(min_length=PLANAR_DIM, max_length=PLANAR_DIM)],
        msgspec.Meta(description="3x3 orthonormal, scaled units, force rows first"),
    ]
    omega_av: Annotated[
        Annotated[list[Finite], msgspec.Meta(max_length=PLANAR_DIM)],
        msgspec.Meta(description="R_a[n_af:] @ v_scaled = omega_av (m/s)"),
    ]
    eta_af: Annotated[
        Annotated[list[Finite], msgspec.Meta(max_length=PLANAR_DIM)],
        msgspec.Meta(description="R_a[:n_af] @ f_scaled = eta_af (N)"),
    ]
    characteristic_length: Annotated[Positive, msgspec.Meta(description="L (m) of the scaling")]
    duration_s: Annotated[
        Positive, msgspec.Meta(description="hold the command this long (s), then stop (zero twist)")
    ]
    mode: Annotated[
        Mode | None, msgspec.Meta(description="the planned contact mode (informative)")
    ] = None

    @classmethod
    def from_control(
        cls,
        cmd: Hfvc,
        *,
        sequence: int,
        stamp_ns: int,
        characteristic_length: float,
        duration_s: float,
        mode: str | None = None,
    ) -> HfvcCommand:
        """The wire form of an :class:`~planner_service.core.hfvc.Hfvc`."""
        return cls(
            sequence=int(sequence),
            stamp_ns=int(stamp_ns),
            n_af=int(cmd.n_af),
            R_a=[[float(v) for v in row] for row in cmd.R_a],
            omega_av=[float(v) for v in cmd.omega_av],
            eta_af=[float(v) for v in cmd.eta_af],
            characteristic_length=float(characteristic_length),
            duration_s=float(duration_s),
            mode=mode,
        )

    def to_control(self) -> Hfvc:
        """The :class:`~planner_service.core.hfvc.Hfvc` to execute (validated)."""
        return Hfvc.from_scaled(
            self.R_a, self.n_af, self.omega_av, self.eta_af, self.characteristic_length
        )


class ContactStateDoc(Doc, frozen=True):
    """Ground truth of one scene contact."""

    name: Annotated[str, msgspec.Meta(description="environment[i] or hand[i], scene order")]
    mode: Annotated[ModeLetter, msgspec.Meta(description="realized mode letter")]
    normal_force: Annotated[NonNegative, msgspec.Meta(description="N, on the object")]
    tangential_force: Annotated[Finite, msgspec.Meta(description="N, on the object along t_L")]
    sliding_speed: Annotated[
        Finite, msgspec.Meta(description="m/s, object relative to the other body along t_L")
    ]


CONTACT_STATE = ContactStateDoc


@message("robot_state")
class RobotState(Message):
    """What the robot measures after (or while) executing a command."""

    name: Annotated[
        ROBOT_NAME, msgspec.Meta(description="robot name (the <name> of the Zenoh keys)")
    ]
    sequence: Annotated[SEQUENCE, msgspec.Meta(description="increasing per robot")]
    stamp_ns: Annotated[STAMP, msgspec.Meta(description="robot clock when measured")]
    time_s: Annotated[NonNegative, msgspec.Meta(description="robot time since its start/reset (s)")]
    command_sequence: Annotated[
        SEQUENCE | None, msgspec.Meta(description="the command in force, null if none")
    ]
    command_elapsed_s: Annotated[
        NonNegative | None, msgspec.Meta(description="how long that command has been in force (s)")
    ]
    hand_pose: Annotated[POSE3, msgspec.Meta(description="pose of H in W (x, y, angle)")]
    hand_twist: Annotated[Vec3, msgspec.Meta(description="body twist v_H (vx, vy, omega) in H")]
    hand_wrench: Annotated[
        Vec3,
        msgspec.Meta(description="wrist sensor f_H (fx, fy, tau) in H: robot's wrench on the hand"),
    ]
    object_pose: Annotated[
        POSE3 | None, msgspec.Meta(description="ground truth (simulation): object pose in W")
    ] = None
    object_twist: Annotated[
        Vec3 | None, msgspec.Meta(description="ground truth: v_O in H (docs/method.md §1)")
    ] = None
    contacts: Annotated[
        list[dict[str, Any]] | None,
        Wire(
            Annotated[
                list[ContactStateDoc] | None,
                msgspec.Meta(description="ground truth per scene contact"),
            ]
        ),
    ] = None
    mode: Annotated[Mode | None, msgspec.Meta(description="ground truth: realized mode string")] = (
        None
    )
    refused: Annotated[
        Annotated[str, msgspec.Meta(min_length=1)] | None,
        msgspec.Meta(
            description="set when this state answers a refused command (command_sequence): the limit it broke"
        ),
    ] = None
    safe_stop: Annotated[
        Annotated[str, msgspec.Meta(min_length=1)] | None,
        msgspec.Meta(
            description="set while the robot holds a safe stop of its own (refusal, command time-out): why"
        ),
    ] = None


@message("env_step")
class EnvStep(Message):
    """One control period of a planner-in-the-loop episode."""

    step: Annotated[
        Annotated[int, msgspec.Meta(ge=0)],
        msgspec.Meta(description="control period index (0 = the first step after reset)"),
    ]
    time_s: Annotated[
        NonNegative, msgspec.Meta(description="simulated time at the end of the period")
    ]
    planned_mode: Annotated[
        Mode | None, msgspec.Meta(description="the planner's mode mapped onto the scene contacts")
    ]
    realized_mode: Annotated[
        Mode, msgspec.Meta(description="the mode the physics realized at the end of the period")
    ]
    agrees: Annotated[
        bool | None, msgspec.Meta(description="planned == realized (null without a plan)")
    ]
    psi: Annotated[
        Finite | None, msgspec.Meta(description="rad, Psi of the plan; null: none or +inf")
    ]
    phi_g: Annotated[Finite | None, msgspec.Meta(description="rad, null: none or +inf")]
    phi_c: Annotated[Finite | None, msgspec.Meta(description="rad, null: none or +inf")]
    hand_pose: POSE3
    hand_twist: Vec3
    hand_wrench: Vec3
    object_pose: POSE3
    object_twist: Vec3
    contact_normal_force: Annotated[
        list[NonNegative], msgspec.Meta(description="N per scene contact")
    ]
    contact_tangential_force: Annotated[
        list[Finite], msgspec.Meta(description="N per scene contact, along t_L")
    ]
    progress: Annotated[Finite, msgspec.Meta(description="task progress (rad or m, see the task)")]
    reward: Finite
    terminated: bool
    truncated: bool
    plan_ms: Annotated[
        NonNegative | None, msgspec.Meta(description="wall time of the planner call")
    ]
    contacts: Annotated[
        list[CONTACT_NAME] | None,
        msgspec.Meta(
            description="names of the contacts of the planned scene of the moment, mode-string order (sgenv.geometry)"
        ),
    ] = None
    planned_by_name: Annotated[
        dict[CONTACT_NAME, MODE_LETTER] | None,
        msgspec.Meta(description="the planned mode by contact name; null without a plan"),
    ] = None
    realized_by_name: Annotated[
        dict[CONTACT_NAME, MODE_LETTER] | None,
        msgspec.Meta(description="the realized mode of the contacts of the moment by contact name"),
    ] = None
    pose_source: Annotated[
        Literal["truth", "hand"] | None,
        msgspec.Meta(description="where the planner's object pose came from"),
    ] = None
    object_pose_estimate: Annotated[
        POSE3 | None,
        msgspec.Meta(
            description="the object pose the planner uses (truth, or the hand's estimate) at the period's end"
        ),
    ] = None
    pose_error_m: Annotated[
        NonNegative | None, msgspec.Meta(description="m, position error of object_pose_estimate")
    ] = None
    pose_error_rad: Annotated[
        NonNegative | None, msgspec.Meta(description="rad, angle error of object_pose_estimate")
    ] = None


@message("episode")
class EpisodeInfo(Message):
    """Episode header (``event`` = start) and outcome (``event`` = end)."""

    event: Annotated[
        Literal["start", "end"], msgspec.Meta(description="header at reset, outcome at the end")
    ]
    scene: Annotated[
        dict[str, Any],
        Wire(Annotated[SceneDoc, msgspec.Meta(description="the scene as loaded (initial state)")]),
    ]
    task: Annotated[str, msgspec.Meta(description="task name")]
    seed: Annotated[int | None, msgspec.Meta(description="reset seed")]
    planner: Annotated[str, msgspec.Meta(description="local, embedded or the endpoint")]
    sgenv_version: str
    steps: Annotated[
        Annotated[int, msgspec.Meta(ge=0)] | None,
        msgspec.Meta(description="end: control periods run"),
    ] = None
    success: Annotated[bool | None, msgspec.Meta(description="end: the task succeeded")] = None
    reason: Annotated[str | None, msgspec.Meta(description="end: why the episode ended")] = None
    agreement: Annotated[
        Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] | None,
        msgspec.Meta(
            description="end: fraction of periods after the first with planned == realized"
        ),
    ] = None
    perturbation: Annotated[
        dict[str, Any] | None,
        Wire(
            Annotated[
                shadow_struct(SimPerturbation) | None,
                msgspec.Meta(
                    description="every field of the simulation's SimPerturbation "
                    "(sgenv/perturbation.py); null: the nominal physics"
                ),
            ]
        ),
    ] = None


def vec(values: Any) -> list[float]:
    """A flat list of Python floats (for message fields)."""
    return [float(v) for v in np.asarray(values, dtype=float).reshape(-1)]


def robot_state_from_sim(
    name: str,
    sequence: int,
    state: Any,
    *,
    command_sequence: int | None,
    stamp_ns: int,
    command_elapsed_s: float | None = None,
    ground_truth: bool = True,
    refused: str | None = None,
    safe_stop: str | None = None,
) -> RobotState:
    """A :class:`RobotState` of a :class:`sgenv.sim.SimState` (with the simulator's ground truth)."""
    extra: dict[str, Any] = {}
    if ground_truth:
        extra = {
            "object_pose": vec(state.object_pose),
            "object_twist": vec(state.object_twist),
            "contacts": [
                {
                    "name": c.name,
                    "mode": c.mode,
                    "normal_force": max(0.0, float(c.normal_force)),
                    "tangential_force": float(c.tangential_force),
                    "sliding_speed": float(c.sliding_speed),
                }
                for c in state.contacts
            ],
            "mode": state.mode,
        }
    return RobotState(
        name=name,
        sequence=int(sequence),
        stamp_ns=int(stamp_ns),
        time_s=max(0.0, float(state.time)),
        command_sequence=command_sequence,
        command_elapsed_s=command_elapsed_s,
        hand_pose=vec(state.hand_pose),
        hand_twist=vec(state.hand_twist),
        hand_wrench=vec(state.hand_wrench),
        refused=refused,
        safe_stop=safe_stop,
        **extra,
    )


__all__ = [
    "CONTACT_STATE",
    "EnvStep",
    "EpisodeInfo",
    "HfvcCommand",
    "RobotState",
    "robot_state_from_sim",
    "vec",
]
