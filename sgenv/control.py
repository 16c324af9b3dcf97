"""Hybrid force-velocity control (HFVC) of the simulated hand.

One HFVC (:class:`planner_service.core.hfvc.Hfvc`, the planner's ``hfvc``: ``R_a``,
``n_af``, ``omega_av``, ``eta_af``) splits the hand's twist space, in the SCALED
units of docs/method.md §4 (twist (vx, vy, L w), wrench (fx, fy, tau/L)), into
``n_af`` force-controlled and ``n_av = 3 - n_af`` velocity-controlled directions,
the rows of the orthonormal ``R_a`` (force rows first). In original units the goals are::

    force_rows    @ f_H = eta_af     force_rows    = R_a[:n_af] @ diag(1, 1, 1/L)
    velocity_rows @ v_H = omega_av   velocity_rows = R_a[n_af:] @ diag(1, 1, L)

with f_H the robot's wrench on the hand and v_H the hand's body twist, both in H.

The controller is that of a position-controlled robot with a wrist force/torque
sensor (the paper's ABB/UR arms with an ATI Mini-40): every physics step it
commands a hand twist, composed in scaled coordinates as::

    v_scaled = R_a.T @ [u_f; omega_av]
    u_f      = k_f * (eta_af - R_a[:n_af] @ S_f @ f_filtered)     (admittance)

so the velocity-controlled directions are tracked stiffly by the robot's motion
controller, and along the force-controlled directions the robot moves at a speed
proportional to the force error (an integrating force loop: zero steady-state
error against a static environment). ``f_filtered`` is the sensor reading through
a first-order low-pass. ``u_f`` is limited in norm to ``max_force_speed``.

Gains (:class:`ControlGains`) and why
-------------------------------------
* ``force_gain`` k_f = 1e-3 (m/s)/N in scaled units. With the simulator's
  contact stiffness (1e5 N/m per contact point) the hand sees 0.8e5 N/m (finger
  on a block on four table points) to 2e5 N/m (palm on a cube) along a normal,
  so the force loop's rate is k_f k = 80..200 1/s (settles in ~20..60 ms, within
  one to three 20 ms control periods) and k_f k dt = 0.08..0.2 per 1 ms step,
  far from the discrete stability limit. The rotational stiffness of a palm is
  much smaller in scaled units (2 k a^2 / L^2 for corners at +-a), so a pure
  torque direction settles more slowly (~1 s for the cube-palm); that is the
  physics of a small palm, not a tuning choice.
* ``sensor_time_constant`` 2 ms: the low-pass removes the step-to-step
  chatter of the contact solver (~0.1 N) while adding little lag to the
  ~10 ms force loop.
* ``max_force_speed`` 0.1 m/s (scaled): the hand never rushes towards a lost
  contact faster than the tasks' own speeds.
* Authority of the force loop: at the full nominal error the hand moves at
  k_f K_F = 0.015 m/s along a force direction. A plan whose velocity-controlled
  motion moves the hand away from a contact faster than that before the object
  follows separates the contact (e.g. finger-slide with table friction 0.9,
  where the planner pivots: 0.05 m/s of lift; see
  ``tests/test_episodes.py::test_where_physics_disagrees_force_loop_authority``).
  The bundled tasks stay well inside it.

Use :func:`execute` to hold one HFVC for a control period (default 0.02 s =
20 physics steps at 1 kHz); :meth:`Hfvc.velocity` and :meth:`Hfvc.force` build the
pure velocity and pure force controls.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from planner_service.core.hfvc import ORTHONORMAL_TOLERANCE, Hfvc
from sgenv.sim import SharedGraspSim, SimState

__all__ = [
    "DEFAULT_CONTROL_PERIOD",
    "ORTHONORMAL_TOLERANCE",
    "ControlGains",
    "Hfvc",
    "HybridForceVelocityController",
    "execute",
    "physics_steps",
]

# Control period of one HFVC action (s): 50 Hz, 20 physics steps at 1 kHz.
DEFAULT_CONTROL_PERIOD = 0.02


@dataclass(frozen=True)
class ControlGains:
    """Gains of :class:`HybridForceVelocityController` (see the module docstring).

    Attributes
    ----------
    force_gain : float
        Admittance k_f: scaled hand speed per scaled force error ((m/s)/N).
    sensor_time_constant : float
        Time constant of the first-order low-pass on the wrist sensor (s); 0 = none.
    max_force_speed : float
        Norm limit of the force loop's scaled speed (m/s).
    force_direction_error : float
        rad: a force-direction error (sgenv.perturbation): the force target ``eta_af``
        turned by this angle in the plane of the first two force-controlled rows
        (counter-clockwise from row 1 towards row 2) before the loop tracks it; no
        effect when ``n_af < 2`` (a 1-D force target has no direction to turn).
    """

    force_gain: float = 1.0e-3
    sensor_time_constant: float = 0.002
    max_force_speed: float = 0.1
    force_direction_error: float = 0.0

    def __post_init__(self) -> None:
        for name in ("force_gain", "sensor_time_constant", "max_force_speed"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(
                    f"ControlGains.{name}: must be a finite number >= 0, got {value!r}"
                )
        turn = self.force_direction_error
        if not (isinstance(turn, (int, float)) and math.isfinite(turn)):
            raise ValueError(f"ControlGains.force_direction_error: must be finite, got {turn!r}")


class HybridForceVelocityController:
    """Per-step HFVC law: stiff velocity tracking plus an admittance force loop.

    Parameters
    ----------
    characteristic_length : float
        L (m) of the scaling, docs/method.md §4 (the scene's).
    time_step : float
        Period of :meth:`update` calls (s), the physics step.
    gains : ControlGains, optional
    """

    def __init__(
        self, characteristic_length: float, time_step: float, gains: ControlGains | None = None
    ) -> None:
        if not (characteristic_length > 0 and time_step > 0):
            raise ValueError("characteristic_length and time_step must be > 0")
        self.L = float(characteristic_length)
        self.dt = float(time_step)
        self.gains = gains or ControlGains()
        tau = self.gains.sensor_time_constant
        self._alpha = 1.0 if tau == 0 else self.dt / (tau + self.dt)  # low-pass blend per step
        self._filtered: list[float] | None = None
        self._cached_command: Hfvc | None = None  # the command of self._law
        self._law_gains: ControlGains | None = None  # the gains of self._law
        self._law: Callable[[Sequence[float]], tuple[float, float, float]] = self._no_law

    @classmethod
    def for_sim(
        cls, sim: SharedGraspSim, gains: ControlGains | None = None
    ) -> HybridForceVelocityController:
        """Controller matching a simulator's L and time step."""
        return cls(sim.characteristic_length, sim.time_step, gains)

    @staticmethod
    def _no_law(measured_wrench: Sequence[float]) -> tuple[float, float, float]:
        raise AssertionError("update() sets the law before calling it")

    def reset(self) -> None:
        """Forget the filter state (the next reading initializes it)."""
        self._filtered = None

    @property
    def filtered_wrench(self) -> np.ndarray | None:
        """The low-passed sensor wrench f_H (original units), None before the first update."""
        return None if self._filtered is None else np.array(self._filtered)

    def update(self, command: Hfvc, measured_wrench: Sequence[float]) -> tuple[float, float, float]:
        """Hand body twist v_H (vx, vy, w) in H to command for the next step.

        Plain-float arithmetic: this runs every physics step.

        Parameters
        ----------
        command : Hfvc
            The control to follow (its scaled ``R_a``, ``n_af``, ``omega_av``, ``eta_af``).
        measured_wrench : sequence of 3 floats
            Wrist sensor f_H (fx, fy, tau) in H, original units.

        Returns
        -------
        tuple of float
            (vx, vy, w) in m/s and rad/s.
        """
        if command is not self._cached_command or self.gains is not self._law_gains:
            self._law = self.law(command)
            self._cached_command, self._law_gains = command, self.gains
        return self._law(measured_wrench)

    def law(self, command: Hfvc) -> Callable[[Sequence[float]], tuple[float, float, float]]:
        """:meth:`update` for one command: ``law(measured_wrench)`` is ``update(command, measured_wrench)``.

        The command's rows, targets and the gains are read once (plain floats); the
        returned function updates this controller's low-pass state like :meth:`update`.
        """
        return self.law_of(
            command.R_a.tolist(), command.n_af, command.omega_av.tolist(), command.eta_af.tolist()
        )

    def law_of(
        self,
        rows: Sequence[Sequence[float]],
        n_af: int,
        omega_av: Sequence[float],
        eta_af: Sequence[float],
    ) -> Callable[[Sequence[float]], tuple[float, float, float]]:
        """:meth:`law` of a command given as plain floats, without an :class:`Hfvc`.

        Parameters
        ----------
        rows : three sequences of 3 floats
            The rows of the orthonormal scaled split ``R_a`` (force rows first).
        n_af : int
            0..3.
        omega_av, eta_af : sequences of floats
            ``3 - n_af`` velocity and ``n_af`` force targets (scaled), unpadded.
        """
        gains = self.gains
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rows
        turn = gains.force_direction_error
        if turn and len(eta_af) >= 2:  # ControlGains.force_direction_error
            c, s = math.cos(turn), math.sin(turn)
            eta = list(eta_af)
            eta[0], eta[1] = c * eta[0] - s * eta[1], s * eta[0] + c * eta[1]
            eta_af = eta
        t0, t1, t2 = (*eta_af, *omega_av)  # [eta_af; omega_av]
        L, alpha = self.L, self._alpha
        kf, limit = gains.force_gain, gains.max_force_speed
        sqrt = math.sqrt

        def law(measured_wrench: Sequence[float]) -> tuple[float, float, float]:
            fx, fy, tau = measured_wrench  # plain unpacking, no generator: this runs every step
            fx, fy, tau = float(fx), float(fy), float(tau)
            flt = self._filtered
            if flt is None:
                self._filtered = flt = [fx, fy, tau]
            else:
                flt[0] += alpha * (fx - flt[0])
                flt[1] += alpha * (fy - flt[1])
                flt[2] += alpha * (tau - flt[2])
            u0, u1, u2 = t0, t1, t2  # u_f (from eta_af) then omega_av
            if n_af:
                gx, gy, gt = flt[0], flt[1], flt[2] / L  # scaled wrench
                u0 = kf * (u0 - (r00 * gx + r01 * gy + r02 * gt))
                norm2 = 0.0 + u0 * u0
                if n_af > 1:
                    u1 = kf * (u1 - (r10 * gx + r11 * gy + r12 * gt))
                    norm2 += u1 * u1
                    if n_af > 2:
                        u2 = kf * (u2 - (r20 * gx + r21 * gy + r22 * gt))
                        norm2 += u2 * u2
                if norm2 > limit * limit:
                    shrink = limit / sqrt(norm2)
                    u0 *= shrink
                    if n_af > 1:
                        u1 *= shrink
                        if n_af > 2:
                            u2 *= shrink
            # scaled twist R_a^T u (summed from 0.0 in row order), then unscale L w -> w
            vx = 0.0 + r00 * u0 + r10 * u1 + r20 * u2
            vy = 0.0 + r01 * u0 + r11 * u1 + r21 * u2
            vw = 0.0 + r02 * u0 + r12 * u1 + r22 * u2
            return (vx, vy, vw / L)

        # what the compiled MuJoCo loop reads instead of calling law (sgenv.mujoco_loop:
        # the same arithmetic in numba), and whose low-pass state it carries on
        law.terms = (  # type: ignore[attr-defined]
            r00, r01, r02, r10, r11, r12, r20, r21, r22, t0, t1, t2,
            float(n_af), L, alpha, float(kf), float(limit),
        )  # fmt: skip
        law.controller = self  # type: ignore[attr-defined]
        return law


def physics_steps(duration: float, time_step: float) -> int:
    """The physics steps that hold a command for ``duration`` s: ``round(duration /
    time_step)``, at least one (a control period, a bridge command or its slices)."""
    return max(1, int(round(duration / time_step)))


def execute(
    sim: SharedGraspSim,
    controller: HybridForceVelocityController,
    command: Hfvc,
    period: float = DEFAULT_CONTROL_PERIOD,
    *,
    record: list[SimState] | None = None,
) -> SimState:
    """Hold one HFVC for ``period`` seconds of physics and return the final state.

    Runs ``round(period / time_step)`` (at least one) steps; each reads the wrist
    sensor, updates the controller and steps the simulator.

    Parameters
    ----------
    record : list, optional
        If given, the full :class:`SimState` after every step is appended (slow:
        a state costs a contact query).
    """
    steps = physics_steps(period, sim.time_step)
    step, update, wrench = sim.step, controller.update, sim.hand_wrench_tuple  # bound once
    if record is None:
        sim.hold(controller.law(command), steps)  # the loop below in one call, to the bit
        return sim.state()
    for _ in range(steps):
        step(update(command, wrench()))
        record.append(sim.state())
    return sim.state()
