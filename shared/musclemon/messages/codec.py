"""Encoding and validating decoding of musclemon messages.

Every decode failure, whatever its cause, is one :class:`musclemon.errors.DecodeError` that names the
key, the expected type and the reason; services count it and go on.
"""

from __future__ import annotations

import math
import time
from typing import Any, TypeVar

from google.protobuf.message import DecodeError as _PbDecodeError
from google.protobuf.message import Message

from musclemon.errors import DecodeError
from musclemon.messages import musclemon_pb2 as pb

SCHEMA_VERSION = 2
"""The contract's version: ``Header.schema_version`` and the proto package ``musclemon.v<N>``."""
PACKAGE = pb.DESCRIPTOR.package
"""The proto package this musclemon reads and writes, e.g. ``musclemon.v2``."""
MAX_PAYLOAD_BYTES = 16 * 1024 * 1024
"""Refuse anything larger before parsing: a batch of 1 s at 1 kHz is about 100 kB."""

M = TypeVar("M", bound=Message)

_BATCH_ARRAYS: dict[str, tuple[str, ...]] = {
    "RawBatch": ("seq", "t_device_ns", "t_host_ns", "adc_counts", "force_n", "flags"),
    "KinematicsBatch": tuple(f.name for f in pb.KinematicsBatch.DESCRIPTOR.fields if f.is_repeated),
    "MuscleBatch": ("seq", "t_device_ns", "t_host_ns", "solver_status", "moment_residual_nm", "flags"),
}
MUSCLE_ARRAYS = tuple(
    f.name
    for f in pb.MuscleBatch.DESCRIPTOR.fields
    if f.is_repeated and f.name not in _BATCH_ARRAYS["MuscleBatch"] and f.name != "muscle_names"
)
"""The MuscleBatch fields with one value per muscle and sample (muscle-major)."""


def package_of(type_name: str) -> str:
    """The package of a full message type name: ``musclemon.v1.RawBatch`` → ``musclemon.v1``."""
    return type_name.rpartition(".")[0]


def version_mismatch(type_name: str) -> str | None:
    """Why a message type of another musclemon schema version cannot be read here, or None.

    ``musclemon.v1.RawBatch`` gives "schema musclemon.v1; this musclemon reads musclemon.v2".
    """
    pkg = package_of(type_name)
    if pkg != PACKAGE and pkg.startswith("musclemon.v"):
        return f"schema {pkg}; this musclemon reads {PACKAGE}"
    return None


def message_types() -> list[type[Message]]:
    """Every top-level message type of the contract (those that carry a Header)."""
    out = []
    for name in pb.DESCRIPTOR.message_types_by_name:
        cls = getattr(pb, name)
        if "header" in cls.DESCRIPTOR.fields_by_name and name not in ("Envelope", "BatchSamples"):
            out.append(cls)
    return out


def _version_of(package: str) -> int:
    """``musclemon.v1`` → 1."""
    try:
        return int(package.removeprefix("musclemon.v"))
    except ValueError:
        raise ValueError(f"{package!r} is not a musclemon schema package (musclemon.v<N>)") from None


def make_header(cls: type[Message], **fields: Any) -> pb.Header:
    """A filled Header for a message of type ``cls``; the keywords are :func:`header_fields`'s (``ward``
    required; ``bed``, ``source``, ``mode``, ``batch_seq``, ``publish_time_ns``, ``package``)."""
    return pb.Header(**header_fields(cls, **fields))


def header_fields(
    cls: type[Message],
    *,
    ward: str,
    bed: str = "",
    source: str = "",
    mode: int = pb.GENERATION_MODE_LIVE,
    batch_seq: int = 0,
    publish_time_ns: int | None = None,
    package: str = PACKAGE,
) -> dict[str, object]:
    """The fields of a Header for a message of type ``cls``, by name: :func:`make_header` builds the Header
    from them, and a message constructor takes them as its ``header`` (a builder of many messages updates
    ``mode`` and ``batch_seq`` per message). ``publish_time_ns`` None is now; ``package`` other than
    :data:`PACKAGE` names the type as another schema version does (for a message whose shape that version
    shares: the benchmark's beds feeding the previous version's estimator)."""
    return {
        "schema_version": SCHEMA_VERSION if package == PACKAGE else _version_of(package),
        "message_type": cls.DESCRIPTOR.full_name if package == PACKAGE else f"{package}.{cls.DESCRIPTOR.name}",
        "ward": ward,
        "bed": bed,
        "source": source,
        "publish_time_ns": time.time_ns() if publish_time_ns is None else publish_time_ns,
        "mode": mode,
        "batch_seq": batch_seq,
    }


def encode(msg: Message, *, package: str = PACKAGE) -> bytes:
    """Serialize ``msg``; its header must already name its own type (see :func:`make_header`).

    ``deterministic=True`` orders map fields, so equal messages give equal bytes (exact replay).
    ``package``: as for :func:`make_header`.
    """
    header = getattr(msg, "header", None)
    want = msg.DESCRIPTOR.full_name if package == PACKAGE else f"{package}.{msg.DESCRIPTOR.name}"
    if header is None or header.message_type != want:
        got = None if header is None else header.message_type
        raise DecodeError(f"header.message_type is {got!r}", expected=want)
    return msg.SerializeToString(deterministic=True)


def decode(
    payload: bytes | bytearray | memoryview, cls: type[M], *, key: str | None = None, package: str = PACKAGE
) -> M:
    """Parse and validate a payload as ``cls``; raise :class:`DecodeError` on any problem.

    ``package`` other than :data:`PACKAGE` accepts that schema version's type of the same name (only for
    a message whose shape that version shares, as :func:`make_header`).
    """
    expected = cls.DESCRIPTOR.full_name if package == PACKAGE else f"{package}.{cls.DESCRIPTOR.name}"
    version = SCHEMA_VERSION if package == PACKAGE else _version_of(package)
    data = bytes(payload)
    if len(data) == 0:
        raise DecodeError("empty payload", key=key, expected=expected)
    if len(data) > MAX_PAYLOAD_BYTES:
        raise DecodeError(f"payload of {len(data)} bytes exceeds {MAX_PAYLOAD_BYTES}", key=key, expected=expected)
    # every message has its header as field 1 (as Envelope): one parse reads both, and only a payload
    # that is not a ``cls`` is parsed again, as an Envelope, to name what it is
    msg = cls()
    try:
        msg.ParseFromString(data)
        failed: Exception | None = None
    except (_PbDecodeError, RuntimeError, ValueError) as exc:
        failed = exc
    header = msg.header if failed is None and msg.HasField("header") else None
    if header is None:
        env = pb.Envelope()
        try:
            env.ParseFromString(data)
        except (_PbDecodeError, RuntimeError, ValueError):
            env = None  # the body's error names the problem
        if env is not None and env.HasField("header"):
            _check_header(env.header, expected, version, key)
        if failed is not None:
            raise DecodeError(f"malformed or truncated protobuf ({failed})", key=key, expected=expected) from None
        raise DecodeError("no header (not a musclemon message, or truncated)", key=key, expected=expected)
    _check_header(header, expected, version, key)
    _check_arrays(msg, key=key, expected=expected)
    return msg


def _check_header(h: pb.Header, expected: str, version: int, key: str | None) -> None:
    """Raise :class:`DecodeError` unless the header names ``expected`` at schema ``version``."""
    if h.message_type != expected and (why := version_mismatch(h.message_type)) is not None:
        raise DecodeError(f"payload is a {h.message_type} of {why}", key=key, expected=expected)
    if h.message_type != expected:
        raise DecodeError(f"payload is a {h.message_type or 'message of unknown type'!s}", key=key, expected=expected)
    if h.schema_version != version:
        raise DecodeError(
            f"schema version {h.schema_version}, this musclemon reads {version}", key=key, expected=expected
        )


def uneven_sample_array(msg: Message) -> tuple[str, int, int] | None:
    """The first per-sample array of a batch message (RawBatch, KinematicsBatch, MuscleBatch) whose length
    is not ``len(seq)``, as (field, its length, len(seq)); None when all are even (or not a batch)."""
    fields = _BATCH_ARRAYS.get(msg.DESCRIPTOR.name)
    if fields is None:
        return None
    n = len(msg.seq)  # type: ignore[attr-defined]
    for f in fields:
        m = len(getattr(msg, f))
        if m != n:
            return f, m, n
    return None


def _check_arrays(msg: Message, *, key: str | None, expected: str) -> None:
    name = msg.DESCRIPTOR.name
    if name not in _BATCH_ARRAYS:
        return
    n = len(msg.seq)  # type: ignore[attr-defined]
    if n == 0:
        # An empty batch is never published; a payload cut at a field boundary looks like one.
        raise DecodeError("batch has no samples (truncated?)", key=key, expected=expected)
    if (uneven := uneven_sample_array(msg)) is not None:
        f, m, n = uneven
        raise DecodeError(f"array {f} has {m} elements but seq has {n} (truncated?)", key=key, expected=expected)
    if name == "MuscleBatch":
        muscles = len(msg.muscle_names)  # type: ignore[attr-defined]
        for f in MUSCLE_ARRAYS:
            m = len(getattr(msg, f))
            if m != muscles * n:
                raise DecodeError(
                    f"array {f} has {m} elements but {muscles} muscles × {n} samples need {muscles * n}",
                    key=key,
                    expected=expected,
                )
    if name == "RawBatch":
        # min() and any(map()) run in C; the loops only name the first bad sample
        if min(msg.t_host_ns) <= 0:  # type: ignore[attr-defined]
            for i, t in enumerate(msg.t_host_ns):  # type: ignore[attr-defined]
                if t <= 0:
                    raise DecodeError(f"sample {i} has host time {t} ns", key=key, expected=expected)
        if any(map(math.isinf, msg.force_n)):  # type: ignore[attr-defined]
            for i, f_n in enumerate(msg.force_n):  # type: ignore[attr-defined]
                if math.isinf(f_n):
                    raise DecodeError(f"sample {i} has infinite force", key=key, expected=expected)
