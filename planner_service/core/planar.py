"""Planar rigid-body helpers shared by the planner and the simulator (docs/method.md §1, §4).

One implementation of each small formula the method and the environment both use:

* :func:`rotation` -- the 2x2 rotation ``R(θ)``;
* :func:`adjoint` -- the planar adjoint of a pose, mapping twists between frames
  (its transpose maps wrenches the other way);
* :func:`cross` -- the planar cross product ``p × d`` (the torque of a force ``d``
  at ``p``), :func:`z_cross` -- ``ω ẑ × v`` (the velocity a rotation adds at a point);
* :func:`twist_scaling`, :func:`wrench_scaling` (the matrices ``D``, ``D⁻¹``),
  :func:`scale_twist`, :func:`scale_wrench` (the same, row-wise) -- the change to the
  scaled units ``(vx, vy, L ω)`` and ``(fx, fy, τ / L)`` of docs/method.md §4;
* :func:`integrate_body_twist` -- the pose after moving with a constant body twist
  (the exponential map of SE(2)).

Conventions: a twist is ``(vx, vy, ω)``, a wrench ``(fx, fy, τ)``, a pose
``(position, angle)`` of a frame B in a frame A maps B coordinates to A:
``p_A = position + R(angle) p_B``. Every docstring carries a small example that can
be checked by hand, in the manner of Lynch & Park, *Modern Robotics*.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = [
    "adjoint",
    "cross",
    "integrate_body_twist",
    "rotation",
    "scale_twist",
    "scale_wrench",
    "twist_scaling",
    "wrench_scaling",
    "z_cross",
]

#: Below this rotation (rad) in one step, :func:`integrate_body_twist` uses the series
#: of ``sin φ / ω`` and ``(1 − cos φ) / ω``: their first neglected terms are φ⁴/120 and
#: φ³/24 relative, i.e. < 1e-37 here, and the closed form would divide by ω ~ 0.
SERIES_ANGLE = 1e-9


def rotation(angle: float) -> np.ndarray:
    """The rotation ``R(θ) = [[cos θ, −sin θ], [sin θ, cos θ]]`` (a fresh (2, 2) array).

    Parameters
    ----------
    angle : float
        θ (rad, counter-clockwise).

    Examples
    --------
    A quarter turn maps x̂ to ŷ, and two quarter turns compose to a half turn,
    ``R(α) R(β) = R(α + β)``:

    >>> np.allclose(rotation(math.pi / 2) @ [1.0, 0.0], [0.0, 1.0])
    True
    >>> np.allclose(rotation(0.5) @ rotation(0.25), rotation(0.75))
    True
    """
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def adjoint(position: np.ndarray | Sequence[float], angle: float) -> np.ndarray:
    """Planar adjoint ``Ad = [[R, (p_y, −p_x)ᵀ], [0, 0, 1]]`` of the pose ``(R(angle), p)``.

    For a frame B at ``p`` with angle θ in A, ``Ad @ v_B`` is the twist ``v_B``
    (given in B) expressed in A: the velocity of the body point at A's origin, in A
    axes, and the same ω. Its transpose maps a wrench given in A to B
    (``f_B = Adᵀ f_A``), so the power ``f_A · (Ad v_B) = (Adᵀ f_A) · v_B`` is the same
    in both frames.

    Parameters
    ----------
    position : array_like (2,)
        ``p``, B's origin in A (m).
    angle : float
        B's angle in A (rad).

    Examples
    --------
    B at ``p = (1, 0)``, not rotated, spinning at ω = 1 about its own origin:
    ``v_B = (0, 0, 1)``. The body point at A's origin is at ``−p`` from B's origin,
    so it moves with ``ω ẑ × (−p) = (0, −1)``:

    >>> adjoint([1.0, 0.0], 0.0) @ [0.0, 0.0, 1.0]
    array([ 0., -1.,  1.])
    """
    c, s = math.cos(angle), math.sin(angle)
    px, py = float(position[0]), float(position[1])
    return np.array([[c, -s, py], [s, c, -px], [0.0, 0.0, 1.0]])


def cross(p: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Planar cross product ``p × d = p_x d_y − p_y d_x`` (row-wise over the last axis).

    The torque about the origin of a force ``d`` applied at ``p``; the third entry
    ``p × d`` of a contact screw ``[d; p × d]``.

    Examples
    --------
    A unit force along ŷ at ``(2, 0)`` turns counter-clockwise with lever arm 2:

    >>> float(cross([2.0, 0.0], [0.0, 1.0]))
    2.0
    """
    p = np.asarray(p, dtype=float)
    d = np.asarray(d, dtype=float)
    return p[..., 0] * d[..., 1] - p[..., 1] * d[..., 0]


def z_cross(v: np.ndarray, w: float) -> np.ndarray:
    """``w ẑ × v = w (−v_y, v_x)``: the velocity a rotation at rate ``w`` adds at offset ``v``.

    Examples
    --------
    Spinning at 2 rad/s, the point 1 m along x̂ moves at 2 m/s along ŷ:

    >>> z_cross(np.array([1.0, 0.0]), 2.0)
    array([-0.,  2.])
    """
    return np.array([-w * v[1], w * v[0]])


def twist_scaling(characteristic_length: float) -> np.ndarray:
    """``D = diag(1, 1, L)``: scaled twist ``= D`` · twist, scaled wrench ``= D⁻¹`` · wrench.

    A row ``r`` acting on scaled twists acts on original twists as ``r D``
    (:func:`scale_twist` of the row); a row acting on scaled wrenches acts on
    original wrenches as ``r D⁻¹`` (:func:`scale_wrench` of the row).

    Examples
    --------
    >>> twist_scaling(0.5)
    array([[1. , 0. , 0. ],
           [0. , 1. , 0. ],
           [0. , 0. , 0.5]])
    """
    return np.array(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, characteristic_length)))


def wrench_scaling(characteristic_length: float) -> np.ndarray:
    """``D⁻¹ = diag(1, 1, 1/L)``: scaled wrench ``= D⁻¹`` · wrench (see :func:`twist_scaling`).

    Examples
    --------
    Scaling a twist and a wrench leaves their power unchanged, ``(D⁻¹ f) · (D v) = f · v``:

    >>> f, v = np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0])
    >>> float((wrench_scaling(0.5) @ f) @ (twist_scaling(0.5) @ v)), float(f @ v)
    (32.0, 32.0)
    """
    return np.array(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0 / characteristic_length)))


def scale_twist(x: np.ndarray, characteristic_length: float) -> np.ndarray:
    """Multiply the angular (third) component by ``L``, row-wise: ``x D`` (docs/method.md §4).

    Maps a twist ``(vx, vy, ω)`` to scaled units ``(vx, vy, L ω)``, and a row acting
    on scaled twists to the same row acting on original twists.

    Examples
    --------
    With ``L = 0.5`` a spin of 2 rad/s is a scaled speed of 1 m/s, and the scaled
    row ``(0, 0, 1)`` (``L ω``) reads ``0.5 ω`` on the original twist:

    >>> scale_twist(np.array([0.1, 0.0, 2.0]), 0.5)
    array([0.1, 0. , 1. ])
    """
    return np.asarray(x, dtype=float) * np.array([1.0, 1.0, characteristic_length])


def scale_wrench(x: np.ndarray, characteristic_length: float) -> np.ndarray:
    """Multiply the torque (third) component by ``1 / L``, row-wise: ``x D⁻¹`` (docs/method.md §4).

    Maps a wrench ``(fx, fy, τ)`` to scaled units ``(fx, fy, τ / L)``, a row acting
    on original twists to the same row on scaled twists (the contact rows of
    :mod:`planner_service.core.contacts`), and a row acting on scaled wrenches to the
    row on original wrenches.
    Scaled power is original power: ``scale_wrench(f) · scale_twist(v) = f · v``.

    Examples
    --------
    With ``L = 0.5`` a torque of 1 N m is a scaled force of 2 N:

    >>> scale_wrench(np.array([3.0, 0.0, 1.0]), 0.5)
    array([3., 0., 2.])
    """
    return np.asarray(x, dtype=float) * np.array([1.0, 1.0, 1.0 / characteristic_length])


def integrate_body_twist(
    x: float, y: float, angle: float, vx: float, vy: float, w: float, dt: float
) -> tuple[float, float, float]:
    """Pose after moving for ``dt`` with the constant body twist ``(vx, vy, w)`` (exact on SE(2)).

    Plain floats (a simulator calls it every physics step).

    Parameters
    ----------
    x, y, angle : float
        Start pose in W.
    vx, vy, w : float
        Body twist, in the moving frame (m/s, rad/s).
    dt : float
        Duration (s).

    Returns
    -------
    tuple of float
        ``(x, y, angle)`` at the end.

    Examples
    --------
    Driving forward at 1 m/s while turning at π/2 rad/s for 1 s traces a quarter
    circle of radius 2/π: from the origin facing x̂ to ``(2/π, 2/π)`` facing ŷ:

    >>> [round(v, 12) for v in integrate_body_twist(0, 0, 0, 1.0, 0.0, math.pi / 2, 1.0)]
    [0.636619772368, 0.636619772368, 1.570796326795]
    """
    phi = w * dt
    if abs(phi) < SERIES_ANGLE:  # series of sin(phi)/w and (1 - cos(phi))/w
        a, b = dt * (1.0 - phi * phi / 6.0), dt * phi / 2.0
    else:
        a, b = math.sin(phi) / w, (1.0 - math.cos(phi)) / w
    lx, ly = a * vx - b * vy, b * vx + a * vy  # displacement in the start frame
    c, s = math.cos(angle), math.sin(angle)
    return x + c * lx - s * ly, y + s * lx + c * ly, angle + phi
