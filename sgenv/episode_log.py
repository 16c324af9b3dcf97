"""MCAP episode logs: every control period of a planner-in-the-loop episode.

Written with :class:`planner_service.service.mcap_log.McapLogWriter` (JSON messages,
JSON Schema channels: Foxglove and the ``mcap`` CLI read them). Topics:

=====================  ===============================  =========================================
topic                  schema                           when
=====================  ===============================  =========================================
``sgenv/episode``      ``sharedgrasp.episode.v1``       header at reset, outcome at the end
``sgenv/plan_request`` ``sharedgrasp.plan_request.v1``  each period, start (scene of the moment)
``sgenv/plan_reply``   ``sharedgrasp.plan_reply.v1``    each period, start
``sgenv/command``      ``sharedgrasp.hfvc_command.v1``  each period, start (the action executed)
``sgenv/robot_state``  ``sharedgrasp.robot_state.v1``   each period, end (with simulator truth)
``sgenv/step``         ``sharedgrasp.env_step.v1``      each period, end (modes, margins, reward)
``/tf``                ``foxglove.FrameTransforms``     at reset and each period, end
``/scene``             ``foxglove.SceneUpdate``         at reset and each period, end
=====================  ===============================  =========================================

Foxglove
--------
``/tf`` and ``/scene`` carry Foxglove's standard messages, JSON-encoded, with
Foxglove's published JSON schemas (``sgenv/foxglove_schemas/``), so an episode
opened in Foxglove plays back in its 3D panel beside plots of ``sgenv/step``
(Ψ, wrenches, forces). The 3-D world is PyBullet's (z up; the scene plane is its
x-z plane, see :mod:`sgenv.sim`). Frames: ``world``; ``object`` (the box) and
``hand`` (H), children of ``world`` at the simulator's poses. Entities, all
re-sent every period after deleting the previous ones: ``table`` (cubes, in
``world``), ``box`` (a cube in ``object``), ``hand`` (the palm cube or the
fingertip sphere, in ``hand``) and ``force:<contact>`` (one arrow per contact
carrying force, in ``world``: the contact's force on the object from its contact
point, :func:`sgenv.render.default_force_scale` newtons per cm, like the pictures;
its metadata gives the contact name and the forces in N).

Log and publish times are the episode's start (wall clock, ns since the epoch)
plus the SIMULATED time, so a log's time axis is the simulation's.

Crash safety is the writer's: a chunk reaches the file at the latest
``flush_interval_s`` (wall clock, default
:data:`~planner_service.service.mcap_log.DEFAULT_FLUSH_INTERVAL_S`) after its first
message, so a killed run loses at most that much. ``sgenv replay`` reads a cut log
(and says it is truncated); ``planner-service log-recover IN OUT`` rewrites it as a
complete file for other MCAP readers.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

import sgenv
from planner_service.core.scene import scene_to_dict
from planner_service.service.mcap_log import McapLogWriter, now_ns
from planner_service.service.messages import PlanReply, PlanRequest
from sgenv.env import SharedGraspEnv, parse_action
from sgenv.messages import EnvStep, EpisodeInfo, HfvcCommand, RobotState, robot_state_from_sim, vec
from sgenv.render import CM, Geometry, Shape, default_force_scale, is_environment_contact
from sgenv.sim import CONTACT_FORCE_TOLERANCE, SimState, _pb, _pb_quat

__all__ = [
    "FOXGLOVE_SCHEMAS",
    "TOPICS",
    "EpisodeLogger",
    "foxglove_schema",
    "frame_transforms",
    "scene_update",
]

TOPIC_EPISODE = "sgenv/episode"
TOPIC_REQUEST = "sgenv/plan_request"
TOPIC_REPLY = "sgenv/plan_reply"
TOPIC_COMMAND = "sgenv/command"
TOPIC_STATE = "sgenv/robot_state"
TOPIC_STEP = "sgenv/step"
TOPIC_TF = "/tf"
TOPIC_SCENE = "/scene"
TOPICS = (
    TOPIC_EPISODE,
    TOPIC_REQUEST,
    TOPIC_REPLY,
    TOPIC_COMMAND,
    TOPIC_STATE,
    TOPIC_STEP,
    TOPIC_TF,
    TOPIC_SCENE,
)
SCHEMA_TF = "foxglove.FrameTransforms"
SCHEMA_SCENE = "foxglove.SceneUpdate"
#: Foxglove's published JSON schemas, kept as data beside this module.
FOXGLOVE_SCHEMAS = Path(__file__).with_name("foxglove_schemas")
WORLD_FRAME, OBJECT_FRAME, HAND_FRAME = "world", "object", "hand"
# Foxglove's SceneEntityDeletionType ALL: delete every entity of the topic older than the stamp.
_DELETE_ALL = 1
# Colours (RGBA 0..1): as in the pictures (sgenv.render); box and hand translucent so
# the arrows inside them (in the plane) show.
_BOX_COLOR = {"r": 0.93, "g": 0.76, "b": 0.42, "a": 0.6}
_HAND_COLOR = {"r": 0.32, "g": 0.48, "b": 0.78, "a": 0.6}
_TABLE_COLOR = {"r": 0.55, "g": 0.55, "b": 0.58, "a": 1.0}
_ENV_ARROW_COLOR = {"r": 0.78, "g": 0.12, "b": 0.12, "a": 1.0}
_HAND_ARROW_COLOR = {"r": 0.08, "g": 0.51, "b": 0.2, "a": 1.0}
# Arrow proportions: head a quarter of the arrow, diameters fractions of the object's smaller side.
_ARROW_HEAD_FRACTION = 0.25
_SHAFT_DIAMETER, _HEAD_DIAMETER = 0.04, 0.1
ROBOT_NAME = "sim"
NS_PER_S = 1_000_000_000


@functools.cache
def foxglove_schema(name: str) -> dict[str, Any]:
    """Foxglove's published JSON schema ``name`` (e.g. ``foxglove.SceneUpdate``), from ``sgenv/foxglove_schemas``."""
    doc: dict[str, Any] = json.loads(
        (FOXGLOVE_SCHEMAS / f"{name.removeprefix('foxglove.')}.json").read_text()
    )
    return doc


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // NS_PER_S, "nsec": ns % NS_PER_S}


def _xyz(v: Any) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _xyzw(q: Any) -> dict[str, float]:
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}


def _plane_pose(pose: Any) -> tuple[dict[str, float], dict[str, float]]:
    """A scene pose (x, y, angle) as a PyBullet-world translation and rotation."""
    return _xyz(_pb(np.asarray(pose[:2]))), _xyzw(_pb_quat(float(pose[2])))


def frame_transforms(state: SimState, stamp_ns: int) -> dict[str, Any]:
    """A ``foxglove.FrameTransforms``: ``world`` -> ``object`` and ``world`` -> ``hand`` at the state's poses."""
    transforms = []
    for child, pose in ((OBJECT_FRAME, state.object_pose), (HAND_FRAME, state.hand_pose)):
        translation, rotation = _plane_pose(pose)
        transforms.append(
            {
                "timestamp": _stamp(stamp_ns),
                "parent_frame_id": WORLD_FRAME,
                "child_frame_id": child,
                "translation": translation,
                "rotation": rotation,
            }
        )
    return {"transforms": transforms}


def _primitive(shape: Shape, color: dict[str, float]) -> dict[str, Any]:
    return {
        "pose": {"position": _xyz(shape.position), "orientation": _xyzw(shape.orientation)},
        "size": _xyz(shape.size),
        "color": color,
    }


def _entity(stamp: dict[str, int], frame: str, entity_id: str, **fields: Any) -> dict[str, Any]:
    return {
        "timestamp": stamp,
        "frame_id": frame,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": frame != WORLD_FRAME,
        **fields,
    }


def _arrow_rotation(direction: np.ndarray) -> dict[str, float]:
    """Quaternion turning +x onto the PyBullet-world direction (x, 0, z) of a scene vector (about the y axis)."""
    return _xyzw(_pb_quat(math.atan2(float(direction[1]), float(direction[0]))))


def scene_update(
    geometry: Geometry, state: SimState, stamp_ns: int, *, force_scale: float, object_size: float
) -> dict[str, Any]:
    """A ``foxglove.SceneUpdate`` of the state: table, box, hand and contact-force arrows (module docstring).

    Parameters
    ----------
    force_scale : float
        N per cm of arrow.
    object_size : float
        The object's smaller side (m): sets the arrows' diameters.
    """
    stamp = _stamp(stamp_ns)
    hand_shapes = {
        "spheres" if geometry.hand_kind == "finger" else "cubes": [
            _primitive(s, _HAND_COLOR) for s in geometry.hand
        ]
    }
    entities = [
        _entity(
            stamp,
            WORLD_FRAME,
            "table",
            cubes=[_primitive(s, _TABLE_COLOR) for s in geometry.tables],
        ),
        _entity(
            stamp, OBJECT_FRAME, "box", cubes=[_primitive(s, _BOX_COLOR) for s in geometry.object]
        ),
        _entity(
            stamp,
            HAND_FRAME,
            "hand",
            metadata=[{"key": "kind", "value": geometry.hand_kind}],
            **hand_shapes,
        ),
    ]
    for c in getattr(state, "named_contacts", None) or state.contacts:
        if c.normal_force <= CONTACT_FORCE_TOLERANCE:
            continue
        n = np.asarray(c.normal, dtype=float)
        force = c.normal_force * n + c.tangential_force * np.array([-n[1], n[0]])
        magnitude = float(np.hypot(*force))
        length = magnitude / force_scale * CM
        arrow = {
            "pose": {
                "position": _xyz(_pb(np.asarray(c.position))),
                "orientation": _arrow_rotation(force),
            },
            "shaft_length": (1 - _ARROW_HEAD_FRACTION) * length,
            "head_length": _ARROW_HEAD_FRACTION * length,
            "shaft_diameter": _SHAFT_DIAMETER * object_size,
            "head_diameter": _HEAD_DIAMETER * object_size,
            "color": _ENV_ARROW_COLOR if is_environment_contact(c.name) else _HAND_ARROW_COLOR,
        }
        metadata = [
            {"key": "contact", "value": c.name},
            {"key": "mode", "value": c.mode},
            {"key": "normal_force_N", "value": repr(float(c.normal_force))},
            {"key": "tangential_force_N", "value": repr(float(c.tangential_force))},
        ]
        entities.append(
            _entity(stamp, WORLD_FRAME, f"force:{c.name}", arrows=[arrow], metadata=metadata)
        )
    return {
        "deletions": [{"timestamp": stamp, "type": _DELETE_ALL, "id": ""}],
        "entities": entities,
    }


class EpisodeLogger:
    """Write one episode (or several, one after another) to an MCAP file.

    Parameters
    ----------
    path : str or Path
        Output file (replaced).
    **writer_options
        Passed to :class:`McapLogWriter` (``chunk_size``, ``compression``, ...).

    Raises
    ------
    planner_service.service.mcap_log.McapLogError
        When the file cannot be created.
    """

    def __init__(self, path: str | os.PathLike[str], **writer_options: Any) -> None:
        self.writer = McapLogWriter(
            path, metadata={"sgenv_version": sgenv.__version__}, **writer_options
        )
        self.path = self.writer.path
        self._t0 = now_ns()
        self._header: dict[str, Any] = {}
        self._sequence = 0
        self._geometry: Geometry | None = None
        self._force_scale = 1.0
        self._object_size = 0.0

    def _t(self, sim_time: float) -> int:
        return self._t0 + int(round(sim_time * NS_PER_S))

    def start(self, env: SharedGraspEnv, *, seed: int | None, planner: str) -> None:
        """Log the episode header (after reset)."""
        self._t0 = now_ns()
        self._sequence = 0
        self._header = {
            "scene": scene_to_dict(env.initial_scene),
            "task": env.task.name,
            "seed": seed,
            "planner": planner,
            "sgenv_version": sgenv.__version__,
            # every field of the simulation's perturbation (sgenv.perturbation), or None
            "perturbation": None
            if getattr(env, "perturbation", None) is None
            else dataclasses.asdict(env.perturbation),
        }
        self.writer.write(
            EpisodeInfo(event="start", **self._header),
            topic=TOPIC_EPISODE,
            log_time_ns=self._t(0.0),
        )
        scene = env.initial_scene
        assert scene.object is not None
        self._geometry = Geometry.of(env.sim)  # the bodies of this reset
        self._force_scale, self._object_size = (
            default_force_scale(scene),
            float(min(scene.object.size)),
        )
        if env.state is not None:
            self._log_foxglove(env.state, self._t(0.0))

    def _log_foxglove(self, state: SimState, t_ns: int) -> None:
        """The Foxglove transforms and scene of a state (module docstring)."""
        if self._geometry is None:
            return
        for topic, name, doc in (
            (TOPIC_TF, SCHEMA_TF, frame_transforms(state, t_ns)),
            (
                TOPIC_SCENE,
                SCHEMA_SCENE,
                scene_update(
                    self._geometry,
                    state,
                    t_ns,
                    force_scale=self._force_scale,
                    object_size=self._object_size,
                ),
            ),
        ):
            data = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()
            self.writer.write_json(topic, name, foxglove_schema(name), data, log_time_ns=t_ns)

    def log_period(
        self,
        env: SharedGraspEnv,
        request: PlanRequest | None,
        reply: PlanReply | None,
        action: Any,
        info: dict[str, Any],
        reward: float,
        terminated: bool,
        truncated: bool,
    ) -> None:
        """Log one control period (called by :class:`sgenv.loop.PlannerInTheLoop` after the step)."""
        state = env.state
        assert state is not None
        t_end = float(info["time"])
        t_start = self._t(max(0.0, t_end - env.control_period))
        self._sequence += 1
        if request is not None:
            self.writer.write(request, topic=TOPIC_REQUEST, log_time_ns=t_start)
        if reply is not None:
            self.writer.write(reply, topic=TOPIC_REPLY, log_time_ns=t_start)
        command = HfvcCommand.from_control(
            parse_action(action, env.initial_scene.characteristic_length),
            sequence=self._sequence,
            stamp_ns=t_start,
            characteristic_length=env.initial_scene.characteristic_length,
            duration_s=env.control_period,
            mode=info.get("planned_mode"),
        )
        self.writer.write(command, topic=TOPIC_COMMAND, log_time_ns=t_start)
        robot: RobotState = robot_state_from_sim(
            ROBOT_NAME,
            self._sequence,
            state,
            command_sequence=self._sequence,
            stamp_ns=self._t(t_end),
            command_elapsed_s=env.control_period,
        )
        self.writer.write(robot, topic=TOPIC_STATE, log_time_ns=self._t(t_end))
        step = EnvStep(
            step=env.steps - 1,
            time_s=t_end,
            planned_mode=info.get("planned_mode"),
            realized_mode=info["realized_mode"],
            agrees=info.get("agrees"),
            psi=info.get("psi"),
            phi_g=info.get("phi_g"),
            phi_c=info.get("phi_c"),
            hand_pose=vec(state.hand_pose),
            hand_twist=vec(state.hand_twist),
            hand_wrench=vec(state.hand_wrench),
            object_pose=vec(state.object_pose),
            object_twist=vec(state.object_twist),
            contact_normal_force=vec(np.maximum(state.contact_normal_forces, 0.0)),
            contact_tangential_force=vec(state.contact_tangential_forces),
            progress=float(info["progress"]),
            reward=float(reward),
            terminated=bool(terminated),
            truncated=bool(truncated),
            plan_ms=float(info["plan_ms"]) if request is not None else None,
            contacts=list(info["contacts"]) if info.get("contacts") is not None else None,
            planned_by_name=info.get("planned_by_name"),
            realized_by_name=info.get("realized_by_name"),
            pose_source=info.get("pose_source"),
            object_pose_estimate=vec(info["object_pose_estimate"])
            if info.get("object_pose_estimate")
            else None,
            pose_error_m=info.get("pose_error_m"),
            pose_error_rad=info.get("pose_error_rad"),
        )
        self.writer.write(step, topic=TOPIC_STEP, log_time_ns=self._t(t_end))
        self._log_foxglove(state, self._t(t_end))

    def end(self, env: SharedGraspEnv, result: Any) -> None:
        """Log the episode outcome (an :class:`sgenv.loop.EpisodeResult`)."""
        self.writer.write(
            EpisodeInfo(
                event="end",
                steps=result.steps,
                success=bool(result.success),
                reason=result.reason or "-",
                agreement=result.agreement(),
                **self._header,
            ),
            topic=TOPIC_EPISODE,
            log_time_ns=self._t(result.sim_time),
        )

    def close(self) -> None:
        """Finish the file (summary section)."""
        self.writer.close()

    def __enter__(self) -> EpisodeLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
