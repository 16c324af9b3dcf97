"""Benchmark: simulated physics steps per second of sgenv.sim + sgenv.control.

Measures, for each scene, the median over repeats of

* ``physics``   -- bare ``pybullet.stepSimulation`` of the built world,
* ``control``   -- one HFVC command executed step by step (sensor read,
  controller update, motor command, physics step),
* ``env-like``  -- ``control`` plus one full :meth:`SharedGraspSim.state`
  measurement per control period (0.02 s), the work a Gymnasium env does
  without the planner,

and prints steps/s and the real-time factor (steps/s x time step). With
``--breakdown`` it also prints where one step's time goes (microseconds per
physics step, medians): the bare physics step, the motor command, the wrist
sensor read, the controller update, and a :meth:`SharedGraspSim.state` (contact
reading and observation) spread over the steps of a control period. The issue's
target is >= 20x real time for cube-palm *with the planner in the loop*; this
benchmark is the simulator's share of that budget.

The command is a representative contact-rich one: the hand presses down with
the scene's nominal force (force-controlled direction) while moving sideways at
2 cm/s with no rotation (velocity-controlled), after a 0.2 s settling press.

Usage::

    python benchmarks/bench_sim.py [--scene cube-palm ...]
        [--seconds 2.0] [--repeats 5] [--breakdown] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np
import pybullet

from planner_service.core.hfvc import Hfvc
from planner_service.core.scene import load_scene
from sgenv.control import DEFAULT_CONTROL_PERIOD, HybridForceVelocityController, execute
from sgenv.sim import SharedGraspSim, SimConfig

REAL_TIME_TARGET = 20.0  # x real time, issue "Speed"
SLIDE_SPEED = 0.02  # m/s, sideways hand speed of the benchmark command
SETTLE_SECONDS = 0.2  # initial press before timing
CONFIG = SimConfig()  # the engine under test (--engine; default pybullet)


def _commands(scene) -> tuple[Hfvc, Hfvc]:
    press = Hfvc.force(np.array([0.0, -scene.force_magnitude, 0.0]), scene.characteristic_length)
    rows = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    slide = Hfvc.from_scaled(
        rows,
        1,
        np.array([SLIDE_SPEED, 0.0]),
        np.array([-scene.force_magnitude]),
        scene.characteristic_length,
    )
    return press, slide


def _prepared(scene) -> tuple[SharedGraspSim, HybridForceVelocityController, Hfvc]:
    sim = SharedGraspSim(scene, CONFIG)
    ctl = HybridForceVelocityController.for_sim(sim)
    press, slide = _commands(scene)
    execute(sim, ctl, press, SETTLE_SECONDS)
    return sim, ctl, slide


def bench_physics(scene, steps: int) -> float:
    sim, _, _ = _prepared(scene)
    if sim.engine == "pybullet":
        client = sim.pybullet_ids["client"]
        t0 = time.perf_counter()
        for _ in range(steps):
            pybullet.stepSimulation(physicsClientId=client)
    else:  # the engine's bare step (MuJoCo: mj_step after setting the hand's velocity)
        world_step = sim.world.step
        t0 = time.perf_counter()
        for _ in range(steps):
            world_step()
    elapsed = time.perf_counter() - t0
    sim.close()
    return steps / elapsed


def bench_control(scene, steps: int, measure_every: int | None) -> float:
    sim, ctl, cmd = _prepared(scene)
    periods = max(1, steps // measure_every) if measure_every else 1
    per_period = measure_every or steps
    t0 = time.perf_counter()
    for _ in range(periods):
        for _ in range(per_period):
            sim.step(ctl.update(cmd, sim.hand_wrench_tuple()))
        if measure_every:
            sim.state()
    elapsed = time.perf_counter() - t0
    sim.close()
    return periods * per_period / elapsed


def _per_call_us(fn, calls: int) -> float:
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls * 1e6


def bench_breakdown(scene, steps: int, repeats: int) -> dict[str, float]:
    """Median microseconds per physics step of each part of a controlled step.

    The parts are timed in the benchmark's sliding state, each on its own (the
    motor command re-sends the last reference, the wrist read and the controller
    act on the last step's reading), so their sum is the step's cost up to the
    call overhead of :meth:`SharedGraspSim.step` itself.
    """
    sim, ctl, cmd = _prepared(scene)
    client = sim.pybullet_ids["client"]
    period_steps = int(round(DEFAULT_CONTROL_PERIOD / sim.time_step))
    wrench = sim.hand_wrench_tuple()
    still = [0.0, 0.0, 0.0]
    parts = {
        "physics (stepSimulation)": lambda: pybullet.stepSimulation(physicsClientId=client),
        "motor command": lambda: sim._command_hand(sim._reference, still),
        "wrist sensor read": sim._true_wrench,
        "controller update": lambda: ctl.update(cmd, wrench),
        "full controlled step": lambda: sim.step(ctl.update(cmd, sim.hand_wrench_tuple())),
    }
    out: dict[str, list[float]] = {name: [] for name in parts}
    out["state() per period / steps"] = []
    calls = max(1, steps // 4)
    for _ in range(repeats):
        for name, fn in parts.items():
            out[name].append(_per_call_us(fn, calls))
        out["state() per period / steps"].append(
            _per_call_us(sim.state, max(1, calls // period_steps)) / period_steps
        )
    sim.close()
    return {name: statistics.median(v) for name, v in out.items()}


def run(names: list[str], seconds: float, repeats: int) -> list[dict]:
    results = []
    for name in names:
        scene = load_scene(name)
        sim = SharedGraspSim(scene)
        dt = sim.time_step
        sim.close()
        steps = max(1, int(round(seconds / dt)))
        period_steps = int(round(DEFAULT_CONTROL_PERIOD / dt))
        cases = {
            "physics": lambda scene=scene, steps=steps: bench_physics(scene, steps),
            "control": lambda scene=scene, steps=steps: bench_control(scene, steps, None),
            "env-like": lambda scene=scene, steps=steps, n=period_steps: bench_control(
                scene, steps, n
            ),
        }
        for case, fn in cases.items():
            rates = [fn() for _ in range(repeats)]
            median = statistics.median(rates)
            results.append(
                {
                    "scene": name,
                    "case": case,
                    "steps_per_s": median,
                    "real_time_factor": median * dt,
                    "repeats": repeats,
                    "sim_seconds": steps * dt,
                    "spread": [min(rates), max(rates)],
                }
            )
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--scene", action="append", help="scene name(s); default cube-palm and finger-slide"
    )
    parser.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per repeat")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--engine", choices=["pybullet", "mujoco"], default="pybullet", help="physics engine"
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument(
        "--breakdown", action="store_true", help="also time the parts of one step (us per step)"
    )
    args = parser.parse_args(argv)
    if args.seconds <= 0 or args.repeats < 1:
        print("bench_sim: --seconds must be > 0 and --repeats >= 1", file=sys.stderr)
        return 2
    names = args.scene or ["cube-palm", "finger-slide"]
    global CONFIG
    CONFIG = SimConfig(engine=args.engine)
    if args.breakdown and args.engine != "pybullet":
        print(
            "bench_sim: --breakdown times PyBullet's parts (engine pybullet only)", file=sys.stderr
        )
        return 2
    results = run(names, args.seconds, args.repeats)
    breakdown = {}
    if args.breakdown:
        for name in names:
            scene = load_scene(name)
            with SharedGraspSim(scene) as sim:
                steps = max(1, int(round(args.seconds / sim.time_step)))
            breakdown[name] = bench_breakdown(scene, steps, args.repeats)
    if args.json:
        payload = {"results": results, "breakdown_us_per_step": breakdown}
        print(json.dumps(payload if breakdown else results, indent=2))
        return 0
    print(
        f"{'scene':<14}{'case':<10}{'steps/s (median)':>18}{'x real time':>13}{'min..max steps/s':>22}"
    )
    for r in results:
        lo, hi = r["spread"]
        print(
            f"{r['scene']:<14}{r['case']:<10}{r['steps_per_s']:>18.0f}{r['real_time_factor']:>13.2f}"
            f"{lo:>11.0f}..{hi:<10.0f}"
        )
    for name, parts in breakdown.items():
        print(f"{name}: microseconds per physics step (median)")
        for part, us in parts.items():
            print(f"  {part:<30}{us:>8.1f}")
    print(f"target: >= {REAL_TIME_TARGET:g}x real time (cube-palm, planner in the loop at 50 Hz)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
