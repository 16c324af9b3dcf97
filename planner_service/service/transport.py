"""Zenoh transport configuration shared by every session the project opens.

One place builds a session's :class:`zenoh.Config` (mode, endpoints, scouting, and
optionally a Zenoh JSON5 configuration file with TLS, authentication and access
control) and checks key prefixes, for the planner server and client, the robot
bridge and the router (``planner-service router``).

Precedence when a Zenoh configuration file is given (``--zenoh-config FILE``),
highest first (see ``docs/security.md``):

1. explicit settings: command-line flags (``--listen``, ``--connect``,
   ``--zenoh-mode``), ``configs/service.yaml``'s ``zenoh`` section, constructor
   arguments;
2. the file's own ``mode``, ``listen/endpoints``, ``connect/endpoints`` and
   ``scouting/multicast/enabled``, and every other key of the file (TLS, auth,
   access control, ...), which the project never sets;
3. the project's defaults (each component's mode and endpoints; multicast
   scouting off; listen nowhere unless told);
4. Zenoh's built-in defaults.

:func:`session_settings` resolves 1-3 into a :class:`SessionSettings`;
:func:`zenoh_config` builds the session configuration from it (the file as the
base, the four resolved keys written over it).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from collections.abc import Mapping, Sequence
from typing import Any

import zenoh

SESSION_MODES = ("peer", "client", "router")

# zenoh.Config() fills keys a file leaves out with these built-in values: a key
# reading back as one of them was not set by the file (``null`` = unset; the
# default listen endpoints are a per-mode table).
_UNSET_LISTEN = json.loads(zenoh.Config().get_json("listen/endpoints"))

# Zenoh's error texts end in " at <rust source path>:<line>." and wrap JSON5
# problems in 'Json5Err(Message { msg: "...", location: ... })'.
_RUST_LOCATION = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")
_JSON5_MSG = re.compile(r'msg:\s*"((?:[^"\\]|\\.)*)"')
# JSON5 syntax errors read " --> L:C | ... | = <problem>".
_JSON5_SYNTAX = re.compile(r"-->\s*(\d+):(\d+).*?=\s*(.*)", re.S)


class ZenohConfigError(zenoh.ZError, ValueError):  # type: ignore[misc]  # ZError is final only in the stubs
    """A Zenoh configuration file or endpoint is unusable (one line, names the file or endpoint).

    A :class:`zenoh.ZError` (callers that open sessions already catch it) and a
    :class:`ValueError` (bad input: CLIs exit 2).
    """


def zenoh_error_text(exc: BaseException) -> str:
    """One line of a Zenoh error: without the Rust source location and ``Json5Err`` wrapping."""
    text = str(exc)
    match = _JSON5_MSG.search(text)
    if match:
        text = match.group(1).replace('\\"', '"')
    text = _RUST_LOCATION.sub("", text)
    syntax = _JSON5_SYNTAX.search(text)
    if syntax:
        text = f"line {syntax.group(1)}, column {syntax.group(2)}: {syntax.group(3)}"
    return " ".join(text.split()) or type(exc).__name__


def check_key(key: str) -> str:
    """Validate a key prefix (a concrete Zenoh key expression, no wildcards).

    Raises
    ------
    ValueError
        ``"key: ..."``.
    """
    if not isinstance(key, str) or not key or any(ch in key for ch in "*$?#"):
        raise ValueError(f"key: {key!r} must be a non-empty Zenoh key without wildcards")
    try:
        zenoh.KeyExpr(key)
    except (zenoh.ZError, ValueError) as exc:
        raise ValueError(f"key: {key!r} is not a valid Zenoh key expression ({exc})") from None
    return key


def check_endpoints(endpoints: Sequence[str], where: str = "endpoint") -> tuple[str, ...]:
    """Validate Zenoh endpoints (``<protocol>/<address>[?<metadata>][#<config>]``).

    Raises
    ------
    ZenohConfigError
        ``"<where>: '<endpoint>': <problem>"`` for the first bad one.
    """
    out = tuple(endpoints)
    scratch = zenoh.Config()
    for endpoint in out:
        if not isinstance(endpoint, str):
            raise ZenohConfigError(f"{where}: {endpoint!r} is not a string")
        try:
            scratch.insert_json5("connect/endpoints", json.dumps([endpoint]))
        except zenoh.ZError as exc:
            raise ZenohConfigError(f"{where}: {endpoint!r}: {zenoh_error_text(exc)}") from None
        problem = _endpoint_problem(endpoint)
        if problem:
            raise ZenohConfigError(f"{where}: {endpoint!r}: {problem}")
    return out


#: The link protocols of the zenoh Python wheel (others, e.g. serial, unixpipe, vsock,
#: are not built into it: a session fails with "Unicast not supported").
LINK_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")
#: Those whose address is HOST:PORT.
_SOCKET_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_MAX_PORT = 65535


def _endpoint_problem(endpoint: str) -> str:
    """What is wrong with an endpoint Zenoh's parser accepted ('' when nothing):
    an unknown protocol, or a socket address without a valid HOST:PORT (Zenoh itself
    only says so when the session opens, with a Rust source path)."""
    protocol, _, rest = endpoint.partition("/")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if protocol not in LINK_PROTOCOLS:
        return f"unknown protocol {protocol!r} (use one of {', '.join(LINK_PROTOCOLS)})"
    if protocol not in _SOCKET_PROTOCOLS:
        return ""
    example = f"e.g. {protocol}/127.0.0.1:7447"
    host, sep, port = address.rpartition(":")
    if not sep or not host:
        return f"needs HOST:PORT after {protocol}/ ({example})"
    if host.startswith("[") != host.endswith("]") or (":" in host and not host.startswith("[")):
        return f"host {host!r}: an IPv6 address goes in brackets ({protocol}/[::1]:7447)"
    if not port.isdigit() or int(port) > _MAX_PORT:
        return f"port {port!r} must be a number from 0 to {_MAX_PORT} ({example})"
    return ""


def load_zenoh_file(path: str | os.PathLike[str]) -> zenoh.Config:
    """Read a Zenoh JSON5 configuration file (Zenoh's own format, every key Zenoh knows).

    Relative paths inside the file (certificates, the password dictionary) are
    resolved by Zenoh from the working directory of the process.

    Raises
    ------
    ZenohConfigError
        ``"<file>: <problem>"`` (unreadable, not JSON5, unknown key or value).
    """
    source = os.fspath(path)
    try:
        with open(source, encoding="utf-8") as fh:
            text = fh.read()
    except (OSError, UnicodeDecodeError) as exc:
        problem = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ZenohConfigError(
            f"{source}: cannot read the Zenoh configuration: {problem}"
        ) from None
    try:
        return zenoh.Config.from_json5(text)
    except zenoh.ZError as exc:
        raise ZenohConfigError(
            f"{source}: invalid Zenoh configuration: {zenoh_error_text(exc)}"
        ) from None


def _file_values(cfg: zenoh.Config, mode: str | None) -> dict[str, Any]:
    """The project-level keys a loaded file sets: mode, listen, connect, multicast_scouting.

    A per-mode endpoint table (``{router: [...], peer: [...]}``) gives the entry of
    ``mode`` (or of the file's own mode).
    """
    file_mode = json.loads(cfg.get_json("mode"))
    mode = mode or file_mode
    out: dict[str, Any] = {}
    if file_mode is not None:
        out["mode"] = file_mode
    listen = json.loads(cfg.get_json("listen/endpoints"))
    if listen != _UNSET_LISTEN:
        if isinstance(listen, Mapping):  # a per-mode table: the entry of the session's mode
            chosen = listen.get(mode or "")
            if chosen is not None:
                out["listen"] = tuple(chosen)
        else:
            out["listen"] = tuple(listen)
    connect = json.loads(cfg.get_json("connect/endpoints"))
    if isinstance(connect, Mapping):
        chosen = connect.get(mode or "")
        if chosen is not None:
            out["connect"] = tuple(chosen)
    elif connect:
        out["connect"] = tuple(connect)
    scouting = json.loads(cfg.get_json("scouting/multicast/enabled"))
    if scouting is not None:
        out["multicast_scouting"] = bool(scouting)
    return out


@dataclasses.dataclass(frozen=True)
class SessionSettings:
    """The resolved transport settings of one Zenoh session.

    Attributes
    ----------
    mode : {"peer", "client", "router"}
    listen, connect : tuple of str
        Endpoints (``listen`` empty: listen nowhere).
    multicast_scouting : bool
    config_file : str or None
        Zenoh JSON5 file underneath (TLS, authentication, access control, ...).
    """

    mode: str
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    config_file: str | None = None

    def config(self) -> zenoh.Config:
        """The :class:`zenoh.Config` of these settings (see :func:`zenoh_config`)."""
        return zenoh_config(
            self.mode,
            self.listen,
            self.connect,
            self.multicast_scouting,
            config_file=self.config_file,
        )


def session_settings(
    config_file: str | os.PathLike[str] | None = None,
    *,
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    multicast_scouting: bool | None = None,
    default_mode: str = "peer",
    default_listen: Sequence[str] | Mapping[str, Sequence[str]] = (),
    default_connect: Sequence[str] = (),
    default_multicast_scouting: bool = False,
    modes: Sequence[str] = SESSION_MODES,
) -> SessionSettings:
    """Resolve a session's mode, endpoints and scouting: explicit > file > project default.

    Parameters
    ----------
    config_file : str or Path, optional
        Zenoh JSON5 configuration file.
    mode, listen, connect, multicast_scouting
        Explicit settings (flags, service.yaml, arguments); None = not given.
    default_mode, default_listen, default_connect, default_multicast_scouting
        The component's own defaults, used for what neither sets; ``default_listen``
        may be a table by mode (e.g. ``{"peer": ("tcp/127.0.0.1:7447",)}``, others: none).
    modes
        The session modes this component supports.

    Raises
    ------
    ZenohConfigError
        Unreadable/invalid file (``"<file>: ..."``), a mode not in ``modes``, a
        malformed endpoint (``"<file>: listen/endpoints: '<endpoint>': ..."`` or
        ``"endpoint: '<endpoint>': ..."``).
    """
    source = None if config_file is None else os.fspath(config_file)
    loaded = None if source is None else load_zenoh_file(source)
    from_file: dict[str, Any] = {} if loaded is None else _file_values(loaded, mode)

    def pick(name: str, explicit: Any, default: Any) -> tuple[Any, str]:
        if explicit is not None:
            return explicit, "endpoint" if name in ("listen", "connect") else name
        if name in from_file:
            return from_file[name], f"{source}: {name}"
        return default, f"default {name}"

    chosen_mode, mode_where = pick("mode", mode, default_mode)
    if chosen_mode not in modes:
        raise ZenohConfigError(f"{mode_where}: {chosen_mode!r} is not one of {', '.join(modes)}")
    if loaded is not None:  # a per-mode endpoint table follows the chosen mode
        from_file = _file_values(loaded, chosen_mode)
    if isinstance(default_listen, Mapping):
        default_listen = default_listen.get(chosen_mode, ())
    chosen_listen, listen_where = pick(
        "listen", None if listen is None else tuple(listen), tuple(default_listen)
    )
    chosen_connect, connect_where = pick(
        "connect", None if connect is None else tuple(connect), tuple(default_connect)
    )
    scouting, _ = pick("multicast_scouting", multicast_scouting, default_multicast_scouting)
    return SessionSettings(
        mode=chosen_mode,
        listen=check_endpoints(
            chosen_listen, listen_where.replace(": listen", ": listen/endpoints")
        ),
        connect=check_endpoints(
            chosen_connect, connect_where.replace(": connect", ": connect/endpoints")
        ),
        multicast_scouting=bool(scouting),
        config_file=source,
    )


def zenoh_config(
    mode: str,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast_scouting: bool = False,
    *,
    config_file: str | os.PathLike[str] | None = None,
) -> zenoh.Config:
    """Build a Zenoh session configuration (shared by server, client, bridge and router).

    ``config_file`` (a Zenoh JSON5 file) is the base; ``mode``, the listen and
    connect endpoints and multicast scouting are then always written over it, so
    a session never opens a port it was not told to (an empty ``listen`` means:
    listen nowhere) and scouting stays off unless asked for. To let the file's own
    values for these four keys count, resolve them first with
    :func:`session_settings` (whose :meth:`SessionSettings.config` calls this).

    Raises
    ------
    ZenohConfigError
        Unreadable/invalid file, unknown mode, malformed endpoint (one line).
    """
    if mode not in SESSION_MODES:
        raise ZenohConfigError(f"mode: {mode!r} is not one of {', '.join(SESSION_MODES)}")
    cfg = zenoh.Config() if config_file is None else load_zenoh_file(config_file)
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("listen/endpoints", json.dumps(list(check_endpoints(listen))))
    cfg.insert_json5("connect/endpoints", json.dumps(list(check_endpoints(connect))))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
    return cfg


def session_zid(session: zenoh.Session) -> str:
    """The Zenoh id of an open session, as the hex string :attr:`zenoh.ZenohId` prints."""
    return str(session.zid())


__all__ = [
    "SESSION_MODES",
    "SessionSettings",
    "ZenohConfigError",
    "check_endpoints",
    "check_key",
    "load_zenoh_file",
    "session_settings",
    "session_zid",
    "zenoh_config",
    "zenoh_error_text",
]
