"""The planner in the loop: every control period, plan on the scene of the moment and act.

Each period :class:`PlannerInTheLoop`

1. builds the scene of the moment (:func:`sgenv.geometry.current_scene`: the
   touching features of box, table and hand by stable name, hand contacts in the
   CURRENT hand frame) at the object pose of ``pose_source`` -- the simulator's, or
   estimated from the hand's motion and the planned modes
   (:class:`sgenv.geometry.HandPoseEstimator`) -- and a
   :class:`~planner_service.service.messages.PlanRequest` of it (with a fixed
   ``mode=`` its ``options.mode``: WrenchStamping of that mode by contact name),
2. asks a planner -- any :class:`~planner_service.core.local.Planner`: in process
   (:class:`~planner_service.core.local.LocalPlanner`) or over Zenoh
   (:class:`~planner_service.service.client.PlannerClient`), through :func:`ask`,
3. checks the reply's best HFVC against the robot limits (:class:`sgenv.limits.RobotLimits`:
   the hand twist its velocity targets command and the wrench its force targets
   command, per axis of H, and the period as the command's duration),
4. steps the environment with it (no solution: the hand holds still, a pure
   zero-velocity command, and the period counts as a disagreement), announcing the
   planned mode (mapped onto all scene contacts) and Ψ.

Safe stops: a plan beyond a limit is not executed -- the period runs the safe stop
(:func:`sgenv.limits.safe_stop_command`, zero hand twist) and the episode ends,
truncated, with reason ``limit_exceeded: ...``. A remote planner must answer within
one control period (the per-request deadline, ``planner_deadline_s``); a period
without a usable answer runs the safe stop, and after ``max_missed_periods``
consecutive such periods the episode ends, truncated, with reason ``planner_lost: ...``.

:func:`open_planner` turns the ``--planner`` option into a planner; without one
it starts an embedded planner server on a loopback Zenoh session (random free
port, multicast scouting off) and queries it through ``PlannerClient`` on that
same session (Zenoh routes the queries inside the process, no network link), and
the server plans each of the loop's queries in the loop's own thread (its
``compute_own_queries``: no hand-off to a worker thread; a plan that outlasts the
deadline still makes a missed period, once it is done).
:func:`run_episode` runs a whole episode and returns an :class:`EpisodeResult`
with the per-mode agreement table.
"""

from __future__ import annotations

import contextlib
import math
import socket
import time
import uuid
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

import planner_service
from planner_service.core.errors import PlannerError
from planner_service.core.hfvc import Hfvc
from planner_service.core.local import LocalPlanner, Planner
from planner_service.core.scene import scene_from_dict, scene_to_dict
from planner_service.core.wrench_stamping import (
    CANDIDATE_CHOICES,
    Candidate,
    CandidateChoice,
    Status,
)
from planner_service.service.client import (
    PlannerClient,
    PlannerServiceError,
    PlannerUnavailableError,
    RemoteInfeasibleError,
)
from planner_service.service.messages import PlanReply, PlanRequest
from sgenv.env import SharedGraspEnv, action_from_hfvc
from sgenv.geometry import (
    ContactModel,
    CurrentScene,
    HandPoseEstimator,
    modes_agree,
    parse_mode_argument,
    pose_error,
)
from sgenv.limits import RobotLimits, safe_stop_command
from sgenv.sim import SimState

if TYPE_CHECKING:
    import zenoh

__all__ = [
    "EMBEDDED",
    "LIMIT_EXCEEDED",
    "LOCAL",
    "MAX_MISSED_PERIODS",
    "MODE_INFEASIBLE",
    "PLANNER_LOST",
    "POSE_SOURCES",
    "EpisodeResult",
    "PlannerInTheLoop",
    "StepRecord",
    "agreement_table",
    "ask",
    "free_loopback_endpoint",
    "open_planner",
    "planner_description",
    "run_episode",
]

LOCAL = "local"  # --planner local: in-process LocalPlanner
EMBEDDED = "embedded"  # no --planner: embedded server on loopback, queried over Zenoh
LOOPBACK = "127.0.0.1"
# Seconds the client waits for a planner answer. The first plan of a process loads
# the compiled kernels (~1 s); 10 s leaves room on a loaded 2-core machine.
PLANNER_TIMEOUT_S = 10.0
# Free-port race: attempts to start the embedded server on a fresh random port.
EMBEDDED_START_ATTEMPTS = 3
NS_PER_MS = 1e6
# Consecutive control periods without a usable planner answer (each a safe stop) after
# which the episode ends as planner_lost: 3 periods = 60 ms at 50 Hz, the tasks' own
# drop_periods; a single late answer on a loaded machine costs one stopped period only.
MAX_MISSED_PERIODS = 3
PLANNER_LOST = "planner_lost"  # reason prefix: the planner stopped answering
LIMIT_EXCEEDED = "limit_exceeded"  # reason prefix: a plan beyond the robot limits was refused
MODE_INFEASIBLE = (
    "mode_infeasible"  # reason prefix: the fixed mode (mode=) has no solution at a step
)
POSE_SOURCES = ("truth", "hand")  # where the planner's object pose comes from (pose_source=)


def planner_description(planner: Planner) -> str:
    """How a planner is named in output and logs: ``local`` or its Zenoh endpoints."""
    if isinstance(planner, PlannerClient):
        return ", ".join(planner.endpoints)
    if isinstance(planner, LocalPlanner):
        return LOCAL
    return type(planner).__name__


def ask(
    planner: Planner, request: PlanRequest, timeout: float | None = None, *, plain: bool = False
) -> PlanReply:
    """One :class:`PlanRequest` in, one :class:`PlanReply` out, from any :class:`Planner`.

    The loop logs the request and the reply of every period, so it speaks messages:
    a :class:`PlannerClient` sends the request as it is (and returns the server's
    validated reply, within ``timeout`` s); any other planner (``LocalPlanner``) plans
    on the request's scene, goal and options as the server does, and its reply is
    built here (its ``candidates`` when first read; ``timeout`` is ignored: in process
    the lockstep simulation waits). ``plain``: the request holds JSON types only (as
    :meth:`PlannerInTheLoop.plan_moment`'s, made by ``scene_to_dict``), which makes
    encoding it cheaper (the same bytes; ``PlannerClient.request``).
    """
    if isinstance(planner, PlannerClient):
        reply = planner.request("plan", request, PlanReply, timeout=timeout, plain=plain)
        assert isinstance(reply, PlanReply)
        return reply
    scene = scene_from_dict(request.scene, source="request.scene")
    t0 = time.perf_counter_ns()
    selection = planner.plan(
        scene,
        goal=request.goal,
        mode=request.option("mode"),
        characteristic_length=request.option("characteristic_length"),
        force_magnitude=request.option("force_magnitude"),
    )
    compute_ms = (time.perf_counter_ns() - t0) / NS_PER_MS
    # selection.to_dict()'s document, its candidates made when first read (the loop reads
    # only best unless the reply is logged or inspected; the selection keeps what they
    # are made of, so they are the same whenever made).
    best = selection.best
    listed = (
        (lambda: selection.candidates)
        if request.option("candidates") in (None, "all")
        else (lambda: selection.solutions)
    )
    return PlanReply.lazy(
        request_id=request.request_id,
        scene=selection.scene,
        best=None if best is None else best.to_dict(),
        candidates=lambda: [c.to_dict() for c in listed()],
        compute_ms=compute_ms,
        planner_version=planner_service.__version__,
    )


def free_loopback_endpoint() -> str:
    """``tcp/127.0.0.1:<port>`` on a port that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return f"tcp/{LOOPBACK}:{s.getsockname()[1]}"


@contextlib.contextmanager
def open_planner(
    spec: str | None, *, timeout: float = PLANNER_TIMEOUT_S, zenoh_config_file: str | None = None
) -> Iterator[Planner]:
    """The planner named by ``spec`` (the CLI's ``--planner``), closed on exit.

    Parameters
    ----------
    spec : str or None
        ``None``: start an embedded planner server on a loopback Zenoh session
        (random free port, scouting off) and query it with ``PlannerClient`` on
        the server's own session;
        ``"local"``: in process; otherwise a Zenoh endpoint such as
        ``tcp/127.0.0.1:7447`` (several separated by commas).
    timeout : float
        Seconds to wait for a remote answer (and for the planner to appear).
    zenoh_config_file : str, optional
        Zenoh JSON5 file of the remote planner's session (TLS, user/password;
        ``docs/security.md``); with ``spec`` None its connect endpoints are used.

    Raises
    ------
    PlannerUnavailableError
        The endpoint cannot be reached or no planner answers there (fails fast,
        naming the endpoint).
    ValueError
        A malformed endpoint.
    """
    if zenoh_config_file is not None and spec == LOCAL:
        raise ValueError(
            "--zenoh-config: only for a remote planner (--planner ENDPOINT or the file's endpoints)"
        )
    if spec == LOCAL:
        with LocalPlanner() as local:
            local.warm_up()  # load the compiled kernels before the first period
            yield local
        return
    if spec is None and zenoh_config_file is None:
        with _embedded_server() as (endpoint, session):
            # On the server's own session: each period's query is routed by Zenoh
            # inside this process, without the loopback TCP link (~0.25 ms per round
            # trip on a loaded 2-core machine; benchmarks/bench_env.py). The server
            # still listens on ``endpoint`` for other clients.
            with PlannerClient(endpoint, timeout=timeout, session=session) as client:
                client.wait_for_planner(timeout)
                yield client
        return
    endpoints = None if spec is None else [e.strip() for e in spec.split(",") if e.strip()]
    if endpoints is not None and (not endpoints or any("/" not in e for e in endpoints)):
        raise ValueError(
            f"--planner: {spec!r} is not 'local' or a Zenoh endpoint such as tcp/127.0.0.1:7447"
        )
    client = PlannerClient(
        endpoints,
        timeout=timeout,
        mode=None if zenoh_config_file else "client",
        zenoh_config_file=zenoh_config_file,
    )
    with client:
        try:
            client.wait_for_planner(min(timeout, 2.0))
        except PlannerServiceError as exc:
            raise PlannerUnavailableError(
                f"--planner {spec or ', '.join(client.endpoints)}: no planner answers: {exc}"
            ) from None
        yield client


@contextlib.contextmanager
def _embedded_server() -> Iterator[tuple[str, zenoh.Session]]:
    """Run a :class:`PlannerServer` on a free loopback port; yields its endpoint and session."""
    from planner_service.service.server import PlannerServer, ServiceConfig, ServiceError

    last: Exception | None = None
    for _ in range(EMBEDDED_START_ATTEMPTS):
        endpoint = free_loopback_endpoint()
        server = PlannerServer(
            ServiceConfig(
                listen=(endpoint,),
                mode="peer",
                multicast_scouting=False,
                workers=1,
                warm_up=True,
                # Lockstep with the simulation: the loop's own queries are planned in
                # its thread (no worker hand-off); a late answer is still a missed period.
                compute_own_queries=True,
            )
        )
        try:
            server.start()
        except ServiceError as exc:  # the port was taken in between: try another
            last = exc
            continue
        try:
            yield endpoint, server.session
        finally:
            server.close()
        return
    raise PlannerUnavailableError(f"embedded planner: could not start on loopback: {last}")


# ---------------------------------------------------------------------- records
@dataclass(frozen=True)
class StepRecord:
    """One control period of a planner-in-the-loop episode."""

    step: int
    time: float
    planned_mode: str | None
    realized_mode: str
    psi: float | None
    phi_g: float | None
    phi_c: float | None
    hand_wrench: np.ndarray
    progress: float
    reward: float
    plan_ms: float
    safe_stop: str | None = None  # why this period ran the safe stop instead of a plan
    stage: str | None = None  # the task stage the period belonged to (sgenv.tasks)
    contacts: tuple[
        str, ...
    ] = ()  # names of the planned scene of the moment, mode-string order (sgenv.geometry)
    planned_by_name: dict[str, str] | None = None  # the plan's mode by contact name
    realized_by_name: dict[str, str] | None = (
        None  # the realized mode of the contacts of the moment, by name
    )
    pose_error_m: float = (
        0.0  # error of the object pose the planner used (pose_source), position (m)
    )
    pose_error_rad: float = 0.0  # ... and angle (rad)

    @property
    def agrees(self) -> bool:
        """The realized mode equals the planned one (False without a plan).

        By contact name when both are known (:func:`sgenv.geometry.modes_agree`),
        else the mode strings over the initial scene's contacts.
        """
        if self.planned_mode is None:
            return False
        if self.planned_by_name is not None and self.realized_by_name is not None:
            return modes_agree(self.planned_by_name, self.realized_by_name)
        return self.planned_mode == self.realized_mode


def agreement_table(records: list[StepRecord], skip_first: int = 1) -> list[dict[str, Any]]:
    """Per planned mode: periods, periods realized as planned, fraction (after ``skip_first``).

    Rows are sorted by period count; a row with ``planned`` None collects periods without a plan.
    Each row also lists the realized modes seen with their counts.
    """
    rows: dict[str | None, dict[str, Any]] = {}
    for r in records[skip_first:]:
        row = rows.setdefault(
            r.planned_mode, {"planned": r.planned_mode, "periods": 0, "agree": 0, "realized": {}}
        )
        row["periods"] += 1
        row["agree"] += int(r.agrees)
        row["realized"][r.realized_mode] = row["realized"].get(r.realized_mode, 0) + 1
    out = sorted(rows.values(), key=lambda row: -row["periods"])
    for row in out:
        row["fraction"] = row["agree"] / row["periods"]
    return out


@dataclass
class EpisodeResult:
    """Outcome of :func:`run_episode`."""

    scene: str
    task: str
    seed: int | None
    planner: str
    records: list[StepRecord] = field(default_factory=list)
    success: bool = False
    terminated: bool = False
    truncated: bool = False
    reason: str = ""
    wall_s: float = 0.0
    stages: list[dict[str, Any]] = field(default_factory=list)  # SharedGraspEnv.stage_summaries()
    sim_total_s: float = 0.0  # simulated seconds since reset, the preload included

    def summary(self) -> dict[str, Any]:
        """The one-line JSON summary of ``sgenv run --json``.

        ``{"scene", "task", "seed", "success", "reason", "periods", "agreement", "stages":
        [{"name", "success", "periods", "agreement"}], "sim_time_s", "wall_time_s"}``;
        ``success`` is the task's criteria (:mod:`sgenv.tasks`), ``agreement`` the
        fraction of periods after the first realized as planned (None: no such period),
        ``sim_time_s`` the simulated seconds since reset (preload included).
        """
        return {
            "scene": self.scene,
            "task": self.task,
            "seed": self.seed,
            "success": bool(self.success),
            "reason": self.reason,
            "periods": self.steps,
            "agreement": self.agreement(),
            "stages": [dict(s) for s in self.stages],
            "sim_time_s": self.sim_total_s,
            "wall_time_s": self.wall_s,
        }

    @property
    def steps(self) -> int:
        """Control periods run."""
        return len(self.records)

    def agreement(self, skip_first: int = 1) -> float | None:
        """Fraction of periods after the first ``skip_first`` whose realized mode was planned."""
        rest = self.records[skip_first:]
        return None if not rest else sum(r.agrees for r in rest) / len(rest)

    def table(self, skip_first: int = 1) -> list[dict[str, Any]]:
        """:func:`agreement_table` of the records."""
        return agreement_table(self.records, skip_first)

    @property
    def sim_time(self) -> float:
        """Simulated seconds."""
        return self.records[-1].time if self.records else 0.0


# ------------------------------------------------------------------------ loop
def _state(env: SharedGraspEnv) -> SimState:
    """The env's state after a step (never None once reset)."""
    assert env.state is not None, "step before reset"
    return env.state


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


class PlannerInTheLoop(gym.Wrapper):
    """Gymnasium wrapper: ``step()`` (no action) plans on the current state and acts.

    Parameters
    ----------
    env : SharedGraspEnv or a wrapper of it
    planner : Planner
        ``LocalPlanner``, ``PlannerClient`` or any object with their ``plan`` method.
    logger : sgenv.episode_log.EpisodeLogger, optional
        Receives every request, reply, command and state.
    replan_every : int
        Ask the planner every k-th period and hold its HFVC in between (stages given
        in planning ``steps`` hold it for the step instead).
    replan_every_period : bool
        Ignore the stages' planning steps: ask every ``replan_every`` periods in every
        stage (to compare a held control with replanning, as the paper's §VI-B does).
    limits : RobotLimits, optional
        Plans beyond these are refused (default: ``configs/limits.yaml``'s values).
    planner_deadline_s : float, optional
        Per-request deadline of a remote planner (s); default: the env's control period.
    max_missed_periods : int
        Consecutive periods without a usable answer that end the episode as ``planner_lost``.
    mode : str or mapping, optional
        Execute Procedure WrenchStamping of this fixed mode (the request's ``options.mode``)
        instead of Algorithm 1. Given by contact name (``"table:box.c0=f,palm:box.c2=f"``
        or ``{name: letter}``, :mod:`sgenv.geometry` names) or as a mode string over the
        starting contacts (mapped to their names). Each period the mode of the moment is
        the letters of the contacts of the moment: a contact that lifted is dropped, a
        contact the mode does not name is ``s``. A step at which the mode has no solution
        ends the episode (truncated) with reason ``mode_infeasible: ...``, one line naming
        the mode and the step.
    pose_source : {"truth", "hand"}
        The object pose the scene of the moment is built at: the simulator's, or
        estimated from the hand's measured motion and the planned modes
        (:class:`sgenv.geometry.HandPoseEstimator`, as a robot without vision), whose
        error accumulates where the planned contacts do not pin the object (each period
        the estimate is settled so that the planned contacts touch their surfaces).
    reply_candidates : {"all", "solutions"}, optional
        Which modes the planner's replies list (the requests' ``options.candidates``):
        every mode with its status, or only those with an HFVC. Default: ``all`` when a
        logger records the replies or a mode is fixed (the loop then reads its status),
        else ``solutions`` -- the loop reads only the best, and a reply of a few
        candidates is a fraction of the encoding and decoding of one that lists all 81
        modes of the cube-palm scene.

    Notes
    -----
    ``step(action)`` with an explicit action bypasses the planner (and the limits) for that period.
    Besides, ``info`` carries ``contacts`` (names of the planned scene of the moment, mode-string
    order), ``planned_by_name`` ({name: letter} or None), ``pose_source``,
    ``object_pose_estimate`` (the pose the planner used, at the period's end), ``pose_error_m`` and
    ``pose_error_rad`` (its error against the simulator's truth; 0 with ``truth``).
    ``info`` gains ``plan_ms``, ``phi_g``, ``phi_c``, ``request``, ``reply`` and
    ``safe_stop`` (None, or why the period ran the safe stop); when the loop ends the
    episode, ``truncated`` is True and ``info["reason"]`` says why.
    """

    def __init__(
        self,
        env: gym.Env,
        planner: Planner,
        logger: Any | None = None,
        *,
        replan_every: int = 1,
        limits: RobotLimits | None = None,
        planner_deadline_s: float | None = None,
        max_missed_periods: int = MAX_MISSED_PERIODS,
        mode: str | Mapping[str, str] | None = None,
        pose_source: str = "truth",
        replan_every_period: bool = False,
        reply_candidates: CandidateChoice | None = None,
    ) -> None:
        super().__init__(env)
        if reply_candidates is not None and reply_candidates not in CANDIDATE_CHOICES:
            raise ValueError(
                f"reply_candidates: must be one of {', '.join(CANDIDATE_CHOICES)}, "
                f"got {reply_candidates!r}"
            )
        self.reply_candidates: CandidateChoice | None = reply_candidates
        if isinstance(replan_every, bool) or not isinstance(replan_every, int) or replan_every < 1:
            raise ValueError(f"replan_every: must be an integer >= 1, got {replan_every!r}")
        if (
            isinstance(max_missed_periods, bool)
            or not isinstance(max_missed_periods, int)
            or max_missed_periods < 1
        ):
            raise ValueError(
                f"max_missed_periods: must be an integer >= 1, got {max_missed_periods!r}"
            )
        if planner_deadline_s is not None and not (
            math.isfinite(planner_deadline_s) and planner_deadline_s > 0
        ):
            raise ValueError(
                f"planner_deadline_s: must be a positive number of seconds, got {planner_deadline_s!r}"
            )
        self.limits = limits or RobotLimits()
        self.max_missed_periods = max_missed_periods
        self._missed = 0
        self.planner = planner
        self.logger = logger
        self.replan_every = replan_every
        self.replan_every_period = bool(replan_every_period)
        self._episode = uuid.uuid4().hex[:12]
        self._count = 0
        self._held: tuple[dict[str, Any], dict[str, Any]] | None = (
            None  # (action, plan) being reused
        )
        self._age = 0
        self._period = 0  # control periods since reset
        self._announced: dict[str, Any] | None = None  # the plan announced for the running period
        base = env.unwrapped
        if not isinstance(base, SharedGraspEnv):
            raise TypeError("PlannerInTheLoop wraps a SharedGraspEnv")
        self.base: SharedGraspEnv = base
        self.planner_deadline_s = (
            float(planner_deadline_s) if planner_deadline_s is not None else base.control_period
        )
        if pose_source not in POSE_SOURCES:
            raise ValueError(
                f"pose_source: must be one of {', '.join(POSE_SOURCES)}, got {pose_source!r}"
            )
        self.pose_source = pose_source
        model = ContactModel.of(base.initial_scene, base.sim.config.finger_radius)
        self.fixed_mode: dict[str, str] | None = None
        self.mode_text: str | None = None
        if mode is not None:
            text = (
                mode
                if isinstance(mode, str)
                else ",".join(f"{k}={v}" for k, v in dict(mode).items())
            )
            self.fixed_mode = parse_mode_argument(text, model, field="mode")
            self.mode_text = ",".join(f"{k}={v}" for k, v in self.fixed_mode.items())
        self.estimator = (
            HandPoseEstimator(
                base.initial_scene,
                finger_radius=base.sim.config.finger_radius,
                contact_gap=base.contact_gap,
                palm_width=base.sim.config.palm_width,
            )
            if pose_source == "hand"
            else None
        )

    def _hold_periods(self) -> int:
        """Periods the held HFVC may still be reused: the stage's planning period for stages
        given in ``steps`` (0 right after a stage change), else ``replan_every``; with
        ``replan_every_period`` every stage is replanned every ``replan_every`` periods."""
        hold = self.base.hold_periods(self.replan_every)
        return min(hold, self.replan_every) if self.replan_every_period else hold

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the environment (and start a new request-id series)."""
        self._episode = uuid.uuid4().hex[:12]
        self._count = 0
        self._held, self._age, self._missed = None, 0, 0
        self._period = 0
        self._announced = None
        out = self.env.reset(seed=seed, options=options)
        if self.estimator is not None:
            self.estimator.reset()
        return out

    def object_pose(self) -> np.ndarray:
        """The object pose the planner uses now (``pose_source``): the simulator's or the estimate."""
        if self.estimator is not None:
            return self.estimator.pose.copy()
        return _state(self.base).object_pose.copy()

    def scene_of_moment(self) -> CurrentScene:
        """The scene of the moment at :meth:`object_pose` (contacts by name, stage goal)."""
        return self.base.current_scene(None if self.estimator is None else self.estimator.pose)

    def plan_moment(
        self, current: CurrentScene | None = None
    ) -> tuple[PlanRequest, PlanReply, float, CurrentScene]:
        """Ask the planner about the scene of the moment; returns request, reply, ms and that scene.

        With a fixed ``mode`` the request's ``options.mode`` is the mode of the moment.
        """
        current = current or self.scene_of_moment()
        self._count += 1
        options = None if self.fixed_mode is None else {"mode": current.mode_of(self.fixed_mode)}
        if self._candidates() == "solutions":
            options = {**(options or {}), "candidates": "solutions"}
        request = PlanRequest(
            request_id=f"{self._episode}-{self._count}",
            scene=scene_to_dict(current.scene),
            options=options,
        )
        t0 = time.perf_counter_ns()
        # scene_to_dict gives lists, str keys and floats (options: strings): JSON types
        reply = ask(self.planner, request, timeout=self.planner_deadline_s, plain=True)
        ms = (time.perf_counter_ns() - t0) / NS_PER_MS
        return request, reply, ms, current

    def _candidates(self) -> CandidateChoice:
        """The requests' ``options.candidates`` (see ``reply_candidates``)."""
        if self.reply_candidates is not None:
            return self.reply_candidates
        return "all" if self.logger is not None or self.fixed_mode is not None else "solutions"

    def plan(self) -> tuple[PlanRequest, PlanReply, float, tuple[int, ...]]:
        """Ask the planner about the scene of the moment; returns request, reply, ms, env indices.

        The legacy form of :meth:`plan_moment` (which returns the scene of the moment, whose
        :meth:`~sgenv.geometry.CurrentScene.initial_mode` and ``by_name`` map modes by name).
        """
        request, reply, ms, current = self.plan_moment()
        return request, reply, ms, current.environment_indices

    def _announce(self, **plan: Any) -> None:
        """Announce the plan of the coming period to the env (``set_plan``) and remember it."""
        self._announced = plan
        self.base.set_plan(**plan)

    @staticmethod
    def _plannable(current: CurrentScene) -> bool:
        return bool(current.scene.environment) and bool(current.scene.hand_contacts)

    def _infeasible(self, current: CurrentScene, problem: str) -> str:
        """The one-line reason of a fixed mode without a solution at this step."""
        now = current.mode_of(self.fixed_mode or {})
        return " ".join(
            (
                f"{MODE_INFEASIBLE}: mode {self.mode_text} has no solution at step {self._period} "
                f"(mode of the moment {now!r} on {', '.join(current.names)}): {problem}"
            ).split()
        )

    def step(self, action: Any = None):
        """One control period: plan (unless ``action`` is given), announce the plan, act.

        With ``replan_every`` k > 1 the planner is asked every k-th period and its
        HFVC (and planned mode) is held in between (those periods have no request).
        A new task stage always replans (its goal differs), and a stage given in
        planning ``steps`` holds each plan for its ``step_duration``
        (:meth:`SharedGraspEnv.hold_periods`).
        A period without a usable planner answer, or whose plan is beyond the limits,
        runs the safe stop instead (see the module docstring).
        """
        request = reply = None
        plan_ms = 0.0
        if action is not None:
            self._announced = None  # an explicit action: no plan of the loop's
        safe_stop: str | None = None  # why this period runs the safe stop
        end: str | None = None  # why the loop ends the episode after this period
        L = self.base.initial_scene.characteristic_length
        no_plan = {"planned_mode": None, "psi": None, "phi_g": None, "phi_c": None}
        if action is None and self._held is not None and self._age < self._hold_periods():
            action, plan = self._held
            self._announce(**plan)
        elif action is None and not self._plannable(current := self.scene_of_moment()):
            # nothing to plan on (no hand or no environment contact of the moment): hold still
            safe_stop = f"nothing to plan: no {'hand' if not current.scene.hand_contacts else 'environment'} contact"
            action = action_from_hfvc(Hfvc.velocity(np.zeros(3), L))
            self._announce(**no_plan, contacts=list(current.names), planned_by_name=None)
            self._held = None
        elif action is None:
            try:
                request, reply, plan_ms, current = self.plan_moment(current)
            except (
                RemoteInfeasibleError,
                PlannerError,
            ) as exc:  # only a fixed mode can be infeasible
                if self.fixed_mode is None:
                    raise
                reply = None
                end = self._infeasible(current, str(exc))
                safe_stop = end
                action = action_from_hfvc(safe_stop_command(L))
                self._announce(**no_plan, contacts=list(current.names), planned_by_name=None)
                self._held = None
            except (
                PlannerServiceError
            ) as exc:  # late, gone, or an error reply: stop for this period
                self._missed += 1
                safe_stop = (
                    f"no planner answer (period {self._missed} of {self.max_missed_periods}): {exc}"
                )
                if self._missed >= self.max_missed_periods:
                    end = (
                        f"{PLANNER_LOST}: no usable planner answer within {self.planner_deadline_s:g} s "
                        f"for {self._missed} consecutive periods (last: {' '.join(str(exc).split())})"
                    )
                action = action_from_hfvc(safe_stop_command(L))
                self._announce(**no_plan)
                self._held = None  # ask again next period
            else:
                self._missed = 0
                best = Candidate.from_dict(reply.best) if reply.best is not None else None
                moment = {"contacts": list(current.names), "planned_by_name": None}
                if best is not None and best.hfvc is not None:
                    command = best.hfvc
                    plan = {
                        "planned_mode": current.initial_mode(best.mode),
                        "psi": _finite(best.psi),
                        "phi_g": _finite(best.phi_g),
                        "phi_c": _finite(best.phi_c),
                        "contacts": list(current.names),
                        "planned_by_name": current.by_name(best.mode),
                    }
                    refusal = self.limits.check(command, L, self.base.control_period)
                    if refusal is not None:  # never executed: stop and end the episode
                        safe_stop = end = (
                            f"{LIMIT_EXCEEDED}: plan {request.request_id} ({best.mode}): {refusal}"
                        )
                        command, plan = safe_stop_command(L), {**no_plan, **moment}
                elif (
                    self.fixed_mode is not None
                ):  # the fixed mode has no solution here: stop and end
                    why = "no candidate"
                    if reply.candidates:
                        c = Candidate.from_dict(reply.candidates[0])
                        why = (
                            f"{c.status}: {c.status.text}"
                            if c.status != Status.SOLUTION
                            else f"Psi = {c.psi:.4g} rad <= 0 (no margin)"
                        )
                    safe_stop = end = self._infeasible(current, why)
                    command, plan = safe_stop_command(L), {**no_plan, **moment}
                else:  # no solution: hold the hand still
                    command = Hfvc.velocity(np.zeros(3), L)
                    plan = {**no_plan, **moment}
                action = action_from_hfvc(command)
                self._announce(**plan)
                self._held, self._age = (action, plan), 0
        self._age += 1
        self._period += 1
        # the hand's pose before the period, for the pose estimate (pose_source "hand")
        hand_start = None if self.estimator is None else _state(self.base).hand_pose.copy()
        plan_now = self._announced
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        state = _state(self.base)
        if self.estimator is not None:
            by_name = plan_now.get("planned_by_name") if plan_now else None
            assert hand_start is not None
            self.estimator.update(by_name, hand_start, state.hand_pose)
        estimate = self.object_pose()
        err_m, err_rad = pose_error(estimate, state.object_pose)
        info.update(
            {
                "pose_source": self.pose_source,
                "object_pose_estimate": estimate.tolist(),  # Python floats, as float(v)
                "pose_error_m": err_m,
                "pose_error_rad": err_rad,
            }
        )
        info.setdefault("contacts", [])
        info.setdefault("planned_by_name", None)
        info.update(
            {"plan_ms": plan_ms, "request": request, "reply": reply, "safe_stop": safe_stop}
        )
        if end is not None and not (terminated or truncated):
            truncated = True
            info["reason"] = end
        info.setdefault("phi_g", None)
        info.setdefault("phi_c", None)
        if self.logger is not None:
            self.logger.log_period(
                self.base, request, reply, action, info, reward, terminated, truncated
            )
        return obs, reward, terminated, truncated, info


def run_episode(
    env: gym.Env,
    planner: Planner,
    *,
    steps: int | None = None,
    seed: int | None = None,
    logger: Any | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
    replan_every: int = 1,
    limits: RobotLimits | None = None,
    planner_deadline_s: float | None = None,
    max_missed_periods: int = MAX_MISSED_PERIODS,
    description: str | None = None,
    mode: str | Mapping[str, str] | None = None,
    pose_source: str = "truth",
    replan_every_period: bool = False,
) -> EpisodeResult:
    """Run one planner-in-the-loop episode.

    Parameters
    ----------
    env : SharedGraspEnv (or a Gymnasium wrapper of one)
    planner : Planner
        ``LocalPlanner`` (in process) or ``PlannerClient`` (over Zenoh).
    description : str, optional
        How the planner is named in the result and the log (default
        :func:`planner_description`).
    steps : int, optional
        Stop after this many control periods (else at termination/truncation).
    seed : int, optional
        Reset seed.
    logger : EpisodeLogger, optional
    on_step : callable, optional
        Called with each :class:`StepRecord` (e.g. to print the table live).
    replan_every : int
        Ask the planner every k-th period (default 1: every period).
    replan_every_period : bool
        See :class:`PlannerInTheLoop`.
    limits, planner_deadline_s, max_missed_periods
        See :class:`PlannerInTheLoop`: a plan beyond ``limits`` ends the episode with
        reason ``limit_exceeded: ...``; ``max_missed_periods`` periods in a row without
        an answer within ``planner_deadline_s`` (default: one control period) end it
        with reason ``planner_lost: ...`` (both truncated, each after a safe stop).
    mode, pose_source
        See :class:`PlannerInTheLoop`: execute WrenchStamping of this fixed mode (by contact
        name) instead of Algorithm 1, ending the episode with reason ``mode_infeasible: ...``
        at a step where it has no solution; plan at the simulator's or the hand-estimated
        object pose.
    """
    loop = PlannerInTheLoop(
        env,
        planner,
        logger,
        replan_every=replan_every,
        limits=limits,
        planner_deadline_s=planner_deadline_s,
        max_missed_periods=max_missed_periods,
        mode=mode,
        pose_source=pose_source,
        replan_every_period=replan_every_period,
    )
    base = loop.base
    description = description or planner_description(planner)
    result = EpisodeResult(base.initial_scene.name, base.task.name, seed, description)
    t0 = time.perf_counter()
    loop.reset(seed=seed)
    if logger is not None:
        logger.start(base, seed=seed, planner=description)
    k = 0
    while steps is None or k < steps:
        _, reward, terminated, truncated, info = loop.step()
        record = StepRecord(
            step=k,
            time=float(info["time"]),
            planned_mode=info["planned_mode"],
            realized_mode=info["realized_mode"],
            psi=info["psi"],
            phi_g=info["phi_g"],
            phi_c=info["phi_c"],
            hand_wrench=np.array(_state(base).hand_wrench),
            progress=float(info["progress"]),
            reward=float(reward),
            plan_ms=float(info["plan_ms"]),
            safe_stop=info.get("safe_stop"),
            stage=info.get("stage"),
            contacts=tuple(info.get("contacts") or ()),
            planned_by_name=info.get("planned_by_name"),
            realized_by_name=info.get("realized_by_name"),
            pose_error_m=float(info.get("pose_error_m", 0.0)),
            pose_error_rad=float(info.get("pose_error_rad", 0.0)),
        )
        result.records.append(record)
        if on_step is not None:
            on_step(record)
        k += 1
        if terminated or truncated:
            result.success = bool(info["success"])
            result.terminated, result.truncated = bool(terminated), bool(truncated)
            result.reason = str(info["reason"])
            break
    else:
        progress = result.records[-1].progress if result.records else 0.0
        result.reason = f"stopped after {k} steps: stage {base.stage.name}, progress {progress:.4g}"
    result.wall_s = time.perf_counter() - t0
    result.stages = base.stage_summaries()
    result.sim_total_s = _state(base).time
    if logger is not None:
        logger.end(base, result)
    return result
