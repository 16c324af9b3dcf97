"""Every shell command of README.md and docs/*.md runs as written, block by block.

Each ```bash block (after README's install block) is one test. Its lines run in
order, in a fresh working directory that holds a copy of ``configs/`` and empty
``docs/`` and ``logs/`` folders (so the figures and logs the commands write never
touch the repository), with the installed ``planner-service`` and ``sgenv`` of this
interpreter. Long-running commands (``serve``, ``router``, ``sgenv bridge``) are
started in the background, must still be running when the block's other commands
are done, and are stopped at the end. Every other command must exit with 0.
README's sample outputs (```console blocks) run the same way: their ``$`` commands in
order, in one working directory, without what a pipe does to the shown output.
docs/security.md's secured deployment runs in a folder holding the secrets its
OpenSSL block makes. Blocks that run ``benchmarks/`` scripts are benchmarks, not
tests (the brief's rule: Monte-Carlo runs and long sweeps are benchmark scripts).

The only changes made to a command's text or the copied settings, so that
concurrent runs never collide and CI stays short:

* loopback endpoints ``tcp/127.0.0.1:<port>`` become free ports (the same port for
  the same number within a block; also in the copied ``configs/service.yaml``),
  and a bridge without an endpoint gets one; the copied ``configs/zenoh/*.json5``
  use a free port instead of 7447 and listen on 127.0.0.1 instead of 0.0.0.0;
* a command that connects to an endpoint no command of its block serves gets a
  ``planner-service serve --listen`` on it, started by the test (as a reader would
  have one running);
* Monte-Carlo sizes are capped: ``--trials`` to :data:`MAX_TRIALS`, ``--samples``
  to :data:`MAX_SAMPLES`.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import pytest
from servers import free_endpoint

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SECURITY = ROOT / "docs" / "security.md"
BIN = Path(sys.executable).parent
FENCE = re.compile(r"^```bash\n(.*?)^```", re.S | re.M)
CONSOLE = re.compile(r"^```console\n(.*?)^```", re.S | re.M)
ENDPOINT = re.compile(r"tcp/127\.0\.0\.1:(\d+)")
# One command of the README at most runs a short episode sweep; a loaded 2-core CI
# machine compiling kernels from cold needs well under this.
COMMAND_TIMEOUT_S = 300.0
# A background service is up when it says so on stderr; the planner says it after
# its warm-up, which on a cold kernel cache compiles them (minutes on a loaded CI box).
START_TIMEOUT_S = 400.0
READY = {
    ("planner-service", "serve"): "INFO serving ",
    ("planner-service", "router"): "listening on",
    ("sgenv", "bridge"): "sgenv bridge: robot ",
}
MAX_TRIALS = 2  # Monte-Carlo commands: enough to run every code path
MAX_SAMPLES = 100


def _commands(block: str) -> list[list[str]]:
    """The block's commands as argument lists (continuations joined, comments cut)."""
    joined = block.replace("\\\n", " ")
    return [argv for line in joined.splitlines() if (argv := shlex.split(line, comments=True))]


def _fences(path: Path) -> list[tuple[int, str]]:
    text = path.read_text(encoding="utf-8")
    return [(text.count("\n", 0, m.start()) + 1, m.group(1)) for m in FENCE.finditer(text)]


def _prompted(block: str) -> str:
    """The ``$ `` command lines of a ```console block (with their continuations), the
    part before a pipe (``| cut ...`` only trims what is shown)."""
    lines, out, more = block.splitlines(), [], False
    for line in lines:
        if line.startswith("$ ") or more:
            command = line[2:] if line.startswith("$ ") else line
            more = command.rstrip().endswith("\\")
            out.append(command.split(" | ")[0])
    return "\n".join(out)


def _console_commands(path: Path) -> list[list[str]]:
    text = path.read_text(encoding="utf-8")
    return [argv for m in CONSOLE.finditer(text) for argv in _commands(_prompted(m.group(1)))]


def _blocks() -> list[tuple[str, list[list[str]]]]:
    blocks = []
    for path in DOCS:
        for line, block in _fences(path):
            commands = _commands(block)
            if not commands or commands[0][0] in ("python3", "source"):
                continue  # the install block (what CI itself runs) and the activation
            if path == SECURITY or commands[0][0] == ".venv/bin/python":
                continue  # the secured deployment (below); benchmark scripts (not tests)
            blocks.append((f"{path.relative_to(ROOT)}:{line}", commands))
    return blocks


BLOCKS = _blocks()
# docs/security.md: the deployment (run from the folder with secrets/), then the secrets
SECURITY_BLOCKS = tuple(block for _, block in reversed(_fences(SECURITY)[:2]))


def test_docs_show_commands() -> None:
    # the planner's, the service's, the simulation's and the robustness commands
    programs = {argv[1] for _, block in BLOCKS for argv in block}
    assert {"select", "serve", "query", "run", "replay", "robustness"} <= programs


def _cap(argv: list[str], flag: str, cap: int) -> list[str]:
    out = list(argv)
    for i, arg in enumerate(out[:-1]):
        if arg == flag and int(out[i + 1]) > cap:
            out[i + 1] = str(cap)
    return out


def _port(endpoint: str) -> int:
    return int(endpoint.rsplit(":", 1)[1])


def _wait_until_ready(process: subprocess.Popen[str], err: Path, ready: str) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        text = err.read_text(encoding="utf-8", errors="replace")
        if ready in text:
            return
        if process.poll() is not None:
            raise AssertionError(f"{process.args} exited with {process.returncode}: {text[-2000:]}")
        time.sleep(0.1)
    raise AssertionError(f"{process.args} did not say {ready!r} within {START_TIMEOUT_S} s")


def _stop(process: subprocess.Popen[str]) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _workdir(tmp: Path) -> Path:
    shutil.copytree(ROOT / "configs", tmp / "configs")
    (tmp / "docs" / "figures").mkdir(parents=True)
    (tmp / "logs").mkdir()
    return tmp


def _run_block(commands: list[list[str]], cwd: Path) -> None:
    """Run one block's commands in ``cwd`` as described in the module docstring."""
    ports: dict[str, str] = {}

    def swap(text: str) -> str:
        return ENDPOINT.sub(lambda m: ports.setdefault(m.group(1), free_endpoint()), text)

    commands = [[swap(arg) for arg in argv] for argv in commands]
    service = cwd / "configs" / "service.yaml"
    service.write_text(swap(service.read_text(encoding="utf-8")), encoding="utf-8")
    secure_port = _port(free_endpoint())
    for path in (cwd / "configs" / "zenoh").glob("*.json5"):
        text = path.read_text(encoding="utf-8").replace("tls/0.0.0.0:7447", "tls/127.0.0.1:7447")
        path.write_text(text.replace(":7447", f":{secure_port}"), encoding="utf-8")

    def listens(argv: list[str]) -> list[str]:
        found = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a in ("--listen", "-l")]
        if found:
            return found
        if tuple(argv[:2]) == ("planner-service", "serve") and "--config" in argv:
            return [m.group(0) for m in ENDPOINT.finditer(service.read_text(encoding="utf-8"))]
        if tuple(argv[:2]) == ("planner-service", "router") and "--zenoh-config" in argv:
            return [f"tls/127.0.0.1:{secure_port}"]
        return []

    served = {ep for argv in commands if tuple(argv[:2]) in READY for ep in listens(argv)}
    env = dict(os.environ, MPLBACKEND="Agg", NO_COLOR="1", COLUMNS="120")
    with ExitStack() as stack:
        background: list[subprocess.Popen[str]] = []

        def start(program: list[str]) -> None:
            err = cwd / f"background-{len(background)}.err"
            with err.open("w") as f:
                process = subprocess.Popen(
                    program, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=f, text=True
                )
            stack.callback(_stop, process)
            background.append(process)
            _wait_until_ready(process, err, READY[(Path(program[0]).name, program[1])])

        for argv in commands:
            argv = _cap(_cap(argv, "--trials", MAX_TRIALS), "--samples", MAX_SAMPLES)
            for arg in argv:
                for match in ENDPOINT.finditer(arg):
                    if tuple(argv[:2]) not in READY and match.group(0) not in served:
                        start([str(BIN / "planner-service"), "serve", "--listen", match.group(0)])
                        served.add(match.group(0))
            if tuple(argv[:2]) == ("sgenv", "bridge") and not {"--listen", "--zenoh-config"} & set(
                argv
            ):
                argv = [*argv, "--listen", free_endpoint()]
            program = [str(BIN / argv[0]), *argv[1:]]
            if tuple(argv[:2]) in READY:
                start(program)
                continue
            done = subprocess.run(
                program,
                cwd=cwd,
                env=env,
                capture_output=True,
                text=True,
                timeout=COMMAND_TIMEOUT_S,
            )
            assert done.returncode == 0, f"{shlex.join(argv)}\n{done.stderr[-3000:]}"
        for process in background:
            assert process.poll() is None, f"{process.args} stopped early"


@pytest.mark.slow
@pytest.mark.parametrize("commands", [c for _, c in BLOCKS], ids=[n for n, _ in BLOCKS])
def test_block_runs(commands: list[list[str]], tmp_path: Path) -> None:
    _run_block(commands, _workdir(tmp_path))


# The sample outputs (```console blocks) of README.md: their ``$`` commands, in order,
# in one working directory (the replay sample reads the log the run before it wrote).
# docs/scenes.md's are run by tests/test_scene_walkthrough.py.
CONSOLE_DOCS = [ROOT / "README.md"]


@pytest.mark.slow
@pytest.mark.parametrize("path", CONSOLE_DOCS, ids=[p.name for p in CONSOLE_DOCS])
def test_sample_output_commands_run(path: Path, tmp_path: Path) -> None:
    commands = _console_commands(path)
    assert len(commands) >= 10  # select, modes, stamp, optimize, ..., sgenv replay
    _run_block(commands, _workdir(tmp_path))


def test_secured_deployment_runs_as_written(tmp_path: Path) -> None:
    # docs/security.md: make the secrets with its OpenSSL block, then run its
    # deployment block from the folder that holds them (as the doc says).
    text = SECURITY.read_text(encoding="utf-8")
    make, deploy = SECURITY_BLOCKS
    cwd = _workdir(tmp_path)
    done = subprocess.run(
        ["bash", "-euo", "pipefail", "-c", make], cwd=cwd, capture_output=True, text=True,
        timeout=COMMAND_TIMEOUT_S,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    secrets = cwd / "secrets"
    for who in ("planner", "operator", "robot", "router"):
        verified = subprocess.run(
            ["openssl", "verify", "-CAfile", "ca.pem", f"{who}.pem"],
            cwd=secrets, capture_output=True, text=True,
        )  # fmt: skip
        assert verified.returncode == 0, verified.stderr
    assert "change-me-planner" in (secrets / "passwords.txt").read_text()
    assert "--zenoh-config" in text
    _run_block(_commands(deploy), cwd)
