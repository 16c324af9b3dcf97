"""Planner service speed: medians on this machine (not run by the tests).

    python benchmarks/bench_service.py [--repeats N] [--duration S] [--in-process]
                                       [--workers N] [--executor thread|process]
                                       [--inline-max-contacts N]

Starts ``planner-service serve`` as a separate process on a free loopback port
(``--in-process``: a server thread in this process instead), then measures for
cube-palm:

* the in-process compute time (``LocalPlanner.plan``) and the server's own
  ``compute_ms``;
* the round trip of a ``PlanRequest`` above the server's compute time (target,
  issue 3: <= 2 ms) at three layers (wire bytes; + reply validation; the full
  ``client.plan`` returning library objects; ``client.plan()`` itself, whose
  candidates other than the best are built on first access), with the costs that
  make it up (``--in-process``: also on the server's own session, and
  ``client.request`` there, as ``sgenv run`` asks its embedded planner);
* sustained throughput (requests/s) with 1, 2 and 4 client threads, each with its
  own Zenoh session, closed loop.

``--pool`` measures a planner pool instead (issue 12; target: 2 servers >= 1.7x the
requests/s of 1, with 4 clients): a ``planner-service router`` process on loopback,
then 1 and 2 ``planner-service serve`` processes joined to it as Zenoh clients, and
``--clients`` closed-loop :class:`~planner_service.service.pool.PlannerPool` clients
(``--client-processes``: each in its own process, so the clients' Python does not
share one GIL). Each server count is measured ``--pool-repeats`` times, alternating;
medians and their ratio are printed; ``--candidates solutions`` asks for the short
replies a control loop asks for (only the modes with an HFVC), ``--replan`` a new hand
pose per request (as a control loop's replans: no planner cache hit)::

    python benchmarks/bench_service.py --pool [--clients 4] [--client-processes]
        [--candidates all|solutions] [--replan]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack
from typing import Any

import zenoh

from planner_service.core.local import LocalPlanner
from planner_service.core.scene import load_scene, scene_from_dict, scene_to_dict
from planner_service.core.wrench_stamping import Selection
from planner_service.service.client import PlannerClient, PlannerUnavailableError
from planner_service.service.messages import PlanReply, PlanRequest, decode, encode
from planner_service.service.server import PlannerServer, ServiceConfig
from planner_service.service.transport import zenoh_config

SCENE = "cube-palm"
# --replan: the hand moves by up to this along x from request to request (m): a new
# geometry each time (the planner's caches keep exact bytes), the same contacts and modes
REPLAN_SHIFT_M = 5e-4
KEY = "bench/planner"
THREAD_COUNTS = (1, 2, 4)
START_TIMEOUT_S = 120.0
REQUEST_TIMEOUT_S = 30.0
POOL_TARGET_RATIO = 1.7  # issue 12: 2 server processes >= 1.7x the requests/s of one
POOL_SERVER_COUNTS = (1, 2)
POOL_WARM_UP_REQUESTS = 20  # per client, before the clock starts (links and routes settle)
# A pool client resends a request no server answered within this (a plan takes ~2 ms;
# a stall is a lost query, which the run then reports).
POOL_ATTEMPT_TIMEOUT_S = 2.0


def free_endpoint() -> str:
    """A loopback TCP endpoint on a currently free port."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def connect(endpoint: str) -> PlannerClient:
    """A client, retrying while the server process is still starting."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while True:
        try:
            return PlannerClient(endpoint, key=KEY, timeout=START_TIMEOUT_S)
        except PlannerUnavailableError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def median_us(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn`` in microseconds (after one warm-up call)."""
    fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        samples.append((time.perf_counter_ns() - t0) / 1e3)
    return statistics.median(samples)


def throughput(endpoint: str, threads: int, duration: float) -> float:
    """Requests/s answered with ``threads`` closed-loop clients over ``duration`` s."""
    scene = load_scene(SCENE)
    counts = [0] * threads
    start = threading.Barrier(threads + 1)
    stop = threading.Event()

    def run(k: int) -> None:
        with PlannerClient(endpoint, key=KEY, timeout=REQUEST_TIMEOUT_S) as client:
            client.plan(scene)
            start.wait()
            while not stop.is_set():
                client.plan(scene)
                counts[k] += 1

    workers = [threading.Thread(target=run, args=(k,)) for k in range(threads)]
    for w in workers:
        w.start()
    start.wait()
    t0 = time.perf_counter()
    time.sleep(duration)
    stop.set()
    for w in workers:
        w.join()
    return sum(counts) / (time.perf_counter() - t0)


def cli_command(*args: str) -> list[str]:
    """``planner-service ARGS`` run by this interpreter."""
    return [sys.executable, "-c", "from planner_service.cli import main; main()", *args]


def _pool_client(
    endpoint: str,
    scene_name: str,
    duration: float,
    barrier: Any,
    out: Any,
    mode: str,
    servers: int,
    candidates: str = "all",
    replan: bool = False,
) -> None:
    """One closed-loop pool client: plan until ``duration`` s after the barrier; put the
    count. ``replan``: each request moves the hand by a random amount within
    ``REPLAN_SHIFT_M`` along x, a geometry no planner has seen (a control loop's replans)."""
    import dataclasses
    import random

    from planner_service.core.scene import Pose
    from planner_service.service.pool import PlannerPool

    scene = load_scene(scene_name)
    rng = random.Random()  # seeded from the OS: no two clients send the same scene
    (hx, hy), angle = scene.hand.position, scene.hand.angle

    def next_scene():  # noqa: ANN202
        if not replan:
            return scene
        dx = rng.uniform(-REPLAN_SHIFT_M, REPLAN_SHIFT_M)
        return dataclasses.replace(scene, hand=Pose((hx + dx, hy), angle))

    count, resent = -1, 0
    try:
        with PlannerPool(
            endpoint,
            key=KEY,
            timeout=REQUEST_TIMEOUT_S,
            mode=mode,
            attempt_timeout=POOL_ATTEMPT_TIMEOUT_S,
        ) as client:
            client.wait_for_servers(servers, START_TIMEOUT_S)
            for _ in range(POOL_WARM_UP_REQUESTS):
                client.plan(next_scene(), candidates=candidates)  # type: ignore[arg-type]
            barrier.wait()
            before = client.stats().resent
            end = time.perf_counter() + duration
            n = 0
            while time.perf_counter() < end:
                client.plan(next_scene(), candidates=candidates)  # type: ignore[arg-type]
                n += 1
            count, resent = n, client.stats().resent - before
    finally:
        out.put((count, resent))  # count -1: this client failed (its traceback is on stderr)


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc; 0 elsewhere)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def pool_throughput(
    endpoint: str,
    clients: int,
    duration: float,
    processes: bool,
    watch: dict[str, list[int]],
    mode: str,
    candidates: str = "all",
    replan: bool = False,
) -> tuple[float, dict[str, float]]:
    """Requests/s of ``clients`` closed-loop pool clients (threads or processes) over
    ``duration`` s, and the CPU seconds per request of each role (pids in ``watch``)."""
    n = len(watch["servers"])
    import multiprocessing as mp
    import queue as queue_mod

    if processes:
        ctx = mp.get_context("spawn")
        barrier: Any = ctx.Barrier(clients + 1)
        out: Any = ctx.Queue()
        workers: list[Any] = [
            ctx.Process(
                target=_pool_client,
                args=(endpoint, SCENE, duration, barrier, out, mode, n, candidates, replan),
            )
            for _ in range(clients)
        ]
    else:
        barrier = threading.Barrier(clients + 1)
        out = queue_mod.SimpleQueue()
        workers = [
            threading.Thread(
                target=_pool_client,
                args=(endpoint, SCENE, duration, barrier, out, mode, n, candidates, replan),
            )
            for _ in range(clients)
        ]
    for w in workers:
        w.start()
    if processes:
        watch = {**watch, "clients": []}
    barrier.wait(START_TIMEOUT_S)
    if processes:
        watch["clients"] = [w.pid for w in workers]
    else:
        watch = {**watch, "clients": [os.getpid()]}
    cpu0 = {role: sum(map(cpu_seconds, pids)) for role, pids in watch.items()}
    t0 = time.perf_counter()
    time.sleep(duration * 0.95)  # CPU read just before the clients stop
    cpu1 = {role: sum(map(cpu_seconds, pids)) for role, pids in watch.items()}
    reports = [out.get(timeout=START_TIMEOUT_S) for _ in range(clients)]
    if min(count for count, _ in reports) < 0:
        raise RuntimeError("a pool client failed (see its traceback above)")
    total = sum(count for count, _ in reports)
    resent = sum(r for _, r in reports)
    elapsed = time.perf_counter() - t0
    for w in workers:
        w.join()
    rate = total / max(elapsed, duration)
    per_request = {role: (cpu1[role] - cpu0[role]) / (0.95 * duration * rate) for role in watch}
    if resent:
        print(f"  ({resent} requests resent to another server during the run)")
    return rate, per_request


def run_pool(args: argparse.Namespace) -> None:
    """Planner pool: requests/s with 1 and 2 server processes behind one router."""
    from planner_service.service.pool import PlannerPool

    endpoint = free_endpoint()
    with ExitStack() as stack:
        router = subprocess.Popen(
            cli_command("router", "--listen", endpoint), stderr=subprocess.DEVNULL
        )
        stack.callback(router.wait, 30)
        stack.callback(router.terminate)
        servers: list[subprocess.Popen[bytes]] = []

        mesh = args.topology == "mesh"

        def start_server() -> None:
            # router: every message goes through the router process. mesh: the servers
            # are peers listening on their own ports; the router only introduces them
            # (gossip) and requests go straight from a (peer) client to a server.
            cmd = cli_command(
                "serve",
                "--zenoh-mode",
                "peer" if mesh else "client",
                *(("--listen", free_endpoint()) if mesh else ()),
                "--connect",
                endpoint,
                "--key",
                KEY,
                "--workers",
                str(args.workers),
                "--executor",
                args.executor,
            )
            proc = subprocess.Popen(cmd, stderr=subprocess.DEVNULL)
            stack.callback(proc.wait, 30)
            stack.callback(proc.terminate)
            servers.append(proc)

        client_mode = "peer" if mesh else "client"
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:  # the router process may still be starting
            try:
                watcher = stack.enter_context(
                    PlannerPool(endpoint, key=KEY, timeout=START_TIMEOUT_S, mode=client_mode)
                )
                break
            except PlannerUnavailableError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        results: dict[int, list[float]] = {n: [] for n in POOL_SERVER_COUNTS}
        cpu: dict[int, list[dict[str, float]]] = {n: [] for n in POOL_SERVER_COUNTS}
        for n in POOL_SERVER_COUNTS:
            while len(servers) < n:
                start_server()
            watcher.wait_for_servers(n, START_TIMEOUT_S)
            watch = {"router": [router.pid], "servers": [p.pid for p in servers[:n]]}
            for _ in range(args.pool_repeats):
                rate, per_request = pool_throughput(
                    endpoint,
                    args.clients,
                    args.duration,
                    args.client_processes,
                    watch,
                    client_mode,
                    args.candidates,
                    args.replan,
                )
                results[n].append(rate)
                cpu[n].append(per_request)
        medians = {n: statistics.median(v) for n, v in results.items()}
        kind = "processes" if args.client_processes else "threads"
        print(
            f"planner pool benchmark, scene {SCENE}, {args.topology}: router + "
            f"`planner-service serve` processes "
            f"({args.workers} {args.executor} workers each), {args.clients} client {kind}, "
            f"{args.pool_repeats} x {args.duration:g} s per count, replies listing "
            f"{args.candidates} candidates (options.candidates)"
            + (", every request a new hand pose (--replan)" if args.replan else "")
        )
        print(f"{'median':>12s}  quantity")
        for n in POOL_SERVER_COUNTS:
            runs = ", ".join(f"{v:.0f}" for v in results[n])
            print(f"{medians[n]:10.1f} /s  {n} server process(es)  (runs: {runs})")
            shares = ", ".join(
                f"{role} {statistics.median(c[role] for c in cpu[n]) * 1e3:.2f}"
                for role in cpu[n][0]
            )
            print(f"{'':14s}CPU ms per request: {shares}")
        ratio = medians[POOL_SERVER_COUNTS[-1]] / medians[POOL_SERVER_COUNTS[0]]
        verdict = "met" if ratio >= POOL_TARGET_RATIO else "NOT met"
        print(
            f"{ratio:10.2f} x   2 servers / 1 server (target >= {POOL_TARGET_RATIO:g}x: {verdict})"
        )
        # Servers and clients share this machine's cores: with every core busy, no
        # more than cores / (CPU per request, all roles) requests/s can be answered.
        n_max = POOL_SERVER_COUNTS[-1]
        per_request = sum(statistics.median(c[role] for c in cpu[n_max]) for role in cpu[n_max][0])
        cores = os.cpu_count() or 1
        if per_request > 0:
            bound = cores / per_request
            print(
                f"{bound:10.1f} /s  CPU bound with {n_max} servers: {cores} cores / "
                f"{per_request * 1e3:.2f} ms CPU per request (all roles) = "
                f"{bound / medians[POOL_SERVER_COUNTS[0]]:.2f}x the 1-server median"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--duration", type=float, default=3.0, help="seconds per throughput run")
    parser.add_argument(
        "--in-process", action="store_true", help="serve from a thread of this process"
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--executor", choices=("thread", "process"), default="process")
    parser.add_argument(
        "--inline-max-contacts",
        type=int,
        default=None,
        help="process executor: scenes up to this size plan in-thread "
        "(default: the server's, 4; 0 measures the planner-process hop)",
    )
    parser.add_argument(
        "--pool", action="store_true", help="measure a planner pool (1 vs 2 servers)"
    )
    parser.add_argument("--clients", type=int, default=4, help="--pool: closed-loop clients")
    parser.add_argument(
        "--client-processes", action="store_true", help="--pool: one process per client"
    )
    parser.add_argument("--pool-repeats", type=int, default=3, help="--pool: runs per server count")
    parser.add_argument(
        "--candidates",
        choices=("all", "solutions"),
        default="all",
        help="--pool: the requests' options.candidates (solutions: the replies of a control loop)",
    )
    parser.add_argument(
        "--replan",
        action="store_true",
        help="--pool: every request a hand pose not seen before (no planner cache hits)",
    )
    parser.add_argument(
        "--topology",
        choices=("router", "mesh"),
        default="mesh",
        help="--pool: all traffic through the router, or peers meeting at the router",
    )
    args = parser.parse_args()
    if args.pool:
        run_pool(args)
        return

    endpoint = free_endpoint()
    scene = load_scene(SCENE)
    local = LocalPlanner()
    local.warm_up()

    with ExitStack() as stack:
        if args.in_process:
            extra = (
                {}
                if args.inline_max_contacts is None
                else {"inline_max_contacts": args.inline_max_contacts}
            )
            server = PlannerServer(
                ServiceConfig(
                    key=KEY,
                    listen=(endpoint,),
                    workers=args.workers,
                    executor=args.executor,
                    **extra,
                )
            )
            stack.enter_context(server)
        else:
            cmd = [
                sys.executable,
                "-c",
                "from planner_service.cli import main; main()",
                "serve",
                "--listen",
                endpoint,
                "--key",
                KEY,
                "--workers",
                str(args.workers),
                "--executor",
                args.executor,
            ]
            config_file = None
            if args.inline_max_contacts is not None:  # no CLI flag for it: a settings file
                config_file = stack.enter_context(
                    tempfile.NamedTemporaryFile("w", suffix=".yaml", prefix="bench-service-")
                )
                config_file.write(f"inline_max_contacts: {args.inline_max_contacts}\n")
                config_file.flush()
                cmd += ["--config", config_file.name]
            proc = subprocess.Popen(cmd, stderr=subprocess.DEVNULL)
            stack.callback(proc.wait, 30)
            stack.callback(proc.terminate)
        client = stack.enter_context(connect(endpoint))
        client.wait_for_planner()
        client.timeout = REQUEST_TIMEOUT_S

        compute_us = median_us(lambda: local.plan(scene), args.repeats)
        request_bytes = encode(PlanRequest(request_id="bench", scene=scene_to_dict(scene)))
        raw = stack.enter_context(zenoh.open(zenoh_config("client", (), (endpoint,))))
        # Three layers of one round trip, each minus the server's own compute_ms:
        #   wire:      request bytes out -> reply bytes in (server decodes, plans, encodes)
        #   message:   + the client validating the reply into a PlanReply
        #   library:   client.plan(): + scene_to_dict/encode before, Selection objects after
        wire, message, library, server_compute = [], [], [], []
        for i in range(args.repeats + 1):
            t0 = time.perf_counter_ns()
            [answer] = list(
                raw.get(f"{KEY}/plan", payload=request_bytes, timeout=REQUEST_TIMEOUT_S)
            )
            t1 = time.perf_counter_ns()
            reply = decode(answer.ok.payload.to_bytes(), PlanReply, reject_duplicate_keys=False)
            t2 = time.perf_counter_ns()
            t3 = time.perf_counter_ns()
            full = client.plan_reply(scene)
            Selection.from_dict(full.selection_dict())
            t4 = time.perf_counter_ns()
            if i == 0:
                continue  # warm-up
            wire.append((t1 - t0) / 1e3 - reply.compute_ms * 1e3)
            message.append((t2 - t0) / 1e3 - reply.compute_ms * 1e3)
            library.append((t4 - t3) / 1e3 - full.compute_ms * 1e3)
            server_compute.append(full.compute_ms * 1e3)
        round_trip_us = statistics.median(library) + statistics.median(server_compute)
        compute_median_us = statistics.median(server_compute)
        # client.plan() itself, to its best candidate (the other candidates are built
        # on first access, as LocalPlanner.plan's), minus the median server compute.
        plan_best: list[float] = []
        for i in range(args.repeats + 1):
            t0 = time.perf_counter_ns()
            _ = client.plan(scene).best
            t1 = time.perf_counter_ns()
            if i:
                plan_best.append((t1 - t0) / 1e3 - compute_median_us)
        # --in-process: the same on the server's own session (how sgenv queries its
        # embedded planner): Zenoh routes it inside the process; `request` is sgenv's
        # call (PlanRequest in, validated PlanReply out).
        same_session: list[float] = []
        same_session_request: list[float] = []
        if args.in_process:
            with PlannerClient(key=KEY, timeout=REQUEST_TIMEOUT_S, session=server.session) as own:
                for i in range(args.repeats + 1):
                    t0 = time.perf_counter_ns()
                    full = own.plan_reply(scene)
                    Selection.from_dict(full.selection_dict())
                    t1 = time.perf_counter_ns()
                    if i:
                        same_session.append((t1 - t0) / 1e3 - full.compute_ms * 1e3)
                for i in range(args.repeats + 1):
                    t0 = time.perf_counter_ns()
                    request = PlanRequest(
                        request_id=own.new_request_id(), scene=scene_to_dict(scene)
                    )
                    full = own.request("plan", request, PlanReply)
                    t1 = time.perf_counter_ns()
                    if i:
                        same_session_request.append((t1 - t0) / 1e3 - full.compute_ms * 1e3)

        # The pieces of the overhead (messages and conversions), measured alone.
        selection = local.plan(scene)
        reply_bytes = encode(client.plan_reply(scene))
        reply_dict = json.loads(reply_bytes)
        pieces = {
            "client: scene_to_dict + encode PlanRequest": median_us(
                lambda: encode(PlanRequest(request_id="b", scene=scene_to_dict(scene))),
                args.repeats,
            ),
            "server: decode PlanRequest + scene_from_dict": median_us(
                lambda: scene_from_dict(decode(request_bytes, PlanRequest).scene), args.repeats
            ),
            "server: Selection.to_dict + encode PlanReply": median_us(
                lambda: encode(
                    PlanReply(
                        request_id="b", compute_ms=1.0, planner_version="x", **selection.to_dict()
                    ),
                    validate=False,
                    plain=True,  # as the server encodes the stock planner's replies
                ),
                args.repeats,
            ),
            "client: decode (validate) PlanReply": median_us(
                lambda: decode(reply_bytes, PlanReply, reject_duplicate_keys=False), args.repeats
            ),
            "client: Selection.from_dict": median_us(
                lambda: Selection.from_dict(reply_dict), args.repeats
            ),
        }

        inline = (
            ""
            if args.inline_max_contacts is None
            else f", inline_max_contacts {args.inline_max_contacts}"
        )
        print(
            f"planner service benchmark, scene {SCENE}, "
            f"{'in-process' if args.in_process else 'separate-process'} server, "
            f"{args.workers} {args.executor} workers{inline}, {args.repeats} requests"
        )
        print(f"  PlanRequest {len(request_bytes)} B, PlanReply {len(reply_bytes)} B")
        print(f"{'median':>12s}  quantity")
        print(f"{compute_us / 1e3:10.3f} ms  in-process compute (LocalPlanner.plan)")
        print(f"{statistics.median(server_compute) / 1e3:10.3f} ms  server compute_ms")
        print(f"{round_trip_us / 1e3:10.3f} ms  round trip of client.plan (to Selection objects)")
        print("  round trip above the server's compute_ms (target <= 2 ms):")
        print(f"{statistics.median(wire) / 1e3:10.3f} ms    wire: request bytes -> reply bytes")
        print(f"{statistics.median(message) / 1e3:10.3f} ms    + reply validated into a PlanReply")
        print(
            f"{statistics.median(library) / 1e3:10.3f} ms    client.plan: + request encoding, Selection objects"
        )
        print(
            f"{statistics.median(plan_best) / 1e3:10.3f} ms    client.plan() to its best "
            "candidate (the others built on first access)"
        )
        if same_session:
            print(
                f"{statistics.median(same_session) / 1e3:10.3f} ms    client.plan on the server's "
                "own session (no network link; sgenv's embedded planner)"
            )
            print(
                f"{statistics.median(same_session_request) / 1e3:10.3f} ms    client.request "
                "(PlanRequest -> PlanReply) on the server's own session: sgenv's call"
            )
        print("  pieces, measured alone:")
        for name, us in pieces.items():
            print(f"{us / 1e3:10.3f} ms    {name}")
        for n in THREAD_COUNTS:
            print(
                f"{throughput(endpoint, n, args.duration):10.1f} /s  throughput, {n} client thread(s)"
            )


if __name__ == "__main__":
    main()
