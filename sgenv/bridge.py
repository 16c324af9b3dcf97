"""Robot bridge over Zenoh: HFVC commands to a robot, its state back.

Keys (``<name>`` is the robot's name, e.g. ``sim``); the protocol is documented
for real-robot implementers in ``docs/robot-bridge.md``:

* ``sharedgrasp/robot/<name>/command`` -- controller publishes
  :class:`sgenv.messages.HfvcCommand` (JSON).
* ``sharedgrasp/robot/<name>/state`` -- robot publishes
  :class:`sgenv.messages.RobotState` after (or while) executing a command; the
  robot also answers a *query* on this key with its latest state (a controller
  uses it to wait for the robot).
* ``sharedgrasp/robot/<name>/reset`` -- optional (simulators): a query resets the
  robot and world; payload ``{"seed": int}`` or empty; the reply is the new
  RobotState.

:class:`SimRobotServer` serves a :class:`~sgenv.sim.SharedGraspSim` in
**lockstep**: each command runs ``duration_s`` of physics in control-period
slices (a state is published after each, the last with ``command_elapsed_s =
duration_s``; state queries are answered between slices, and a newer command
preempts the running one); simulated time stands still between commands.
Commands beyond the robot's :class:`~sgenv.limits.RobotLimits` are refused (the
reply state names the limit in ``refused``) and the robot holds a safe stop
instead; when no command has come for ``command_timeout_s`` (wall time while the
simulator waits) a robot that is not at rest executes a safe stop: zero hand
twist for one control period. :class:`RobotBridgeClient` is the controller side
and works the same against a real robot (which streams states while the command
runs): :meth:`RobotBridgeClient.execute` returns the first state of that command
with ``command_elapsed_s >= duration_s`` and raises :class:`CommandRefusedError`
when the robot refused it.

:func:`run_planner_controller` is a controller written only against the
bridge: it plans on the scene of the moment (object pose from the robot's
ground truth when given, else from the hand pose and the initial grasp) and
sends the best HFVC each period.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from planner_service.core.hfvc import Hfvc
from planner_service.core.local import Planner
from planner_service.core.scene import Scene, scene_to_dict
from planner_service.core.wrench_stamping import Candidate
from planner_service.service.messages import MessageError, PlanRequest, decode, encode
from planner_service.service.transport import check_key, zenoh_config, zenoh_error_text
from sgenv import control
from sgenv.control import DEFAULT_CONTROL_PERIOD, HybridForceVelocityController, physics_steps
from sgenv.geometry import DEFAULT_CONTACT_GAP, current_scene, expand_mode, object_pose_from_hand
from sgenv.limits import RobotLimits
from sgenv.loop import ask
from sgenv.messages import HfvcCommand, RobotState, robot_state_from_sim
from sgenv.sim import SharedGraspSim

__all__ = [
    "KEY_PREFIX",
    "BridgeError",
    "BridgeRecord",
    "CommandRefusedError",
    "RobotBridgeClient",
    "SimRobotServer",
    "robot_keys",
    "run_planner_controller",
]

LOGGER = logging.getLogger("sgenv.bridge")
KEY_PREFIX = "sharedgrasp/robot"
JSON_ENCODING = zenoh.Encoding.APPLICATION_JSON
DEFAULT_TIMEOUT_S = 5.0
# While a command is unanswered the client re-sends it this often (s); a robot
# ignores a sequence it has executed (and re-publishes that command's last state).
RESEND_INTERVAL_S = 1.0
# Back-off while waiting for a robot to answer its state query (s).
_RETRY_SLEEP_S = (0.005, 0.01, 0.02, 0.05, 0.1)
# A state "completes" a command when command_elapsed_s >= duration_s - this (s).
_ELAPSED_TOLERANCE_S = 1e-9


class BridgeError(RuntimeError):
    """The robot could not be reached or answered unusably (one line)."""


class CommandRefusedError(BridgeError):
    """The robot refused a command (a limit); ``state`` is its reply (``state.refused`` names the limit)."""

    def __init__(self, message: str, state: RobotState) -> None:
        super().__init__(message)
        self.state = state


def robot_keys(name: str) -> dict[str, str]:
    """The Zenoh keys of robot ``name``: ``command``, ``state``, ``reset``.

    Raises
    ------
    ValueError
        ``"name: ..."`` when ``name`` is not a single key chunk.
    """
    if not isinstance(name, str) or not name or "/" in name:
        raise ValueError(f"name: {name!r} must be a non-empty robot name without '/'")
    base = f"{KEY_PREFIX}/{name}"
    try:
        check_key(base)
    except ValueError:
        raise ValueError(f"name: {name!r} is not usable in a Zenoh key") from None
    return {"command": f"{base}/command", "state": f"{base}/state", "reset": f"{base}/reset"}


# ------------------------------------------------------------------- robot side
class SimRobotServer:
    """Serve a simulated robot on the bridge keys (lockstep, see the module docstring).

    Parameters
    ----------
    sim : SharedGraspSim
    name : str
        Robot name (key chunk).
    listen, connect : sequence of str
        Zenoh endpoints (loopback, e.g. ``tcp/127.0.0.1:7450``).
    mode : {"peer", "client"}
    zenoh_config_file : str, optional
        Zenoh JSON5 file under the session (TLS, user/password; ``docs/security.md``);
        ``mode``/``listen``/``connect`` are written over it.
    gains : ControlGains, optional
        Of the simulated robot's HFVC controller.
    ground_truth : bool
        Add object pose/twist and contact forces/modes to the states (default True).
    limits : RobotLimits, optional
        Refusal limits, speed clamp and command time-out (default: ``configs/limits.yaml``'s values).
    control_period : float
        Slice of a command's execution (s): a state is published, state queries are
        answered and newer commands are looked at after each; also the length of a safe stop.
    real_time_factor : float, optional
        Pace a command's execution like a robot: the slice that starts at simulated
        time t into the command starts no sooner than t / factor of wall time after the
        command began (1.0: real time), and the server waits for a newer command
        meanwhile. None (default): as fast as the simulation runs.
    """

    def __init__(
        self,
        sim: SharedGraspSim,
        name: str = "sim",
        *,
        listen: Sequence[str] = (),
        connect: Sequence[str] = (),
        mode: str = "peer",
        gains: control.ControlGains | None = None,
        ground_truth: bool = True,
        limits: RobotLimits | None = None,
        control_period: float = DEFAULT_CONTROL_PERIOD,
        zenoh_config_file: str | None = None,
        real_time_factor: float | None = None,
    ) -> None:
        self.zenoh_config_file = (
            zenoh_config_file  # TLS/auth (docs/security.md); endpoints/mode win
        )
        if not (math.isfinite(control_period) and control_period > 0):
            raise ValueError(
                f"control_period: must be a positive number of seconds, got {control_period!r}"
            )
        if real_time_factor is not None and not (
            math.isfinite(real_time_factor) and real_time_factor > 0
        ):
            raise ValueError(
                f"real_time_factor: must be a positive number or None, got {real_time_factor!r}"
            )
        self.real_time_factor = real_time_factor
        self.sim = sim
        self.name = name
        self.keys = robot_keys(name)
        self.listen, self.connect, self.mode = tuple(listen), tuple(connect), mode
        self.controller = HybridForceVelocityController.for_sim(sim, gains)
        self.ground_truth = ground_truth
        self.limits = limits or RobotLimits()
        self._slice_steps = physics_steps(control_period, sim.time_step)
        self.rejected = 0  # commands that failed validation
        self.refused = 0  # valid commands beyond a limit (answered, never executed)
        self.executed = 0  # commands run to their end
        self.preempted = 0  # commands cut short by a newer one
        self.safe_stops = 0  # safe-stop periods executed (refusal, time-out)
        self.clamped_steps = 0  # physics steps whose twist was scaled into the speed limits
        self._at_rest = True  # after a reset or a safe stop: nothing to stop
        self._safe_stop: str | None = (
            None  # why the robot holds a safe stop (None: executing commands)
        )
        self._refused: str | None = None  # the refusal the latest state answers
        self._last_heard = time.monotonic()  # last command message (any, incl. re-sends)
        self._idle_since = (
            time.monotonic()
        )  # end of the last command (lockstep: the watchdog starts here)
        self._generation = 0  # bumped by a reset: a running command is dropped
        self._lock = threading.Lock()  # guards the simulator and the last state
        self._queue: queue.Queue[HfvcCommand | None] = queue.Queue()
        self._sequence = 0
        self._last_command: int | None = None
        self._last_elapsed: float | None = None
        self._session: zenoh.Session | None = None
        self._publisher: Any = None
        self._declared: list[Any] = []
        self._worker: threading.Thread | None = None
        self._state = self._snapshot(self.sim.state())

    def _snapshot(self, state: Any) -> RobotState:
        self._sequence += 1
        return robot_state_from_sim(
            self.name,
            self._sequence,
            state,
            command_sequence=self._last_command,
            stamp_ns=time.time_ns(),
            command_elapsed_s=self._last_elapsed,
            ground_truth=self.ground_truth,
            refused=self._refused,
            safe_stop=self._safe_stop,
        )

    def start(self) -> SimRobotServer:
        """Open the session, declare publisher, subscriber and queryables.

        Raises
        ------
        BridgeError
            When the Zenoh session cannot be opened.
        """
        try:
            self._session = zenoh.open(
                zenoh_config(
                    self.mode, self.listen, self.connect, False, config_file=self.zenoh_config_file
                )
            )
        except zenoh.ZError as exc:
            where = ", ".join(self.listen or self.connect) or "(no endpoint)"
            raise BridgeError(
                f"bridge: cannot open a Zenoh {self.mode} session on {where}: {zenoh_error_text(exc)}"
            ) from None
        s = self._session
        self._publisher = s.declare_publisher(self.keys["state"], encoding=JSON_ENCODING)
        self._worker = threading.Thread(target=self._work, name=f"robot-{self.name}", daemon=True)
        self._worker.start()
        self._declared = [
            s.declare_subscriber(self.keys["command"], self._on_command),
            s.declare_queryable(self.keys["state"], self._on_state_query, complete=True),
            s.declare_queryable(self.keys["reset"], self._on_reset_query, complete=True),
        ]
        LOGGER.info(
            "robot %s: serving %s/{command,state,reset} on %s",
            self.name,
            f"{KEY_PREFIX}/{self.name}",
            list(self.listen or self.connect),
        )
        return self

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        if self._session is None:
            return
        for d in self._declared:
            try:
                d.undeclare()
            except zenoh.ZError:
                pass
        self._declared.clear()
        self._queue.put(None)
        if self._worker is not None:
            self._worker.join(timeout=5.0)
        self._session.close()
        self._session = None

    def __enter__(self) -> SimRobotServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --------------------------------------------------------------- callbacks
    def _on_command(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), HfvcCommand)
        except MessageError as exc:
            self.rejected += 1
            LOGGER.warning("robot %s: rejected command: %s", self.name, exc)
            return
        assert isinstance(msg, HfvcCommand)
        self._last_heard = time.monotonic()
        self._queue.put(msg)

    def _on_state_query(self, query: zenoh.Query) -> None:
        # The latest state without the simulator's lock: ``_state`` is only ever replaced
        # by a whole new snapshot, so reading the reference is enough. Waiting for the
        # lock held a query up for a whole command: a lock is not fair, and the worker
        # took it again for its next slice before a waiting query could.
        data = encode(self._state)
        query.reply(self.keys["state"], data, encoding=JSON_ENCODING)

    def _on_reset_query(self, query: zenoh.Query) -> None:
        seed = None
        try:
            raw = query.payload.to_bytes() if query.payload is not None else b""
            if raw.strip():
                doc = json.loads(raw)
                if not isinstance(doc, dict) or set(doc) - {"seed"}:
                    raise ValueError('expected {"seed": int}')
                seed = doc.get("seed")
                if seed is not None and (
                    isinstance(seed, bool) or not isinstance(seed, int) or seed < 0
                ):
                    raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        except ValueError as exc:
            query.reply_err(f"reset: {exc}".encode(), encoding=zenoh.Encoding.TEXT_PLAIN)
            return
        with self._lock:
            state = self.sim.reset(seed=seed)
            self.controller.reset()
            self._last_command, self._last_elapsed = None, None
            self._at_rest, self._safe_stop, self._refused = True, None, None
            self._generation += 1
            self._state = self._snapshot(state)
            data = encode(self._state)
        query.reply(self.keys["reset"], data, encoding=JSON_ENCODING)

    def _work(self) -> None:
        pending: HfvcCommand | None = None
        while True:
            if pending is None:
                timeout = None
                if (
                    not self._at_rest
                ):  # watchdog: from the last message or the end of the last command
                    start = max(self._last_heard, self._idle_since)
                    timeout = max(0.0, start + self.limits.command_timeout_s - time.monotonic())
                try:
                    msg = self._queue.get(timeout=timeout)
                except queue.Empty:
                    quiet = time.monotonic() - max(self._last_heard, self._idle_since)
                    if (
                        not self._at_rest and quiet >= self.limits.command_timeout_s
                    ):  # (a reset may have come)
                        self._guarded(
                            self._stop,
                            f"no command for {self.limits.command_timeout_s:g} s "
                            "(command_timeout_s)",
                            None,
                        )
                    continue
            else:
                msg, pending = pending, None
            if msg is None:
                return
            try:
                pending = self._handle(msg)
            except Exception:  # never let the worker die: log and go on
                LOGGER.exception("robot %s: command %d failed", self.name, msg.sequence)

    def _guarded(self, fn: Any, *args: Any) -> None:
        try:
            fn(*args)
        except Exception:  # never let the worker die
            LOGGER.exception("robot %s: safe stop failed", self.name)

    def _handle(self, msg: HfvcCommand) -> HfvcCommand | None:
        """Execute (or refuse, or re-answer) one command; returns a newer command that preempted it."""
        with self._lock:
            if self._last_command is not None and msg.sequence <= self._last_command:
                data = encode(self._state) if msg.sequence == self._last_command else None
                if data is not None:
                    self._publisher.put(data)
                return None
            if not math.isclose(
                msg.characteristic_length, self.sim.characteristic_length, rel_tol=1e-9
            ):
                self.rejected += 1
                LOGGER.warning(
                    "robot %s: command %d: characteristic_length %g != the robot's %g",
                    self.name,
                    msg.sequence,
                    msg.characteristic_length,
                    self.sim.characteristic_length,
                )
                return None
            command = msg.to_control()
            refusal = self.limits.check(command, msg.characteristic_length, msg.duration_s)
        if refusal is not None:
            self.refused += 1
            LOGGER.warning("robot %s: command %d refused: %s", self.name, msg.sequence, refusal)
            self._stop(f"command {msg.sequence} refused", (msg.sequence, refusal))
            return None
        return self._run(msg, command)

    def _step(self, command: Hfvc) -> None:
        twist, clamped = self.limits.clamp_twist(
            self.controller.update(command, self.sim.hand_wrench_tuple())
        )
        self.clamped_steps += clamped
        self.sim.step(twist)

    def _run(self, msg: HfvcCommand, command: Hfvc) -> HfvcCommand | None:
        """Run ``msg`` in control-period slices; a newer command arriving in between preempts it."""
        total = physics_steps(msg.duration_s, self.sim.time_step)
        done = 0
        with self._lock:
            self._last_command, self._last_elapsed = msg.sequence, 0.0
            self._at_rest, self._safe_stop, self._refused = False, None, None
            generation = self._generation
        began, factor = time.monotonic(), self.real_time_factor
        while True:
            with self._lock:
                if (
                    self._generation != generation
                ):  # reset in between: the command belonged to the old world
                    return None
                n = min(self._slice_steps, total - done)
                for _ in range(n):
                    self._step(command)
                done += n
                complete = done >= total
                self._last_elapsed = msg.duration_s if complete else done * self.sim.time_step
                self.executed += complete  # counted before the completing state goes out
                self._state = self._snapshot(self.sim.state())
                data = encode(self._state)
            self._publisher.put(data)
            if complete:
                self._idle_since = time.monotonic()
                return None
            # paced (real_time_factor): wait for the slice's wall time, or a newer command
            wait = 0.0 if factor is None else began + done * self.sim.time_step / factor
            wait -= 0.0 if factor is None else time.monotonic()
            try:
                newer = self._queue.get(timeout=wait) if wait > 0 else self._queue.get_nowait()
            except queue.Empty:
                continue
            if newer is None:  # closing: let the main loop see it
                self._queue.put(None)
                return None
            if newer.sequence > msg.sequence:
                self.preempted += 1
                return newer
            # a re-send of this (or an older) command: keep going

    def _stop(self, why: str, refusal: tuple[int, str] | None) -> None:
        """Safe stop: zero hand twist for one control period (unless at rest), then hold; publish the state."""
        with self._lock:
            if not self._at_rest:
                for _ in range(self._slice_steps):
                    self.sim.step((0.0, 0.0, 0.0))
                self.safe_stops += 1
                self._at_rest = True
            self._safe_stop = why
            if refusal is not None:
                self._last_command, self._last_elapsed = refusal[0], None
                self._refused = refusal[1]
            else:
                self._refused = None
            self._state = self._snapshot(self.sim.state())
            data = encode(self._state)
            self._idle_since = time.monotonic()
        self._publisher.put(data)


# ------------------------------------------------------------- controller side
class RobotBridgeClient:
    """Controller side of the bridge (works against :class:`SimRobotServer` or a real robot).

    Parameters
    ----------
    name : str
        Robot name.
    endpoint : str or sequence of str
        Zenoh endpoint(s) of the robot (or a router).
    timeout : float
        Seconds to wait for the robot (and for each command's state).
    mode : {"client", "peer"}
        ``client`` fails at once when the endpoint is unreachable.
    zenoh_config_file : str, optional
        Zenoh JSON5 file under the session (TLS, user/password; ``docs/security.md``).

    Raises
    ------
    BridgeError
        When the endpoint cannot be reached.
    """

    def __init__(
        self,
        name: str = "sim",
        endpoint: str | Sequence[str] = "tcp/127.0.0.1:7450",
        *,
        timeout: float = DEFAULT_TIMEOUT_S,
        mode: str = "client",
        zenoh_config_file: str | None = None,
    ) -> None:
        self.name = name
        self.keys = robot_keys(name)
        self.endpoints = (endpoint,) if isinstance(endpoint, str) else tuple(endpoint)
        if not (timeout > 0 and math.isfinite(timeout)):
            raise ValueError(f"timeout: must be a positive number of seconds, got {timeout}")
        self.timeout = float(timeout)
        try:
            self._session = zenoh.open(
                zenoh_config(mode, (), self.endpoints, False, config_file=zenoh_config_file)
            )
        except zenoh.ZError as exc:
            raise BridgeError(
                f"robot {name}: cannot reach {', '.join(self.endpoints)}: "
                f"{str(exc).split(' at ')[0]}"
            ) from None
        self._states: queue.Queue[RobotState] = queue.Queue()
        self._subscriber = self._session.declare_subscriber(self.keys["state"], self._on_state)
        self._publisher = self._session.declare_publisher(
            self.keys["command"], encoding=JSON_ENCODING
        )
        self._sequence = 0
        self.last_state: RobotState | None = None

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), RobotState)
        except MessageError as exc:
            LOGGER.warning("robot %s: invalid state ignored: %s", self.name, exc)
            return
        assert isinstance(msg, RobotState)
        self._states.put(msg)

    def _get(self, key: str, payload: bytes | None, timeout: float) -> RobotState:
        deadline = time.monotonic() + timeout
        attempt = 0
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise BridgeError(
                    f"robot {self.name}: no answer on {key} at {', '.join(self.endpoints)} "
                    f"(waited {timeout:g} s)"
                )
            for reply in self._session.get(key, payload=payload, timeout=remaining):
                if reply.ok is None:
                    text = (
                        reply.err.payload.to_bytes().decode("utf-8", "replace")
                        if reply.err
                        else "error"
                    )
                    raise BridgeError(f"robot {self.name}: {key}: {text}")
                try:
                    msg = decode(reply.ok.payload.to_bytes(), RobotState)
                except MessageError as exc:
                    raise BridgeError(f"robot {self.name}: {key}: invalid state: {exc}") from None
                assert isinstance(msg, RobotState)
                self.last_state = msg
                return msg
            time.sleep(
                min(_RETRY_SLEEP_S[min(attempt, len(_RETRY_SLEEP_S) - 1)], max(0.0, remaining))
            )
            attempt += 1

    def wait_for_robot(self, timeout: float | None = None) -> RobotState:
        """Block until the robot answers a state query; returns its latest state."""
        return self._get(self.keys["state"], None, self.timeout if timeout is None else timeout)

    def state(self) -> RobotState:
        """The robot's latest state (a query)."""
        return self.wait_for_robot()

    def reset(self, seed: int | None = None) -> RobotState:
        """Reset a simulated robot (the optional ``reset`` query); returns the new state."""
        payload = json.dumps({"seed": seed}).encode() if seed is not None else None
        state = self._get(self.keys["reset"], payload, self.timeout)
        while not self._states.empty():  # states of the old world are stale now
            self._states.get_nowait()
        return state

    def execute(
        self,
        command: Hfvc,
        *,
        characteristic_length: float,
        duration_s: float = DEFAULT_CONTROL_PERIOD,
        mode: str | None = None,
    ) -> RobotState:
        """Send one command and return the state that completes it.

        Raises
        ------
        CommandRefusedError
            The robot refused the command (a limit; it holds a safe stop instead).
        BridgeError
            No completing state within ``timeout`` seconds.
        """
        self._sequence = (
            max(self._sequence, (self.last_state.command_sequence or 0) if self.last_state else 0)
            + 1
        )
        msg = HfvcCommand.from_control(
            command,
            sequence=self._sequence,
            stamp_ns=time.time_ns(),
            characteristic_length=characteristic_length,
            duration_s=duration_s,
            mode=mode,
        )
        data = encode(msg)
        deadline = time.monotonic() + self.timeout
        self._publisher.put(data)
        next_send = time.monotonic() + RESEND_INTERVAL_S
        while True:
            now = time.monotonic()
            if now >= deadline:
                raise BridgeError(
                    f"robot {self.name}: no state for command {msg.sequence} within "
                    f"{self.timeout:g} s at {', '.join(self.endpoints)}"
                )
            try:
                state = self._states.get(timeout=min(deadline, next_send) - now)
            except queue.Empty:
                if time.monotonic() >= next_send:
                    self._publisher.put(data)
                    next_send = time.monotonic() + RESEND_INTERVAL_S
                continue
            self.last_state = state
            if state.command_sequence == msg.sequence and state.refused is not None:
                raise CommandRefusedError(
                    f"robot {self.name}: command {msg.sequence} refused: {state.refused}", state
                )
            if (
                state.command_sequence == msg.sequence
                and state.command_elapsed_s is not None
                and state.command_elapsed_s >= duration_s - _ELAPSED_TOLERANCE_S
            ):
                return state

    def publish_raw(self, payload: bytes) -> None:
        """Publish raw bytes on the command key (tests of the robot's validation)."""
        self._publisher.put(payload)

    def close(self) -> None:
        """Close the session (idempotent)."""
        if self._session is not None:
            self._session.close()
            self._session = None  # type: ignore[assignment]  # closed: no session any more

    def __enter__(self) -> RobotBridgeClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ------------------------------------------------------- a bridge controller
@dataclass(frozen=True)
class BridgeRecord:
    """One period of :func:`run_planner_controller`."""

    planned_mode: str | None
    realized_mode: str | None
    psi: float | None
    state: RobotState


def run_planner_controller(
    client: RobotBridgeClient,
    scene: Scene,
    planner: Planner,
    steps: int,
    *,
    period: float = DEFAULT_CONTROL_PERIOD,
    finger_radius: float = 0.005,
    contact_gap: float = DEFAULT_CONTACT_GAP,
) -> list[BridgeRecord]:
    """Plan and act through the bridge only (the robot may be real or simulated).

    Each period: read the last state, estimate the object pose (the state's
    ``object_pose`` when the robot reports one, else :func:`object_pose_from_hand`),
    plan on the scene of the moment, send the best HFVC (or a zero twist when
    there is none) and wait for the state that completes it.
    """
    state = client.last_state or client.wait_for_robot()
    records: list[BridgeRecord] = []
    n_env = len(scene.environment)
    for k in range(steps):
        hand_pose = np.array(state.hand_pose)
        obj = (
            np.array(state.object_pose)
            if state.object_pose is not None
            else object_pose_from_hand(scene, hand_pose)
        )
        now = current_scene(
            scene, obj, hand_pose, finger_radius=finger_radius, contact_gap=contact_gap
        )
        reply = ask(
            planner, PlanRequest(request_id=f"bridge-{k + 1}", scene=scene_to_dict(now.scene))
        )
        best = Candidate.from_dict(reply.best) if reply.best is not None else None
        if best is not None and best.hfvc is not None:
            planned = expand_mode(best.mode, now.environment_indices, n_env)
            command = best.hfvc
            psi = best.psi
        else:
            planned, psi = None, None
            command = Hfvc.velocity(np.zeros(3), scene.characteristic_length)
        state = client.execute(
            command,
            characteristic_length=scene.characteristic_length,
            duration_s=period,
            mode=planned,
        )
        records.append(BridgeRecord(planned, state.mode, psi, state))
    return records
