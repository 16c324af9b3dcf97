"""The MuJoCo world's control-period loop compiled: :meth:`sgenv.mujoco_sim.MujocoWorld.hold` in numba.

One call runs a control period's physics steps -- per step the wrist reading, the
hybrid force-velocity law (:meth:`sgenv.control.HybridForceVelocityController.law`),
the hand reference's integration, the hand's velocity servo, the table corners'
explicit sliding friction (:meth:`sgenv.mujoco_sim.MujocoWorld._sliding_friction`)
and ``mj_step`` -- with the same arithmetic in the same order as the Python loop, so
the same trajectory to the bit (tests/test_mujoco.py compares every field of both).
``mj_step`` is MuJoCo's C function, called from the compiled code by name: the
shared library the ``mujoco`` package ships is made visible to numba's linker
(:func:`llvmlite.binding.load_library_permanently`), so the compiled loop is cached
on disk like the planner's kernels (the bindings' ``mujoco.mj_step`` does the same
call, plus the GIL's release and its error interception around it).

Python spends about 5 µs per step around a 4–6 µs ``mj_step`` on the bundled scenes;
compiled, the loop's own share is a fraction of a microsecond. After a compiled
period the measurement's contact reading is compiled too
(:meth:`sgenv.mujoco_sim.MujocoWorld.contact_sums`: ``d.contact`` summed into the
contacts of the moment, about 10 µs of Python less per period).

When it runs: like the planner's kernels (:mod:`planner_service.core._jit`), by
``PLANNER_SERVICE_JIT``: ``off`` never (the Python loop), ``eager`` from the first
period, ``lazy`` (default) once the Python loop has spent
:data:`~planner_service.core._jit.COMPILE_AFTER_SECONDS` in this process, so a short
run never pays numba's start-up (loading the cached loop costs about 0.3 s, a cold
compile a few seconds).
"""

from __future__ import annotations

import contextlib
import glob
import os
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np

from planner_service.core import _jit

__all__ = [
    "LAW",
    "STATE_SIZE",
    "compile_hold",
    "compiled_contacts",
    "compiled_hold",
    "interpreted",
    "is_compiled",
    "shared_library",
]

# Layout of the float arrays the loop reads and updates (MujocoWorld keeps one of each).
#: Length of ``state``: at 0 the hand reference (x, y, angle); at 3 and 6 the last two
#: hand rates (the current, then the one before: the wrist sensor's acceleration); at 9
#: the wrench applied at the object's centre (fx, fz, ty: MuJoCo's axes); at 12 the
#: push of the next step (scene fx, fy, tau); at 15 the first step's wrist reading
#: (flag, fx, fy, tau); at 19 the law's low-pass state (flag, fx, fy, tau); at 23 the
#: last step's hand target (flag, x, y, a, vx, vy, w). ``motion`` (8) holds the
#: constants of a step: the servo's gain per second, the hand's mass and inertia, the
#: wrist sensor's time step, the integration's series bound, the object's reach, the
#: explicit friction's speed (:data:`sgenv.mujoco_sim.EXPLICIT_SLIDING_SPEED`) and the
#: reference's integration step (``dt`` of ``hold``).
STATE_SIZE = 30
#: Length of ``law``: R_a's rows (9), the targets [eta_af; omega_av] (3), n_af, L, the
#: low-pass blend, the force gain and the largest force-loop speed.
LAW = 17

_lock = threading.Lock()
_loop: Any = None  # the compiled loop, once loaded
_contacts: Any = None  # its contact reading (_mujoco_kernel.contact_sums), loaded with it
_spent = 0.0  # seconds the Python loop has run in this process (the lazy policy)
_held_off = 0  # > 0 inside interpreted(): the Python loop whatever the policy


def shared_library() -> str:
    """Path of the MuJoCo shared library the ``mujoco`` package loaded."""
    import mujoco

    found = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))
    if not found:
        raise RuntimeError(f"no libmujoco.so* next to {mujoco.__file__}")
    return found[0]


def compiled_hold(python_seconds: float = 0.0) -> Any:
    """The compiled loop, or None while the policy runs the Python one.

    Parameters
    ----------
    python_seconds : float
        Time the caller's Python loop just spent, counted toward the ``lazy`` policy.
    """
    global _spent
    if _held_off:
        return None
    if _loop is not None:
        return _loop
    policy = _jit._policy()
    if policy == "off":
        return None
    _spent += python_seconds
    if policy == "lazy" and _spent <= _jit.COMPILE_AFTER_SECONDS:
        return None
    return _load()


def compile_hold() -> bool:
    """Switch this process to the compiled loop now (for long-running programs and
    benchmarks, as :func:`planner_service.core._jit.compile_kernels`); False when the
    policy is ``off``."""
    if _jit._policy() == "off":
        return False
    _load()
    return True


def is_compiled() -> bool:
    """Whether :meth:`MujocoWorld.hold <sgenv.mujoco_sim.MujocoWorld.hold>` runs the compiled loop now."""
    return _loop is not None and not _held_off


@contextlib.contextmanager
def interpreted() -> Iterator[None]:
    """Run the Python loop inside the block, whatever the policy (tests compare the two)."""
    global _held_off
    with _lock:
        _held_off += 1
    try:
        yield
    finally:
        with _lock:
            _held_off -= 1


def compiled_contacts() -> Any:
    """The compiled contact reading (:func:`sgenv._mujoco_kernel.contact_sums`), loaded
    with the loop (None before): :meth:`sgenv.mujoco_sim.MujocoWorld.contact_sums`
    uses it after a compiled loop."""
    return _contacts


def _load() -> Any:
    global _loop, _contacts
    with _lock:
        if _loop is None:
            import llvmlite.binding as llvm

            llvm.load_library_permanently(shared_library())
            from sgenv import _mujoco_kernel

            _contacts = _mujoco_kernel.contact_sums
            _loop = _mujoco_kernel.hold_loop
    return _loop


def pack_law(terms: tuple[float, ...]) -> np.ndarray:
    """The ``law`` array of the loop from :meth:`HybridForceVelocityController.law`'s ``terms``."""
    out = np.array(terms, dtype=np.float64)
    if out.shape != (LAW,):
        raise ValueError(f"law terms: expected {LAW} floats, got {out.shape}")
    return out
