"""Gymnasium environment ``sgenv/SharedGrasp-v0``: one HFVC command per step.

::

    import gymnasium, sgenv
    env = gymnasium.make("sgenv/SharedGrasp-v0", scene="cube-palm", task="pivot-slide")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(action)

Action (``gymnasium.spaces.Dict``, fixed shapes)
-----------------------------------------------
One hybrid force-velocity command, the planner's ``hfvc`` (docs/method.md §6-7),
held for ``control_period`` seconds (default 0.02 s = 20 physics steps):

``R_a``      Box (3, 3)      the scaled split, force rows first. Must be finite and
                             full rank; the env uses it as given when orthonormal
                             (the planner's is), else its nearest orthonormal
                             matrix (polar factor).
``n_af``     Discrete(4)     number of force-controlled directions (0..3).
``omega_av`` Box (3,)        velocity targets, PADDED: entries ``[:3 - n_af]`` are
                             used (m/s, scaled), the rest ignored (set them to 0).
``eta_af``   Box (3,)        force targets, PADDED: entries ``[:n_af]`` are used (N,
                             scaled), the rest ignored.

Bounds: ``|omega_av| <= MAX_SCALED_SPEED``, ``|eta_af| <= MAX_FORCE``,
``|R_a| <= 1``. A malformed action (missing or extra key, wrong shape, NaN/inf,
out of bounds, singular R_a) raises ``ValueError("action.<field>: ...")``.
The action is a view of a :class:`planner_service.core.hfvc.Hfvc`:
``hfvc.to_action()`` (or :func:`action_from_hfvc`, which also takes the JSON dict)
builds one, :func:`parse_action` checks one and returns its ``Hfvc``.

Observation (``Dict`` of float64 Boxes, plus mode codes)
--------------------------------------------------------
``hand_pose`` (x, y, angle) of H in W; ``hand_twist`` v_H in H; ``hand_wrench``
the wrist sensor f_H in H (robot's wrench on the hand); ``object_pose`` in W;
``object_twist`` v_O in H (docs/method.md §1); per scene contact (environment
contacts, then hand contacts, scene order): ``contact_normal_force`` (N, >= 0),
``contact_tangential_force`` (N along t_L) and ``contact_mode`` (codes
``MODE_CODES``: s 0, f 1, l 2, r 3).

Info
----
``realized_mode`` (string, e.g. ``"slff"``), ``planned_mode`` and ``psi`` (set
by a planner wrapper through :meth:`SharedGraspEnv.set_plan` before the step,
else None), ``agrees``, ``time`` (s since the TASK start, i.e. after the preload),
``sim_time`` (s since reset), ``stage`` and ``stage_index`` (the stage the period
belonged to), ``stage_done``, ``progress`` (of that stage), ``success``,
``dropped``, ``reason``, ``max_penetration``, ``unmodeled_force``; when the episode
ends also ``stages`` (:meth:`SharedGraspEnv.stage_summaries`) and ``agreement``.

Tasks and stages
----------------
Reward, termination and truncation are the task's (:mod:`sgenv.tasks`, task files
``configs/tasks/*.yaml``). The task runs its stages in order; the goal ``G V = b``
of the scene of the moment (:meth:`SharedGraspEnv.current_scene`, what a planner
plans on) is the CURRENT stage's, evaluated at the pose of the moment
(:meth:`SharedGraspEnv.stage_goal`).

Preload
-------
At reset, before the task starts, the hand presses along the grasp normal (the
mean of the hand contacts' normals, in H) to the scene's nominal force K_F: one
force-controlled direction (the normal) and the two others (tangent, rotation)
held still, until the wrist force along the normal, averaged over a control
period, is within ``PRELOAD_TOLERANCE`` x K_F of K_F, or ``Preload.max_duration``
has passed. Holding the tangent still is what the robot does, so the compliant
contacts may keep a tangential load (step-crawl: ~4.5 N, the block tips ~4e-4 rad
under the off-centre finger and the sticking fingertip resists it).
Without it an episode starts at zero force and a slow force loop (``force_gain``
1e-4) loses the contacts in the first period. ``reset``'s info reports
``preload_duration`` (s), ``preload_force`` (N along the grasp normal) and
``preload_reached``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any

import gymnasium as gym
import msgspec
import numpy as np
from gymnasium import spaces

from planner_service.core.errors import SettingsError, check_dataclass
from planner_service.core.hfvc import ACTION_KEYS, Hfvc
from planner_service.core.scene import Goal, Pose, Scene, load_scene
from sgenv import tasks as _tasks
from sgenv.control import (
    DEFAULT_CONTROL_PERIOD,
    ControlGains,
    HybridForceVelocityController,
    physics_steps,
)
from sgenv.geometry import DEFAULT_CONTACT_GAP, CurrentScene, current_scene, modes_agree
from sgenv.sim import CONTACT_FORCE_TOLERANCE, SharedGraspSim, SimConfig, SimState
from sgenv.tasks import GoalContext

__all__ = [
    "ACTION_KEYS",
    "ENV_ID",
    "MAX_FORCE",
    "MAX_SCALED_SPEED",
    "MODE_CODES",
    "PRELOAD_TOLERANCE",
    "Preload",
    "SharedGraspEnv",
    "action_from_hfvc",
    "grasp_normal",
    "parse_action",
]

ENV_ID = "sgenv/SharedGrasp-v0"

# Mode letter -> observation code (docs/method.md §2 letters).
MODE_CODES = {"s": 0, "f": 1, "l": 2, "r": 3}

# Action bounds. 1 m/s (scaled) is 10x the bundled goal speeds; 100 N is 6.7x the
# nominal force K_F = 15 N and well inside the hand motors' 500 N.
MAX_SCALED_SPEED = 1.0
MAX_FORCE = 100.0
# Largest |entry| of an action's R_a: an orthonormal matrix's entries are in [-1, 1];
# 1e-9 above it admits the round-off of one computed in floating point.
MAX_ROTATION_ENTRY = 1.0 + 1e-9

# Smallest singular value (of a matrix with entries <= 1) accepted for R_a before
# taking its orthonormal polar factor; below it the split is ill-defined.
_MIN_SINGULAR_VALUE = 1e-3
# An R_a orthonormal within this (max |R R^T - I|) is used as given (the planner's
# are, to round-off), so the executed command is exactly the planner's.
_ORTHONORMAL_AS_IS = 1e-12
# Bound on the difference between two evaluations of an entry of R R^T (plain floats
# and BLAS, in any summation order, with or without fused multiply-adds): three
# products of entries <= MAX_ROTATION_ENTRY, each evaluation within ~3 units in the last
# place of their sum (<= 3 (1 + 1e-9)^2) of the exact value, ~2e-15; 1e-14 leaves 5x.
_ROUND_OFF_MARGIN = 1e-14
_EYE3 = np.eye(3)
_Rows = tuple[list[float], list[float], list[float]]  # R_a's rows as plain floats
# a command as HybridForceVelocityController.law_of's arguments: rows, n_af, omega_av, eta_af
_Terms = tuple[Sequence[Sequence[float]], int, list[float], list[float]]

_OBS_VECTORS = ("hand_pose", "hand_twist", "hand_wrench", "object_pose", "object_twist")
# Mode strings whose observation codes the envs of a process keep (_MODE_CODES_OF, shared:
# the codes of a string never change, and an observation gets a copy): 4^4 = 256 covers
# every mode of the bundled scenes' four contacts; more contacts compute the rest.
_MODE_CODE_CACHE = 256
_MODE_CODES_OF: dict[str, np.ndarray] = {}

# The preload is reached when the wrist force along the grasp normal, averaged over one
# control period, is within this fraction of K_F: 3 % = 0.45 N at the bundled 15 N,
# twice the residual of 1 N sensor noise averaged over a 20-step period (1/sqrt(20) N =
# 0.22 N), and small against the tasks' force margins (the planner's force targets
# are K_F times unit directions).
PRELOAD_TOLERANCE = 0.03


@dataclass(frozen=True)
class Preload:
    """Pressing to the nominal force at reset (module docstring, "Preload").

    Attributes
    ----------
    enabled : bool
        Press before the task starts (default). Off: the task starts at zero force.
    max_duration : float
        s; the preload stops here even if the force is not reached (``preload_reached``
        False in the reset info). 1 s is 2.5x what the slowest bundled contact (a
        finger on a block, ~8e4 N/m) needs at ``force_gain`` 1e-4: the error decays at
        k_f k = 8 1/s, to 3 % in ln(1/0.03) / 8 = 0.44 s.
    """

    enabled: bool = True
    max_duration: Annotated[float, msgspec.Meta(gt=0.0, le=60.0)] = 1.0  # s

    def __post_init__(self) -> None:
        check_dataclass(self, SettingsError, "Preload.")


def _agrees(plan: Mapping[str, Any] | None, state: SimState) -> bool | None:
    """Planned == realized: by contact name when the plan gives ``planned_by_name``
    (:func:`sgenv.geometry.modes_agree`), else the mode strings; None without a plan."""
    if not plan or plan.get("planned_mode") is None:
        return None
    by_name = plan.get("planned_by_name")
    if by_name is not None:
        return modes_agree(by_name, state.realized_by_name)
    return plan["planned_mode"] == state.mode


def grasp_normal(scene: Scene) -> np.ndarray:
    """Unit mean of the hand contacts' normals (into the object), in H.

    Raises
    ------
    ValueError
        If the normals cancel (no direction presses on the object).
    """
    n = scene.hand_normals.sum(axis=0)
    norm = float(np.linalg.norm(n))
    if norm < 1e-9 * len(scene.hand_contacts):
        raise ValueError(
            f"{scene.name}: contacts.hand: the hand normals cancel; no grasp normal to preload along"
        )
    return n / norm


def _box(shape: tuple[int, ...], low: float = -np.inf) -> spaces.Box:
    return spaces.Box(low=low, high=np.inf, shape=shape, dtype=np.float64)


def _vector(action: Mapping[str, Any], key: str, shape: tuple[int, ...]) -> np.ndarray:
    try:
        value = np.asarray(action[key], dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"action.{key}: expected numbers of shape {shape}, got {action[key]!r}"
        ) from None
    if value.shape != shape:
        raise ValueError(f"action.{key}: expected shape {shape}, got {value.shape}")
    if not np.isfinite(value).all():  # the method, not np.all: a parse per control period
        raise ValueError(f"action.{key}: must be finite, got {value.tolist()}")
    return value


def parse_action(action: Any, characteristic_length: float) -> Hfvc:
    """Validate a Dict action and return the :class:`~planner_service.core.hfvc.Hfvc` it stands for.

    Parameters
    ----------
    action : mapping
        ``R_a``, ``n_af``, padded ``omega_av`` and ``eta_af`` (see the module docstring).
    characteristic_length : float
        ``L`` (m) of the scene, for the HFVC's rows in original units.

    Raises
    ------
    ValueError
        ``"action.<field>: <problem>"`` (one line).
    """
    plain = _plain_action(action)  # what Hfvc.to_action gives, checked with plain floats
    if plain is not None:
        R, n_af, omega, eta, rows = plain
        return _hfvc_of(R, n_af, omega, eta, characteristic_length, rows)
    if not isinstance(action, Mapping):
        raise ValueError(
            f"action: expected a dict with keys {', '.join(ACTION_KEYS)}, got {type(action).__name__}"
        )
    for key in ACTION_KEYS:
        if key not in action:
            raise ValueError(f"action.{key}: missing")
    extra = sorted(set(map(str, action)) - set(ACTION_KEYS))
    if extra:
        raise ValueError(f"action.{extra[0]}: unknown field (expected {', '.join(ACTION_KEYS)})")
    R = _vector(action, "R_a", (3, 3))
    if np.abs(R).max() > MAX_ROTATION_ENTRY:
        raise ValueError(
            f"action.R_a: entries must be in [-1, 1], got max |R_a| = {np.max(np.abs(R)):.4g}"
        )
    raw_n = np.asarray(action["n_af"])
    if (
        raw_n.shape != ()
        or raw_n.dtype.kind not in "iuf"
        or not np.isfinite(raw_n)
        or float(raw_n) != int(raw_n)
    ):
        raise ValueError(f"action.n_af: expected an integer 0..3, got {action['n_af']!r}")
    n_af = int(raw_n)
    if not 0 <= n_af <= 3:
        raise ValueError(f"action.n_af: expected an integer 0..3, got {n_af}")
    omega = _vector(action, "omega_av", (3,))
    eta = _vector(action, "eta_af", (3,))
    if np.abs(omega).max() > MAX_SCALED_SPEED:
        raise ValueError(
            f"action.omega_av: |value| must be <= {MAX_SCALED_SPEED:g} m/s, got {omega.tolist()}"
        )
    if np.abs(eta).max() > MAX_FORCE:
        raise ValueError(f"action.eta_af: |value| must be <= {MAX_FORCE:g} N, got {eta.tolist()}")
    return _hfvc_of(R, n_af, omega, eta, characteristic_length)


def _plain_action(action: Any) -> tuple[np.ndarray, int, np.ndarray, np.ndarray, _Rows] | None:
    """The fields of a valid action in :meth:`Hfvc.to_action`'s exact form, else None.

    A dict of the four keys, float64 arrays of the shapes and an int ``n_af``, whose
    entries pass :func:`parse_action`'s bounds (compared as plain floats: NaN and inf
    fail them), and R_a's rows as plain floats; anything else (None) goes through
    :func:`parse_action`'s checks, which also word the errors.
    """
    fields = _plain_fields(action)
    return None if fields is None else _in_bounds(*fields)


def _plain_fields(action: Any) -> tuple[np.ndarray, int, np.ndarray, np.ndarray] | None:
    """``R_a, n_af, omega_av, eta_af`` of an action of :meth:`Hfvc.to_action`'s types and
    shapes (:func:`_plain_action`, bounds not checked), else None."""
    if type(action) is not dict or len(action) != len(ACTION_KEYS):
        return None
    try:
        R, n_af = action["R_a"], action["n_af"]
        omega, eta = action["omega_av"], action["eta_af"]
    except KeyError:
        return None
    if not (
        type(n_af) is int
        and 0 <= n_af <= 3
        and type(R) is np.ndarray
        and R.dtype == np.float64
        and R.shape == (3, 3)
        and type(omega) is np.ndarray
        and omega.dtype == np.float64
        and omega.shape == (3,)
        and type(eta) is np.ndarray
        and eta.dtype == np.float64
        and eta.shape == (3,)
    ):
        return None
    return R, n_af, omega, eta


def _in_bounds(
    R: np.ndarray, n_af: int, omega: np.ndarray, eta: np.ndarray
) -> tuple[np.ndarray, int, np.ndarray, np.ndarray, _Rows] | None:
    """:func:`_plain_fields`' fields and R_a's rows if within the action bounds, else None."""
    (r0, r1, r2), w, f = R.tolist(), omega.tolist(), eta.tolist()
    top, speed, force = MAX_ROTATION_ENTRY, MAX_SCALED_SPEED, MAX_FORCE
    for v in (*r0, *r1, *r2):
        if not -top <= v <= top:
            return None
    for v in w:
        if not -speed <= v <= speed:
            return None
    for v in f:
        if not -force <= v <= force:
            return None
    return R, n_af, omega, eta, (r0, r1, r2)


def _orthonormal_as_is(R: np.ndarray, rows: _Rows | None = None) -> bool:
    """``max |R R^T - I| <= _ORTHONORMAL_AS_IS``, numpy's ``R @ R.T`` deciding.

    With ``rows`` (R's rows as plain floats) the six distinct entries are summed as
    plain floats first; they differ from numpy's (BLAS: another summation order,
    fused multiply-adds) by less than ``_ROUND_OFF_MARGIN``, so only an error within
    that margin of the bound needs numpy's product.
    """
    if rows is not None:
        (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = rows
        err = max(
            abs(a0 * a0 + a1 * a1 + a2 * a2 - 1.0),
            abs(b0 * b0 + b1 * b1 + b2 * b2 - 1.0),
            abs(c0 * c0 + c1 * c1 + c2 * c2 - 1.0),
            abs(a0 * b0 + a1 * b1 + a2 * b2),
            abs(a0 * c0 + a1 * c1 + a2 * c2),
            abs(b0 * c0 + b1 * c1 + b2 * c2),
        )
        if err <= _ORTHONORMAL_AS_IS - _ROUND_OFF_MARGIN:
            return True
        if err > _ORTHONORMAL_AS_IS + _ROUND_OFF_MARGIN:
            return False
    return float(np.abs(R @ R.T - _EYE3).max()) <= _ORTHONORMAL_AS_IS


def _hfvc_of(
    R: np.ndarray,
    n_af: int,
    omega: np.ndarray,
    eta: np.ndarray,
    characteristic_length: float,
    rows: _Rows | None = None,
) -> Hfvc:
    """The Hfvc of a checked action (:func:`parse_action`); R_a made orthonormal if need be."""
    if not _orthonormal_as_is(R, rows):
        u, s, vt = np.linalg.svd(R)
        if s[-1] < _MIN_SINGULAR_VALUE:
            raise ValueError(f"action.R_a: must be full rank (smallest singular value {s[-1]:.3g})")
        R = u @ vt
    # checked above (R_a orthonormal within _ORTHONORMAL_AS_IS, far inside Hfvc's
    # ORTHONORMAL_TOLERANCE): Hfvc.from_action's checks would repeat these
    return Hfvc.from_scaled(
        R, n_af, omega[: 3 - n_af], eta[:n_af], characteristic_length, validate=False
    )


def action_from_hfvc(hfvc: Hfvc | Mapping[str, Any]) -> dict[str, Any]:
    """The padded Dict action of an :class:`~planner_service.core.hfvc.Hfvc` or of its JSON dict."""
    return (hfvc if isinstance(hfvc, Hfvc) else Hfvc.from_dict(hfvc)).to_action()


class SharedGraspEnv(gym.Env):
    """A simulated shared grasp executing one HFVC command per step (see the module docstring).

    Parameters
    ----------
    scene : str, path or Scene
        Bundled scene name, scene file, or a :class:`Scene` (default ``cube-palm``).
    task : str or Task, optional
        Task name (:data:`sgenv.tasks.TASKS`); default: the task defined on the scene.
    sim_config : SimConfig, optional
        The simulator's settings; the task's ``sim`` fields (e.g. the cube flip's
        ``palm_width``, ``friction_anchor``) are set on top (:meth:`Task.sim_config`).
    gains : ControlGains, optional
    control_period : float
        Seconds each action is held (default 0.02 s, 50 Hz).
    contact_gap : float
        See :func:`sgenv.geometry.current_scene`.
    render_mode : {None, "rgb_array"}
        ``"rgb_array"``: :meth:`render` returns the picture of the moment, an
        (H, W, 3) uint8 array: PyBullet's headless renderer, a side view of the
        plane with contact-force arrows (:class:`sgenv.render.Renderer`).
        ``metadata["render_fps"]`` is 1 / ``control_period`` (one frame per step).
    perturbation : sgenv.perturbation.SimPerturbation, optional
        Changes the SIMULATED physics only (friction, contact geometry, object,
        gravity, external wrenches, wrist sensor, force-loop gain): the simulator is
        built from ``perturbation.apply(scene, sim_config, gains)`` while
        ``initial_scene``, the task and the scene of the moment a planner plans on
        stay nominal.

    Raises
    ------
    TaskError, SceneError, SimBuildError
        ``ValueError`` subclasses with one-line messages.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1.0 / DEFAULT_CONTROL_PERIOD)}

    def __init__(
        self,
        scene: str | os.PathLike[str] | Scene | None = None,
        task: str | os.PathLike[str] | _tasks.Task | None = None,
        *,
        sim_config: SimConfig | None = None,
        gains: ControlGains | None = None,
        control_period: float = DEFAULT_CONTROL_PERIOD,
        contact_gap: float = DEFAULT_CONTACT_GAP,
        preload: Preload | bool = True,
        render_mode: str | None = None,
        perturbation: Any = None,
    ) -> None:
        super().__init__()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: {render_mode!r} is not supported "
                f"(supported: {', '.join(self.metadata['render_modes'])} or None)"
            )
        self.render_mode = render_mode
        self._renderer: Any = None  # sgenv.render.Renderer, made on the first render()
        self._shown_plan: dict[str, Any] | None = None  # the plan of the last step, for pictures
        if not (
            isinstance(control_period, (int, float))
            and math.isfinite(control_period)
            and control_period > 0
        ):
            raise ValueError(
                f"control_period: must be a positive number of seconds, got {control_period!r}"
            )
        chosen = (
            task
            if isinstance(task, _tasks.Task)
            else (None if task is None else _tasks.load_task(task))
        )
        if scene is None:
            scene = chosen.scene if chosen is not None else "cube-palm"
        self.initial_scene = scene if isinstance(scene, Scene) else load_scene(scene)
        self.task = chosen if chosen is not None else _tasks.default_task(self.initial_scene)
        self.task.check_scene(self.initial_scene)
        self.preload = preload if isinstance(preload, Preload) else Preload(enabled=bool(preload))
        self.grasp_normal = grasp_normal(self.initial_scene)
        self.control_period = float(control_period)
        fps = 1.0 / self.control_period
        self.metadata = {
            **type(self).metadata,
            "render_fps": round(fps) if abs(fps - round(fps)) < 1e-9 else fps,
        }
        self.contact_gap = float(contact_gap)
        # the simulated world: the scene + the task's `sim`, perturbed (physics only)
        self.perturbation = perturbation
        sim_scene, sim_cfg, disturbance = self.initial_scene, self.task.sim_config(sim_config), None
        if perturbation is not None:
            sim_scene, sim_cfg, gains, disturbance = perturbation.apply(
                self.initial_scene, sim_cfg, gains
            )
        self.sim = SharedGraspSim(sim_scene, sim_cfg, disturbance=disturbance)
        self.controller = HybridForceVelocityController.for_sim(self.sim, gains)
        self.num_environment = len(self.initial_scene.environment)
        self.num_contacts = self.num_environment + len(self.initial_scene.hand_contacts)
        n = self.num_contacts
        self.action_space = spaces.Dict(
            {
                "R_a": spaces.Box(-1.0, 1.0, shape=(3, 3), dtype=np.float64),
                "n_af": spaces.Discrete(4),
                "omega_av": spaces.Box(
                    -MAX_SCALED_SPEED, MAX_SCALED_SPEED, shape=(3,), dtype=np.float64
                ),
                "eta_af": spaces.Box(-MAX_FORCE, MAX_FORCE, shape=(3,), dtype=np.float64),
            }
        )
        obs: dict[str, spaces.Space[Any]] = {key: _box((3,)) for key in _OBS_VECTORS}
        obs["contact_normal_force"] = _box((n,), low=0.0)
        obs["contact_tangential_force"] = _box((n,))
        obs["contact_mode"] = spaces.MultiDiscrete([len(MODE_CODES)] * n)
        self.observation_space = spaces.Dict(obs)
        self.state: SimState | None = None
        self._plan: dict[str, Any] | None = None
        self.run: _tasks.TaskRun | None = None
        self._task_start = 0.0  # sim time at the end of the preload (s)
        self._steps = 0
        # physics steps of a control period (sgenv.control.execute's)
        self._period_steps = physics_steps(self.control_period, self.sim.time_step)
        # the preload's command as HybridForceVelocityController.law_of's terms (_press)
        self._preload_terms: _Terms | None = None
        # the last plain action's bits (R_a, omega_av, eta_af, n_af) and its command: the
        # law_of terms of its plain floats, or the Hfvc of parse_action (_law)
        self._last_key: bytes | None = None
        self._last_command: _Terms | Hfvc | None = None
        # the law of the last plain action and the gains it was made with (_law)
        self._last_law: Callable[[Sequence[float]], tuple[float, float, float]] | None = None
        self._law_gains: ControlGains | None = None

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Rebuild the scene's initial state (deterministic for a seed)."""
        super().reset(seed=seed)
        # the disturbance clock starts after the preload; _press measures the state
        self.sim.restart(seed=seed, disturbance_clock=False)
        self.controller.reset()
        preload = self._press()
        assert self.state is not None
        self._task_start = self.state.time
        self.sim.start_disturbance_clock()  # a perturbation's impulse is timed from here
        self.run = _tasks.TaskRun(
            self.task, self.control_period, self.state.object_pose, self.state.hand_pose
        )
        self._steps = 0
        self._plan = self._shown_plan = None
        info = self._info(self.state, None, None)
        info.update(preload)
        return self._observation(self.state), info

    def step(self, action: Any):
        """Hold the action's HFVC for one control period."""
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        law = self._law(action)
        plan, self._plan = self._plan, None
        self._shown_plan = plan
        # sgenv.control.execute's calls, of the law (no Hfvc is needed for one)
        self.sim.hold(law, self._period_steps)
        state = self.sim.state()
        self.state = state
        self._steps += 1
        assert self.run is not None
        status = self.run.update(
            state.object_pose,
            state.hand_pose,
            held=self._held(state),
            agrees=bool(_agrees(plan, state)),
            time=state.time - self._task_start,
        )
        terminated = status.success or status.dropped
        info = self._info(state, plan, status)
        if terminated or status.truncated:
            info["stages"] = self.run.summaries()
            info["agreement"] = self.run.agreement
        return (
            self._observation(state),
            float(status.reward),
            bool(terminated),
            bool(status.truncated),
            info,
        )

    def render(self) -> np.ndarray | None:
        """The picture of the moment ((H, W, 3) uint8) with ``render_mode="rgb_array"``, else None."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode (use render_mode='rgb_array')")
            return None
        if self.state is None:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            from sgenv.render import Renderer

            self._renderer = Renderer(self.sim)
        plan = self._shown_plan or {}
        stage = getattr(
            getattr(self, "stage", None), "name", None
        )  # staged tasks: the stage of the moment
        return self._renderer.render(
            self.state,
            planned_mode=plan.get("planned_mode"),
            caption=[f"{self.task.name}" + (f", stage {stage}" if stage else "")],
        )

    def close(self) -> None:
        """Release PyBullet."""
        self.sim.close()

    # ----------------------------------------------------------------- helpers
    def set_plan(self, planned_mode: str | None, psi: float | None = None, **extra: Any) -> None:
        """Announce the plan behind the next action; it appears in that step's ``info``.

        Parameters
        ----------
        planned_mode : str or None
            The planned mode over ALL scene contacts (see :func:`sgenv.geometry.expand_mode`).
        psi : float, optional
            Ψ of the plan (rad).
        **extra
            Further entries for ``info`` (e.g. ``phi_g``, ``phi_c``).
        """
        if planned_mode is not None and len(planned_mode) != self.num_contacts:
            raise ValueError(
                f"planned_mode: {planned_mode!r} must have {self.num_contacts} letters"
            )
        self._plan = {"planned_mode": planned_mode, "psi": psi, **extra}

    def current_scene(self, object_pose: np.ndarray | None = None) -> CurrentScene:
        """The planner's scene of the moment (contacts in the current H; :mod:`sgenv.geometry`).

        Its goal is the stage goal of the moment (:meth:`stage_goal`), evaluated at the
        scene's own hand and object pose. ``object_pose`` (x, y, angle in W) replaces the
        simulator's, e.g. by an estimate (``sgenv.loop``'s ``pose_source: hand``).
        """
        if self.state is None:
            raise RuntimeError("call reset() first")
        config = self.sim.config
        # the scene made once, with its goal (not made and then replaced)
        return current_scene(
            self.initial_scene,
            self.state.object_pose if object_pose is None else object_pose,
            self.state.hand_pose,
            finger_radius=config.finger_radius,
            contact_gap=self.contact_gap,
            palm_width=config.palm_width,
            goal_at=self._goal_of,
        )

    # ------------------------------------------------------------------ stages
    @property
    def stage(self) -> _tasks.Stage:
        """The stage of the moment (the first before reset; the last once the task has ended)."""
        return self.run.stage if self.run is not None else self.task.stages[0]

    @property
    def stage_index(self) -> int:
        """Index of the stage of the moment in ``task.stages``."""
        return self.run.index if self.run is not None else 0

    def _goal_at(self, scene: Scene) -> Goal:
        """The stage goal of the moment at ``scene``'s hand and object pose."""
        return self._goal_of(scene.hand, scene.object.pose if scene.object is not None else None)

    def _goal_of(self, hand: Pose, obj: Pose | None) -> Goal:
        """The stage goal of the moment at these poses of H and the object (W).

        A stage whose rows do not read the poses has one goal (:meth:`Stage.pose_free_goal`,
        made once); any other is built at the poses (:meth:`Stage.goal_at`).
        """
        stage = self.stage
        goal = stage.pose_free_goal(self.initial_scene)
        if goal is not None:
            return goal
        return stage.goal_at(GoalContext(hand, obj, self.initial_scene))

    def stage_goal(self) -> Goal:
        """The current stage's goal ``G V = b`` at the pose of the moment (G in the current H)."""
        return self.current_scene().scene.goal  # type: ignore[return-value]

    def hold_periods(self, default: int) -> int:
        """Control periods a planner loop may hold one HFVC before asking again.

        0 right after a stage change (the held control was planned for the previous
        goal), the stage's planning period for stages given in ``steps``, else ``default``.
        """
        if self.run is None or self.run.stage_changed:
            return 0
        periods = self.stage.planning_periods(self.control_period)
        return default if periods is None else periods

    def stage_summaries(self) -> list[dict[str, Any]]:
        """Per stage ``{"name", "success", "periods", "agreement"}`` so far (:class:`sgenv.tasks.TaskRun`)."""
        return (
            self.run.summaries()
            if self.run is not None
            else [_tasks.StageStats(s.name).summary() for s in self.task.stages]
        )

    # ------------------------------------------------------------------ preload
    def _law(self, action: Any) -> Callable[[Sequence[float]], tuple[float, float, float]]:
        """The controller's law of a step's action (:meth:`HybridForceVelocityController.law`
        of :func:`parse_action`'s Hfvc).

        A plain action (:func:`_plain_fields`) within the bounds whose R_a is used as given
        (:func:`_orthonormal_as_is`) goes to :meth:`~HybridForceVelocityController.law_of`
        as plain floats, the numbers the Hfvc would hold, without making one; the same
        bits as the last plain action (a held plan) give the last one's command.
        """
        controller = self.controller
        fields = _plain_fields(action)
        if fields is None:
            return controller.law(parse_action(action, self.sim.characteristic_length))
        R, n_af, omega, eta = fields
        key = R.tobytes() + omega.tobytes() + eta.tobytes() + bytes((n_af,))  # fixed lengths
        if (
            key == self._last_key
            and controller.gains is self._law_gains
            and self._last_law is not None
        ):
            return self._last_law  # its law again (a law reads the controller's filter)
        if key != self._last_key:
            plain = _in_bounds(R, n_af, omega, eta)
            if plain is None:  # out of bounds: parse_action words the error
                return controller.law(parse_action(action, self.sim.characteristic_length))
            rows = plain[4]
            command: _Terms | Hfvc
            if _orthonormal_as_is(R, rows):
                command = (rows, n_af, omega.tolist()[: 3 - n_af], eta.tolist()[:n_af])
            else:  # its orthonormal polar factor (_hfvc_of)
                command = _hfvc_of(R, n_af, omega, eta, self.sim.characteristic_length, rows)
            self._last_key, self._last_command = key, command
        last = self._last_command
        assert last is not None
        law = controller.law(last) if isinstance(last, Hfvc) else controller.law_of(*last)
        self._last_law, self._law_gains = law, controller.gains
        return law

    def _press(self) -> dict[str, Any]:
        """Press to K_F along the grasp normal (module docstring, "Preload"); the reset info
        entries. Sets :attr:`state` (measured after the preload)."""
        target = self.initial_scene.force_magnitude
        n = self.grasp_normal
        if not self.preload.enabled:
            self.state = self.sim.state()
            return {
                "preload_duration": 0.0,
                "preload_force": float(self.state.hand_wrench[:2] @ n),
                "preload_reached": False,
            }
        steps = self._period_steps
        nx, ny = float(n[0]), float(n[1])
        if self._preload_terms is None:  # the same for every reset
            # one force row, K_F along the (unit) normal; tangent and rotation held still
            # (scaled rows, orthonormal): the Hfvc's numbers as plain floats
            R = [[nx, ny, 0.0], [-ny, nx, 0.0], [0.0, 0.0, 1.0]]
            self._preload_terms = (R, 1, [0.0, 0.0], [float(target)])
        start, force, reached = self.sim.time, 0.0, False
        law = self.controller.law_of(*self._preload_terms)
        readings: list[tuple[float, float, float]] = []
        while self.sim.time - start < self.preload.max_duration - 1e-9:
            readings.clear()
            self.sim.hold(law, steps, readings)  # and the reading before each step
            readings.append(self.sim.hand_wrench_tuple())
            normal = 0.0
            for fx, fy, _ in readings[1:]:  # the reading after each step
                normal += fx * nx + fy * ny
            force = normal / steps
            if abs(force - target) <= PRELOAD_TOLERANCE * target:
                reached = True
                break
        self.state = self.sim.state()
        return {
            "preload_duration": self.sim.time - start,
            "preload_force": force,
            "preload_reached": reached,
        }

    @property
    def steps(self) -> int:
        """Control periods since reset."""
        return self._steps

    def _held(self, state: SimState) -> bool:
        # the forces as plain floats (SimState.loads: the contacts are not built for them)
        named, normal, _ = state.loads()
        if named:  # the contacts of the moment (a face that landed on the palm holds too)
            loaded = [
                name.startswith("table") for name, force in named if force > CONTACT_FORCE_TOLERANCE
            ]
            return any(loaded) and not all(loaded)
        forces = np.array(normal)  # = state.contact_normal_forces
        n_e = self.num_environment
        return bool(
            np.any(forces[:n_e] > CONTACT_FORCE_TOLERANCE)
            and np.any(forces[n_e:] > CONTACT_FORCE_TOLERANCE)
        )

    def _observation(self, state: SimState) -> dict[str, np.ndarray]:
        # fresh float64 copies (np.array copies), in _OBS_VECTORS order; the contact
        # forces as SimState.contact_normal_forces / contact_tangential_forces, as float64
        _, normal, tangential = state.loads()
        codes = _MODE_CODES_OF.get(state.mode)
        if codes is None:
            codes = np.array([MODE_CODES[c] for c in state.mode], dtype=np.int64)
            codes.flags.writeable = False  # shared: observations get copies
            if len(_MODE_CODES_OF) < _MODE_CODE_CACHE:
                _MODE_CODES_OF[state.mode] = codes
        return {
            "hand_pose": np.array(state.hand_pose, dtype=np.float64),
            "hand_twist": np.array(state.hand_twist, dtype=np.float64),
            "hand_wrench": np.array(state.hand_wrench, dtype=np.float64),
            "object_pose": np.array(state.object_pose, dtype=np.float64),
            "object_twist": np.array(state.object_twist, dtype=np.float64),
            "contact_normal_force": np.maximum(np.array(normal, dtype=np.float64), 0.0),
            "contact_tangential_force": np.array(tangential, dtype=np.float64),
            "contact_mode": codes.copy(),
        }

    def _info(
        self, state: SimState, plan: dict[str, Any] | None, status: _tasks.TaskStatus | None
    ) -> dict[str, Any]:
        planned = plan["planned_mode"] if plan else None
        info: dict[str, Any] = {
            "time": state.time - self._task_start,
            "sim_time": state.time,
            "stage": self.task.stages[status.stage].name if status else self.stage.name,
            "stage_index": status.stage if status else self.stage_index,
            "stage_done": bool(status.stage_done) if status else False,
            "realized_mode": state.mode,
            "realized_by_name": state.realized_by_name,
            "planned_mode": planned,
            "psi": plan.get("psi") if plan else None,
            "agrees": _agrees(plan, state),
            "progress": status.progress if status else 0.0,
            "success": bool(status.success) if status else False,
            "dropped": bool(status.dropped) if status else False,
            "reason": status.reason if status else "",
            "max_penetration": state.max_penetration,
            "unmodeled_force": state.unmodeled_force,
        }
        if plan:
            info.update({k: v for k, v in plan.items() if k not in info})
        return info
