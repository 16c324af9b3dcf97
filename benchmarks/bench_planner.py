"""Planner speed: medians on this machine (not run by the tests).

    python benchmarks/bench_planner.py [--repeats N]

Measures, in-process: Algorithm 1 on every bundled scene — cold (replan caches
cleared before each call), a replan after a pose change (the hand moved, same
contacts and μ: the hand group is reused) and the same request again —, Φ_g of one mode, Procedure WrenchStamping of one
mode, the enumeration of one group of MAX_CONTACTS_PER_GROUP contacts (the largest
a scene may have); and ``planner-service select cube-palm --json`` as a fresh process (whose kernels run
interpreted: planner_service/core/_jit.py), also with ``PLANNER_SERVICE_JIT=eager``
(numba loaded) for comparison.
Targets (issue 12): Algorithm 1 on cube-palm <= 0.25 ms, every bundled scene
<= 0.15 ms, a replan after a pose change <= 0.1 ms, fresh process <= 1.0 s. The authors' MATLAB: ~1.7 s for Algorithm 1; C++: ~17 ms
per wrench-stamping call.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import time

import numpy as np
from timing import median_time

from planner_service.core._jit import compile_kernels
from planner_service.core.cones import intersect_cones
from planner_service.core.contacts import ContactSystem
from planner_service.core.margins import geometric_margin
from planner_service.core.modes import GROUP_CACHE_SIZE, GroupModes
from planner_service.core.planner import analyze, select, stamp
from planner_service.core.scene import (
    MAX_CONTACTS_PER_GROUP,
    Scene,
    example_names,
    load_scene,
    scene_from_dict,
    scene_to_dict,
)
from planner_service.core.wrench_stamping import clear_caches


def _moved(scene: Scene, dx: float) -> Scene:
    """``scene`` with the hand moved by ``dx`` along x and turned by ``10 dx`` rad."""
    d = scene_to_dict(scene)
    d["hand"]["position"] = [d["hand"]["position"][0] + dx, d["hand"]["position"][1]]
    d["hand"]["angle"] = d["hand"]["angle"] + 10 * dx
    return scene_from_dict(d)


def largest_group() -> ContactSystem:
    """MAX_CONTACTS_PER_GROUP environment contacts with distinct normals (a fan
    around up), one hand contact: the worst case the scene format admits per group."""
    k = MAX_CONTACTS_PER_GROUP
    angles = np.pi / 2 + np.linspace(-0.6, 0.6, k)
    return ContactSystem.from_arrays(
        hand_position=np.array([0.0, 0.1]),
        hand_angle=0.0,
        env_positions=np.c_[np.linspace(-0.05, 0.05, k), np.zeros(k)],
        env_normals=np.c_[np.cos(angles), np.sin(angles)],
        env_friction=np.full(k, 0.3),
        hand_positions=np.zeros((1, 2)),
        hand_normals=np.array([[0.0, -1.0]]),
        hand_friction=np.ones(1),
    )


#: The issue-12 targets of the in-process figures (s), and of the fresh process.
TARGET_CUBE_PALM = 0.25e-3
TARGET_SCENE = 0.15e-3
TARGET_REPLAN = 0.1e-3
TARGET_PROCESS = 1.0


def _verdict(t: float, target: float) -> str:
    """``"<= target met"`` or ``"<= target MISSED"`` (the target in ms below 1 s)."""
    shown = f"{target:g} s" if target >= 1.0 else f"{target * 1e3:g} ms"
    return f"<= {shown:8s} {'met' if t <= target else 'MISSED'}"


def kernel_times(repeats: int) -> None:
    """Print the compiled kernels of a cold ``select`` one by one (cube-palm; as called
    from Python, so each figure includes its call's argument and result conversion)."""
    from planner_service.core import batch
    from planner_service.core.cones import TOL
    from planner_service.core.hybrid_servoing import EIGEN_TOL, RANK_TOL, _servo
    from planner_service.core.modes import _contiguous, _group_data_flat
    from planner_service.core.wrench_stamping import _stamps, scaled_goal

    scene = load_scene("cube-palm")
    a = analyze(scene)
    s = a.system
    groups = {
        "env": (s.env_normal, s.env_tangent, s.env_edges),
        "hand": (s.hand_normal, s.hand_tangent, s.hand_edges),
    }
    for name, (n, t, e) in groups.items():
        rows = (_contiguous(n), _contiguous(t), _contiguous(e, (-1, 2, 3)))
        dt = median_time(lambda r=rows: _group_data_flat(*r, MAX_CONTACTS_PER_GROUP, TOL), repeats)
        print(f"{'  kernel _group_data (cube-palm, ' + name + ')':48s} {dt * 1e6:10.1f} µs")
    env, hand = a.space.env, a.space.hand
    af = (env.index["f" * s.n_env], hand.index["f" * s.n_hand])
    packed = (env.wrench_cones.packed, hand.wrench_cones.packed)
    dt = median_time(lambda: batch.analyze_groups(*packed, *af, TOL), repeats)
    print(f"{'  kernel _analyze (cube-palm)':48s} {dt * 1e6:10.1f} µs")
    G, b = scaled_goal(scene.goal.G_array, scene.goal.b_array, s.characteristic_length)
    asked = np.ones(a.arrays.feasible.shape[0], np.bool_)
    dt = median_time(lambda: _stamps(a, G, b, asked), repeats)
    print(f"{'  kernel _stamp_modes (cube-palm)':48s} {dt * 1e6:10.1f} µs")
    N = np.ascontiguousarray(a.space.constraints("slff")[0])
    dt = median_time(lambda: _servo(N, G, b, RANK_TOL, EIGEN_TOL), repeats)
    print(f"{'  kernel _servo (cube-palm, slff)':48s} {dt * 1e6:10.1f} µs")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--process-repeats", type=int, default=7)
    args = parser.parse_args()
    compile_kernels()  # in-process figures are of the compiled kernels

    print(f"load average (uptime): {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{'benchmark':48s} {'median':>12s}   target")
    for name in example_names():
        scene = load_scene(name)

        def cold(scene: Scene = scene) -> None:
            clear_caches()  # a scene never seen: nothing to reuse
            select(scene)

        t = median_time(cold, args.repeats)
        target = TARGET_CUBE_PALM if name == "cube-palm" else TARGET_SCENE
        label = "Algorithm 1 (select, cold) " + name
        print(f"{label:48s} {t * 1e3:10.3f} ms   {_verdict(t, target)}")
        # More distinct hand poses than the cache keeps: every call is a new pose.
        moved = [_moved(scene, 0.0002 * k) for k in range(4 * GROUP_CACHE_SIZE)]
        state = {"k": 0}

        def replan(moved: list[Scene] = moved, state: dict[str, int] = state) -> None:
            state["k"] = (state["k"] + 1) % len(moved)  # same contacts and μ, new pose
            select(moved[state["k"]])

        t = median_time(replan, args.repeats)
        label = "  replan after a pose change " + name
        print(f"{label:48s} {t * 1e3:10.3f} ms   {_verdict(t, TARGET_REPLAN)}")
        t = median_time(lambda scene=scene: select(scene), args.repeats)
        print(f"{'  the same request again ' + name:48s} {t * 1e3:10.3f} ms")

    scene = load_scene("cube-palm")
    a = analyze(scene)
    e, h = a.space.wrench_cones("slff")
    cm = intersect_cones(e, h)
    t = median_time(lambda: geometric_margin(e, h, cm), args.repeats, 20)
    print(f"{'Φ_g of one mode (slff, C_m given)':48s} {t * 1e6:10.1f} µs")
    t = median_time(lambda: geometric_margin(e, h), args.repeats, 20)
    print(f"{'Φ_g of one mode (slff, incl. C_e ∩ C_h)':48s} {t * 1e6:10.1f} µs")
    t = median_time(lambda: stamp(scene, "slff"), args.repeats)
    print(f"{'WrenchStamping(slff) incl. analysis':48s} {t * 1e3:10.3f} ms")
    big = largest_group()
    t = median_time(
        lambda: GroupModes.build(big.env_normal, big.env_tangent, big.env_edges), args.repeats
    )
    label = f"modes + cones of one group of {MAX_CONTACTS_PER_GROUP} contacts"
    print(f"{label:48s} {t * 1e3:10.3f} ms")
    kernel_times(args.repeats)

    exe = shutil.which("planner-service") or str(
        __import__("pathlib").Path(sys.executable).with_name("planner-service")
    )
    cmd = [exe, "select", "cube-palm", "--json"]
    subprocess.run(cmd, check=True, capture_output=True)  # warm the numba cache
    samples = []
    for _ in range(args.process_repeats):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        samples.append(time.perf_counter() - t0)
    t = statistics.median(samples)
    label = "planner-service select cube-palm --json (process)"
    print(f"{label:48s} {t:10.3f} s    {_verdict(t, TARGET_PROCESS)}")
    env = dict(os.environ, PLANNER_SERVICE_JIT="eager")
    samples = []
    for _ in range(args.process_repeats):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, env=env)
        samples.append(time.perf_counter() - t0)
    label = "  the same, compiled (PLANNER_SERVICE_JIT=eager)"
    print(f"{label:48s} {statistics.median(samples):10.3f} s")


if __name__ == "__main__":
    main()
