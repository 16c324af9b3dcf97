"""What a newcomer trips on at the command line (issue 13), run as fresh processes.

A mistyped flag or command is one line ``error: ...`` with exit code 2 (not click's
box); ``--plot``/``--video``/``--csv`` create missing folders as ``--log`` does, and an
output path that cannot be written is one line naming the flag (nothing written); a
scene whose contacts lie off its ``object`` box is planned with a one-line warning.
A scene no bundled task runs on gets a task inferred from its goal (or one line saying
which goal rows it needs); ``sgenv tasks`` lists targets, time limits and goal rows;
``sgenv run``'s table has units and a legend; Φ_c = +∞ is explained where printed; a
cold kernel cache is announced on stderr; malformed endpoints are one line.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import yaml

from planner_service.core.scene import example_path

BIN = Path(sys.executable).parent
# Magic numbers of the written files (PNG and GIF specifications).
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
GIF_MAGIC = (b"GIF87a", b"GIF89a")
STEPS = 3  # control periods of the short episode below: a few seconds of simulation


def cli(tool: str, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BIN / tool), *args], capture_output=True, text=True, timeout=300, cwd=cwd
    )


def assert_one_line_usage_error(done: subprocess.CompletedProcess[str], *names: str) -> None:
    assert done.returncode == 2, done.stderr
    assert done.stdout == ""
    lines = done.stderr.splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("error: ")
    assert "╭" not in lines[0] and "Traceback" not in done.stderr
    for name in names:
        assert name in lines[0]


@pytest.mark.parametrize(
    "tool, args, names",
    [
        ("planner-service", ["select", "cube-palm", "--jsno"], ["--jsno", "--json"]),
        ("planner-service", ["selec", "cube-palm"], ["selec", "select"]),
        ("planner-service", ["select", "cube-palm", "-L", "abc"], ["-L", "abc"]),
        ("planner-service", ["stamp", "cube-palm"], ["--mode"]),
        ("sgenv", ["run", "cube-palm", "--stpes", "3"], ["--stpes", "--steps"]),
        ("sgenv", ["rn", "cube-palm"], ["rn", "run"]),
        ("sgenv", ["run", "cube-palm", "--steps", "many"], ["--steps", "many"]),
    ],
)
def test_mistyped_flag_or_command_is_one_line(tool, args, names):
    assert_one_line_usage_error(cli(tool, *args), *names)


def test_help_and_good_commands_still_work():
    for tool in ("planner-service", "sgenv"):
        done = cli(tool, "--help")
        assert done.returncode == 0 and "Usage" in done.stdout, done.stderr
    done = cli("planner-service", "examples", "--json")
    assert done.returncode == 0 and "cube-palm" in json.loads(done.stdout)["examples"]
    # The project's own bad-input errors keep their exit code 2 and their one line.
    done = cli("planner-service", "select", "no-such-scene")
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1


@pytest.mark.slow
def test_output_files_create_missing_folders(tmp_path):
    log = tmp_path / "logs" / "run.mcap"
    video = tmp_path / "videos" / "new" / "run.gif"
    done = cli(
        "sgenv", "run", "cube-palm", "--steps", str(STEPS), "--log", str(log), "--video", str(video)
    )
    # 0 or 1: the episode ran (a few periods rarely finish the task, which is exit 1).
    assert done.returncode in (0, 1) and "video:" in done.stdout, done.stderr
    assert log.is_file()
    assert video.read_bytes()[:6] in GIF_MAGIC
    plot = tmp_path / "plots" / "a" / "run.png"
    table = tmp_path / "tables" / "b" / "run.csv"
    done = cli("sgenv", "replay", str(log), "--plot", str(plot), "--csv", str(table))
    assert done.returncode == 0, done.stderr
    assert plot.read_bytes()[:8] == PNG_MAGIC
    with table.open(newline="") as f:
        rows = list(csv.reader(f))
    assert 1 <= len(rows) - 1 <= STEPS  # header, then at most one row per period
    trace = tmp_path / "figures" / "c" / "trace.png"
    done = cli(
        "planner-service", "optimize", "finger-pivot", "--mode", "sff", "--vary", "hand.0.x",
        "--plot", str(trace),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert trace.read_bytes()[:8] == PNG_MAGIC


def test_replay_plot_of_an_unknown_figure_format_is_a_usage_error(tmp_path):
    plot = tmp_path / "run.txt"
    done = cli("sgenv", "replay", str(tmp_path / "missing.mcap"), "--plot", str(plot))
    assert_one_line_usage_error(done, "--plot", ".txt")
    assert not plot.exists()


# 1.35 cm beyond the cube's right bottom corner (x = 0.02175 m), the example.
OFF_BOX_X = 0.02175 + 0.0135


def _off_box_scene(tmp_path: Path) -> Path:
    doc = yaml.safe_load(example_path("cube-palm").read_text())
    doc["contacts"]["environment"][0]["position"] = [OFF_BOX_X, 0.0]
    path = tmp_path / "off-box.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize(
    "args", [["select"], ["modes"], ["stamp", "--mode", "sfff"]], ids=["select", "modes", "stamp"]
)
def test_contacts_off_the_box_warn_but_plan(tmp_path, args):
    scene = _off_box_scene(tmp_path)
    done = cli("planner-service", args[0], str(scene), *args[1:], "--json")
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout)  # the planner still answers, stdout stays one document
    assert doc["scene"] == "cube-palm"
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: "), done.stderr
    assert "contacts.environment[0]" in lines[0]


def test_bundled_scene_gives_no_warning():
    done = cli("planner-service", "select", "cube-palm", "--json")
    assert done.returncode == 0 and done.stderr == ""


# ------------------------------------------------------------ tasks for any scene
# The goal's rates of the scenes below, and the numbers docs/tasks.md documents for an
# inferred task: target = rate x 0.5 s, time limit twice that.
NOMINAL_S = 0.5
SLIDE_RATE = 0.1  # m/s: G = [[2, 0, 0, 0, 0, 0]], b = [-0.2] fixes v_x = -0.2 / 2
PIVOT_RATE = 0.5  # rad/s: cube-palm's second row [0, 0, 1, 0, 0, 0] V = 0.5
CONTROL_PERIOD = 0.02  # s: configs/env.yaml's control_period


def _scene_file(tmp_path: Path, bundled: str, name: str, goal: dict | None = None) -> Path:
    doc = yaml.safe_load(example_path(bundled).read_text())
    doc["name"] = name  # no bundled task runs on this name
    if goal is not None:
        doc["goal"] = goal
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _run_json(scene: Path) -> tuple[dict, list[str]]:
    done = cli("sgenv", "run", str(scene), "--json")
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout), done.stderr.splitlines()


@pytest.mark.slow
def test_translation_goal_of_a_custom_scene_infers_a_task_that_succeeds(tmp_path):
    scene = _scene_file(
        tmp_path, "finger-slide", "my-block", {"G": [[2, 0, 0, 0, 0, 0]], "b": [-0.2]}
    )
    summary, notes = _run_json(scene)
    assert len(notes) == 1 and notes[0].startswith("task inferred from the goal: translation")
    target = SLIDE_RATE * NOMINAL_S
    assert f"target {target:g} m" in notes[0] and "along [-1, 0]" in notes[0]
    assert f"time limit {2 * NOMINAL_S:g} s" in notes[0]
    assert summary["task"] == "my-block-translation" and summary["success"] is True
    assert summary["reason"].endswith(f">= target {target:g}")
    # 5 cm at 0.1 m/s: about 25 periods of 20 ms, never past the 1 s limit (50 periods)
    assert (
        target / SLIDE_RATE / CONTROL_PERIOD <= summary["periods"] <= 2 * NOMINAL_S / CONTROL_PERIOD
    )


@pytest.mark.slow
def test_rotation_goal_of_a_copied_scene_infers_a_task_that_succeeds(tmp_path):
    scene = _scene_file(tmp_path, "cube-palm", "my-cube")
    summary, notes = _run_json(scene)
    assert len(notes) == 1 and notes[0].startswith("task inferred from the goal: rotation")
    target = PIVOT_RATE * NOMINAL_S
    assert f"turns at +{PIVOT_RATE:g} rad/s (goal row 1)" in notes[0]
    assert f"target +{target:g} rad" in notes[0]
    assert summary["task"] == "my-cube-rotation" and summary["success"] is True
    assert summary["reason"].endswith(f">= target {target:g}")
    assert (
        target / PIVOT_RATE / CONTROL_PERIOD <= summary["periods"] <= 2 * NOMINAL_S / CONTROL_PERIOD
    )


def test_a_goal_on_the_hand_only_explains_which_rows_a_task_needs(tmp_path):
    scene = _scene_file(
        tmp_path, "finger-slide", "hand-only", {"G": [[0, 0, 0, 1, 0, 0]], "b": [-0.1]}
    )
    done = cli("sgenv", "run", str(scene))
    assert done.returncode == 2 and done.stdout == ""
    lines = done.stderr.splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("error: hand-only: goal: ")
    for needed in (
        "fixes no object velocity",
        "[0, 0, 1, 0, 0, 0] V = w",
        "p_x d_y - p_y d_x",
        "--task",
    ):
        assert needed in lines[0]


@pytest.mark.slow
def test_a_bundled_scene_keeps_its_bundled_task():
    done = cli("sgenv", "run", "finger-pivot", "--steps", "1", "--json")
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert json.loads(done.stdout)["task"] == "finger-pivot"


def _goal_scene(G, b, *, hand_angle: float = 0.0):
    import dataclasses

    from planner_service.core.scene import Goal, Pose, load_scene

    s = load_scene("finger-slide")  # hand at (0, 0.1) over a 0.1 m block centred at (0, 0.05)
    return dataclasses.replace(
        s,
        name="my-box",
        goal=Goal(G=tuple(map(tuple, G)), b=tuple(b)),
        hand=Pose(s.hand.position, hand_angle),
    )


def test_goal_motion_solves_the_goal_for_the_object_twist():
    from sgenv.tasks import goal_motion, infer_task

    # v_Ox + v_Hx = -0.1 and v_Hx = 0.05: v_Ox = -0.15 (the rows combined), w left free.
    m = goal_motion(_goal_scene([[1, 0, 0, 1, 0, 0], [0, 0, 0, 1, 0, 0]], [-0.1, 0.05]))
    assert m.kind == "translation" and m.rows == (0, 1) and not m.rotation_fixed
    assert m.rate == pytest.approx(0.15, abs=1e-12)
    assert m.direction == pytest.approx((-1.0, 0.0), abs=1e-12)
    # [1, 0, 0.02] fixes the x-velocity of the points with p x (1, 0) = -p_y = 0.02; the
    # one nearest the block's centre (0, -0.05 in H) is (0, -0.02).
    m = goal_motion(_goal_scene([[1, 0, 0.02, 0, 0, 0]], [-0.1]))
    assert m.point == pytest.approx((0.0, -0.02), abs=1e-12)
    # w fixed at 0 too: the centre's velocity. The hand turned by 90 degrees maps -x of H
    # to -y of W, and the centre, 0.05 m below H's origin in W, to (-0.05, 0) in H.
    m = goal_motion(
        _goal_scene([[1, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0]], [-0.1, 0.0], hand_angle=math.pi / 2)
    )
    assert m.rotation_fixed and m.point == pytest.approx((-0.05, 0.0), abs=1e-12)
    assert m.direction == pytest.approx((0.0, -1.0), abs=1e-12) and m.rows == (0,)
    # A rotation: w = -0.3 / 3 from the scaled row, whatever the hand row.
    task, m = infer_task(_goal_scene([[0, 0, 3, 0, 0, 0], [0, 0, 0, 1, 0, 0]], [-0.3, 0.2]))
    assert m.kind == "rotation" and m.rate == pytest.approx(-0.1) and m.rows == (0,)
    until = task.stages[0].until
    assert until.kind == "object_angle" and until.target == pytest.approx(-0.1 * NOMINAL_S)
    assert task.stages[0].duration == pytest.approx(2 * NOMINAL_S)
    assert task.failure.tilted == pytest.approx((-0.1, 0.05))  # [2 target, -target]


@pytest.mark.parametrize(
    "G, b, problem",
    [
        ([[0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 0, 1]], [0.1, 0.2], "fixes no object velocity"),
        ([[1, 0, 0, -1, 0, 0]], [0.0], "fixes no object velocity"),  # v_O relative to v_H
        ([[0, 0, 1, 0, 0, 0]], [0.0], "fixes only the object's rotation rate"),
        (
            [[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0]],
            [0, 0, 0],
            "holds the object still",
        ),
    ],
)
def test_goals_without_object_motion_define_no_task(G, b, problem):
    from sgenv.tasks import TaskError, infer_task

    with pytest.raises(TaskError) as err:
        infer_task(_goal_scene(G, b))
    assert str(err.value).startswith("my-box: goal: ") and problem in str(err.value)


def test_sgenv_tasks_lists_targets_limits_and_goal_rows():
    done = cli("sgenv", "tasks")
    assert done.returncode == 0 and done.stderr == "", done.stderr
    rows = {line.split()[0]: line for line in done.stdout.splitlines() if line.strip()}
    for name in ("pivot-slide", "finger-slide", "finger-pivot", "step-crawl"):
        doc = yaml.safe_load(
            (Path(__file__).parents[1] / "configs/tasks" / f"{name}.yaml").read_text()
        )
        stage = doc["stages"][0]
        ((kind, value),) = ((k, v) for k, v in stage["until"].items() if k != "direction")
        unit = "m" if kind == "displacement" else "rad"
        row = rows[name]
        assert f" {value:.3g} {unit} " in row and f" {stage['duration']:.3g} s " in row, row
        assert row.rstrip().endswith(", ".join(next(iter(r)) for r in stage["goal"]))
    assert "rate x 0.5 s" in done.stdout
    verbose = cli("sgenv", "tasks", "--verbose").stdout
    assert "done when: object angle +0.3 rad; time limit 1.2 s" in verbose
    assert "[0, 0, 1, 0, 0, 0] V = w" in verbose


# ------------------------------------------------------------ sgenv run's table
@pytest.mark.slow
def test_run_table_has_units_and_a_legend():
    done = cli("sgenv", "run", "finger-slide", "--steps", "2")
    assert done.returncode in (0, 1), done.stderr
    lines = done.stdout.splitlines()
    header = next(i for i, line in enumerate(lines) if line.lstrip().startswith("step"))
    for column in (
        "t [s]",
        "psi [rad]",
        "fx [N]",
        "fy [N]",
        "tau [N·m]",
        "progress [m]",
        "plan [ms]",
    ):
        assert column in lines[header]
    legend = lines[header + 1]
    assert legend.startswith("legend: ")
    for word in ("planned/realized", "ok:", "psi:", "progress:", "slide 0.05 m"):
        assert word in legend
    assert len(lines[header + 2].split()) == len(lines[header].replace(" [", "[").split())


def test_infinite_phi_c_is_explained_where_printed():
    done = cli("planner-service", "select", "cube-palm")
    assert done.returncode == 0, done.stderr
    assert "+inf" in done.stdout  # cube-palm's slff has no competitor (docs/method.md §7)
    assert "+inf: Φ_c = +∞ means no other compatible mode" in done.stdout
    modes = cli("planner-service", "modes", "cube-palm").stdout  # only finite Φ_g there
    assert "+inf" not in modes


def test_seed_help_says_what_the_seed_draws():
    done = subprocess.run(
        [str(BIN / "sgenv"), "run", "--help"], capture_output=True, text=True, timeout=60,
        env={**os.environ, "COLUMNS": "200"},
    )  # fmt: skip
    text = " ".join(done.stdout.replace("│", " ").split())
    assert "configs/env.yaml" in text and "sensor_noise" in text and "object_pose_noise" in text
    assert "changes nothing" in text


# ------------------------------------------------------------ compile notice
NOTICE = "compiling numeric kernels (once, about a minute) ..."
# Seconds to wait for the notice: a fresh process imports the planner and numba and
# starts the embedded planner first (a few seconds; generous for a loaded machine).
NOTICE_WAIT_S = 120


@pytest.mark.slow
def test_first_run_with_a_cold_cache_says_it_compiles(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}  # nothing cached there
    env.pop("PLANNER_SERVICE_JIT", None)
    env.pop("NUMBA_DISABLE_JIT", None)
    proc = subprocess.Popen(
        [str(BIN / "sgenv"), "run", "cube-palm", "--steps", "1", "--quiet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env,
        start_new_session=True,  # its planner processes too: one group to stop
    )  # fmt: skip
    first: list[str] = []
    reader = threading.Thread(target=lambda: first.append(proc.stderr.readline()), daemon=True)
    reader.start()
    try:
        reader.join(NOTICE_WAIT_S)
    finally:  # the compile itself takes minutes: stop the command (and its children) now
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert first and first[0] == NOTICE + "\n"


_COMPILE_ONE = (
    "import numpy as np\n"
    "from planner_service.core import cones\n"
    "print(cones._stack.dispatcher()(np.zeros((1, 3)), np.ones((2, 3))).shape)\n"
)  # one small kernel (and its inlined helper): compiled in a few seconds


def _compile_one(cache: Path, *, notice: bool) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    env.pop("NUMBA_DISABLE_JIT", None)
    if notice:
        env["PLANNER_SERVICE_COMPILE_NOTICE"] = "1"  # as a command line sets it for its children
    else:
        env.pop("PLANNER_SERVICE_COMPILE_NOTICE", None)
    done = subprocess.run(
        [sys.executable, "-c", _COMPILE_ONE], capture_output=True, text=True, timeout=300, env=env
    )
    assert done.returncode == 0 and done.stdout == "(3, 3)\n", done.stderr
    return done


@pytest.mark.slow
def test_compile_notice_only_when_compiling_and_silent_for_libraries(tmp_path):
    cache = tmp_path / "numba"
    assert _compile_one(cache, notice=True).stderr == NOTICE + "\n"  # cold: compiled
    assert _compile_one(cache, notice=True).stderr == ""  # warm: loaded from the cache
    # A library (no command line set it up): the notice is an INFO log record only.
    assert _compile_one(tmp_path / "other", notice=False).stderr == ""


# ------------------------------------------------------------ endpoints
@pytest.mark.parametrize(
    "tool, args, endpoint, problem",
    [
        ("sgenv", ["bridge", "cube-palm", "--listen"], "tcp/127.0.0.1", "HOST:PORT"),
        ("sgenv", ["bridge", "cube-palm", "--listen"], "tcp/127.0.0.1:99999", "port '99999'"),
        ("sgenv", ["run", "cube-palm", "--planner"], "tcp/[::1]:x", "port 'x'"),
        ("sgenv", ["run", "cube-palm", "--planner"], "foo/1.2.3.4:5", "unknown protocol 'foo'"),
        ("planner-service", ["serve", "--listen"], "tcp/::1:7447", "IPv6"),
        ("planner-service", ["query", "cube-palm", "--connect"], "udp/localhost", "HOST:PORT"),
        (
            "planner-service",
            ["query", "cube-palm", "--connect"],
            "tcp127.0.0.1:7447",
            "Endpoints must be",
        ),
    ],
)
def test_malformed_endpoints_are_one_line_naming_the_endpoint(tool, args, endpoint, problem):
    done = cli(tool, *args, endpoint)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    assert repr(endpoint) in lines[0] and problem in lines[0]
    assert ".rs:" not in lines[0] and "Json5Err" not in lines[0]


def test_endpoint_check_accepts_what_zenoh_opens():
    from planner_service.service.transport import check_endpoints

    good = ("tcp/127.0.0.1:0", "tcp/localhost:7447", "tcp/[::1]:7447", "tls/localhost:7447",
            "udp/127.0.0.1:7447", "unixsock-stream//tmp/x.sock", "tcp/127.0.0.1:7447#iface=lo")  # fmt: skip
    assert check_endpoints(good) == good


def test_a_listen_address_that_cannot_be_bound_is_one_line():
    # 192.0.2.1 (TEST-NET-1, RFC 5737) is on no interface: the listener cannot bind.
    done = cli("sgenv", "bridge", "cube-palm", "--listen", "tcp/192.0.2.1:7450")
    assert done.returncode == 2
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and "tcp/192.0.2.1:7450" in lines[0] and ".rs:" not in lines[0]


# ------------------------------------------------------------ output paths
@pytest.mark.parametrize(
    "tool, args, flag",
    [
        ("sgenv", ["run", "cube-palm", "--log", "{f}/run.mcap"], "--log"),
        ("sgenv", ["run", "cube-palm", "--video", "{f}/run.gif"], "--video"),
        ("sgenv", ["replay", "{d}/none.mcap", "--plot", "{f}/sub/p.png"], "--plot"),
        ("sgenv", ["replay", "{d}/none.mcap", "--csv", "{f}/p.csv"], "--csv"),
        ("sgenv", ["trials", "finger-pivot", "--log-dir", "{f}/logs"], "--log-dir"),
        ("planner-service", ["serve", "--log", "{f}/s.mcap"], "--log"),
        (
            "planner-service",
            [
                "optimize",
                "finger-pivot",
                "--mode",
                "sff",
                "--vary",
                "hand.0.x",
                "--plot",
                "{f}/t.png",
            ],
            "--plot",
        ),  # fmt: skip
    ],
)
def test_an_output_under_a_file_is_one_line_and_writes_nothing(tmp_path, tool, args, flag):
    blocker = tmp_path / "notes.txt"
    blocker.write_text("a file, not a folder\n")
    done = cli(tool, *(a.format(f=blocker, d=tmp_path) for a in args))
    assert done.returncode == 2 and done.stdout == "", done.stderr
    lines = done.stderr.splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith(f"error: {flag}: {blocker}/")
    assert lines[0].endswith(f"cannot write: {blocker} is a file, not a folder")
    assert (
        sorted(tmp_path.iterdir()) == [blocker] and blocker.read_text() == "a file, not a folder\n"
    )


def test_an_output_that_is_a_folder_is_one_line(tmp_path):
    done = cli("sgenv", "replay", str(tmp_path / "none.mcap"), "--csv", str(tmp_path))
    assert (
        done.returncode == 2
        and done.stderr == f"error: --csv: {tmp_path}: cannot write: is a folder\n"
    )
