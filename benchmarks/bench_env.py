"""Benchmark: planner-in-the-loop episodes per wall second (sgenv.loop).

For each scene/task, the median over repeats of whole episodes (reset + run to
the task's end) with

* ``env-only``  -- the same episode's commands replayed without planning (the
  simulator's share: physics, controller, measurement),
* ``local``     -- the planner in process (``LocalPlanner``),
* ``zenoh``     -- the planner server on a loopback Zenoh session in this
  process, queried through ``PlannerClient`` (what ``sgenv run`` does by default),

reporting control periods per second, physics steps per second and the
real-time factor (simulated seconds per wall second), plus the median planner
call time. On MuJoCo the compiled control-period loop (sgenv.mujoco_loop) is loaded
first, as a long run switches to it. Issue 12's targets for cube-palm: >= 30x real
time env-only (>= 100x on MuJoCo) and >= 20x with the Zenoh planner every period
(50 Hz); the script prints each as met or MISSED.

Usage::

    python benchmarks/bench_env.py [--task pivot-slide ...] [--repeats 5] [--json]
        [--engine pybullet|mujoco]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from typing import Literal, cast

from planner_service.core.wrench_stamping import clear_caches
from sgenv.env import SharedGraspEnv
from sgenv.loop import PlannerInTheLoop, open_planner, run_episode
from sgenv.physics import ENGINES
from sgenv.sim import SimConfig
from sgenv.tasks import get_task

REAL_TIME_TARGET = 20.0  # x real time with the planner every period (issue 12)
# x real time, physics and controller alone, per engine (issue 12)
ENV_ONLY_TARGET = {"pybullet": 30.0, "mujoco": 100.0}
Engine = Literal["pybullet", "mujoco"]  # SimConfig.engine (sgenv.physics.ENGINES)


def _episode(
    task: str, planner, engine: Engine = "pybullet"
) -> tuple[float, float, int, list[float], list]:
    env = SharedGraspEnv(get_task(task).scene, task, sim_config=SimConfig(engine=engine))
    # The actions the loop sent, for the env-only replay: the plans' HFVCs and, in a
    # period without a plan, the loop's hold or safe stop.
    actions: list = []
    env_step = env.step

    def recording_step(action):
        actions.append(action)
        return env_step(action)

    env.step = recording_step  # type: ignore[method-assign]
    # Every repeat is the same episode (seed 0): without this, its scenes of the moment
    # would be in the planner's caches from the first repeat on, and the figure that of
    # replaying a run, not of `sgenv run` (every period a scene never seen). The planner
    # runs in this process in both cases (the embedded Zenoh server plans the bundled
    # scenes in its own thread: inline_max_contacts).
    clear_caches()
    t0 = time.perf_counter()
    loop = PlannerInTheLoop(env, planner)
    loop.reset(seed=0)
    plan_ms = []
    while True:
        _, _, terminated, truncated, info = loop.step()
        plan_ms.append(info["plan_ms"])
        if terminated or truncated:
            break
    wall = time.perf_counter() - t0
    sim_time = env.state.time
    steps = env.steps
    env.close()
    return wall, sim_time, steps, plan_ms, actions


def _env_only(task: str, actions: list, engine: Engine = "pybullet") -> tuple[float, float, int]:
    env = SharedGraspEnv(get_task(task).scene, task, sim_config=SimConfig(engine=engine))
    t0 = time.perf_counter()
    env.reset(seed=0)
    for action in actions:
        env.step(action)
    wall = time.perf_counter() - t0
    sim_time, steps = env.state.time, env.steps
    env.close()
    return wall, sim_time, steps


def run(tasks: list[str], repeats: int, engine: Engine = "pybullet") -> list[dict]:
    if engine == "mujoco":  # the steady state of a long run: the compiled period loop
        from sgenv.mujoco_loop import compile_hold

        compile_hold()
    results = []
    for task in tasks:
        per_case: dict[str, list[tuple[float, float, int, list[float]]]] = {
            "local": [],
            "zenoh": [],
        }
        actions: list = []
        for case, spec in (("local", "local"), ("zenoh", None)):
            with open_planner(spec) as planner:
                run_episode(
                    SharedGraspEnv(get_task(task).scene, task, sim_config=SimConfig(engine=engine)),
                    planner,
                    steps=2,
                )  # warm the path
                for _ in range(repeats):
                    wall, sim_time, steps, plan_ms, actions = _episode(task, planner, engine)
                    per_case[case].append((wall, sim_time, steps, plan_ms))
        env_runs = []
        for _ in range(repeats):
            wall, sim_time, steps = _env_only(task, actions, engine)
            env_runs.append((wall, sim_time, steps, []))
        per_case = {"env-only": env_runs, **per_case}
        for case, runs in per_case.items():
            rtf = [sim / wall for wall, sim, _, _ in runs]
            periods = [n / wall for wall, _, n, _ in runs]
            ms = [m for _, _, _, plan in runs for m in plan]
            sim_time, steps = runs[0][1], runs[0][2]
            results.append(
                {
                    "task": task,
                    "engine": engine,
                    "case": case,
                    "repeats": repeats,
                    "periods": steps,
                    "sim_seconds": sim_time,
                    "periods_per_s": statistics.median(periods),
                    "physics_steps_per_s": statistics.median(periods) * (sim_time / steps) * 1000.0,
                    "real_time_factor": statistics.median(rtf),
                    "rtf_spread": [min(rtf), max(rtf)],
                    "plan_ms_median": statistics.median(ms) if ms else None,
                }
            )
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--task", action="append", help="task(s); default pivot-slide, finger-slide, finger-pivot"
    )
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument(
        "--engine", choices=ENGINES, default="pybullet", help="physics engine (docs/engines.md)"
    )
    args = parser.parse_args(argv)
    if args.repeats < 1:
        print("bench_env: --repeats must be >= 1", file=sys.stderr)
        return 2
    results = run(
        args.task or ["pivot-slide", "finger-slide", "finger-pivot"],
        args.repeats,
        cast(Engine, args.engine),
    )
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(
        f"{'task':<14}{'case':<10}{'periods/s':>10}{'steps/s':>10}{'x real time':>13}{'min..max':>14}"
        f"{'plan ms':>9}"
    )
    for r in results:
        lo, hi = r["rtf_spread"]
        ms = "-" if r["plan_ms_median"] is None else f"{r['plan_ms_median']:.2f}"
        print(
            f"{r['task']:<14}{r['case']:<10}{r['periods_per_s']:>10.0f}{r['physics_steps_per_s']:>10.0f}"
            f"{r['real_time_factor']:>13.2f}{f'{lo:.2f}..{hi:.2f}':>14}{ms:>9}"
        )
    for r in results:
        if r["task"] != "pivot-slide" or r["case"] not in ("env-only", "zenoh"):
            continue
        target = ENV_ONLY_TARGET[r["engine"]] if r["case"] == "env-only" else REAL_TIME_TARGET
        verdict = "met" if r["real_time_factor"] >= target else "MISSED"
        what = (
            "physics and controller alone"
            if r["case"] == "env-only"
            else "Zenoh planner every period"
        )
        print(
            f"cube-palm pivot-slide ({r['engine']}), {what}: {r['real_time_factor']:.1f}x real time "
            f"(target >= {target:g}x: {verdict})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
