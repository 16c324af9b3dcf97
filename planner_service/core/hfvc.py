"""The hybrid force-velocity control (HFVC), one type for every layer (paper eq. hfvc).

An HFVC splits the hand's twist/wrench space, in the scaled units of docs/method.md
§4 (twist ``(vx, vy, L ω)``, wrench ``(fx, fy, τ / L)``), into ``n_af``
force-controlled and ``n_av = 3 − n_af`` velocity-controlled directions: the rows
of the orthonormal ``R_a``, force rows first. In original units the goals are::

    force_rows    @ f_H = eta_af      force_rows    = R_a[:n_af] D⁻¹
    velocity_rows @ v_H = omega_av    velocity_rows = R_a[n_af:] D,   D = diag(1, 1, L)

with ``f_H`` the robot's wrench on the hand and ``v_H`` the hand's body twist, both in H.

:class:`Hfvc` is what every layer passes around:

* the planner: :func:`planner_service.core.hybrid_servoing.hybrid_servoing` builds the
  velocity half (``η_af = 0``), Procedure WrenchStamping completes it with
  ``dataclasses.replace(hfvc, eta_af=...)``;
* the controller (:mod:`sgenv.control`) executes one for a control period;
* the environment's padded Dict action is a view of it (:meth:`Hfvc.to_action`,
  :meth:`Hfvc.from_action`);
* its JSON form (the ``hfvc`` object of ``planner-service select --json`` and of the
  service's replies) is :meth:`Hfvc.to_dict` / :meth:`Hfvc.from_dict`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from planner_service.core.fields import from_fields
from planner_service.core.planar import scale_twist, scale_wrench, twist_scaling, wrench_scaling

__all__ = ["ACTION_KEYS", "ORTHONORMAL_TOLERANCE", "PLANAR_DIM", "Hfvc"]

#: Twist/wrench dimension of the planar problem.
PLANAR_DIM = 3

#: ``R_a`` given from outside (an action, a wire message) must satisfy
#: ``max |R_a R_aᵀ − I| <=`` this. The planner builds ``R_a`` from orthonormal bases
#: (round-off ~1e-15); JSON with ~10 printed digits is off by ~1e-10. 1e-6 accepts
#: both and rejects any genuinely non-orthonormal matrix.
ORTHONORMAL_TOLERANCE = 1e-6

#: Keys of the padded Dict action (:meth:`Hfvc.to_action`).
ACTION_KEYS = ("R_a", "n_af", "omega_av", "eta_af")


def _fail(field: str, problem: str) -> ValueError:
    return ValueError(f"Hfvc.{field}: {problem}")


#: Distinct scaling lengths whose ``D``, ``D⁻¹`` are kept (:func:`_scalings`): a run
#: plans with one or a few ``L``.
_SCALING_CACHE_SIZE = 16


@lru_cache(maxsize=_SCALING_CACHE_SIZE)
def _scalings(characteristic_length: float) -> tuple[np.ndarray, np.ndarray]:
    """``(D, D⁻¹)`` of ``L``, read-only (shared by every HFVC of that ``L``)."""
    d, d_inv = twist_scaling(characteristic_length), wrench_scaling(characteristic_length)
    d.flags.writeable = False
    d_inv.flags.writeable = False
    return d, d_inv


@dataclass(frozen=True, eq=False)
class Hfvc:
    """A hybrid force-velocity control (paper eq. hfvc; see the module docstring).

    Attributes
    ----------
    n_af, n_av : int
        Force- and velocity-controlled dimensions (``n_af + n_av = 3``).
    R_a : (3, 3)
        Scaled, orthonormal; force rows first.
    velocity_rows : (n_av, 3)
        In original units: ``velocity_rows @ v_H = omega_av`` (v_H = (vx, vy, ω) in H).
    omega_av : (n_av,)
        Velocity targets (scaled, m/s): ``R_a[n_af:] @ v_scaled = omega_av``.
    force_rows : (n_af, 3)
        In original units: ``force_rows @ f_H = eta_af`` (f_H = (fx, fy, τ) in H, the
        robot's wrench on the hand).
    eta_af : (n_af,)
        Force targets (scaled, N): ``R_a[:n_af] @ f_scaled = eta_af``.
    """

    n_af: int
    n_av: int
    R_a: np.ndarray
    velocity_rows: np.ndarray
    omega_av: np.ndarray
    force_rows: np.ndarray
    eta_af: np.ndarray

    # ------------------------------------------------------------ construction
    @classmethod
    def from_scaled(
        cls,
        R_a: Any,
        n_af: int,
        omega_av: Any,
        eta_af: Any,
        characteristic_length: float,
        *,
        validate: bool = True,
    ) -> Hfvc:
        """The HFVC of a scaled split ``R_a``, its targets and the scaling length ``L``.

        Parameters
        ----------
        R_a : array_like (3, 3)
            Orthonormal, force rows first.
        n_af : int
            0..3.
        omega_av : array_like (3 − n_af,)
        eta_af : array_like (n_af,)
        characteristic_length : float
            ``L`` (m) of the scaling, for ``velocity_rows`` and ``force_rows``.
        validate : bool
            Check shapes, finiteness and orthonormality (within
            :data:`ORTHONORMAL_TOLERANCE`); callers whose ``R_a`` is orthonormal by
            construction (hybrid servoing) skip it.

        Raises
        ------
        ValueError
            ``"Hfvc.<field>: <problem>"`` (one line), when ``validate``.
        """
        R = np.array(R_a, dtype=float)
        omega = np.array(omega_av, dtype=float).reshape(-1)
        eta = np.array(eta_af, dtype=float).reshape(-1)
        if validate:
            if R.shape != (PLANAR_DIM, PLANAR_DIM) or not np.all(np.isfinite(R)):
                raise _fail("R_a", f"must be a finite 3x3 matrix, got shape {R.shape}")
            if isinstance(n_af, bool) or int(n_af) != n_af or not 0 <= int(n_af) <= PLANAR_DIM:
                raise _fail("n_af", f"must be an integer in 0..3, got {n_af!r}")
            err = float(np.max(np.abs(R @ R.T - np.eye(PLANAR_DIM))))
            if err > ORTHONORMAL_TOLERANCE:
                raise _fail(
                    "R_a",
                    f"must be orthonormal (|R R^T - I| = {err:.3g} > {ORTHONORMAL_TOLERANCE:g})",
                )
            n = int(n_af)
            if omega.shape != (PLANAR_DIM - n,) or not np.all(np.isfinite(omega)):
                raise _fail(
                    "omega_av", f"must be {PLANAR_DIM - n} finite numbers, got {omega.tolist()}"
                )
            if eta.shape != (n,) or not np.all(np.isfinite(eta)):
                raise _fail("eta_af", f"must be {n} finite numbers, got {eta.tolist()}")
        n = int(n_af)
        d, d_inv = _scalings(float(characteristic_length))
        # Rows as matrix products R D and R D⁻¹ (not scale_twist/scale_wrench of the rows):
        # the same numbers, and the same signs of zero (-0.0 * 1 + 0.0 * 0 = 0.0) as the
        # planner's JSON has always had.
        if validate or cls is not Hfvc:
            return cls(n, PLANAR_DIM - n, R, R[n:] @ d, omega, R[:n] @ d_inv, eta)
        # The planner's path (one HFVC per solved mode): the fields written straight into
        # the new object, as __init__ would (a frozen dataclass's __init__ sets each
        # through object.__setattr__; Hfvc has no __post_init__), at a third of the cost.
        fields = {
            "n_af": n,
            "n_av": PLANAR_DIM - n,
            "R_a": R,
            "velocity_rows": R[n:] @ d,
            "omega_av": omega,
            "force_rows": R[:n] @ d_inv,
            "eta_af": eta,
        }
        return from_fields(Hfvc, fields)

    @classmethod
    def velocity(cls, twist: Any, characteristic_length: float) -> Hfvc:
        """Pure velocity control (``n_af = 0``, ``R_a = I``) of the hand body twist (vx, vy, ω) in H."""
        L = float(characteristic_length)
        return cls.from_scaled(np.eye(PLANAR_DIM), 0, scale_twist(twist, L), np.zeros(0), L)

    @classmethod
    def force(cls, wrench: Any, characteristic_length: float) -> Hfvc:
        """Pure force control (``n_af = 3``, ``R_a = I``) of the robot's wrench (fx, fy, τ) on the hand in H."""
        L = float(characteristic_length)
        return cls.from_scaled(
            np.eye(PLANAR_DIM), PLANAR_DIM, np.zeros(0), scale_wrench(wrench, L), L
        )

    # ------------------------------------------------------------ scaled views
    @property
    def scaled_force_rows(self) -> np.ndarray:
        """``R_a^(af)``: the first ``n_af`` rows of ``R_a`` (scaled wrench)."""
        return self.R_a[: self.n_af]

    @property
    def scaled_velocity_rows(self) -> np.ndarray:
        """``R_a^(av)``: the last ``n_av`` rows of ``R_a`` (scaled twist)."""
        return self.R_a[self.n_af :]

    def velocity_constraint(self) -> np.ndarray:
        """``C_v = [0, R_a^(av)]`` on the scaled ``V = [v_O; v_H]`` (paper eq. v command)."""
        return np.hstack((np.zeros((self.n_av, PLANAR_DIM)), self.scaled_velocity_rows))

    # ------------------------------------------------------------ JSON form
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the ``hfvc`` object of ``planner-service select --json``)."""
        return {
            "n_af": self.n_af,
            "n_av": self.n_av,
            "R_a": self.R_a.tolist(),
            "velocity_rows": self.velocity_rows.tolist(),
            "omega_av": self.omega_av.tolist(),
            "force_rows": self.force_rows.tolist(),
            "eta_af": self.eta_af.tolist(),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Hfvc:
        """Inverse of :meth:`to_dict` (input assumed validated)."""
        return cls(
            n_af=int(d["n_af"]),
            n_av=int(d["n_av"]),
            R_a=np.array(d["R_a"], dtype=float).reshape(3, 3),
            velocity_rows=np.array(d["velocity_rows"], dtype=float).reshape(-1, 3),
            omega_av=np.array(d["omega_av"], dtype=float).reshape(-1),
            force_rows=np.array(d["force_rows"], dtype=float).reshape(-1, 3),
            eta_af=np.array(d["eta_af"], dtype=float).reshape(-1),
        )

    # ------------------------------------------------------------ padded action
    def to_action(self) -> dict[str, Any]:
        """The environment's fixed-shape Dict action: ``omega_av`` and ``eta_af`` padded to 3.

        ``{"R_a": (3, 3), "n_af": int, "omega_av": (3,), "eta_af": (3,)}``; entries
        ``omega_av[:n_av]`` and ``eta_af[:n_af]`` are used, the rest are 0.
        """
        omega, eta = np.zeros(PLANAR_DIM), np.zeros(PLANAR_DIM)
        omega[: self.n_av] = self.omega_av
        eta[: self.n_af] = self.eta_af
        return {
            "R_a": np.array(self.R_a, dtype=np.float64),
            "n_af": int(self.n_af),
            "omega_av": omega,
            "eta_af": eta,
        }

    @classmethod
    def from_action(cls, action: Mapping[str, Any], characteristic_length: float) -> Hfvc:
        """Inverse of :meth:`to_action`: drop the padding (validated by :meth:`from_scaled`).

        The environment checks the action against its space first
        (:func:`sgenv.env.parse_action`).
        """
        n_af = int(action["n_af"])
        omega = np.asarray(action["omega_av"], dtype=float).reshape(-1)
        eta = np.asarray(action["eta_af"], dtype=float).reshape(-1)
        return cls.from_scaled(
            action["R_a"], n_af, omega[: PLANAR_DIM - n_af], eta[:n_af], characteristic_length
        )
