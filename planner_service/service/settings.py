"""Settings of the planner service: ``configs/service.yaml`` <-> :class:`ServiceConfig`.

Declared once: :class:`ServiceConfig`'s annotations carry the constraints (msgspec
``Meta``), and the settings file is the msgspec struct :class:`ServiceFile` built on
the same field types; both report ``"<file>: <field>: <problem>"``.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Annotated, Any, Literal

import msgspec

from planner_service.core.errors import (
    SettingsError,
    SharedGraspError,
    check_dataclass,
    field_problem,
    join_field,
)
from planner_service.core.yaml_files import YamlFileError, read_yaml
from planner_service.service.mcap_log import (
    DEFAULT_CHUNK_SIZE,
    DEFAULT_COMPRESSION,
    DEFAULT_FLUSH_INTERVAL_S,
)
from planner_service.service.messages import MAX_DEADLINE_MS
from planner_service.service.transport import (
    SESSION_MODES,
    ZenohConfigError,
    check_key,
    session_settings,
)

DEFAULT_KEY = "sharedgrasp/planner"
DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)
DEFAULT_WORKERS = 2  # this machine has 2 cores
DEFAULT_QUEUE_LIMIT = 8  # requests waiting beyond the busy workers
ZENOH_MODES = ("peer", "client")
EXECUTORS = ("thread", "process")  # where the planner computes (see ServiceConfig.executor)
COMPRESSIONS = ("zstd", "lz4", "none")
# Upper bounds of the settings: far beyond useful values, but every one keeps the
# service finite. More workers than 64 threads/processes only contend for the cores;
# 10 000 waiting requests already wait seconds each; a 64 MiB chunk is held in memory;
# a log flushed less than once a minute loses that much on a crash.
MAX_WORKERS = 64
MAX_QUEUE_LIMIT = 10_000
MAX_CHUNK_SIZE = 64 << 20  # bytes
MAX_FLUSH_INTERVAL_S = 60.0
MAX_ENDPOINTS = 16
MAX_TEXT = 256  # characters of a key, endpoint or path
# ms a computation may run when its request sets no shorter deadline; then its planner
# process is killed (process executor). Plans take ~2 ms (bundled scenes) and well
# under a second at the contact bound, so 10 s only ever stops a runaway kernel; at
# most an hour (a longer limit is no limit).
DEFAULT_COMPUTE_LIMIT_MS = 10_000.0
MAX_COMPUTE_LIMIT_MS = 3_600_000.0
# Process executor: a scene with at most this many contacts is planned in the worker
# thread itself (the bundled scenes have 3-4 and plan in ~1-2 ms; a hop to a planner
# process costs ~0.5 ms on a loaded 2-core machine, benchmarks/bench_service.py);
# bigger scenes go to a planner process that a deadline can stop. 0: always a process.
DEFAULT_INLINE_MAX_CONTACTS = 4
MAX_INLINE_MAX_CONTACTS = 64

Text = Annotated[str, msgspec.Meta(min_length=1, max_length=MAX_TEXT)]
Endpoints = Annotated[tuple[Text, ...], msgspec.Meta(max_length=MAX_ENDPOINTS)]
Workers = Annotated[int, msgspec.Meta(ge=1, le=MAX_WORKERS)]
QueueLimit = Annotated[int, msgspec.Meta(ge=0, le=MAX_QUEUE_LIMIT)]
Deadline = Annotated[float, msgspec.Meta(gt=0.0, le=MAX_DEADLINE_MS)]
ChunkSize = Annotated[int, msgspec.Meta(ge=1, le=MAX_CHUNK_SIZE)]
FlushInterval = Annotated[float, msgspec.Meta(ge=0.0, le=MAX_FLUSH_INTERVAL_S)]
ComputeLimit = Annotated[float, msgspec.Meta(gt=0.0, le=MAX_COMPUTE_LIMIT_MS)]
InlineContacts = Annotated[int, msgspec.Meta(ge=0, le=MAX_INLINE_MAX_CONTACTS)]
ZenohMode = Literal["peer", "client"]
Executor = Literal["thread", "process"]
Compression = Literal["zstd", "lz4", "none"]


class ServiceError(SharedGraspError, RuntimeError):
    """The service could not start (bad configuration, Zenoh session, log file)."""


class ServiceSettingsError(SettingsError, ServiceError):
    """A bad service setting: ``"<file>: <field>: <problem>"`` (also a :class:`ServiceError`)."""


# ---------------------------------------------------------------------- config
@dataclasses.dataclass(frozen=True)
class ServiceConfig:
    """Everything ``planner-service serve`` needs; see ``configs/service.yaml``.

    Attributes
    ----------
    key : str
        Key prefix; queryables at ``<key>/plan``, ``<key>/modes``, ``<key>/health``.
    mode : {"peer", "client"}
        Zenoh session mode (``client`` needs a router or peer in ``connect``).
    listen, connect : tuple of str
        Zenoh endpoints, e.g. ``tcp/127.0.0.1:7447`` (at most 16 each).
    multicast_scouting : bool
        Zenoh multicast scouting (off by default: only explicit endpoints).
    workers : int
        Requests computed at once (1 to 64).
    queue_limit : int
        Requests allowed to wait for a worker (0 to 10 000); beyond: ``deadline_exceeded``.
    default_deadline_ms : float or None
        Deadline for requests that set none (at most a minute).
    log_path : str or None
        MCAP log file; None disables logging.
    log_chunk_size, log_flush_interval_s, log_compression
        See :class:`~planner_service.service.mcap_log.McapLogWriter` (at most 64 MiB, 60 s).
    warm_up : bool
        Plan once before answering, so the first request does not pay for
        loading the compiled kernels.
    executor : {"process", "thread"}
        ``process`` (default): each worker thread hands the computation of a
        scene bigger than ``inline_max_contacts`` to its planner process (forked
        from a forkserver with the kernels loaded, fed through a pipe), which is
        killed and replaced when it overruns a deadline or crashes -- a heavy
        request cannot take the server down or hold a worker. ``thread``: the planner runs in the worker threads
        (no isolation: a deadline is only checked once the answer is ready, a
        runaway computation cannot be stopped; for embedding and debugging).
    compute_limit_ms : float
        Longest a computation may run (``process`` executor); beyond it, or beyond
        the request's ``deadline_ms``, its planner process is killed and replaced
        and the request answered ``deadline_exceeded``.
    inline_max_contacts : int
        ``process`` executor: scenes with at most this many contacts are planned in
        the worker thread (fast path, milliseconds; not stoppable, so kept small);
        0 sends every request to a planner process.
    compute_own_queries : bool
        Plan a query from the server's own session (a client in this process,
        ``PlannerClient(session=server.session)``) in the querying thread when its
        scene is small (``inline_max_contacts``) and a worker's turn is free, saving
        the hand-off to a worker thread; the caller's timeout then cannot interrupt
        the computation (see :mod:`planner_service.service.server`). Off by default;
        ``sgenv run``'s embedded planner (lockstep with its simulation) turns it on.
        Not a settings-file key: only an embedding program has own-session clients.
    zenoh_config_file : str or None
        Zenoh JSON5 configuration file under the session (TLS, authentication,
        access control; ``docs/security.md``). ``mode``/``listen``/``connect``/
        ``multicast_scouting`` are written over it; :func:`load_service_config`
        lets the file's own values for those count where nothing explicit is given.
    """

    key: Text = DEFAULT_KEY
    mode: ZenohMode = "peer"
    listen: Endpoints = DEFAULT_LISTEN
    connect: Endpoints = ()
    multicast_scouting: bool = False
    workers: Workers = DEFAULT_WORKERS
    queue_limit: QueueLimit = DEFAULT_QUEUE_LIMIT
    default_deadline_ms: Deadline | None = None
    log_path: Text | None = None
    log_chunk_size: ChunkSize = DEFAULT_CHUNK_SIZE
    log_flush_interval_s: FlushInterval = DEFAULT_FLUSH_INTERVAL_S
    log_compression: Compression = DEFAULT_COMPRESSION  # type: ignore[assignment]
    warm_up: bool = True
    executor: Executor = "process"
    compute_limit_ms: ComputeLimit = DEFAULT_COMPUTE_LIMIT_MS
    inline_max_contacts: InlineContacts = DEFAULT_INLINE_MAX_CONTACTS
    zenoh_config_file: Text | None = None
    compute_own_queries: bool = False

    def __post_init__(self) -> None:
        check_dataclass(self, ServiceSettingsError)
        try:
            check_key(self.key)
        except ValueError as exc:
            raise ServiceSettingsError(str(exc)) from None
        if self.mode == "client" and not self.connect:
            raise ServiceSettingsError(
                "zenoh.connect", "client mode needs at least one endpoint to connect to"
            )


_FIELD = {f.name: f for f in dataclasses.fields(ServiceConfig)}


class _Section(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    pass


class ZenohSection(_Section, frozen=True):
    """``zenoh:`` of the settings file."""

    mode: ZenohMode | None = None
    listen: Endpoints | None = None
    connect: Endpoints | None = None
    multicast_scouting: bool | None = None
    config_file: Text | None = None


class LogSection(_Section, frozen=True):
    """``log:`` of the settings file."""

    path: Text | None = None
    chunk_size: ChunkSize | None = None
    flush_interval_s: FlushInterval | None = None
    compression: Compression | None = None


class ServiceFile(_Section, frozen=True):
    """The settings file (``configs/service.yaml``); every key optional."""

    key: Text | None = None
    zenoh: ZenohSection | None = None
    workers: Workers | None = None
    queue_limit: QueueLimit | None = None
    default_deadline_ms: Deadline | None = None
    warm_up: bool | None = None
    executor: Executor | None = None
    compute_limit_ms: ComputeLimit | None = None
    inline_max_contacts: InlineContacts | None = None
    log: LogSection | None = None


# settings-file path -> ServiceConfig attribute
_FILE_FIELDS = {
    ("key",): "key",
    ("zenoh", "mode"): "mode",
    ("zenoh", "listen"): "listen",
    ("zenoh", "connect"): "connect",
    ("zenoh", "multicast_scouting"): "multicast_scouting",
    ("zenoh", "config_file"): "zenoh_config_file",
    ("workers",): "workers",
    ("queue_limit",): "queue_limit",
    ("default_deadline_ms",): "default_deadline_ms",
    ("warm_up",): "warm_up",
    ("executor",): "executor",
    ("compute_limit_ms",): "compute_limit_ms",
    ("inline_max_contacts",): "inline_max_contacts",
    ("log", "path"): "log_path",
    ("log", "chunk_size"): "log_chunk_size",
    ("log", "flush_interval_s"): "log_flush_interval_s",
    ("log", "compression"): "log_compression",
}


def load_service_config(
    path: str | os.PathLike[str] | None = None, **overrides: Any
) -> ServiceConfig:
    """Read ``configs/service.yaml``-style settings; keyword overrides win (None = keep).

    Parameters
    ----------
    path : str or Path, optional
        YAML file (unknown keys rejected). Without it the built-in defaults apply.
    **overrides
        :class:`ServiceConfig` attribute names (``listen``, ``connect``, ``key``,
        ``log_path``, ``workers``, ...).

    Raises
    ------
    ServiceError
        A :class:`ServiceSettingsError` ``"<file>: <field>: <problem>"`` for the first problem.
    """
    values: dict[str, Any] = {}
    source: str | None = None
    if path is not None:
        source = os.fspath(path)
        try:
            data = read_yaml(source)
        except YamlFileError as exc:
            raise ServiceSettingsError(exc.field, exc.problem, source=source) from None
        data = {} if data is None else data
        try:
            doc = msgspec.convert(data, ServiceFile)
        except Exception as exc:  # ValidationError, or a ValueError msgspec lets through
            where, problem = field_problem(exc, ServiceFile, data)
            raise ServiceSettingsError(
                join_field(*where) or "(top level)", problem, source=source
            ) from None
        for keys, name in _FILE_FIELDS.items():
            node: Any = doc
            for key in keys:
                node = getattr(node, key) if node is not None else None
            if node is not None:
                values[name] = node
    for name, value in overrides.items():
        if name not in _FIELD:
            raise TypeError(f"unknown service setting {name!r}")
        if value is not None:
            values[name] = tuple(value) if name in ("listen", "connect") else value
    # Precedence: explicit (service.yaml, flags) > the Zenoh file > defaults; endpoints checked.
    zenoh_file = values.get("zenoh_config_file")
    try:
        resolved = session_settings(
            zenoh_file,
            mode=values.get("mode"),
            listen=values.get("listen"),
            connect=values.get("connect"),
            multicast_scouting=values.get("multicast_scouting"),
            default_mode="peer",
            default_listen={"peer": DEFAULT_LISTEN},
            modes=ZENOH_MODES
            if zenoh_file is not None
            else SESSION_MODES,  # else ServiceConfig names it
        )
    except ZenohConfigError as exc:
        raise ServiceSettingsError(str(exc)) from None
    if zenoh_file is None and resolved.mode == "client" and "listen" not in values:
        # A client session (a pool member behind a router) listens nowhere unless told:
        # several servers on one machine must not all claim the default port.
        values["listen"] = ()
    if zenoh_file is not None:
        values.update(
            mode=resolved.mode,
            listen=resolved.listen,
            connect=resolved.connect,
            multicast_scouting=resolved.multicast_scouting,
        )
    try:
        return ServiceConfig(**values)
    except ServiceSettingsError as exc:
        if source is None or exc.source is not None:
            raise
        field = {v: "/".join(k) for k, v in _FILE_FIELDS.items()}.get(exc.field, exc.field)
        raise ServiceSettingsError(field.replace("/", "."), exc.problem, source=source) from None


__all__ = [
    "DEFAULT_KEY",
    "DEFAULT_LISTEN",
    "DEFAULT_QUEUE_LIMIT",
    "DEFAULT_WORKERS",
    "EXECUTORS",
    "ServiceConfig",
    "ServiceError",
    "ServiceFile",
    "ServiceSettingsError",
    "ZENOH_MODES",
    "load_service_config",
]
