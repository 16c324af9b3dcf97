"""Benchmark: simulation speed against fidelity for PyBullet physics settings (issue 12).

For each physics setting (time step, solver iterations, hand motor gain: the public
:class:`sgenv.sim.SimConfig` knobs) and each bundled task, runs planner-in-the-loop
episodes (:func:`sgenv.loop.run_episode`, the in-process ``LocalPlanner`` or the
embedded Zenoh planner of ``sgenv run``) for a few seeds and measures

* **speed** -- the real-time factor (simulated seconds per CPU second of this process,
  reset and preload included; per wall second beside it) of the episode with the
  planner, of the same episode's commands replayed without the planner (``env-only``:
  physics, controller, measurement) and of bare ``stepSimulation`` on the final world
  (``physics``). CPU time is used because the machine is shared: other processes'
  load lengthens wall time far more than it does this process's CPU time;
* **fidelity** -- the task's own success, the planned = realized agreement
  (:meth:`sgenv.loop.EpisodeResult.agreement`), the force-tracking error (RMS over the
  periods after the first of ``force_rows @ f_H - eta_af`` of the executed HFVC, f_H
  the hand's wrench from the simulator's contact forces, :func:`contact_wrench`, so the
  wrist sensor's noise does not hide it), the velocity-tracking error (same for
  ``velocity_rows @ v_H - omega_av``), the deepest contact penetration PyBullet reports
  (``SimState.max_penetration``, at the end of every period) and the physical checks of
  ``tests/test_episodes.py`` / ``tests/test_cube_flip.py`` (:func:`physical_checks`).

A setting keeps fidelity (:func:`keeps_fidelity`) when, against the 1 ms baseline of the
same run: every task succeeds on as many seeds, the agreement drops by at most
``AGREEMENT_DROP``, the force error grows by at most ``FORCE_ERROR_MARGIN``, the
penetration stays below ``PENETRATION_LIMIT`` and every physical check that passes on all
baseline seeds passes on all seeds. Settings are interleaved seed by seed so baseline and
candidates see the same machine load; speed-ups are medians of per-episode ratios against
the baseline episode of the same seed and task.

Usage::

    python benchmarks/speed_fidelity.py [--task pivot-slide ...] [--seeds 3]
        [--setting 1ms/50it --setting 4ms/20it/kp0.4 ...] [--noise 1.0]
        [--planner local|embedded] [--json FILE]

A setting is written ``<dt>ms/<iterations>it[/kp<gain>]`` (kp: ``hand_position_gain``,
the fraction of the hand's pose error corrected per step; default 0.1).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import statistics
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pybullet
from numpy.typing import ArrayLike

from planner_service.core.hfvc import Hfvc
from sgenv.env import SharedGraspEnv, parse_action
from sgenv.sim import ContactState, SimConfig, SimState
from sgenv.tasks import get_task

TASKS = ("pivot-slide", "finger-slide", "finger-pivot", "step-crawl", "cube-flip")
BASELINE = "1ms/50it"
# kp0.2 at 2 ms and kp0.4 at 4 ms keep the hand motor's 10 ms time constant of kp 0.1 at 1 ms
DEFAULT_SETTINGS = (
    BASELINE,
    "1ms/20it",
    "2ms/50it",
    "2ms/50it/kp0.2",
    "2ms/30it/kp0.2",
    "2ms/100it/kp0.2",
    "4ms/50it",
    "4ms/50it/kp0.4",
    "4ms/100it/kp0.4",
    "4ms/200it/kp0.4",
)
DEFAULT_KP = 0.1  # SimConfig.hand_position_gain's default (fraction per step)

# ---------------------------------------------------------------- fidelity criterion
# Agreement may drop by 2 percentage points (one period in 50) against the baseline.
AGREEMENT_DROP = 0.02
# Force-tracking RMS error may grow by 0.5 N: 3 % of the bundled K_F (15 N), half the
# 1 N wrist-sensor noise the robustness runs use.
FORCE_ERROR_MARGIN = 0.5
# Deepest penetration allowed (m): the tests' "corner on the table" tolerance and the
# planner's contact gap (0.5 mm); a deeper contact is seen where it is not.
PENETRATION_LIMIT = 5e-4
# Bare stepSimulation timed over this much simulated time after each episode (s).
PHYSICS_PROBE_SECONDS = 0.5

# ---------------------------------------------------------------- physical checks
# Tolerances of tests/test_episodes.py and tests/test_cube_flip.py (same numbers).
RATE_TOLERANCE_PIVOT_SLIDE = 0.03  # relative error of the cube's turn rate (0.5 rad/s)
RATE_TOLERANCE = 0.05  # relative error of the block's speed / turn rate (0.1 m/s, rad/s)
ON_TABLE = 5e-4  # m: a corner this close to the table is on it
STUCK_POSITION = 1e-3  # m: a sticking hand contact drifts less than this on the object
STUCK_ANGLE = 2e-3  # rad: ... and turns less than this against it
NO_TURN = 5e-3  # rad: a sliding block should not turn
FLIP_WINDOW = math.radians(3.0)  # the cube flip's success window: 90° ± 3°


@dataclass(frozen=True)
class Setting:
    """One combination of physics settings (the public SimConfig knobs)."""

    name: str
    time_step: float  # s
    solver_iterations: int
    hand_position_gain: float  # fraction of the hand pose error corrected per step

    def sim_config(self, noise: float, characteristic_length: float) -> SimConfig:
        """The SimConfig of this setting with wrist noise ``noise`` N (torque: noise x L)."""
        return SimConfig(
            time_step=self.time_step,
            solver_iterations=self.solver_iterations,
            hand_position_gain=self.hand_position_gain,
            sensor_noise=(noise, noise, noise * characteristic_length),
        )


_SETTING = re.compile(r"^(?P<dt>\d+(\.\d+)?)ms/(?P<it>\d+)it(/kp(?P<kp>\d+(\.\d+)?))?$")


def parse_setting(text: str) -> Setting:
    """``"4ms/20it"`` or ``"4ms/50it/kp0.4"`` -> :class:`Setting`.

    Raises
    ------
    ValueError
        ``"--setting: <text>: ..."`` for a malformed or out-of-range setting.
    """
    m = _SETTING.match(text)
    if m is None:
        raise ValueError(f"--setting: {text!r}: expected <dt>ms/<iterations>it[/kp<gain>]")
    kp = float(m["kp"]) if m["kp"] else DEFAULT_KP
    setting = Setting(text, float(m["dt"]) * 1e-3, int(m["it"]), kp)
    try:
        setting.sim_config(0.0, 1.0)  # SimConfig's declared bounds
    except ValueError as exc:
        raise ValueError(f"--setting: {text!r}: {' '.join(str(exc).split())}") from None
    return setting


# ---------------------------------------------------------------- metric functions
def contact_wrench(contacts: Iterable[ContactState], hand_pose: ArrayLike) -> np.ndarray:
    """The robot's wrench on the hand f_H = (fx, fy, tau) in H that balances the hand contacts.

    Each hand contact pushes the object with ``normal_force * n + tangential_force * t_L``
    (n into the object, ``t_L = (-n_y, n_x)``) at its position; quasi-statically the robot
    supplies the sum of these forces, expressed in H, and their torque about H's origin.
    Contacts named ``table...`` (environment) are ignored.

    Parameters
    ----------
    contacts : iterable of ContactState
        ``SimState.named_contacts`` (W quantities).
    hand_pose : (3,)
        H's pose (x, y, angle) in W.
    """
    hx, hy, ha = (float(v) for v in np.asarray(hand_pose, dtype=float))
    fx = fy = tau = 0.0
    for c in contacts:
        if c.name.startswith("table"):
            continue
        nx, ny = float(c.normal[0]), float(c.normal[1])
        gx = c.normal_force * nx - c.tangential_force * ny
        gy = c.normal_force * ny + c.tangential_force * nx
        fx, fy = fx + gx, fy + gy
        tau += (c.position[0] - hx) * gy - (c.position[1] - hy) * gx
    ch, sh = math.cos(ha), math.sin(ha)
    return np.array([ch * fx + sh * fy, -sh * fx + ch * fy, tau])


def tracking_errors(
    command: Hfvc, wrench: ArrayLike, twist: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """Errors of an HFVC's goals: ``force_rows @ f_H - eta_af`` (N, scaled) and
    ``velocity_rows @ v_H - omega_av`` (m/s, scaled), each as long as its directions."""
    f = np.asarray(wrench, dtype=float)
    v = np.asarray(twist, dtype=float)
    return command.force_rows @ f - command.eta_af, command.velocity_rows @ v - command.omega_av


def rms(values: Sequence[float]) -> float:
    """Root mean square (0 for no values)."""
    return math.sqrt(sum(x * x for x in values) / len(values)) if values else 0.0


def _rot(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def _hand_on_object(obj: np.ndarray, hand: np.ndarray) -> tuple[np.ndarray, float]:
    """H's origin in the object's frame and H's angle against the object's."""
    return _rot(obj[2]).T @ (hand[:2] - obj[:2]), float(hand[2] - obj[2])


@dataclass(frozen=True)
class Check:
    """One physical check: a deviation (SI units) and the largest one allowed."""

    name: str
    value: float
    limit: float

    @property
    def passed(self) -> bool:
        return bool(self.value <= self.limit)


def physical_checks(
    task: str,
    size: Sequence[float],
    start: tuple[np.ndarray, np.ndarray],
    end: tuple[np.ndarray, np.ndarray],
    t: float,
) -> list[Check]:
    """The physical checks of a bundled task's episode, from the true poses.

    Parameters
    ----------
    task : str
        A name of :data:`TASKS`.
    size : (2,)
        The box's width and height (m).
    start, end : (object pose, hand pose)
        At the task start (after the preload) and at the episode's end, (x, y, angle) in W.
    t : float
        Task time at the end (s since the task start).

    Returns
    -------
    list of Check
        pivot-slide: the turn rate (0.5 rad/s), the left corner on the table, its slide
        ``(v/w) ln(sec th + tan th)`` (v = 0.1 m/s), the right corner at ``2a sin th``, the
        palm stuck to the cube. finger-slide, step-crawl: the speed (0.1 m/s left), no lift,
        no turn, the finger stuck. finger-pivot: the turn rate (0.1 rad/s), the left corner
        fixed, the finger stuck. cube-flip: the turn (-90° ± 3°), corners c1 and c2 on the table.
    """
    o0, h0 = (np.asarray(p, dtype=float) for p in start)
    o1, h1 = (np.asarray(p, dtype=float) for p in end)
    w_box, h_box = float(size[0]), float(size[1])
    rel0, ang0 = _hand_on_object(o0, h0)
    rel1, ang1 = _hand_on_object(o1, h1)
    slip = [
        Check("hand slip (m)", float(np.max(np.abs(rel1 - rel0))), STUCK_POSITION),
        Check("hand turn on object (rad)", abs(ang1 - ang0), STUCK_ANGLE),
    ]
    turn = float(o1[2] - o0[2])
    if task == "pivot-slide":
        a = w_box / 2  # the cube's half side
        v, w = 0.1, 0.5
        theta = float(o1[2])
        corner = o1[:2] + _rot(theta) @ np.array([-a, -a])
        right = o1[:2] + _rot(theta) @ np.array([a, -a])
        slide = -(v / w) * math.log(1 / math.cos(theta) + math.tan(theta))
        return [
            Check("turn rate (rel)", abs(turn / t / w - 1.0), RATE_TOLERANCE_PIVOT_SLIDE),
            Check("left corner height (m)", abs(float(corner[1])), ON_TABLE),
            Check("left corner slide (rel)", abs((corner[0] + a) / slide - 1.0), RATE_TOLERANCE),
            Check("right corner height (m)", abs(right[1] - 2 * a * math.sin(theta)), ON_TABLE),
            *slip,
        ]
    if task in ("finger-slide", "step-crawl"):
        return [
            Check("speed (rel)", abs((o1[0] - o0[0]) / (-0.1 * t) - 1.0), RATE_TOLERANCE),
            Check("lift (m)", abs(float(o1[1] - o0[1])), ON_TABLE),
            Check("turn (rad)", abs(turn), NO_TURN),
            slip[0],
        ]
    if task == "finger-pivot":
        pivot = o1[:2] + _rot(o1[2]) @ np.array([-w_box / 2, -h_box / 2])
        pivot0 = o0[:2] + _rot(o0[2]) @ np.array([-w_box / 2, -h_box / 2])
        return [
            Check("turn rate (rel)", abs(turn / t / 0.1 - 1.0), RATE_TOLERANCE),
            Check("pivot corner moved (m)", float(np.max(np.abs(pivot - pivot0))), ON_TABLE),
            slip[0],
        ]
    if task == "cube-flip":
        c1 = o1[:2] + _rot(o1[2]) @ np.array([w_box / 2, -h_box / 2])
        c2 = o1[:2] + _rot(o1[2]) @ np.array([w_box / 2, h_box / 2])
        return [
            Check("turn error (rad)", abs(turn + math.pi / 2), FLIP_WINDOW),
            Check("corner c1 height (m)", abs(float(c1[1])), ON_TABLE),
            Check("corner c2 height (m)", abs(float(c2[1])), ON_TABLE),
        ]
    raise ValueError(f"task: {task!r}: no physical checks (known: {', '.join(TASKS)})")


# ---------------------------------------------------------------- episodes
@dataclass(frozen=True)
class Episode:
    """Speed and fidelity of one episode."""

    task: str
    setting: str
    seed: int
    success: bool
    reason: str
    periods: int
    agreement: float | None
    force_error: float  # N, RMS
    velocity_error: float  # m/s, RMS (scaled)
    max_penetration: float  # m
    checks: tuple[Check, ...]
    sim_s: float  # simulated seconds of the episode (preload included)
    wall_s: float  # with the planner (reset included)
    cpu_s: float
    env_wall_s: float  # the same commands without the planner
    env_cpu_s: float
    physics_sim_s: float  # bare stepSimulation on the final world
    physics_wall_s: float
    physics_cpu_s: float

    @property
    def rtf(self) -> float:
        """With the planner: simulated seconds per CPU second."""
        return self.sim_s / self.cpu_s

    @property
    def env_rtf(self) -> float:
        """Env-only: simulated seconds per CPU second."""
        return self.sim_s / self.env_cpu_s

    @property
    def physics_rtf(self) -> float:
        """Bare stepSimulation: simulated seconds per CPU second."""
        return self.physics_sim_s / self.physics_cpu_s

    @property
    def wall_rtf(self) -> tuple[float, float]:
        """(with the planner, env-only): simulated seconds per wall second."""
        return self.sim_s / self.wall_s, self.sim_s / self.env_wall_s


class _Collector:
    """Logger-shaped hook of :func:`sgenv.loop.run_episode`: keeps every period's action and
    state (both fresh objects; the metrics are computed after the episode, off the clock)."""

    def __init__(self) -> None:
        self.actions: list[Any] = []
        self.states: list[SimState] = []
        self.start_poses: tuple[np.ndarray, np.ndarray] | None = None

    def start(self, env: SharedGraspEnv, *, seed: int | None, planner: str) -> None:
        st = env.state
        assert st is not None
        self.start_poses = (st.object_pose.copy(), st.hand_pose.copy())

    def log_period(
        self, env: SharedGraspEnv, request, reply, action, info, reward, terminated, truncated
    ) -> None:
        assert env.state is not None
        self.actions.append(action)
        self.states.append(env.state)

    def end(self, env: SharedGraspEnv, result: Any) -> None:
        pass

    def errors(self, characteristic_length: float) -> tuple[float, float, float]:
        """RMS force and velocity errors over the periods after the first (the transient
        from rest, as the agreement skips it) and the deepest penetration of any period."""
        force: list[float] = []
        velocity: list[float] = []
        for action, st in list(zip(self.actions, self.states, strict=True))[1:]:
            command = parse_action(action, characteristic_length)
            ef, ev = tracking_errors(
                command, contact_wrench(st.named_contacts, st.hand_pose), st.hand_twist
            )
            force.extend(float(x) for x in ef)
            velocity.extend(float(x) for x in ev)
        penetration = max((st.max_penetration for st in self.states), default=0.0)
        return rms(force), rms(velocity), float(penetration)


def _clocks() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def run_one(task: str, setting: Setting, seed: int, noise: float, planner: Any) -> Episode:
    """One episode with the planner, its replay without it, and a bare-physics probe.

    Times are wall seconds and this process's CPU seconds (all its threads: the embedded
    Zenoh planner's too); CPU time is what the machine's other load disturbs least.
    """
    from sgenv.loop import run_episode

    spec = get_task(task)
    L = _scene_length(spec.scene)
    cfg = setting.sim_config(noise, L)
    env = SharedGraspEnv(spec.scene, task, sim_config=cfg)
    collect = _Collector()
    try:
        w0, c0 = _clocks()
        result = run_episode(env, planner, seed=seed, logger=collect)
        w1, c1 = _clocks()
        st = env.state
        assert st is not None and collect.start_poses is not None
        box = env.initial_scene.object
        assert box is not None  # every bundled task's scene has its box
        size = box.size
        checks = physical_checks(
            task,
            size,
            collect.start_poses,
            (st.object_pose.copy(), st.hand_pose.copy()),
            result.records[-1].time,
        )
    finally:
        env.close()
    force_error, velocity_error, penetration = collect.errors(L)
    replay = SharedGraspEnv(spec.scene, task, sim_config=cfg)
    try:
        e0, d0 = _clocks()
        replay.reset(seed=seed)
        for action in collect.actions:
            replay.step(action)
        e1, d1 = _clocks()
        client = replay.sim.pybullet_ids["client"]
        n = max(1, int(round(PHYSICS_PROBE_SECONDS / setting.time_step)))
        p0, q0 = _clocks()
        for _ in range(n):
            pybullet.stepSimulation(physicsClientId=client)
        p1, q1 = _clocks()
    finally:
        replay.close()
    return Episode(
        task=task,
        setting=setting.name,
        seed=seed,
        success=bool(result.success),
        reason=result.reason,
        periods=result.steps,
        agreement=result.agreement(),
        force_error=force_error,
        velocity_error=velocity_error,
        max_penetration=penetration,
        checks=tuple(checks),
        sim_s=result.sim_total_s,
        wall_s=w1 - w0,
        cpu_s=c1 - c0,
        env_wall_s=e1 - e0,
        env_cpu_s=d1 - d0,
        physics_sim_s=n * setting.time_step,
        physics_wall_s=p1 - p0,
        physics_cpu_s=q1 - q0,
    )


def _scene_length(scene: str) -> float:
    from planner_service.core.scene import load_scene

    return load_scene(scene).characteristic_length


# ---------------------------------------------------------------- summaries
@dataclass(frozen=True)
class Row:
    """One task under one setting, over the seeds (medians, means, worst cases)."""

    task: str
    setting: str
    seeds: int
    successes: int
    agreement: float  # mean over seeds
    force_error: float  # N, mean of the per-episode RMS
    velocity_error: float  # m/s, mean of the per-episode RMS
    max_penetration: float  # m, worst
    checks_failed: tuple[str, ...]  # checks failing on some seed
    worst_check: tuple[str, float]  # the check with the largest value / limit over the seeds
    rtf: float  # with the planner, median (simulated s per CPU s)
    env_rtf: float  # env-only, median (per CPU s)
    physics_rtf: float  # bare stepSimulation, median (per CPU s)
    wall_rtf: float  # with the planner, median (per wall s)
    env_wall_rtf: float  # env-only, median (per wall s)
    speedup: float  # with the planner, median of per-seed ratios against the baseline
    env_speedup: float  # env-only, the same


def summarize(episodes: Sequence[Episode], baseline: str = BASELINE) -> list[Row]:
    """Rows per (setting, task), in first-seen order; speed-ups against ``baseline``."""
    groups: dict[tuple[str, str], list[Episode]] = {}
    for e in episodes:
        groups.setdefault((e.setting, e.task), []).append(e)
    base = {(e.task, e.seed): e for e in episodes if e.setting == baseline}
    rows = []
    for (setting, task), eps in groups.items():
        ratios = [
            (e.rtf / base[(task, e.seed)].rtf, e.env_rtf / base[(task, e.seed)].env_rtf)
            for e in eps
            if (task, e.seed) in base
        ]
        failed = sorted({c.name for e in eps for c in e.checks if not c.passed})
        worst = max(
            ((c.name, c.value / c.limit) for e in eps for c in e.checks),
            key=lambda x: x[1],
            default=("-", 0.0),
        )
        rows.append(
            Row(
                task=task,
                setting=setting,
                seeds=len(eps),
                successes=sum(e.success for e in eps),
                agreement=statistics.fmean(e.agreement or 0.0 for e in eps),
                force_error=statistics.fmean(e.force_error for e in eps),
                velocity_error=statistics.fmean(e.velocity_error for e in eps),
                max_penetration=max(e.max_penetration for e in eps),
                checks_failed=tuple(failed),
                worst_check=worst,
                rtf=statistics.median(e.rtf for e in eps),
                env_rtf=statistics.median(e.env_rtf for e in eps),
                physics_rtf=statistics.median(e.physics_rtf for e in eps),
                wall_rtf=statistics.median(e.wall_rtf[0] for e in eps),
                env_wall_rtf=statistics.median(e.wall_rtf[1] for e in eps),
                speedup=statistics.median(r[0] for r in ratios) if ratios else math.nan,
                env_speedup=statistics.median(r[1] for r in ratios) if ratios else math.nan,
            )
        )
    return rows


def keeps_fidelity(row: Row, base: Row) -> list[str]:
    """Why ``row`` does not keep the fidelity of ``base`` (the same task at the baseline);
    an empty list when it does. The criterion is the module docstring's."""
    why = []
    if row.successes * base.seeds < base.successes * row.seeds:
        why.append(f"success {row.successes}/{row.seeds} < {base.successes}/{base.seeds}")
    if row.agreement < base.agreement - AGREEMENT_DROP:
        why.append(f"agreement {row.agreement:.3f} < {base.agreement:.3f} - {AGREEMENT_DROP:g}")
    if row.force_error > base.force_error + FORCE_ERROR_MARGIN:
        why.append(
            f"force error {row.force_error:.2f} N > {base.force_error:.2f} + {FORCE_ERROR_MARGIN:g} N"
        )
    if row.max_penetration > PENETRATION_LIMIT:
        why.append(
            f"penetration {row.max_penetration * 1e3:.2f} mm > {PENETRATION_LIMIT * 1e3:g} mm"
        )
    new = sorted(set(row.checks_failed) - set(base.checks_failed))
    if new:
        why.append("fails " + ", ".join(new))
    return why


def verdicts(rows: Sequence[Row], baseline: str = BASELINE) -> dict[str, dict[str, list[str]]]:
    """``{setting: {task: reasons}}`` from :func:`keeps_fidelity` against the baseline rows."""
    base = {r.task: r for r in rows if r.setting == baseline}
    out: dict[str, dict[str, list[str]]] = {}
    for r in rows:
        if r.task in base:
            out.setdefault(r.setting, {})[r.task] = keeps_fidelity(r, base[r.task])
    return out


def markdown(rows: Sequence[Row], baseline: str = BASELINE) -> str:
    """The summary table per setting and the detailed table per setting and task."""
    verdict = verdicts(rows, baseline)
    settings = list(dict.fromkeys(r.setting for r in rows))
    lines = [
        "Real-time factors: simulated s per CPU s (wall s in brackets); speed-ups: medians over "
        "tasks of the per-task medians of per-seed ratios to the baseline (CPU time).",
        "",
        "| setting | fidelity kept | pivot-slide physics x RT | pivot-slide env-only x RT "
        "| pivot-slide with planner x RT | env-only speed-up | with planner speed-up |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in settings:
        mine = [r for r in rows if r.setting == s]
        ps = next((r for r in mine if r.task == "pivot-slide"), None)
        bad = {t: why for t, why in verdict.get(s, {}).items() if why}
        failures = "; ".join(f"{t}: {', '.join(w)}" for t, w in bad.items())
        kept = "yes" if not bad else f"no: {failures}"
        speed = (
            f"{ps.physics_rtf:.1f} | {ps.env_rtf:.1f} ({ps.env_wall_rtf:.1f}) "
            f"| {ps.rtf:.1f} ({ps.wall_rtf:.1f})"
            if ps
            else "- | - | -"
        )
        lines.append(
            f"| {s} | {kept} | {speed} | {statistics.median(r.env_speedup for r in mine):.2f} "
            f"| {statistics.median(r.speedup for r in mine):.2f} |"
        )
    lines += [
        "",
        "| task | setting | success | agreement | force err (N) | vel err (mm/s) | max pen (mm) "
        "| worst check (value / limit) | physics x RT | env-only x RT | with planner x RT "
        "| env-only / base | with planner / base |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task in dict.fromkeys(r.task for r in rows):
        for r in (r for r in rows if r.task == task):
            lines.append(
                f"| {r.task} | {r.setting} | {r.successes}/{r.seeds} | {r.agreement:.3f} "
                f"| {r.force_error:.2f} | {r.velocity_error * 1e3:.2f} | {r.max_penetration * 1e3:.3f} "
                f"| {r.worst_check[0]} {r.worst_check[1]:.2f} | {r.physics_rtf:.1f} | {r.env_rtf:.1f} "
                f"| {r.rtf:.1f} | {r.env_speedup:.2f} | {r.speedup:.2f} |"
            )
    return "\n".join(lines)


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f}, {five:.2f}, {fifteen:.2f} ({os.cpu_count()} CPUs)"


def run(
    tasks: Sequence[str],
    settings: Sequence[Setting],
    seeds: Sequence[int],
    noise: float,
    planner_spec: str | None,
    progress: bool = True,
) -> list[Episode]:
    """All episodes, interleaved: for each seed, each task, each setting."""
    from planner_service.core._jit import compile_kernels
    from sgenv.loop import open_planner, run_episode

    compile_kernels()
    episodes = []
    with open_planner(planner_spec) as planner:
        for task in tasks:  # warm the path (first plans, first PyBullet world)
            warm = SharedGraspEnv(get_task(task).scene, task)
            run_episode(warm, planner, steps=2)
            warm.close()
        for seed in seeds:
            for task in tasks:
                for setting in settings:
                    e = run_one(task, setting, seed, noise, planner)
                    episodes.append(e)
                    if progress:
                        print(
                            f"seed {seed} {task:<13} {setting.name:<16} success {e.success!s:<5} "
                            f"agreement {e.agreement or 0:.3f} x RT {e.rtf:5.1f} env {e.env_rtf:5.1f}"
                            + ("" if e.success else f" ({e.reason})"),
                            file=sys.stderr,
                            flush=True,
                        )
    return episodes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", action="append", help=f"task(s); default {', '.join(TASKS)}")
    parser.add_argument(
        "--setting",
        action="append",
        help=f"physics setting(s), <dt>ms/<iterations>it[/kp<gain>]; default {', '.join(DEFAULT_SETTINGS)}"
        f" (the baseline {BASELINE} is always run)",
    )
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 (default 3)")
    parser.add_argument(
        "--noise", type=float, default=1.0, help="wrist noise std (N; torque N x L), default 1"
    )
    parser.add_argument(
        "--planner",
        choices=("local", "embedded"),
        default="local",
        help="in-process LocalPlanner (default) or the embedded Zenoh planner of `sgenv run`",
    )
    parser.add_argument("--json", metavar="FILE", help="also write every episode as JSON")
    args = parser.parse_args(argv)
    try:
        if args.seeds < 1:
            raise ValueError(f"--seeds: must be >= 1, got {args.seeds}")
        if not (math.isfinite(args.noise) and args.noise >= 0):
            raise ValueError(f"--noise: must be a finite number >= 0, got {args.noise}")
        tasks = args.task or list(TASKS)
        for t in tasks:
            if t not in TASKS:
                raise ValueError(f"--task: {t!r}: not a bundled task ({', '.join(TASKS)})")
        names = list(dict.fromkeys([BASELINE, *(args.setting or DEFAULT_SETTINGS)]))
        settings = [parse_setting(s) for s in names]
    except ValueError as exc:
        print(f"speed_fidelity: {exc}", file=sys.stderr)
        return 2
    load_before = _load()
    t0 = time.perf_counter()
    spec = None if args.planner == "embedded" else "local"
    episodes = run(tasks, settings, range(args.seeds), args.noise, spec)
    minutes = (time.perf_counter() - t0) / 60
    rows = summarize(episodes)
    print(markdown(rows))
    print(
        f"\n{len(episodes)} episodes in {minutes:.1f} min; {args.seeds} seeds, wrist noise "
        f"{args.noise:g} N, planner {args.planner}; before: {load_before}; after: {_load()}"
    )
    if args.json:
        doc = [
            {
                **{k: v for k, v in dataclasses.asdict(e).items() if k != "checks"},
                "checks": [dict(dataclasses.asdict(c), passed=c.passed) for c in e.checks],
                "rtf": e.rtf,
                "env_rtf": e.env_rtf,
                "physics_rtf": e.physics_rtf,
                "wall_rtf": e.wall_rtf,
            }
            for e in episodes
        ]
        text = json.dumps(doc, indent=1)  # all of it first: nothing half-written on error
        tmp = f"{args.json}.tmp"
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
