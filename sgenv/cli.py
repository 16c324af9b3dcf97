"""``sgenv``: run planner-in-the-loop episodes, serve the simulated robot, replay logs.

::

    sgenv run cube-palm                               # embedded planner over loopback Zenoh
    sgenv run finger-slide --planner local --log logs/run.mcap
    sgenv run cube-palm --planner tcp/127.0.0.1:7447  # a running `planner-service serve`
    sgenv bridge cube-palm --name sim --listen tcp/127.0.0.1:7450
    sgenv replay logs/run.mcap --plot run.png --check
    sgenv run cube-palm --task pivot-slide --json     # one JSON summary on stdout
    sgenv trials pivot-slide --trials 100 --workers 2  # Monte-Carlo trials, perturbed physics
    sgenv robustness cube-palm-x-velocity --plot f.png  # Psi against simulated break-away sizes
    sgenv baselines pivot-slide --trials 20       # position control / Phi_g only / planner
    sgenv tasks --verbose                             # targets, time limits, goal rows
    sgenv run my-box.yaml                             # no bundled task: one inferred from the goal

Bad input (scene, task, flag, unreachable planner, unreadable log) prints one
line ``error: ...`` on stderr and exits with code 2. ``run`` exits 1 when the
task did not succeed (``run --json``: 0 whenever the episode ran; the summary says
whether it succeeded), ``replay --check`` when a reply did not reproduce.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import os
import signal
import sys
import threading
from typing import Any, NoReturn, cast

import typer

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1

app = typer.Typer(
    name="sgenv",
    help="Shared-grasp environment: PyBullet episodes with the planner in the loop, robot bridge, replay.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _fail(message: str) -> NoReturn:
    sys.stderr.write(f"error: {' '.join(str(message).split())}\n")
    raise typer.Exit(EXIT_BAD_INPUT)


@contextlib.contextmanager
def _quiet_stderr() -> Any:
    """Silence C-level stderr (PyBullet prints its build time there on import)."""
    sys.stderr.flush()
    try:
        fd = sys.stderr.fileno()
    except (
        AttributeError,
        OSError,
        ValueError,
    ):  # not a real file (e.g. a test runner): nothing to hide
        yield
        return
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
            try:
                yield
            finally:
                with contextlib.suppress(Exception):
                    ctypes.CDLL(None).fflush(None)
                os.dup2(saved, fd)
    finally:
        os.close(saved)


def _imports() -> None:
    with _quiet_stderr():
        import pybullet  # noqa: F401


def _fmt(x: float | None, spec: str = ".4f") -> str:
    if x is None:
        return "-"
    return "+inf" if math.isinf(x) else format(x, spec)


def _make_env(
    scene: str,
    task: str | None,
    config: str | None,
    render_mode: str | None = None,
    *,
    note: Any = None,
    engine: str | None = None,
) -> Any:
    """The env of ``scene`` and ``task``; without ``--task`` the scene's default task, or,
    when no bundled task runs on the scene, one inferred from its goal
    (:func:`sgenv.tasks.task_for_scene`), announced by ``note(text)``."""
    from planner_service.core.scene import load_scene
    from sgenv.config import load_settings
    from sgenv.env import SharedGraspEnv
    from sgenv.tasks import task_for_scene

    try:
        settings = load_settings(config)
        if engine is not None:  # --engine over the settings file's sim.engine
            if engine not in ("pybullet", "mujoco"):
                _fail(f"--engine: must be pybullet or mujoco, got {engine!r}")
            import dataclasses

            from sgenv.physics import Engine

            sim = dataclasses.replace(settings.sim, engine=cast(Engine, engine))
            settings = dataclasses.replace(settings, sim=sim)
        s = load_scene(scene)
        chosen: Any = task
        if task is None:
            chosen, motion = task_for_scene(s)
            if motion is not None and note is not None:
                note(f"task inferred from the goal: {chosen.description} (sgenv tasks --verbose)")
        return SharedGraspEnv(s, chosen, **settings.env_kwargs(), render_mode=render_mode)
    except ValueError as exc:  # SceneError, SimBuildError, TaskError, ConfigError
        _fail(str(exc))


def _check_outputs(*flags: tuple[str, str | None]) -> None:
    """Fail (one line, exit 2) before any work when an output flag's file cannot be
    written (:func:`planner_service.cli.output.check_output_path`; a ``--plot`` figure also
    needs a figure suffix, :func:`~planner_service.cli.output.check_figure_path`); missing
    folders are made."""
    from planner_service.cli.output import check_figure_path, check_output_path

    for flag, path in flags:
        if path is not None:
            (check_figure_path if flag == "--plot" else check_output_path)(flag, path)


# ------------------------------------------------------------------------- run
def _loop_options(
    env: Any, config: str | None, pose_source: str | None, mode: str | None
) -> tuple[str, dict[str, str] | None]:
    """``--pose-source`` (default: the settings file's) and ``--mode`` checked against the scene."""
    from sgenv.config import load_settings
    from sgenv.geometry import ContactModel, parse_mode_argument
    from sgenv.loop import POSE_SOURCES

    try:
        source = pose_source if pose_source is not None else load_settings(config).pose_source
        if source not in POSE_SOURCES:
            raise ValueError(
                f"--pose-source: must be one of {', '.join(POSE_SOURCES)}, got {source!r}"
            )
        fixed = (
            None
            if mode is None
            else parse_mode_argument(
                mode,
                ContactModel.of(env.initial_scene, env.sim.config.finger_radius),
                field="--mode",
            )
        )
    except ValueError as exc:
        env.close()
        _fail(str(exc))
    return source, fixed


#: Unit of a stage's progress by its end condition (``None``: no end condition, seconds).
_PROGRESS_UNITS = {"object_angle": "rad", "hand_angle": "rad", "displacement": "m", None: "s"}
#: What ``--seed`` draws (the noise of the settings file, off by default).
SEED_HELP = (
    "Reset seed: draws the wrist-sensor noise and the initial object-pose noise "
    "(sim.sensor_noise, sim.object_pose_noise in the --config file, see configs/env.yaml). "
    "Both are 0 by default, so the seed changes nothing unless a settings file turns them on."
)


def _progress_unit(task: Any) -> str:
    """The unit of the progress column: one for all stages, else ``"rad|m"`` (legend says)."""
    units = sorted({_PROGRESS_UNITS[s.until.kind if s.until else None] for s in task.stages})
    return "|".join(units)


def _table_header(task: Any) -> tuple[str, str]:
    """The per-step table's header (units in brackets) and its one-line legend."""
    unit = _progress_unit(task)
    header = (
        f"{'step':>4} {'t [s]':>6} {'planned':>8} {'realized':>8} {'ok':>3} {'psi [rad]':>9} "
        f"{'fx [N]':>7} {'fy [N]':>7} {'tau [N·m]':>9} {f'progress [{unit}]':>14} {'plan [ms]':>9}"
    )
    targets = ", ".join(
        f"{s.name} {s.until.amount:g} {_PROGRESS_UNITS[s.until.kind]}"
        if s.until is not None
        else (
            f"{s.name} {s.duration:g} s" if s.duration is not None else f"{s.name} {s.steps} steps"
        )
        for s in task.stages
    )
    legend = (
        "legend: planned/realized: contact mode (environment contacts, then hand; s separates, "
        "f fixed, l/r slides left/right); ok: realized as planned; psi: the plan's stability "
        "margin Ψ ('-': no plan); fx fy tau: wrist wrench on the hand in H; progress: of the "
        f"stage towards its target ({targets}); plan: planner time"
    )
    return header, legend


#: Under a table that printed a margin of +inf (docs/method.md §5, §7).
INF_FOOTNOTE = (
    "+inf: unbounded margin (Φ_c = +∞: no other compatible mode; Φ_g = +∞: the mode's cone "
    "has no facet; Ψ = min(Φ_g, Φ_c))"
)
_printed_inf: list[bool] = []  # a +inf was printed in this command's table


def _print_record(r: Any) -> None:
    w = r.hand_wrench
    ok = "-" if r.planned_mode is None else ("yes" if r.agrees else "NO")
    # the loop records an unbounded margin of a plan as None (JSON null)
    psi = math.inf if r.planned_mode is not None and r.psi is None else r.psi
    if psi is not None and math.isinf(psi) and not _printed_inf:
        _printed_inf.append(True)
    print(
        f"{r.step:>4} {r.time:>6.2f} {r.planned_mode or '-':>8} {r.realized_mode:>8} {ok:>3} {_fmt(psi):>9} "
        f"{w[0]:>7.2f} {w[1]:>7.2f} {w[2]:>9.4f} {r.progress:>14.4f} {r.plan_ms:>9.2f}",
        flush=True,
    )


def print_agreement(rows: list[dict[str, Any]]) -> None:
    """Print the per-mode agreement table (rows of ``agreement_table``)."""
    print(
        f"{'planned':>8} {'periods':>8} {'realized as planned':>20} {'agreement':>10}  realized modes"
    )
    for row in rows:
        seen = ", ".join(
            f"{m} x{n}" for m, n in sorted(row["realized"].items(), key=lambda kv: -kv[1])
        )
        print(
            f"{row['planned'] or '(none)':>8} {row['periods']:>8} {row['agree']:>20} "
            f"{100 * row['fraction']:>9.1f}%  {seen}"
        )


# The options of the commands that run many episodes (trials, robustness, baselines).
WORKERS_OPTION = typer.Option(None, "--workers", "-w", help="Run on a pool of N local processes.")
DASK_OPTION = typer.Option(None, "--dask", help="Run on the dask.distributed scheduler at ADDRESS.")
DASK_TIMEOUT_OPTION = typer.Option(
    5.0, "--dask-timeout", help="Seconds to wait for the scheduler (<= 10)."
)


@app.command()
def run(
    scene: str = typer.Argument(..., help="Bundled scene name or scene file."),
    task: str | None = typer.Option(
        None,
        "--task",
        "-t",
        help="Task name or file (default: the scene's bundled task; on a scene without one, a task "
        "inferred from its goal, printed first). See `sgenv tasks --verbose`.",
    ),
    planner: str | None = typer.Option(
        None,
        "--planner",
        "-p",
        help="'local' (in process) or a Zenoh endpoint (tcp/HOST:PORT). Default: an embedded planner server "
        "on a loopback Zenoh session, queried over Zenoh.",
    ),
    steps: int | None = typer.Option(
        None, "--steps", "-n", help="Run at most N control periods (the task may end sooner)."
    ),
    seed: int = typer.Option(0, "--seed", "-s", help=SEED_HELP),
    replan_every: int = typer.Option(
        1,
        "--replan-every",
        help="Ask the planner every K-th control period (default 1: every period); "
        "stages given in planning steps hold each plan for its step instead.",
    ),
    replan_every_period: bool = typer.Option(
        False,
        "--replan-every-period",
        help="Ignore the stages' planning steps: ask the planner every --replan-every "
        "periods in every stage (to compare with the held control).",
    ),
    log: str | None = typer.Option(None, "--log", help="Write the episode to this MCAP file."),
    video: str | None = typer.Option(
        None,
        "--video",
        help="Write the episode's pictures to this .gif (.mp4 needs the video extra: pip install 'sharedgrasp\\[video]').",
    ),
    config: str | None = typer.Option(
        None, "--config", "-c", help="Settings file (configs/env.yaml)."
    ),
    limits_file: str | None = typer.Option(
        None,
        "--limits",
        help="Robot limits file (configs/limits.yaml); a plan beyond them stops the episode.",
    ),
    timeout: float = typer.Option(
        10.0, "--timeout", help="Seconds to wait for a remote planner's answer."
    ),
    zenoh_config: str | None = typer.Option(
        None,
        "--zenoh-config",
        help="Zenoh JSON5 file for the remote planner's session (TLS, auth; docs/security.md).",
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No per-step table, only the summary."),
    mode: str | None = typer.Option(
        None,
        "--mode",
        "-m",
        help="Execute WrenchStamping of this fixed mode instead of Algorithm 1, by contact name "
        "(e.g. table:box.c0=l,palm:box.c2=f,palm:box.c3=f; a lifted contact drops out) or as a mode "
        "string over the starting contacts (e.g. slff).",
    ),
    pose_source: str | None = typer.Option(
        None,
        "--pose-source",
        help="Object pose the planner uses: truth (the simulator's) or hand (estimated from the hand's motion "
        "and the planned modes). Default: the settings file's pose_source (truth).",
    ),
    engine: str | None = typer.Option(
        None,
        "--engine",
        help="Physics engine: pybullet or mujoco (the mujoco extra). Default: the settings "
        "file's sim.engine (pybullet).",
    ),
    as_json: bool = typer.Option(
        False,
        "--json",
        help="Print only one JSON summary (success, agreement, per-stage) on stdout; exit 0 "
        "whenever the episode ran.",
    ),
) -> None:
    """Run one episode with the planner in the loop; print a per-step table and a summary.

    With ``--json`` stdout is exactly one line, ``{"scene", "task", "seed", "success",
    "reason", "periods", "agreement", "stages": [{"name", "success", "periods",
    "agreement"}], "sim_time_s", "wall_time_s"}``, and the exit code is 0 whether or
    not the task succeeded (2 on bad input, as always); a task inferred from the goal is
    announced on stderr then.
    """
    quiet = quiet or as_json
    _imports()
    from planner_service.service.client import PlannerServiceError
    from planner_service.service.mcap_log import McapLogError
    from sgenv.episode_log import EpisodeLogger
    from sgenv.limits import load_limits
    from sgenv.loop import EMBEDDED, open_planner, planner_description, run_episode

    if steps is not None and steps < 1:
        _fail(f"--steps: must be >= 1, got {steps}")
    if seed < 0:
        _fail(f"--seed: must be >= 0, got {seed}")
    if replan_every < 1:
        _fail(f"--replan-every: must be >= 1, got {replan_every}")
    if not (math.isfinite(timeout) and timeout > 0):
        _fail(f"--timeout: must be a positive number of seconds, got {timeout}")
    try:
        limits = load_limits(limits_file)
    except ValueError as exc:
        _fail(f"--limits: {exc}")
    if video is not None:
        from sgenv.video import VideoError, check_video_path

        try:
            check_video_path(video)
        except VideoError as exc:
            _fail(f"--video: {exc}")
    _check_outputs(("--log", log), ("--video", video))
    _printed_inf.clear()
    inferred: list[str] = []  # "task inferred from the goal: ..." (no --task, no bundled task)
    env = _make_env(
        scene,
        task,
        config,
        render_mode="rgb_array" if video is not None else None,
        note=inferred.append,
        engine=engine,
    )
    if inferred and quiet:  # else the first line of the table says it
        print(inferred[0], file=sys.stderr if as_json else sys.stdout, flush=True)
    pose_source, fixed_mode = _loop_options(env, config, pose_source, mode)
    recorder = None
    if video is not None:
        from sgenv.video import FrameRecorder

        recorder = FrameRecorder(env)
    logger = None
    try:
        if log is not None:
            try:
                logger = EpisodeLogger(log)
            except McapLogError as exc:
                _fail(f"--log: {exc}")
        try:
            with open_planner(planner, timeout=timeout, zenoh_config_file=zenoh_config) as chosen:
                description = planner_description(chosen)
                if planner is None and zenoh_config is None:
                    description = f"{EMBEDDED} ({description})"
                if not quiet:
                    what = inferred[0] if inferred else env.task.description
                    print(f"{env.initial_scene.name} / {env.task.name}: {what}")
                    print(f"planner: {description}")
                    header, legend = _table_header(env.task)
                    print(header)
                    print(legend)
                result = run_episode(
                    recorder or env,
                    chosen,
                    description=description,
                    steps=steps,
                    seed=seed,
                    logger=logger,
                    on_step=None if quiet else _print_record,
                    replan_every=replan_every,
                    limits=limits,
                    mode=fixed_mode,
                    pose_source=pose_source,
                    replan_every_period=replan_every_period,
                )
        except PlannerServiceError as exc:
            _fail(str(exc))
        except ValueError as exc:
            _fail(str(exc))
    finally:
        if logger is not None:
            logger.close()
        env.close()
    if recorder is not None and video is not None:
        from sgenv.video import VideoError, write_video

        try:
            write_video(video, recorder.frames, env.metadata["render_fps"])
        except VideoError as exc:
            _fail(f"--video: {exc}")
    if as_json:
        import json

        print(json.dumps(result.summary()))
        return
    if _printed_inf:
        print(INF_FOOTNOTE)
    agreement = result.agreement()
    rest = max(0, result.steps - 1)
    agree = sum(r.agrees for r in result.records[1:])
    print()
    print(
        f"episode: {result.scene} / {result.task}, seed {seed}, {result.steps} periods, "
        f"{result.sim_time:.2f} s simulated in {result.wall_s:.2f} s wall "
        f"({result.sim_time / result.wall_s if result.wall_s > 0 else float('nan'):.1f}x real time)"
    )
    print(f"success: {'yes' if result.success else 'no'} ({result.reason})")
    print(
        f"agreement: {agree}/{rest} periods after the first "
        f"({'-' if agreement is None else f'{100 * agreement:.1f}%'}) realized the planned mode"
    )
    print_agreement(result.table())
    if log is not None:
        print(f"log: {log}")
    if recorder is not None:
        print(f"video: {video} ({len(recorder.frames)} frames)")
    if not result.success:
        raise typer.Exit(EXIT_FAILED)


# --------------------------------------------------------------------- trials
@app.command()
def trials(
    task: str = typer.Argument(..., help="Task name or file (see `sgenv tasks`)."),
    scene: str | None = typer.Option(
        None, "--scene", help="Scene name or file (default: the task's)."
    ),
    mode: str | None = typer.Option(
        None,
        "--mode",
        "-m",
        help="Execute this fixed mode (as `sgenv run --mode`) instead of Algorithm 1.",
    ),
    n_trials: int = typer.Option(10, "--trials", "-n", help="Number of trials."),
    seed: int = typer.Option(
        0, "--seed", "-s", help="Seed: trial k's draw and reset depend on (seed, k) only."
    ),
    randomize: str = typer.Option(
        "default",
        "--randomize",
        "-r",
        help="Randomization file or bundled name (configs/randomization: default, friction, none).",
    ),
    steps: int | None = typer.Option(
        None, "--steps", help="Run each episode for at most N control periods."
    ),
    workers: int | None = WORKERS_OPTION,
    dask: str | None = DASK_OPTION,
    dask_timeout: float = DASK_TIMEOUT_OPTION,
    log_dir: str | None = typer.Option(
        None, "--log-dir", help="Write every trial's MCAP episode log (trial-NNNN.mcap) here."
    ),
    engine: str = typer.Option(
        "pybullet", "--engine", help="Physics engine: pybullet or mujoco (docs/engines.md)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print only the JSON summary on stdout."),
) -> None:
    """Monte-Carlo trials of a task under randomized SIMULATED physics (sgenv/trials.py).

    The success rate with its Wilson 95 % interval, the agreement of planned and
    realized modes, failures by reason and per-trial rows with the drawn perturbation;
    serial, --workers and --dask give the same JSON.
    """
    _imports()
    from planner_service.cli.executors import check_executor_options, executor, progress
    from sgenv import trials as tr
    from sgenv.env import SharedGraspEnv
    from sgenv.geometry import ContactModel, parse_mode_argument
    from sgenv.perturbation import load_randomization
    from sgenv.physics import Engine
    from sgenv.sim import SimConfig

    if n_trials < 1:
        _fail(f"--trials: must be >= 1, got {n_trials}")
    if engine not in ("pybullet", "mujoco"):
        _fail(f"--engine: must be pybullet or mujoco, got {engine!r}")
    if seed < 0:
        _fail(f"--seed: must be >= 0, got {seed}")
    if steps is not None and steps < 1:
        _fail(f"--steps: must be >= 1, got {steps}")
    check_executor_options(workers, dask, dask_timeout)
    try:
        randomization = load_randomization(randomize)
        sim_config = SimConfig(engine=cast(Engine, engine))
        env = SharedGraspEnv(scene, task, sim_config=sim_config)
    except ValueError as exc:  # RandomizationError, TaskError, SceneError, SimBuildError
        _fail(str(exc))
    try:
        if mode is not None:
            parse_mode_argument(
                mode,
                ContactModel.of(env.initial_scene, env.sim.config.finger_radius),
                field="--mode",
            )
        # every range end must give a world the simulator can build
        for where, perturbation in randomization.extremes():
            try:
                SharedGraspEnv(
                    env.initial_scene, env.task, perturbation=perturbation, sim_config=sim_config
                ).close()
            except ValueError as exc:
                raise ValueError(f"{randomization.source}: {where}: {exc}") from None
    except ValueError as exc:
        _fail(str(exc))
    finally:
        env.close()
    if log_dir is not None:
        _check_outputs(("--log-dir", os.path.join(log_dir, "trial-0000.mcap")))
        try:
            os.makedirs(log_dir, exist_ok=True)
        except OSError as exc:
            _fail(f"--log-dir: {log_dir}: cannot create ({exc.strerror or exc})")
    spec = tr.TrialsSpec(
        task=task,
        scene=scene,
        mode=mode,
        seed=seed,
        randomization=randomization,
        steps=steps,
        log_dir=log_dir,
        engine=cast(Engine, engine),
    )
    with (
        executor(workers, dask, dask_timeout) as pool,
        progress(n_trials, not as_json) as on_progress,
    ):
        summary = tr.run_trials(spec, n_trials, executor=pool, on_progress=on_progress)
    if as_json:
        import json

        print(json.dumps(summary.to_dict(), allow_nan=False))
        return
    lo, hi = summary.ci95
    agreement = summary.agreement_mean
    print(
        f"{summary.task} on {summary.scene}, mode {summary.mode or '(planner)'}, randomization "
        f"{randomization.source}, seed {seed}"
    )
    print(
        f"success: {summary.successes}/{summary.trials} = {100 * summary.success_rate:.1f}% "
        f"(Wilson 95%: {100 * lo:.1f}% .. {100 * hi:.1f}%)"
    )
    print(
        f"agreement (planned = realized): {'-' if agreement is None else f'{100 * agreement:.1f}%'} mean over trials"
    )
    for reason, count in summary.failures.items():
        print(f"failed: {count:>4} x {reason}")
    for r in summary.rows:
        if not r.success:
            print(f"  trial {r.trial} (seed {r.seed}): {r.reason}")
    if log_dir is not None:
        print(f"logs: {log_dir}/trial-*.mcap ({summary.trials} files; `sgenv replay` reads them)")


# ----------------------------------------------------------------- robustness
@app.command()
def robustness(
    target: str = typer.Argument(
        ...,
        help="A bundled case (configs/robustness), a case file, or a scene name/file (its goal).",
    ),
    modes: str | None = typer.Option(
        None,
        "--modes",
        help="Comma-separated modes (default: the case's, or every mode that solves the goal).",
    ),
    perturb: list[str] | None = typer.Option(
        None,
        "--perturb",
        "-p",
        help="FIELD:LO:HI of sgenv/perturbation.py (repeatable; replaces the case's).",
    ),
    goal: str | None = typer.Option(
        None, "--goal", help='JSON {"G": [[6 numbers], ...], "b": [...]} (default: the scene\'s).'
    ),
    steps: int | None = typer.Option(
        None, "--steps", help="Sizes per sweep (default: the case's, else 9)."
    ),
    n_trials: int | None = typer.Option(
        None, "--trials", "-n", help="Trials per size (default: the case's, else 3)."
    ),
    seed: int | None = typer.Option(
        None, "--seed", "-s", help="Seed of the trials' draws and resets."
    ),
    duration: float | None = typer.Option(
        None, "--duration", help="Seconds per episode (default 0.5)."
    ),
    randomize: str | None = typer.Option(
        None, "--randomize", "-r", help="Base randomization of every trial (file or bundled name)."
    ),
    workers: int | None = WORKERS_OPTION,
    dask: str | None = DASK_OPTION,
    dask_timeout: float = DASK_TIMEOUT_OPTION,
    plot: str | None = typer.Option(
        None, "--plot", help="Write the margins-against-break-away figure (.png/.svg/.pdf)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print only the JSON result on stdout."),
) -> None:
    """Margins against physics: each mode's break-away size under growing perturbations
    of the simulation, against Ψ, Φ_g, Φ_c (sgenv/robustness.py, docs/robustness.md)."""
    _imports()
    import dataclasses
    import json

    from planner_service.cli.executors import check_executor_options, executor, progress
    from sgenv import robustness as rb

    check_executor_options(workers, dask, dask_timeout)
    _check_outputs(("--plot", plot))
    try:
        data = rb.case_document(target)
        if goal is not None:
            try:
                data["goal"] = json.loads(goal)
            except json.JSONDecodeError as exc:
                raise rb.RobustnessError("--goal", f"not JSON: {exc.msg}") from None
        if modes is not None:
            data["entries"] = [{"mode": m.strip()} for m in modes.split(",") if m.strip()] or None
            if data["entries"] is None:
                raise rb.RobustnessError("--modes", "names no mode")
        if perturb:
            data["perturb"] = list(perturb)
        elif "perturb" not in data:
            raise rb.RobustnessError("--perturb", "missing: give at least one FIELD:LO:HI")
        for key, value in (
            ("steps", steps),
            ("trials", n_trials),
            ("seed", seed),
            ("duration", duration),
        ):
            if value is not None:
                data[key] = value
        case = rb.case_from_dict(data, source=target)
        if randomize is not None:
            from sgenv.perturbation import load_randomization

            case = dataclasses.replace(case, base=load_randomization(randomize))
    except ValueError as exc:  # RobustnessError, RandomizationError, SceneError
        _fail(str(exc).replace("--trials: trials", "--trials").replace("--steps: steps", "--steps"))
    total = (
        sum(len(vs) for p in case.perturbations for vs in p.values(case.steps))
        * case.trials
        * len(case.entries)
    )
    with executor(workers, dask, dask_timeout) as pool, progress(total, not as_json) as on_progress:
        result = rb.run_robustness(case, executor=pool, on_progress=on_progress)
    doc = result.to_dict()
    if plot is not None:
        from sgenv.figures import plot_break_away

        plot_break_away([doc], plot)
    if as_json:
        print(json.dumps(doc, allow_nan=False))
        return
    fields = doc["perturbations"]
    print(
        f"{doc['case']} on {doc['scene']}: {len(doc['modes'])} plans, {case.steps} sizes x {case.trials} trials per field"
    )
    print(
        f"{'plan':28s} {'psi':>7s} {'phi_g':>7s} {'phi_c':>7s} {'dm_g N':>7s}  "
        + "  ".join(f"{f:>22s}" for f in fields)
    )
    unbounded = lambda x: math.inf if x is None else x  # noqa: E731 - JSON null: +inf
    for m in doc["modes"]:
        cells = []
        for f in fields:
            b = m["break_away"][f]
            cells.append(
                f"{'< first' if b is None else f'{b:.4g}'}{'+' if f in m['censored'] else ' '}".rjust(
                    22
                )
            )
        print(
            f"{m['label']:28s} {_fmt(unbounded(m['psi'])):>7} {_fmt(unbounded(m['phi_g'])):>7} "
            f"{_fmt(unbounded(m['phi_c'])):>7} {_fmt(m['disturbance_margin'], '7.2f'):>7}  "
            + "  ".join(cells)
        )
    print(
        "spearman rho(psi, break-away): "
        + ", ".join(f"{f} {_fmt(r, '.3f')}" for f, r in doc["spearman"].items())
    )
    print("(+: still held at the largest size; break-away sizes are |value - nominal|)")
    if any(m[k] is None for m in doc["modes"] for k in ("psi", "phi_g", "phi_c")):
        print(INF_FOOTNOTE)
    if plot is not None:
        print(f"figure: {plot}")


# ------------------------------------------------------------------ baselines
@app.command()
def baselines(
    tasks: list[str] | None = typer.Argument(
        None,
        help="Tasks (default: pivot-slide finger-pivot step-crawl cube-flip cube-push cube-push-offset "
        "tall-box-push).",
    ),
    n_trials: int = typer.Option(20, "--trials", "-n", help="Trials per task and baseline."),
    seed: int = typer.Option(
        0, "--seed", "-s", help="Seed: trial k's draw and reset depend on (seed, k) only."
    ),
    randomize: str = typer.Option(
        "default", "--randomize", "-r", help="Randomization file or bundled name."
    ),
    only: str | None = typer.Option(
        None, "--baselines", help="Comma-separated subset of position,phi_g_only,planner."
    ),
    workers: int | None = WORKERS_OPTION,
    dask: str | None = DASK_OPTION,
    dask_timeout: float = DASK_TIMEOUT_OPTION,
    as_json: bool = typer.Option(False, "--json", help="Print only the JSON result on stdout."),
) -> None:
    """Position control, Φ_g-only mode choice and the planner under the same randomized
    physics and seeds: success rates with Wilson 95 % intervals (sgenv/baselines.py)."""
    _imports()
    import json

    from planner_service.cli.executors import check_executor_options, executor, progress
    from sgenv import baselines as bl
    from sgenv.perturbation import load_randomization
    from sgenv.tasks import load_task

    if n_trials < 1:
        _fail(f"--trials: must be >= 1, got {n_trials}")
    if seed < 0:
        _fail(f"--seed: must be >= 0, got {seed}")
    check_executor_options(workers, dask, dask_timeout)
    names = tuple(b.strip() for b in only.split(",")) if only else bl.BASELINES
    for b in names:
        if b not in bl.BASELINES:
            _fail(f"--baselines: unknown baseline {b!r} (known: {', '.join(bl.BASELINES)})")
    chosen = tuple(tasks) if tasks else bl.BASELINE_TASKS
    try:
        randomization = load_randomization(randomize)
        for t in chosen:
            load_task(t)
    except ValueError as exc:
        _fail(str(exc))
    total = len(chosen) * len(names) * n_trials
    with executor(workers, dask, dask_timeout) as pool, progress(total, not as_json) as on_progress:
        result = bl.run_baselines(
            chosen,
            trials=n_trials,
            seed=seed,
            randomization=randomization,
            baselines=names,
            executor=pool,
            on_progress=on_progress,
        )
    doc = result.to_dict()
    if as_json:
        print(json.dumps(doc, allow_nan=False))
        return
    print(f"randomization {doc['randomization']}, seed {seed}, {n_trials} trials each")
    for row in doc["rows"]:
        lo, hi = row["ci95"]
        failures = ", ".join(f"{n} x {r}" for r, n in row["failures"].items()) or "-"
        print(
            f"{row['task']:14s} {row['baseline']:11s} {row['successes']:4d}/{row['trials']:<4d} "
            f"{100 * row['success_rate']:5.1f}% [{100 * lo:5.1f}, {100 * hi:5.1f}]  failures: {failures}"
        )


# ---------------------------------------------------------------------- tasks
def _row_text(row: Any) -> str:
    """One goal row of a task file, as written (e.g. ``object_rotation 0.5 rad/s``)."""
    key = row.template
    if key in ("object_still", "hand_still"):
        return f"{key} (3 rows)"
    if key == "row":
        return f"row {[float(g) for g in row.row]} = {row.b:g}" + (
            f" ({row.frame})" if row.frame else ""
        )
    value = getattr(row, key)
    if key.endswith("rotation"):
        return f"{key} {value:g} rad/s"
    point = "" if row.point is None else f" at {row.point}"
    return f"{key} {value:g} m/s along {row.direction}{point} ({row.frame or 'hand'})"


def _targets(task: Any, control_period: float) -> tuple[str, str]:
    """A task's stage targets and time limits, e.g. ``("0.3 rad", "1.2 s")``."""

    units = {_PROGRESS_UNITS[s.until.kind] for s in task.stages if s.until is not None}
    one = len(units) == 1

    def target(s: Any) -> str:
        if s.until is None:
            return "-"
        return f"{s.until.target:.3g}" + ("" if one else f" {_PROGRESS_UNITS[s.until.kind]}")

    return (
        ", ".join(target(s) for s in task.stages) + (f" {units.pop()}" if one else ""),
        ", ".join(f"{s.duration_s(control_period):.3g}" for s in task.stages) + " s",
    )


@app.command()
def tasks(
    verbose: bool = typer.Option(
        False, "--verbose", "-v", help="Each stage's goal rows, end condition and time limit."
    ),
) -> None:
    """List the bundled tasks (configs/tasks/*.yaml): scene, stages, targets, time limits.

    A scene no bundled task runs on gets a task inferred from its goal (``sgenv run
    SCENE``); ``--verbose`` says how, and what the goal must fix.
    """
    _imports()
    from sgenv import tasks as tk
    from sgenv.config import load_settings

    try:
        found = [tk.load_task(name) for name in tk.task_names()]
        period = load_settings(None).control_period  # stages given in steps without step_duration
    except ValueError as exc:  # a broken bundled task file
        _fail(str(exc))
    print(
        f"{'task':<16} {'scene':<13} {'stages':<26} {'target per stage':<32} "
        f"{'time limit':<22} goal rows"
    )
    for t in found:
        stages = ", ".join(s.name for s in t.stages)
        target, limit = _targets(t, period)
        rows = " | ".join(", ".join(r.template for r in s.rows) for s in t.stages)
        print(f"{t.name:<16} {t.scene:<13} {stages:<26} {target:<32} {limit:<22} {rows}")
        if not verbose:
            continue
        print(f"  {t.description}")
        for s in t.stages:
            print(f"  stage {s.name}: goal: {'; '.join(_row_text(r) for r in s.rows)}")
            until = "its time budget has passed" if s.until is None else s.until.describe()
            print(f"    done when: {until}; time limit {s.duration_s(period):.4g} s")
        c, f = t.success, t.failure
        success = ["held at the end" if c.held else "not required to be held"]
        if c.object_angle is not None:
            success.append(f"turned {c.object_angle[0]:g} +- {c.object_angle[1]:g} rad")
        if c.displacement is not None:
            success.append(f"moved {c.displacement[0]:g} +- {c.displacement[2]:g} m")
        if c.min_agreement is not None:
            success.append(f"agreement >= {c.min_agreement:g}")
        tilted = (
            "" if f.tilted is None else f", turned outside [{f.tilted[0]:g}, {f.tilted[1]:g}] rad"
        )
        print(f"  success: {', '.join(success)}; failure: dropped for {f.dropped} periods{tilted}")
    print()
    print(
        "targets: rad for object/hand angles, m for the object centre's displacement; "
        "a stage with a target ends when it is reached while the object is held, and the "
        "episode is truncated at the stage's time limit."
    )
    print(
        "other scenes (`sgenv run SCENE` on a scene no task above runs on): a task is inferred "
        f"from the scene's goal: target = the goal's rate x {tk.INFERRED_NOMINAL_DURATION:g} s, "
        f"time limit {tk.INFERRED_TIME_MARGIN:g} x {tk.INFERRED_NOMINAL_DURATION:g} s"
        + (f"; {tk.INFERRED_REQUIREMENT}" if verbose else " (--verbose: what the goal needs)")
    )


# --------------------------------------------------------------------- bridge
@app.command()
def bridge(
    scene: str = typer.Argument(..., help="Bundled scene name or scene file."),
    name: str = typer.Option(
        "sim", "--name", help="Robot name: keys sharedgrasp/robot/<name>/{command,state,reset}."
    ),
    listen: str | None = typer.Option(
        None,
        "--listen",
        "-l",
        help="Zenoh endpoint to listen on (default tcp/127.0.0.1:7450, or the --zenoh-config file's).",
    ),
    zenoh_config: str | None = typer.Option(
        None,
        "--zenoh-config",
        help="Zenoh JSON5 file (TLS, auth, mode/endpoints; docs/security.md); --listen wins.",
    ),
    seed: int = typer.Option(0, "--seed", "-s", help=SEED_HELP),
    config: str | None = typer.Option(
        None, "--config", "-c", help="Settings file (configs/env.yaml)."
    ),
    limits_file: str | None = typer.Option(
        None,
        "--limits",
        help="Robot limits file (configs/limits.yaml): commands beyond them are refused.",
    ),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log on stderr."),
) -> None:
    """Serve the simulated robot on the bridge keys until Ctrl-C or SIGTERM."""
    _imports()
    from planner_service.core.scene import load_scene
    from sgenv.bridge import BridgeError, SimRobotServer, robot_keys
    from sgenv.config import load_settings
    from sgenv.limits import load_limits
    from sgenv.sim import SharedGraspSim

    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        stream=sys.stderr,
        format="sgenv bridge: %(levelname)s %(message)s",
    )
    try:
        robot_keys(name)
        try:
            limits = load_limits(limits_file)
        except ValueError as exc:
            _fail(f"--limits: {exc}")
        settings = load_settings(config)
        sim = SharedGraspSim(load_scene(scene), settings.sim, seed=seed)
    except ValueError as exc:
        _fail(str(exc))
    if listen is not None and "/" not in listen:
        _fail(f"--listen: {listen!r} is not a Zenoh endpoint such as tcp/127.0.0.1:7450")
    from planner_service.service.transport import ZenohConfigError, session_settings

    try:  # precedence: --listen > the Zenoh file > tcp/127.0.0.1:7450 (peer)
        zs = session_settings(
            zenoh_config,
            listen=None if listen is None else (listen,),
            default_mode="peer",
            default_listen={"peer": ("tcp/127.0.0.1:7450",)},
            modes=("peer", "client"),
        )
    except ZenohConfigError as exc:
        _fail(str(exc))
    listen = ", ".join(zs.listen or zs.connect) or "(no endpoint)"
    sim.reset(seed=seed)
    server = SimRobotServer(
        sim,
        name,
        listen=zs.listen,
        connect=zs.connect,
        mode=zs.mode,
        zenoh_config_file=zs.config_file,
        gains=settings.gains,
        limits=limits,
        control_period=settings.control_period,
    )
    stop = threading.Event()
    previous = {
        sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        try:
            server.start()
        except BridgeError as exc:
            _fail(str(exc))
        sys.stderr.write(f"sgenv bridge: robot {name} ({sim.scene.name}) on {listen}\n")
        sys.stderr.flush()
        while not stop.wait(0.2):
            pass
    finally:
        server.close()
        sim.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


# --------------------------------------------------------------------- replay
@app.command()
def replay(
    log: str = typer.Argument(..., help="MCAP episode log written by `sgenv run --log`."),
    plot: str | None = typer.Option(
        None,
        "--plot",
        help="Write the episode's figure (wrenches, contact forces, modes, margins, object path) "
        "to this PNG, SVG or PDF.",
    ),
    csv_file: str | None = typer.Option(
        None,
        "--csv",
        help="Write the per-period table (modes, margins, wrench, contact forces) to this CSV file.",
    ),
    check: bool = typer.Option(
        False, "--check", help="Re-run the planner on every logged request."
    ),
) -> None:
    """Summarise an episode log; optionally plot it and re-check every planner reply."""
    _imports()
    from sgenv import replay as rp

    _check_outputs(("--plot", plot), ("--csv", csv_file))
    try:
        ep = rp.load_episode(log)
    except rp.ReplayError as exc:
        _fail(str(exc))
    s = rp.summarize(ep)
    agree, rest = s["agreement_periods"]
    state = "complete" if ep.complete else "TRUNCATED (cut short, no footer)"
    if ep.damaged:
        state += f", {len(ep.damaged)} damaged chunk(s) skipped"
    print(f"log: {log} ({state}; read {ep.readable()})")
    print(f"episode: {s['scene']} / {s['task']}, seed {s['seed']}, planner {s['planner']}")
    print(f"perturbation: {rp.perturbation_line(s['perturbation'])}")
    print(
        f"steps: {s['steps']} ({s['sim_time_s']:.2f} s simulated), plan requests: {s['plan_requests']}"
    )
    if s["success"] is not None:
        print(f"success: {'yes' if s['success'] else 'no'} ({s['reason']})")
    pct = "-" if s["agreement"] is None else f"{100 * s['agreement']:.1f}%"
    print(f"agreement: {agree}/{rest} periods after the first ({pct})")
    if s["table"]:
        print_agreement(s["table"])
    print(
        f"psi: min {_fmt(s['psi_min'])}, median {_fmt(s['psi_median'])} rad; "
        f"planner median {_fmt(s['plan_ms_median'], '.2f')} ms"
    )
    if s["max_abs_wrench"] is not None:
        fx, fy, tau = s["max_abs_wrench"]
        print(f"max |hand wrench|: fx {fx:.2f} N, fy {fy:.2f} N, tau {tau:.4f} N m")
    if csv_file is not None:
        try:
            rp.write_csv(ep, csv_file)
        except OSError as exc:
            _fail(f"--csv: {csv_file}: cannot write ({exc.strerror or exc})")
        print(f"csv: {csv_file} ({len(ep.steps)} rows)")
    if plot is not None:
        try:
            rp.plot(ep, plot)
        except OSError as exc:
            _fail(f"--plot: {plot}: cannot write ({exc.strerror})")
        print(f"plot: {plot}")
    differences = 0
    if check:
        checked, diffs = rp.check(ep)
        differences = len(diffs)
        for d in diffs:
            print(f"differs: {d}")
        print(
            f"check: {checked} requests re-planned, {len({d.request_id for d in diffs})} replies differ"
        )
    if not ep.complete:
        _fail(
            f"{log}: log is truncated ({ep.truncation or 'no footer'}); read {ep.readable()}; "
            f"`planner-service log-recover {log} OUT` writes a complete copy"
        )
    if ep.damaged:
        _fail(
            f"{log}: {len(ep.damaged)} damaged chunk(s) skipped ({ep.damaged[0]}); read {ep.readable()}"
        )
    if differences:
        raise typer.Exit(EXIT_FAILED)


def main() -> None:
    """Entry point of the ``sgenv`` command (usage errors: one line, exit 2)."""
    from planner_service.core._jit import print_compile_notice

    print_compile_notice()  # first: the planner's imports may compile (PLANNER_SERVICE_JIT=eager)
    from planner_service.cli.output import run_app

    run_app(app)


if __name__ == "__main__":
    main()
