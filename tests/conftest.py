"""Test-session set-up: numba's on-disk cache filled once, before any test starts a process.

The compiled kernels (planner_service/core/_jit.py) and the MuJoCo period loop
(sgenv/mujoco_loop.py) are cached on disk. On a fresh checkout the cache is empty, and
every process that compiles before it is filled compiles everything itself: the
gymnasium ``AsyncVectorEnv`` test's two sub-envs and the ``--workers 2`` commands of the
README each spent a minute or more of CPU compiling the same code side by side. One
process that plans a bundled scene and holds a MuJoCo period first fills the cache; the
test processes (this one included) then load from it. It runs in its own process so that
this one keeps its own compile policy (``PLANNER_SERVICE_JIT``, lazy by default) and the
tests see it as they would without this step. With a warm cache it takes about a second.
"""

from __future__ import annotations

import subprocess
import sys

_FILL_CACHE = """
from planner_service.core.local import LocalPlanner
LocalPlanner().warm_up()
from planner_service.core.scene import load_scene
from sgenv.control import HybridForceVelocityController
from sgenv.mujoco_loop import compile_hold
from sgenv.sim import SharedGraspSim, SimConfig
from planner_service.core.hfvc import Hfvc
if compile_hold():
    sim = SharedGraspSim(load_scene("cube-palm"), SimConfig(engine="mujoco"))
    sim.hold(HybridForceVelocityController.for_sim(sim).law(Hfvc.velocity([0.0, 0.0, 0.0], 0.05)), 1)
"""

# The warm-up may compile everything (about 1.5 min of CPU on 2 cores); a hung one must
# not hold the session (the tests would then compile as they go).
FILL_CACHE_TIMEOUT_S = 600


def pytest_sessionstart(session) -> None:  # noqa: ANN001 (pytest's hook signature)
    try:
        done = subprocess.run(
            [sys.executable, "-c", _FILL_CACHE],
            capture_output=True,
            text=True,
            timeout=FILL_CACHE_TIMEOUT_S,
        )
    except subprocess.TimeoutExpired:
        print("conftest: the compile cache warm-up timed out; tests compile as they go")
        return
    if done.returncode != 0:  # the tests that use the kernels will say what is wrong
        print(f"conftest: the compile cache warm-up failed:\n{done.stderr}")
