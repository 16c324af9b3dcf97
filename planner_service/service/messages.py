"""Versioned wire messages of the planner service (JSON, UTF-8).

Every message is a JSON object carrying ``"schema": "sharedgrasp.<name>.v<N>"``.
Each message type is declared ONCE, as a class whose annotated attributes are the
message's fields, with msgspec types (:class:`msgspec.Meta` constraints, the
:class:`~planner_service.core.scene.SceneDoc` of the scene format, ...); the
:func:`message` decorator turns that declaration into

* strict validation on decode *and* on encode (unknown fields, wrong types, wrong
  shapes, non-finite numbers, lone surrogates are errors naming the field, e.g.
  ``goal.G[0]: expected 6 items, got 5``), by :mod:`msgspec` (fast: a scene request
  decodes in a few microseconds),
* the JSON Schema document of the message (:func:`json_schema`), which the MCAP
  logs attach to their channels and the docs quote.

The Python objects hold plain JSON values: scenes travel as the dictionaries of
:func:`planner_service.core.scene.scene_to_dict`, results as the dictionaries of
``Selection.to_dict()`` (exactly what ``planner-service select --json`` prints). A
nested field is declared as ``Annotated[dict[str, Any], Wire(SceneDoc)]``: a dict in
Python, checked against ``SceneDoc`` on the wire. Conversion to library objects
happens in the server and the client.

Adding a message::

    @message("robot_state")
    class RobotState(Message):
        stamp_ns: Annotated[int, msgspec.Meta(ge=0)]
        hand_pose: Annotated[dict[str, Any], Wire(PoseDoc)]
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import typing
from collections.abc import Callable, Mapping, Sequence
from enum import StrEnum
from itertools import chain
from operator import countOf
from types import UnionType
from typing import Annotated, Any, ClassVar, Literal, TypeVar, Union

import msgspec

from planner_service.core.errors import (
    FLOAT_MAX,
    MessageError,
    field_problem,
    join_field,
    kind,
    one_line,
)
from planner_service.core.modes import MODE_LETTERS
from planner_service.core.scene import (
    MAX_CHARACTERISTIC_LENGTH,
    MAX_FORCE_MAGNITUDE,
    MIN_CHARACTERISTIC_LENGTH,
    Doc,
    Finite,
    GoalDoc,
    NonNegative,
    SceneDoc,
)
from planner_service.core.wrench_stamping import CANDIDATE_CHOICES, STATUSES, LazyCandidates

SCHEMA_PREFIX = "sharedgrasp"
SCHEMA_KEY = "schema"
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
MAX_PAYLOAD_BYTES = 1 << 20  # a scene with a few contacts is ~1 kB
MAX_REQUEST_ID_LENGTH = 128
TWIST_DIM = 6  # V = [v_O; v_H]
PLANAR_DIM = 3  # (fx, fy, tau) / (vx, vy, omega)
CANDIDATE_STATUSES = STATUSES  # defined by the method (core.wrench_stamping)
SOLUTION_STATUS = "solution"
# A deadline longer than a minute is not a deadline: no client waits that long for a
# plan (the planner answers in about a millisecond), and the value holds a worker slot.
MAX_DEADLINE_MS = 60_000.0


class ErrorCode(StrEnum):
    """The ``code`` of an :class:`ErrorReply`."""

    BAD_REQUEST = "bad_request"
    INFEASIBLE = "infeasible"
    DEADLINE_EXCEEDED = "deadline_exceeded"
    INTERNAL = "internal"


# --------------------------------------------------------------------- shared shapes
def _mode_problem(value: Any) -> str:
    bad = "".join(sorted(set(str(value)) - set(MODE_LETTERS)))
    if not bad:
        return "must have at least 1 character(s)"
    return f"{value!r} has unknown letter(s) {bad!r} (allowed: {', '.join(MODE_LETTERS)})"


RequestId = Annotated[str, msgspec.Meta(min_length=1, max_length=MAX_REQUEST_ID_LENGTH)]
Text = Annotated[str, msgspec.Meta(min_length=1)]
Mode = Annotated[
    str,
    msgspec.Meta(min_length=1, pattern=f"^[{MODE_LETTERS}]+$", extra={"explain": _mode_problem}),
]
Count = Annotated[int, msgspec.Meta(ge=0)]
Vec3 = Annotated[list[Finite], msgspec.Meta(min_length=PLANAR_DIM, max_length=PLANAR_DIM)]
Rows3 = Annotated[list[Vec3], msgspec.Meta(max_length=PLANAR_DIM)]
Values3 = Annotated[list[Finite], msgspec.Meta(max_length=PLANAR_DIM)]
Angle = Annotated[Finite | None, msgspec.Meta(description="rad, null = +inf")]


class Wire:
    """``Annotated[<python type>, Wire(<wire type>)]``: how a field is checked on the wire."""

    def __init__(self, tp: Any) -> None:
        self.type = tp


class HfvcDoc(Doc, frozen=True):
    """velocity_rows @ v_H = omega_av and force_rows @ f_H = eta_af, original units, in H."""

    n_af: Annotated[int, msgspec.Meta(ge=0, le=PLANAR_DIM)]
    n_av: Annotated[int, msgspec.Meta(ge=0, le=PLANAR_DIM)]
    R_a: Annotated[
        list[Vec3],
        msgspec.Meta(
            min_length=PLANAR_DIM, max_length=PLANAR_DIM, description="3x3, scaled, orthonormal"
        ),
    ]
    velocity_rows: Annotated[Rows3, msgspec.Meta(description="n_av x 3")]
    omega_av: Annotated[Values3, msgspec.Meta(description="n_av")]
    force_rows: Annotated[Rows3, msgspec.Meta(description="n_af x 3")]
    eta_af: Annotated[Values3, msgspec.Meta(description="n_af")]

    def __post_init__(self) -> None:
        if self.n_af + self.n_av != PLANAR_DIM:
            raise ValueError(f"n_av: n_af + n_av must be 3, got {self.n_af} + {self.n_av}")
        for name, n in (
            ("velocity_rows", self.n_av),
            ("omega_av", self.n_av),
            ("force_rows", self.n_af),
            ("eta_af", self.n_af),
        ):
            got = len(getattr(self, name))
            if got != n:
                raise ValueError(f"{name}: expected {n} item{'s' if n != 1 else ''}, got {got}")


class CandidateDoc(Doc, frozen=True):
    """One mode with its WrenchStamping result."""

    mode: Mode
    status: Literal[STATUSES]  # type: ignore[valid-type]
    phi_g: Angle
    phi_c: Angle
    psi: Angle
    hfvc: HfvcDoc | None

    def __post_init__(self) -> None:
        if (self.status == SOLUTION_STATUS) != (self.hfvc is not None):
            raise ValueError("hfvc: must be an object exactly when status is 'solution'")


class ModeEntryDoc(Doc, frozen=True):
    """One row of the mode table."""

    mode: Mode
    f_feasible: bool
    phi_g: Annotated[
        Finite | None, msgspec.Meta(description="rad, 0.0 when F-infeasible, null = +inf")
    ]


class PlanOptions(Doc, frozen=True):
    """Options of a plan request (all optional)."""

    mode: (
        Annotated[Mode, msgspec.Meta(description="stamp this mode instead of selecting")] | None
    ) = None
    characteristic_length: (
        Annotated[
            float,
            msgspec.Meta(
                ge=MIN_CHARACTERISTIC_LENGTH,
                le=MAX_CHARACTERISTIC_LENGTH,
                description="m, overrides the scene's",
            ),
        ]
        | None
    ) = None
    force_magnitude: (
        Annotated[
            float,
            msgspec.Meta(gt=0.0, le=MAX_FORCE_MAGNITUDE, description="N, overrides the scene's"),
        ]
        | None
    ) = None
    deadline_ms: (
        Annotated[
            float,
            msgspec.Meta(
                gt=0.0, le=MAX_DEADLINE_MS, description="answer within this time of receipt"
            ),
        ]
        | None
    ) = None
    candidates: (
        Annotated[
            Literal[CANDIDATE_CHOICES],  # type: ignore[valid-type]
            msgspec.Meta(
                description="the reply lists every mode with its status (all, the default) "
                "or only the modes with an HFVC (solutions: a smaller reply for a control loop)"
            ),
        ]
        | None
    ) = None


class LatencyDoc(Doc, frozen=True):
    """ms from receipt to reply over recent requests; null before the first."""

    p50: NonNegative | None
    p90: NonNegative | None
    p99: NonNegative | None
    max: NonNegative | None


# ------------------------------------------------------------------------ messages
M = TypeVar("M", bound="Message")
_REGISTRY: dict[str, type[Message]] = {}
_DECODERS: dict[tuple[type[Message], ...], msgspec.json.Decoder[Any]] = {}
_BY_WIRE: dict[type, type[Message]] = {}


class Message:
    """Base of the wire messages (frozen dataclasses made by :func:`message`).

    Attributes hold plain JSON values (floats, lists, dicts); optional fields are
    ``None`` when absent. ``WIRE`` is the msgspec Struct the declaration generates
    (tagged on ``"schema"``, unknown fields forbidden).
    """

    SCHEMA: ClassVar[str]
    NAME: ClassVar[str]
    WIRE: ClassVar[type[msgspec.Struct]]
    _FIELDS: ClassVar[tuple[tuple[str, bool], ...]]  # (name, required)

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready document, ``"schema"`` first, absent optional fields omitted."""
        out: dict[str, Any] = {SCHEMA_KEY: self.SCHEMA}
        for name, required in self._FIELDS:
            value = getattr(self, name)
            if value is None and not required:
                continue
            out[name] = value
        return out

    @classmethod
    def from_dict(cls: type[M], data: Any) -> M:
        """Validate ``data`` against this message's declaration and build the message.

        Raises
        ------
        MessageError
            Naming the offending field.
        """
        return decode(data, cls)

    def validate(self: M) -> M:
        """Re-validate (and normalize) this message; returns the normalized copy."""
        return type(self).from_dict(self.to_dict())


def _wire_type(hint: Any) -> Any:
    if typing.get_origin(hint) is Annotated:
        for meta in hint.__metadata__:
            if isinstance(meta, Wire):
                return meta.type
    return hint


@typing.dataclass_transform(frozen_default=True)
def message(
    name: str,
    *,
    version: int = 1,
    check: Callable[[Any], None] | None = None,
    localns: Mapping[str, Any] | None = None,
) -> Callable[[type[M]], type[M]]:
    """Class decorator declaring a wire message.

    Parameters
    ----------
    name : str
        Short name; the schema string is ``sharedgrasp.<name>.v<version>``.
    version : int
        Schema version.
    check : callable, optional
        Cross-field rule run on the decoded wire struct; raises ``ValueError("<field>:
        <problem>")``. Its docstring describes the rule in the JSON Schema.
    localns : mapping, optional
        Names the annotations use that are not module globals (declarations in functions).

    The decorated class annotates the message's fields (``schema`` excluded), in order;
    it becomes a frozen dataclass whose fields with a default are optional.
    """

    def wrap(cls: type[M]) -> type[M]:
        schema = f"{SCHEMA_PREFIX}.{name}.v{version}"
        if schema in _REGISTRY:
            raise TypeError(f"schema {schema!r} declared twice")
        data_cls = dataclasses.dataclass(frozen=True)(cls)
        hints = typing.get_type_hints(data_cls, localns=dict(localns or {}), include_extras=True)
        fields: list[Any] = []
        flags: list[tuple[str, bool]] = []
        for f in dataclasses.fields(data_cls):  # type: ignore[arg-type]
            required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            wire = _wire_type(hints[f.name])
            fields.append((f.name, wire) if required else (f.name, wire, f.default))
            flags.append((f.name, required))
        namespace: dict[str, Any] = {"__doc__": (cls.__doc__ or "").strip()}
        if check is not None:

            def __post_init__(self: Any) -> None:
                check(self)

            namespace["__post_init__"] = __post_init__
        data_cls.WIRE = msgspec.defstruct(
            f"{cls.__name__}Wire",
            fields,
            namespace=namespace,
            tag_field=SCHEMA_KEY,
            tag=schema,
            forbid_unknown_fields=True,
            kw_only=True,
            omit_defaults=True,
            frozen=True,
        )
        data_cls.SCHEMA = schema
        data_cls.NAME = name
        data_cls._FIELDS = tuple(flags)
        data_cls._CHECK_NOTE = (check.__doc__ or "").strip() if check is not None else ""  # type: ignore[attr-defined]
        _REGISTRY[schema] = data_cls
        _BY_WIRE[data_cls.WIRE] = data_cls
        _DECODERS.clear()
        return data_cls

    return wrap


SceneField = Annotated[dict[str, Any], Wire(SceneDoc)]


@message("plan_request")
class PlanRequest(Message):
    """Ask for Algorithm 1 (or, with ``options.mode``, WrenchStamping of one mode)."""

    request_id: Annotated[
        RequestId, msgspec.Meta(description="chosen by the client, echoed in the reply")
    ]
    scene: SceneField
    goal: Annotated[
        dict[str, Any] | None,
        Wire(Annotated[GoalDoc | None, msgspec.Meta(description="overrides the scene's goal")]),
    ] = None
    options: Annotated[dict[str, Any] | None, Wire(PlanOptions | None)] = None

    def option(self, name: str) -> Any:
        """The value of option ``name`` or ``None`` when not given."""
        return (self.options or {}).get(name)


@message("plan_reply")
class PlanReply(LazyCandidates, Message):
    """Answer to a :class:`PlanRequest`: ``scene``/``best``/``candidates`` are ``select --json``."""

    request_id: RequestId
    scene: Annotated[Text, msgspec.Meta(description="scene name")]
    best: Annotated[
        dict[str, Any] | None,
        Wire(
            Annotated[
                CandidateDoc | None, msgspec.Meta(description="the chosen candidate, null if none")
            ]
        ),
    ]
    candidates: Annotated[
        list[dict[str, Any]],
        Wire(Annotated[list[CandidateDoc], msgspec.Meta(description="every mode with its status")]),
    ]
    compute_ms: Annotated[NonNegative, msgspec.Meta(description="planner time inside the server")]
    planner_version: Text

    def selection_dict(self) -> dict[str, Any]:
        """The document ``planner-service select --json`` prints for this result."""
        return {"scene": self.scene, "best": self.best, "candidates": self.candidates}

    # A reply built in process (:meth:`lazy`) makes ``candidates`` on first read
    # (LazyCandidates): a planner in the loop reads only ``best`` unless it logs or
    # inspects the reply.

    def __getstate__(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name, _ in self._FIELDS}

    @classmethod
    def lazy(
        cls,
        *,
        request_id: str,
        scene: str,
        best: dict[str, Any] | None,
        candidates: Callable[[], list[dict[str, Any]]],
        compute_ms: float,
        planner_version: str,
    ) -> PlanReply:
        """The reply whose ``candidates`` are ``candidates()``, called on first read
        (then kept): in every other respect (fields, equality, encoding, pickling) the
        reply built with that list. Not validated, as the constructor."""
        obj = object.__new__(cls)
        for name, value in (
            ("request_id", request_id),
            ("scene", scene),
            ("best", best),
            ("compute_ms", compute_ms),
            ("planner_version", planner_version),
        ):
            object.__setattr__(obj, name, value)
        obj.__dict__["_build_candidates"] = candidates
        return obj


@message("modes_request")
class ModesRequest(Message):
    """Ask for the mode table (every mode with F-feasibility and Phi_g)."""

    request_id: RequestId
    scene: SceneField


def _check_modes(msg: Any) -> None:
    """num_modes equals the number of modes listed."""
    if msg.num_modes != len(msg.modes):
        raise ValueError(f"num_modes: is {msg.num_modes} but {len(msg.modes)} modes are listed")


@message("modes_reply", check=_check_modes)
class ModesReply(Message):
    """Answer to a :class:`ModesRequest`: ``scene``/``num_modes``/``modes`` are ``modes --json``."""

    request_id: RequestId
    scene: Annotated[Text, msgspec.Meta(description="scene name")]
    num_modes: Count
    modes: Annotated[list[dict[str, Any]], Wire(list[ModeEntryDoc])]
    compute_ms: NonNegative
    planner_version: Text

    def table_dict(self) -> dict[str, Any]:
        """The document ``planner-service modes --json`` prints for this table."""
        return {"scene": self.scene, "num_modes": self.num_modes, "modes": self.modes}


@message("error_reply")
class ErrorReply(Message):
    """A request that could not be answered."""

    request_id: Annotated[
        RequestId | None, msgspec.Meta(description="null when it could not be read")
    ]
    code: Literal[tuple(c.value for c in ErrorCode)]  # type: ignore[valid-type]
    message: Annotated[Text, msgspec.Meta(description="one line naming the field")]
    field: (
        Annotated[Text, msgspec.Meta(description="dotted path of the offending field")] | None
    ) = None
    planner_version: Text | None = None


# Bytes of a rejected payload kept in its log record (with its size and SHA-256): enough
# to see what was sent, while a 50 MB request adds 256 bytes to the log, not 50 MB.
REJECTED_EXCERPT_BYTES = 256


@message("rejected_request")
class RejectedRequest(Message):
    """A request that could not be decoded: an excerpt, its size and hash (for logs; never sent)."""

    request_id: Annotated[
        RequestId | None, msgspec.Meta(description="null when it could not be read")
    ]
    payload: Annotated[
        str,
        msgspec.Meta(
            description=f"the first {REJECTED_EXCERPT_BYTES} bytes received, as UTF-8 (invalid bytes replaced)"
        ),
    ]
    size: Annotated[Count, msgspec.Meta(description="bytes received")]
    sha256: (
        Annotated[
            str,
            msgspec.Meta(
                pattern="^[0-9a-f]{64}$", description="SHA-256 of all the bytes received (hex)"
            ),
        ]
        | None
    ) = None
    problem: (
        Annotated[Text, msgspec.Meta(description="why it was rejected (the error reply's message)")]
        | None
    ) = None

    @classmethod
    def of(
        cls, payload: bytes, request_id: str | None = None, problem: str | None = None
    ) -> RejectedRequest:
        """Record ``payload``: its first bytes (lone surrogates escaped), size and SHA-256."""
        text = bytes(payload[:REJECTED_EXCERPT_BYTES]).decode("utf-8", "replace")
        text = (
            text.encode("utf-8", "backslashreplace").decode("utf-8")
            if _has_surrogate(text)
            else text
        )
        return cls(
            request_id=request_id,
            payload=text,
            size=len(payload),
            sha256=hashlib.sha256(payload).hexdigest(),
            problem=problem or None,
        )


@message("health")
class Health(Message):
    """State of a running planner server (reply on ``<key>/health``)."""

    planner_version: Text
    key: Annotated[Text, msgspec.Meta(description="Zenoh key prefix served")]
    uptime_s: NonNegative
    requests_served: Annotated[
        Count, msgspec.Meta(description="requests answered (replies and errors)")
    ]
    error_count: Annotated[Count, msgspec.Meta(description="error replies sent")]
    in_flight: Annotated[Count, msgspec.Meta(description="requests being computed or waiting")]
    workers: Annotated[int, msgspec.Meta(ge=1)]
    queue_limit: Count
    latency_ms: Annotated[dict[str, float | None], Wire(LatencyDoc)]


# ----------------------------------------------------------------- encode / decode
class _NoMessage(msgspec.Struct, tag_field=SCHEMA_KEY, tag="\x00"):
    """Never matches: makes a one-type decoder a tagged union, so ``schema`` is required."""


def _decoder(types: tuple[type[Message], ...]) -> msgspec.json.Decoder[Any]:
    dec = _DECODERS.get(types)
    if dec is None:
        union: Any = Union[tuple(cls.WIRE for cls in types) + (_NoMessage,)]  # noqa: UP007
        dec = _DECODERS[types] = msgspec.json.Decoder(union)
    return dec


# ------------------------------------------------------------- fast reply decoding
# msgspec checks a string's ``pattern`` by calling Python's ``re`` once per string: on a
# plan reply (one mode per candidate, 81 on cube-palm) that is about half of the whole
# decode (~25 of ~55 us). Replies are therefore decoded with twins of their declared
# types in which a mode carries every constraint but the pattern; the modes' letters are
# then checked all at once (``_modes_ok``). A reply the twins or that check refuse takes
# the declared types (the exact path), which name the problem: the result, and every
# error, stay those of the declaration.
_PlainMode = Annotated[str, msgspec.Meta(min_length=1)]


def _substitute(tp: Any, subs: Mapping[Any, Any]) -> Any:
    """``tp`` with every type in ``subs`` (compared by equality) replaced, at any depth."""
    for old, new in subs.items():
        if tp == old:
            return new
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is None or not args:
        return tp
    if origin is Annotated:
        return Annotated[(_substitute(args[0], subs), *tp.__metadata__)]
    new_args = tuple(_substitute(a, subs) for a in args)
    if new_args == args:
        return tp
    if origin in (Union, UnionType):
        return Union[new_args]  # noqa: UP007
    return origin[new_args if len(new_args) > 1 else new_args[0]]


def _twin(cls: type[msgspec.Struct], subs: Mapping[Any, Any], **config: Any) -> Any:
    """A copy of the Struct ``cls`` (same fields, defaults, options and ``__post_init__``)
    with the types in ``subs`` replaced."""
    fields: list[tuple[str, Any] | tuple[str, Any, Any]] = []
    for f in msgspec.structs.fields(cls):
        tp = _substitute(f.type, subs)
        if f.default is not msgspec.NODEFAULT:
            fields.append((f.name, tp, f.default))
        elif f.default_factory is not msgspec.NODEFAULT:
            fields.append((f.name, tp, msgspec.field(default_factory=f.default_factory)))
        else:
            fields.append((f.name, tp))
    cfg = cls.__struct_config__
    namespace = {"__post_init__": cls.__post_init__} if hasattr(cls, "__post_init__") else {}
    return msgspec.defstruct(
        f"{cls.__name__}Fast",
        fields,
        namespace=namespace,
        forbid_unknown_fields=cfg.forbid_unknown_fields,
        frozen=cfg.frozen,
        omit_defaults=cfg.omit_defaults,
        kw_only=True,
        **config,
    )


_ModeList = Callable[[dict[str, Any]], list[Any]]  # every mode string of a decoded document


def _mode_lists(cls: type[Message]) -> _ModeList:
    """The function listing every mode string of a decoded ``cls`` document."""
    if cls is PlanReply:
        return lambda doc: (
            [c["mode"] for c in doc["candidates"]]
            + ([doc["best"]["mode"]] if doc.get("best") is not None else [])
        )
    return lambda doc: [m["mode"] for m in doc["modes"]]


def _fast_reply_decoders() -> dict[type[Message], tuple[msgspec.json.Decoder[Any], _ModeList]]:
    """The twin decoder of the plan and modes replies, with the lister of their modes."""
    plain = {Mode: _PlainMode}
    candidate = _twin(CandidateDoc, plain)
    entry = _twin(ModeEntryDoc, plain)
    out: dict[type[Message], tuple[msgspec.json.Decoder[Any], _ModeList]] = {}
    for cls, subs in ((PlanReply, {CandidateDoc: candidate}), (ModesReply, {ModeEntryDoc: entry})):
        wire = _twin(
            cls.WIRE,
            subs,
            tag_field=cls.WIRE.__struct_config__.tag_field,
            tag=cls.WIRE.__struct_config__.tag,
        )
        _BY_WIRE[wire] = cls
        out[cls] = (msgspec.json.Decoder(Union[wire, _NoMessage]), _mode_lists(cls))  # noqa: UP007
    return out


def _modes_ok(modes: list[Any]) -> bool:
    """Every mode (already a non-empty string) uses only the mode letters."""
    return not "".join(modes).strip(MODE_LETTERS)


_FAST_REPLY = _fast_reply_decoders()

_SPACED_KEY = re.compile(rb'"\s+:')


def _may_repeat_keys(payload: bytes | bytearray | memoryview | str, doc: dict[str, Any]) -> bool:
    """False only when ``payload`` provably repeats no key of any object (cheap, in C).

    Every key is a string followed by ``":`` and the re-encoded document has exactly
    one ``":`` per key it kept, plus the same occurrences inside string values as the
    payload (the same characters, escaped the same way, when the payload has no
    ``\\u`` escapes). Equal counts mean the payload had no key beyond those kept, so
    none twice. Anything unusual (``\\u`` escapes, a space before a colon, a dropped
    default) only sends the payload to the exact check.
    """
    raw = payload.encode("utf-8") if isinstance(payload, str) else bytes(payload)
    if b"\\u" in raw or _SPACED_KEY.search(raw):
        return True
    return raw.count(b'":') != msgspec.json.encode(doc).count(b'":')


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out = dict(pairs)
    if len(out) != len(pairs):
        seen: set[str] = set()
        for key, _ in pairs:
            if key in seen:
                raise MessageError("payload", f"duplicate key {key!r}")
            seen.add(key)
    return out


def _peek_request_id(data: Any) -> str | None:
    if isinstance(data, Mapping):
        rid = data.get("request_id")
        if (
            isinstance(rid, str)
            and 0 < len(rid) <= MAX_REQUEST_ID_LENGTH
            and not _has_surrogate(rid)
        ):
            return rid
    return None


def _has_surrogate(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return True
    return False


def _surrogate_field(value: Any, path: tuple[str | int, ...] = ()) -> tuple[str | int, ...] | None:
    """Path of the first string (key or value) that cannot be encoded as UTF-8, or None."""
    if isinstance(value, str):
        return path if _has_surrogate(value) else None
    if isinstance(value, Mapping):
        for k, v in value.items():
            if isinstance(k, str) and _has_surrogate(k):
                return path
            found = _surrogate_field(v, path + (k,))
            if found is not None:
                return found
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            found = _surrogate_field(v, path + (i,))
            if found is not None:
                return found
    return None


def peek_request_id(payload: bytes | bytearray | memoryview | str) -> str | None:
    """Best-effort ``request_id`` of a payload that may be malformed (None if unreadable)."""
    try:
        return _peek_request_id(parse_json(payload))
    except MessageError:
        return None


def _text_of(payload: bytes | bytearray | memoryview | str) -> str:
    if isinstance(payload, str):
        size = len(payload.encode("utf-8", "surrogatepass"))
        text = payload
    else:
        size = len(payload)
        if size > MAX_PAYLOAD_BYTES:
            raise MessageError("payload", f"{size} bytes exceeds the limit of {MAX_PAYLOAD_BYTES}")
        try:
            text = bytes(payload).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise MessageError("payload", f"not valid UTF-8 (byte {exc.start})") from None
    if size > MAX_PAYLOAD_BYTES:
        raise MessageError("payload", f"{size} bytes exceeds the limit of {MAX_PAYLOAD_BYTES}")
    if not text.strip():
        raise MessageError("payload", "empty, expected a JSON object")
    return text


def parse_json(
    payload: bytes | bytearray | memoryview | str, *, reject_duplicate_keys: bool = True
) -> Any:
    """Parse a UTF-8 JSON document (NaN tokens are kept for the validator to name).

    Parameters
    ----------
    payload : bytes or str
        The document.
    reject_duplicate_keys : bool
        Refuse objects that repeat a key (default).

    Raises
    ------
    MessageError
        Field ``payload``: too large, not UTF-8, malformed JSON, an integer too long to
        convert, nested too deeply -- whatever the cause, never another exception.
    """
    text = _text_of(payload)
    try:
        if reject_duplicate_keys:
            return json.loads(text, object_pairs_hook=_no_duplicate_keys)
        return json.loads(text)
    except MessageError:
        raise
    except json.JSONDecodeError as exc:
        raise MessageError(
            "payload", f"malformed JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from None
    except RecursionError:
        raise MessageError("payload", "JSON nested too deeply") from None
    except Exception as exc:  # e.g. ValueError: an integer of more than 4300 digits
        raise MessageError("payload", f"cannot parse JSON: {one_line(exc)}") from None


def _types(expected: type[Message] | Sequence[type[Message]] | None) -> tuple[type[Message], ...]:
    if expected is None:
        return tuple(_REGISTRY.values())
    if isinstance(expected, type):
        return (expected,)
    return tuple(expected)


def _build(cls: type[M], doc: dict[str, Any]) -> M:
    doc.pop(SCHEMA_KEY, None)
    return cls(**doc)


def _check_data(data: Any, types: tuple[type[Message], ...], explicit: bool) -> Message:
    """The slow, exact path: validate parsed data, naming the field of the first problem."""
    if not isinstance(data, dict):
        raise MessageError("payload", f"expected a JSON object, got {kind(data)}")
    rid = _peek_request_id(data)
    if SCHEMA_KEY not in data:
        raise MessageError(SCHEMA_KEY, "missing required field", rid)
    schema = data[SCHEMA_KEY]
    if not isinstance(schema, str):
        raise MessageError(SCHEMA_KEY, f"expected a string, got {kind(schema)}", rid)
    wanted = {cls.SCHEMA: cls for cls in types}
    if schema not in wanted:
        if explicit:
            raise MessageError(
                SCHEMA_KEY, f"expected {' or '.join(map(repr, wanted))}, got {schema!r}"[:300], rid
            )
        raise MessageError(SCHEMA_KEY, f"unknown message schema {schema!r}"[:300], rid)
    cls = wanted[schema]
    bad = _surrogate_field(data)
    if bad is not None:
        raise MessageError(
            join_field(*bad) or "payload",
            "not valid Unicode text (a lone surrogate cannot be encoded as UTF-8)",
            rid,
        )
    try:
        wire = msgspec.convert(data, cls.WIRE)
    except Exception as exc:  # ValidationError, or a ValueError msgspec lets through
        path, problem = field_problem(exc, cls.WIRE, data)
        raise MessageError(join_field(*path) or "payload", problem, rid) from None
    return _build(cls, msgspec.to_builtins(wire))


@typing.overload
def decode(
    payload: bytes | bytearray | memoryview | str | Mapping[str, Any],
    expected: type[M],
    *,
    reject_duplicate_keys: bool = True,
) -> M: ...


@typing.overload
def decode(
    payload: bytes | bytearray | memoryview | str | Mapping[str, Any],
    expected: Sequence[type[Message]] | None = None,
    *,
    reject_duplicate_keys: bool = True,
) -> Message: ...


def decode(
    payload: bytes | bytearray | memoryview | str | Mapping[str, Any],
    expected: type[M] | Sequence[type[Message]] | None = None,
    *,
    reject_duplicate_keys: bool = True,
) -> Message:
    """Decode and validate one message.

    Parameters
    ----------
    payload : bytes or str or dict
        The UTF-8 JSON document (or an already parsed one).
    expected : Message subclass or sequence of them, optional
        Accepted message types; anything else is an error on field ``schema``.
    reject_duplicate_keys : bool
        Refuse objects that repeat a key (default; see :func:`parse_json`).

    Returns
    -------
    Message
        An instance of the class registered for the document's ``schema``.

    Raises
    ------
    MessageError
        Naming the field (``payload`` when the document itself is unusable); its
        ``request_id`` is set whenever the document had a readable one. No other
        exception escapes, whatever the payload.
    """
    types = _types(expected)
    if isinstance(payload, Mapping):
        return _check_data(dict(payload), types, expected is not None)
    try:
        size = len(payload) if not isinstance(payload, str) else len(payload) * 4
        if size > MAX_PAYLOAD_BYTES:
            raise ValueError("large: use the exact path")
        # Fast path: msgspec checks the whole declaration in one pass (C).
        fast = _FAST_REPLY.get(types[0]) if len(types) == 1 else None
        if fast is None:
            wire = _decoder(types).decode(payload)
            doc = msgspec.to_builtins(wire)
        else:  # a reply: the twin types, then every mode's letters at once
            wire = fast[0].decode(payload)
            doc = msgspec.to_builtins(wire)
            if not _modes_ok(fast[1](doc)):
                raise ValueError("a mode with other letters: use the exact path")
        if reject_duplicate_keys and _may_repeat_keys(payload, doc):
            parse_json(payload, reject_duplicate_keys=True)  # raises on a repeated key
        msg = _build(_BY_WIRE[type(wire)], doc)
        scene = getattr(wire, "scene", None)
        if type(scene) is SceneDoc:  # checked already: see checked_scene_doc
            object.__setattr__(msg, _SCENE_DOC, scene)
        return msg
    except MessageError:
        raise
    except Exception:  # anything at all: find and name the problem on the exact path
        pass
    data = parse_json(payload, reject_duplicate_keys=reject_duplicate_keys)
    return _check_data(data, types, expected is not None)


# The attribute under which a request decoded from bytes keeps its scene's checked
# :class:`SceneDoc` (the fast path's own, not a field): see :func:`checked_scene_doc`.
_SCENE_DOC = "_checked_scene_doc"


def checked_scene_doc(msg: Message) -> SceneDoc | None:
    """The checked :class:`SceneDoc` of a request's ``scene`` when ``msg`` was decoded
    from bytes by :func:`decode` (else None).

    It is the document ``scene_doc(msg.scene)`` would return (``msg.scene`` is its
    ``msgspec.to_builtins``, and a checked document converts back to an equal one),
    so the server builds the scene from it without checking the dict a second time.
    """
    doc = msg.__dict__.get(_SCENE_DOC)
    return doc if type(doc) is SceneDoc else None


_JSON_ENCODER = msgspec.json.Encoder()
_JSON_DECODER = msgspec.json.Decoder()


def _nones(data: dict[str, Any]) -> int:
    """How many of ``data``'s values, of the values of its dict values and of the values
    of the dicts in its list values are None: a lower bound of all its Nones (a plan
    reply's are all counted: ``best``, each candidate's angles and ``hfvc``).

    Raises
    ------
    TypeError
        A list value that starts with a dict holds something else too.
    """
    n = countOf(data.values(), None)
    for value in data.values():
        if type(value) is dict:
            n += countOf(value.values(), None)
        elif type(value) is list and value and type(value[0]) is dict:
            n += countOf(chain.from_iterable(map(dict.values, value)), None)
    return n


def _fast_json(data: dict[str, Any], plain: bool = False) -> bytes | None:
    """``data`` as compact JSON by msgspec (~10x faster than ``json.dumps`` on a plan
    reply), or None when that output is not exactly ``data``.

    msgspec writes NaN/inf as ``null`` (and a tuple as a list, an int key as a
    string), so its output is kept only when it decodes back equal to ``data``
    (``nan != None``); anything else takes the ``json.dumps`` path, which raises
    on a non-finite number as before. The check costs about half the saving.

    ``plain``: the caller knows ``data`` holds only JSON types (dicts with string
    keys, lists, strings, ints, floats, bools, None), so only a non-finite float can
    keep the output from decoding back equal, and each one adds a ``null``: when the
    output has no more ``null`` than :func:`_nones` finds None in ``data`` (text
    containing "null" only adds more), there is none, and the decode is skipped
    (~20 of ~50 us on a plan reply); otherwise the check above decides, as always.
    """
    try:
        out = _JSON_ENCODER.encode(data)
        if plain and out.count(b"null") == _nones(data):
            return out
        if _JSON_DECODER.decode(out) == data:
            return out
    except Exception:  # noqa: BLE001 - e.g. a lone surrogate, a huge int: the exact path
        pass
    return None


def encode(msg: Message, *, validate: bool = True, plain: bool = False) -> bytes:
    """Encode a message as compact UTF-8 JSON.

    Parameters
    ----------
    msg : Message
        The message.
    validate : bool
        Check it against its declaration first (default). Encoding never emits
        NaN/inf nor a lone surrogate.
    plain : bool
        The caller guarantees that the message's values are JSON types only (dicts
        with string keys, lists, str, int, float, bool, None; e.g. the library's
        ``to_dict()`` output): the check for non-finite numbers is then cheaper. The
        bytes are the same either way.

    Raises
    ------
    MessageError
        When ``validate`` and the message does not conform, or it cannot be encoded.
    """
    data = msg.to_dict()
    if validate:
        try:
            msgspec.convert(data, type(msg).WIRE)
        except Exception as exc:
            path, problem = field_problem(exc, type(msg).WIRE, data)
            raise MessageError(
                join_field(*path) or "payload", problem, _peek_request_id(data)
            ) from None
    fast = _fast_json(data, plain)
    if fast is not None:
        return fast
    try:
        text = json.dumps(data, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
        return text.encode("utf-8")
    except UnicodeEncodeError:
        bad = _surrogate_field(data) or ()
        raise MessageError(
            join_field(*bad) or "payload",
            "not valid Unicode text (a lone surrogate cannot be encoded as UTF-8)",
            _peek_request_id(data),
        ) from None
    except (TypeError, ValueError) as exc:  # non-finite number (or not JSON) with validate=False
        raise MessageError("payload", one_line(exc), _peek_request_id(data)) from None


def _clean_schema(node: Any) -> Any:
    """msgspec's JSON Schema, tidied: no +-FLOAT_MAX bounds, closed objects."""
    if isinstance(node, dict):
        out = {k: _clean_schema(v) for k, v in node.items()}
        for key in ("minimum", "maximum"):
            if key in out and isinstance(out[key], float) and abs(out[key]) == FLOAT_MAX:
                del out[key]
        if out.get("type") == "object" and "properties" in out:
            out["additionalProperties"] = False
        return out
    if isinstance(node, list):
        return [_clean_schema(v) for v in node]
    return node


def json_schema(cls: type[Message]) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) document of a message type (from its declaration)."""
    raw = msgspec.json.schema(cls.WIRE)
    defs = raw.get("$defs", {})
    ref = raw["$ref"].rsplit("/", 1)[-1]
    body = _clean_schema(defs.pop(ref))
    body.pop("title", None)
    props = body["properties"]
    props[SCHEMA_KEY] = {"type": "string", "const": cls.SCHEMA}
    body["properties"] = {SCHEMA_KEY: props.pop(SCHEMA_KEY), **props}
    body["required"] = [SCHEMA_KEY] + [r for r in body.get("required", []) if r != SCHEMA_KEY]
    doc: dict[str, Any] = {"$schema": JSON_SCHEMA_DIALECT, "title": cls.SCHEMA}
    if cls.__doc__:
        doc["description"] = cls.__doc__.strip().splitlines()[0]
    body.pop("description", None)
    note = getattr(cls, "_CHECK_NOTE", "")
    if note:
        doc["description"] = f"{doc.get('description', '')} ({note})".strip()
    doc.update(body)
    if defs:
        doc["$defs"] = _clean_schema(defs)
    return doc


def message_types() -> dict[str, type[Message]]:
    """Every registered message type by schema string."""
    return dict(_REGISTRY)


__all__ = [
    "CandidateDoc",
    "ErrorCode",
    "ErrorReply",
    "Health",
    "HfvcDoc",
    "LatencyDoc",
    "MAX_DEADLINE_MS",
    "Message",
    "MessageError",
    "ModeEntryDoc",
    "ModesReply",
    "ModesRequest",
    "PlanOptions",
    "PlanReply",
    "PlanRequest",
    "RejectedRequest",
    "SceneDoc",
    "Wire",
    "checked_scene_doc",
    "decode",
    "encode",
    "json_schema",
    "message",
    "message_types",
    "parse_json",
    "peek_request_id",
]
