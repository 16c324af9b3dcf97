"""Every shell command of README.md runs as written, block by block.

Each ```bash block after the install block is one test. Its lines run in order, in
a fresh working directory that holds a copy of ``configs/`` and empty ``docs/`` and
``logs/`` folders (so the figures and logs the commands write never touch the
repository), with the installed ``planner-service`` and ``sgenv`` of this
interpreter. Long-running commands (``serve``, ``router``, ``sgenv bridge``) are
started in the background, must still be running when the block's other commands
are done, and are stopped at the end. Every other command must exit with 0.

The only changes made to a command's text, so that concurrent runs never collide
and CI stays short:

* loopback endpoints ``tcp/127.0.0.1:<port>`` become free ports (the same port for
  the same number within a block; also in the copied ``configs/service.yaml``),
  and a bridge without ``--listen`` gets one;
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
README = ROOT / "README.md"
BIN = Path(sys.executable).parent
FENCE = re.compile(r"^```bash\n(.*?)^```", re.S | re.M)
ENDPOINT = re.compile(r"tcp/127\.0\.0\.1:(\d+)")
# One command of the README at most runs a short episode sweep; a loaded 2-core CI
# machine compiling kernels from cold needs well under this.
COMMAND_TIMEOUT_S = 300.0
# A background service is up when its port accepts connections (or, for a client
# without a port of its own, after this grace period).
START_TIMEOUT_S = 60.0
CLIENT_GRACE_S = 3.0
MAX_TRIALS = 2  # Monte-Carlo commands: enough to run every code path
MAX_SAMPLES = 100
LONG_RUNNING = {("planner-service", "serve"), ("planner-service", "router"), ("sgenv", "bridge")}


def _commands(block: str) -> list[list[str]]:
    """The block's commands as argument lists (continuations joined, comments cut)."""
    joined = block.replace("\\\n", " ")
    return [argv for line in joined.splitlines() if (argv := shlex.split(line, comments=True))]


def _blocks() -> list[tuple[str, list[list[str]]]]:
    text = README.read_text(encoding="utf-8")
    blocks = []
    for match in FENCE.finditer(text):
        commands = _commands(match.group(1))
        if not commands or commands[0][0] in ("python3", "source"):
            continue  # the install block (what CI itself runs) and the activation
        line = text.count("\n", 0, match.start()) + 1
        blocks.append((f"README.md:{line}", commands))
    return blocks


BLOCKS = _blocks()


def test_readme_shows_commands() -> None:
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


def _wait_for_port(port: int, process: subprocess.Popen[str]) -> None:
    import socket

    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            out, err = process.communicate()
            raise AssertionError(f"{process.args} exited with {process.returncode}: {err[-2000:]}")
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise AssertionError(f"{process.args} did not listen on port {port} in {START_TIMEOUT_S} s")


def _stop(process: subprocess.Popen[str]) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


@pytest.mark.slow
@pytest.mark.parametrize("commands", [c for _, c in BLOCKS], ids=[n for n, _ in BLOCKS])
def test_readme_block_runs(commands: list[list[str]], tmp_path: Path) -> None:
    shutil.copytree(ROOT / "configs", tmp_path / "configs")
    (tmp_path / "docs" / "figures").mkdir(parents=True)
    (tmp_path / "logs").mkdir()
    ports: dict[str, str] = {}

    def swap(text: str) -> str:
        return ENDPOINT.sub(lambda m: ports.setdefault(m.group(1), free_endpoint()), text)

    commands = [[swap(arg) for arg in argv] for argv in commands]
    service = tmp_path / "configs" / "service.yaml"
    service.write_text(swap(service.read_text(encoding="utf-8")), encoding="utf-8")

    def listens(argv: list[str]) -> list[str]:
        found = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a in ("--listen", "-l")]
        if tuple(argv[:2]) == ("planner-service", "serve") and "--config" in argv and not found:
            found = [m.group(0) for m in ENDPOINT.finditer(service.read_text(encoding="utf-8"))]
        return found

    served = {ep for argv in commands if tuple(argv[:2]) in LONG_RUNNING for ep in listens(argv)}
    env = dict(os.environ, MPLBACKEND="Agg", NO_COLOR="1", COLUMNS="120")
    with ExitStack() as stack:
        background: list[subprocess.Popen[str]] = []
        for argv in commands:
            argv = _cap(_cap(argv, "--trials", MAX_TRIALS), "--samples", MAX_SAMPLES)
            for arg in argv:
                for match in ENDPOINT.finditer(arg):
                    if tuple(argv[:2]) not in LONG_RUNNING and match.group(0) not in served:
                        server = subprocess.Popen(
                            [str(BIN / "planner-service"), "serve", "--listen", match.group(0)],
                            cwd=tmp_path,
                            env=env,
                            stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE,
                            text=True,
                        )
                        stack.callback(_stop, server)
                        _wait_for_port(_port(match.group(0)), server)
                        served.add(match.group(0))
            if tuple(argv[:2]) == ("sgenv", "bridge") and "--listen" not in argv:
                argv = [*argv, "--listen", free_endpoint()]
            program = [str(BIN / argv[0]), *argv[1:]]
            if tuple(argv[:2]) in LONG_RUNNING:
                process = subprocess.Popen(
                    program,
                    cwd=tmp_path,
                    env=env,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.PIPE,
                    text=True,
                )
                stack.callback(_stop, process)
                background.append(process)
                if own := listens(argv):
                    _wait_for_port(_port(own[0]), process)
                else:
                    time.sleep(CLIENT_GRACE_S)
                continue
            done = subprocess.run(
                program,
                cwd=tmp_path,
                env=env,
                capture_output=True,
                text=True,
                timeout=COMMAND_TIMEOUT_S,
            )
            assert done.returncode == 0, f"{shlex.join(argv)}\n{done.stderr[-3000:]}"
        for process in background:
            assert process.poll() is None, f"{process.args} stopped early"
