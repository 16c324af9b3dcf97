"""``planner-service serve`` and ``planner-service query`` (registered by :mod:`planner_service.cli`).

Start a planner in one terminal and query it from another::

    planner-service serve --listen tcp/127.0.0.1:7447 --log logs/planner.mcap
    planner-service query cube-palm --connect tcp/127.0.0.1:7447 [--json]

A planner pool (:mod:`planner_service.service.pool`): servers joined through a router,
``query --pool`` sends to one live server and resends if it leaves::

    planner-service router --listen tcp/127.0.0.1:7447
    planner-service serve --zenoh-mode client --connect tcp/127.0.0.1:7447   # x N
    planner-service query cube-palm --pool --connect tcp/127.0.0.1:7447

``query`` prints exactly what ``planner-service select`` (or ``stamp --mode``) prints,
computed by the remote planner. ``schemas`` prints the JSON Schema of the messages.
"""

from __future__ import annotations

import logging
import sys

import typer

#: Exit code when the planner cannot be reached or answers with a non-input error.
EXIT_SERVICE_ERROR = 1
LOG_FORMAT = "planner-service: %(levelname)s %(message)s"


def _serve(
    config: str | None = typer.Option(
        None, "--config", "-c", help="Service settings (YAML), e.g. configs/service.yaml."
    ),
    listen: list[str] | None = typer.Option(
        None,
        "--listen",
        "-l",
        help="Zenoh endpoint to listen on (repeatable), e.g. tcp/127.0.0.1:7447.",
    ),
    connect: list[str] | None = typer.Option(
        None, "--connect", "-e", help="Zenoh endpoint to connect to (repeatable)."
    ),
    key: str | None = typer.Option(
        None, "--key", "-k", help="Key prefix (default sharedgrasp/planner)."
    ),
    log: str | None = typer.Option(
        None, "--log", help="Write every request and reply to this MCAP file."
    ),
    zenoh_mode: str | None = typer.Option(
        None, "--zenoh-mode", help="Zenoh session mode: peer or client."
    ),
    workers: int | None = typer.Option(None, "--workers", help="Requests computed concurrently."),
    executor: str | None = typer.Option(
        None,
        "--executor",
        help="Compute in worker threads (thread) or planner processes (process).",
    ),
    queue_limit: int | None = typer.Option(
        None, "--queue-limit", help="Requests allowed to wait; beyond: deadline_exceeded."
    ),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log every request on stderr."),
    zenoh_config: str | None = typer.Option(
        None,
        "--zenoh-config",
        help="Zenoh JSON5 config file (TLS, auth; docs/security.md); flags win over it.",
    ),
) -> None:
    """Serve plan/modes/health queries over Zenoh until Ctrl-C or SIGTERM."""
    from planner_service.cli.output import check_output_path, fail
    from planner_service.service.server import ServiceError, load_service_config, run_server

    if log is not None:
        check_output_path("--log", log)
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO, stream=sys.stderr, format=LOG_FORMAT
    )
    try:
        settings = load_service_config(
            config,
            listen=listen or None,
            connect=connect or None,
            key=key,
            log_path=log,
            mode=zenoh_mode,
            workers=workers,
            queue_limit=queue_limit,
            executor=executor,
            zenoh_config_file=zenoh_config,
        )
    except ServiceError as exc:
        fail(str(exc))
    try:
        run_server(settings)
    except ServiceError as exc:
        sys.stderr.write(f"error: {' '.join(str(exc).split())}\n")
        raise typer.Exit(EXIT_SERVICE_ERROR) from None


def _query(
    scene: str = typer.Argument(..., help="Example name or scene file."),
    connect: list[str] | None = typer.Option(
        None, "--connect", "-e", help="Planner (or router) endpoint (default tcp/127.0.0.1:7447)."
    ),
    key: str | None = typer.Option(
        None, "--key", "-k", help="Key prefix (default sharedgrasp/planner)."
    ),
    mode: str | None = typer.Option(
        None, "--mode", "-m", help="Stamp this mode (as `stamp --mode`) instead of selecting."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON document on stdout."),
    characteristic_length: float | None = typer.Option(
        None,
        "--characteristic-length",
        "-L",
        help="Override the scene's characteristic length L (m).",
    ),
    force_magnitude: float | None = typer.Option(
        None, "--force-magnitude", "-K", help="Override the scene's nominal force K_F (N)."
    ),
    deadline_ms: float | None = typer.Option(
        None, "--deadline-ms", help="Ask for an answer within this many ms of receipt."
    ),
    timeout: float = typer.Option(5.0, "--timeout", help="Seconds to wait for the planner."),
    zenoh_mode: str | None = typer.Option(
        None, "--zenoh-mode", help="Zenoh session mode: client (default) or peer."
    ),
    zenoh_config: str | None = typer.Option(
        None,
        "--zenoh-config",
        help="Zenoh JSON5 config file (TLS, auth; docs/security.md); flags win over it.",
    ),
    expect_responder: list[str] | None = typer.Option(
        None,
        "--expect-responder",
        help="Accept replies only from this planner Zenoh id (repeatable).",
    ),
    pool: bool = typer.Option(
        False,
        "--pool",
        help="Planner pool: send to one live server of the key (liveliness), "
        "resend to another if it leaves.",
    ),
) -> None:
    """Ask a running planner for Algorithm 1 on SCENE; prints what `select` prints."""
    from planner_service.cli.output import (
        emit_json,
        fail,
        load_or_fail,
        positive_or_fail,
        print_selection,
    )
    from planner_service.service.client import (
        DEFAULT_KEY,
        PlannerClient,
        PlannerServiceError,
        RemoteBadRequestError,
    )
    from planner_service.service.messages import MessageError
    from planner_service.service.pool import PlannerPool

    s = load_or_fail(scene)
    length = positive_or_fail("--characteristic-length", characteristic_length)
    force = positive_or_fail("--force-magnitude", force_magnitude)
    deadline = positive_or_fail("--deadline-ms", deadline_ms)
    try:
        client = (PlannerPool if pool else PlannerClient)(
            list(connect) if connect else None,
            key=key or DEFAULT_KEY,
            timeout=timeout,
            mode=zenoh_mode,
            zenoh_config_file=zenoh_config,
            expected_responder=list(expect_responder) if expect_responder else None,
        )
    except ValueError as exc:
        fail(str(exc))
    except PlannerServiceError as exc:
        sys.stderr.write(f"error: {' '.join(str(exc).split())}\n")
        raise typer.Exit(EXIT_SERVICE_ERROR) from None
    try:
        with client:
            result = client.plan(
                s,
                mode=mode,
                characteristic_length=length,
                force_magnitude=force,
                deadline_ms=deadline,
            )
    except (MessageError, RemoteBadRequestError) as exc:
        fail(str(exc))
    except PlannerServiceError as exc:
        sys.stderr.write(f"error: {' '.join(str(exc).split())}\n")
        raise typer.Exit(EXIT_SERVICE_ERROR) from None
    if as_json:
        emit_json(result.to_dict())
    else:
        print_selection(result, len(s.environment))


def _schemas(
    name: str | None = typer.Argument(
        None, help="One message, e.g. sharedgrasp.plan_request.v1 or plan_request (default: all)."
    ),
) -> None:
    """Print the JSON Schema of the service's wire messages (one JSON document)."""
    from planner_service.cli.output import emit_json, fail
    from planner_service.service.messages import json_schema, message_types

    types = message_types()
    if name is None:
        emit_json({schema: json_schema(cls) for schema, cls in types.items()})
        return
    matches = [cls for schema, cls in types.items() if name in (schema, cls.NAME)]
    if not matches:
        fail(f"schemas: unknown message {name!r}; known: {', '.join(types)}")
    emit_json(json_schema(matches[0]))


def register(app: typer.Typer) -> None:
    """Add the ``serve``, ``query`` and ``schemas`` commands to the ``planner-service`` app."""
    app.command("serve")(_serve)
    app.command("query")(_query)
    app.command("schemas")(_schemas)


__all__ = ["EXIT_SERVICE_ERROR", "register"]
