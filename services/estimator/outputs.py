"""Turn one chain result into the bus messages of a bed: KinematicsBatch, MuscleBatch and Summary.

Pure functions of the raw batch and the chain's result (no clock, no randomness), so that a replay of
the same raw stream gives byte-identical bodies; the header's ``publish_time_ns`` and ``source`` are
provenance and filled in by the publisher (:mod:`musclemon.estimator.publishing`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from google.protobuf.message import Message

from musclemon.errors import MusclemonError
from musclemon.keys import Stream
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.model.states import SERIES_FIELDS

MUSCLE_NAMES: tuple[str, ...] = ("TRClg", "TRClt", "TRCm", "BRA", "BRD", "BICl", "BICs")
"""The paper's seven muscle parts (Table 1), in the order of the chain's (n, 7) arrays."""

KINEMATICS_FIELDS: tuple[str, ...] = (
    "theta_rad",
    "omega_rad_s",
    "alpha_rad_s2",
    "band_length_m",
    "band_rate_m_s",
    "rope_force_n",
    "rope_power_w",
)
OPTIONAL_MUSCLE_FIELDS: tuple[str, ...] = ("fiber_length_change_m",)
MUSCLE_FIELDS: tuple[str, ...] = tuple(f for f in SERIES_FIELDS if f not in OPTIONAL_MUSCLE_FIELDS)
"""The (n, 7) arrays of a chain result, named as the fields of ``musclemon.v1.MuscleSeries`` (one list,
kept by the model: :data:`musclemon.model.states.SERIES_FIELDS`)."""
"""NaN when the chain does not provide them (every MuscleSeries array has one element per sample)."""


class ChainOutputError(MusclemonError):
    """The chain returned arrays of the wrong shape (names the field and the shapes)."""


def _column(obj: Any, name: str, n: int, sl: slice) -> np.ndarray:
    a = np.asarray(getattr(obj, name))[sl]
    if a.shape[0] != n:
        raise ChainOutputError(f"chain result {name} has {a.shape[0]} samples, the batch {n}")
    return a


def _header(cls: type[Message], ward: str, bed: str, mode: int, batch_seq: int) -> pb.Header:
    # publish_time_ns 0 and source "" here: the publisher stamps both (provenance, not data).
    return codec.make_header(cls, ward=ward, bed=bed, source="", mode=mode, batch_seq=batch_seq, publish_time_ns=0)


# ---- wire format -----------------------------------------------------------------------------------
# The batches are built as bytes, in field-number order, and handed to zenoh as they are: the packed
# doubles (most of a batch) laid out by numpy, the varint fields (sequence numbers, times, flags) by
# protobuf from small messages holding only them, the header by hand. Building whole messages through
# the protobuf API (``extend(array.tolist())`` per field) and serializing them cost more than the
# muscle model per bed. Every field is written as proto3 serializes it (a repeated scalar packed, a
# default left out), so the bytes are those of ``SerializeToString`` (tests/test_estimator_beds.py).

_ONE_BYTE = tuple(bytes((v,)) for v in range(0x80))


def _varint(v: int) -> bytes:
    """``v`` (0 ≤ v < 2^64) as a protobuf varint: 7 bits a byte, low first, the top bit set on all but the last."""
    if v < 0x80:
        return _ONE_BYTE[v]
    out = bytearray()
    while v >= 0x80:
        out.append((v & 0x7F) | 0x80)
        v >>= 7
    out.append(v)
    return bytes(out)


@functools.lru_cache(maxsize=256)
def _double_heads(numbers: tuple[int, ...], n: int) -> np.ndarray:
    """(fields, h) uint8: each packed double field's tag and byte length for n values."""
    size = _varint(8 * n)
    return np.array([list(_varint((num << 3) | 2) + size) for num in numbers], dtype=np.uint8)


def _packed_doubles(numbers: tuple[int, ...], stack: np.ndarray) -> bytes:
    """Packed ``repeated double`` fields: ``stack`` (fields, n), one row per field of ``numbers``."""
    if stack.shape[1] == 0:
        return b""
    return _doubles_rows(numbers, stack[None]).tobytes()


def _doubles_rows(numbers: tuple[int, ...], stack: np.ndarray) -> np.ndarray:
    """:func:`_packed_doubles` of several messages at once: ``stack`` (messages, fields, n ≥ 1), one
    (messages, bytes) uint8 row per message (every message has the same layout: n values per field)."""
    b, f, n = stack.shape
    heads = _double_heads(numbers, n)
    h = heads.shape[1]
    body = np.empty((b, f, h + 8 * n), dtype=np.uint8)
    body[:, :, :h] = heads
    body[:, :, h:] = np.ascontiguousarray(stack, dtype="<f8").view(np.uint8).reshape(b, f, -1)
    return body.reshape(b, -1)


@functools.lru_cache(maxsize=4096)
def _header_prefix(message_type: str, ward: str, bed: str) -> bytes:
    return b"".join(
        (
            _scalar_field(1, codec.SCHEMA_VERSION),
            _string_field(2, message_type),
            _string_field(3, ward),
            _string_field(4, bed),
        )
    )


def _scalar_field(number: int, value: int) -> bytes:
    """A varint field (uint32/uint64/int64/enum); nothing for 0, as proto3 writes it."""
    if not value:
        return b""
    return _varint(number << 3) + _varint(value & 0xFFFF_FFFF_FFFF_FFFF)  # int64: two's complement


@functools.lru_cache(maxsize=4096)
def _string_field(number: int, value: str) -> bytes:
    """A string field; nothing for "". Cached: the strings of a header are a few per publisher."""
    if not value:
        return b""
    raw = value.encode("utf-8")
    return _varint((number << 3) | 2) + _varint(len(raw)) + raw


def header_wire(
    cls: type[Message], *, ward: str, bed: str, source: str, publish_time_ns: int, mode: int, batch_seq: int
) -> bytes:
    """The bytes of ``codec.make_header(cls, ...)`` serialized (without its field tag in the message)."""
    return b"".join(
        (
            _header_prefix(cls.DESCRIPTOR.full_name, ward, bed),
            _string_field(5, source),
            _scalar_field(6, publish_time_ns),
            _scalar_field(7, mode),
            _scalar_field(8, batch_seq),
        )
    )


def message_wire(header: bytes, body: bytes) -> bytes:
    """A whole message: its header (field 1) and the rest of its fields (:func:`kinematics_body` …)."""
    return b"\x0a" + _varint(len(header)) + header + body


def _parsed(cls: type[Message], ward: str, bed: str, mode: int, batch_seq: int, body: bytes) -> Any:
    """The message of ``body`` with its header (publish time and source unset), parsed by protobuf."""
    head = header_wire(cls, ward=ward, bed=bed, source="", publish_time_ns=0, mode=mode, batch_seq=batch_seq)
    return cls.FromString(message_wire(head, body))


def samples_wire(device_session: int, seq: np.ndarray, t_device_ns: np.ndarray, t_host_ns: np.ndarray) -> bytes:
    """Fields 2-5, the same in both batches: device_session, seq, t_device_ns, t_host_ns."""
    return pb.KinematicsBatch(
        device_session=int(device_session),
        seq=np.asarray(seq, np.uint64).tolist(),
        t_device_ns=np.asarray(t_device_ns, np.int64).tolist(),
        t_host_ns=np.asarray(t_host_ns, np.int64).tolist(),
    ).SerializeToString()


_KIN_NUMBERS = tuple(pb.KinematicsBatch.DESCRIPTOR.fields_by_name[f].number for f in KINEMATICS_FIELDS)


def kinematics_body(*, samples: bytes, kinematics: Any, flags: np.ndarray, rows: slice, n: int) -> bytes:
    """A KinematicsBatch without its header, in wire format; ``samples`` from :func:`samples_wire`."""
    stack = np.empty((len(KINEMATICS_FIELDS), n))
    for k, name in enumerate(KINEMATICS_FIELDS):
        stack[k] = _column(kinematics, name, n, rows)
    return samples + _packed_doubles(_KIN_NUMBERS, stack) + _kinematics_tail(flags)


def _kinematics_tail(flags: np.ndarray) -> bytes:
    """A KinematicsBatch's last field (13, the flags), after the doubles."""
    return pb.KinematicsBatch(flags=np.asarray(flags, np.uint32).tolist()).SerializeToString()


def muscle_body(
    *, samples: bytes, muscles: Any, flags: np.ndarray, names: Sequence[str], rows: slice, n: int
) -> bytes:
    """A MuscleBatch without its header, in wire format; ``samples`` from :func:`samples_wire`."""
    m = len(names)
    fields = MUSCLE_FIELDS + OPTIONAL_MUSCLE_FIELDS
    stack = np.empty((len(fields), n, m))
    for k, name in enumerate(fields):
        if getattr(muscles, name, None) is None and name in OPTIONAL_MUSCLE_FIELDS:
            stack[k] = math.nan
            continue
        a = _column(muscles, name, n, rows)
        if a.ndim != 2 or a.shape[1] != m:
            raise ChainOutputError(f"chain result {name} has shape {a.shape}, expected ({n}, {m})")
        stack[k] = a
    return samples + _muscle_series_wire(stack, names) + _muscle_tail(muscles, flags, rows, n)


def _muscle_tail(muscles: Any, flags: np.ndarray, rows: slice, n: int) -> bytes:
    """A MuscleBatch's fields 7-9 (solver status, moment residual, flags), after the series (6)."""
    return pb.MuscleBatch(
        solver_status=_column(muscles, "solver_status", n, rows).astype(np.uint32, copy=False).tolist(),
        moment_residual_nm=_column(muscles, "moment_residual_nm", n, rows).astype(float, copy=False).tolist(),
        flags=np.asarray(flags, np.uint32).tolist(),
    ).SerializeToString()


def kinematics_bodies(
    *, samples: Sequence[bytes], kinematics: Sequence[Any], flags: Sequence[np.ndarray], n: int
) -> list[bytes]:
    """:func:`kinematics_body` of several one-batch messages of the same n ≥ 1 samples (a round's beds),
    the doubles of all of them laid out in one pass: the same bytes, at a fraction of the calls.

    Raises ``ChainOutputError`` (or numpy's ``ValueError``) when a result does not have n samples per
    field: the caller then builds each message alone, so that the error is that bed's.
    """
    stack = np.array([[getattr(k, name) for name in KINEMATICS_FIELDS] for k in kinematics], dtype=float)
    if stack.shape != (len(kinematics), len(KINEMATICS_FIELDS), n) or n == 0:
        raise ChainOutputError(f"kinematics of shape {stack.shape} for {len(kinematics)} batches of {n} samples")
    flat = _doubles_rows(_KIN_NUMBERS, stack)
    size = flat.shape[1]
    flat_bytes = flat.tobytes()
    return [
        smp + flat_bytes[b * size : (b + 1) * size] + _kinematics_tail(fl)
        for b, (smp, fl) in enumerate(zip(samples, flags, strict=True))
    ]


def muscle_bodies(
    *, samples: Sequence[bytes], muscles: Sequence[Any], flags: Sequence[np.ndarray], names: Sequence[str], n: int
) -> list[bytes]:
    """:func:`muscle_body` of several one-batch messages of the same n ≥ 1 samples and muscles, the
    series of all of them laid out in one pass (as :func:`kinematics_bodies`; every field present)."""
    fields = MUSCLE_FIELDS + OPTIONAL_MUSCLE_FIELDS
    stack = np.array([[getattr(mu, name) for name in fields] for mu in muscles], dtype=float)
    if stack.shape != (len(muscles), len(fields), n, len(names)) or n == 0:
        raise ChainOutputError(f"muscle states of shape {stack.shape} for {len(muscles)} batches of {n} samples")
    flat = _series_rows(stack, names)
    size = flat.shape[1]
    flat_bytes = flat.tobytes()
    return [
        smp + flat_bytes[b * size : (b + 1) * size] + _muscle_tail(mu, fl, slice(None), n)
        for b, (smp, mu, fl) in enumerate(zip(samples, muscles, flags, strict=True))
    ]


def kinematics_batch(
    *,
    ward: str,
    bed: str,
    mode: int,
    batch_seq: int,
    device_session: int,
    seq: np.ndarray,
    t_device_ns: np.ndarray,
    t_host_ns: np.ndarray,
    kinematics: Any,
    flags: np.ndarray,
    rows: slice = slice(None),
) -> pb.KinematicsBatch:
    """The KinematicsBatch of n samples from the EJAEM part of a chain result.

    Parameters
    ----------
    ward, bed : str
        Ids for the header.
    mode : int
        ``GenerationMode`` of the input, carried over (replayed in, replayed out).
    batch_seq : int
        This publisher's message counter on the key.
    device_session : int
        The raw batch's device session.
    seq, t_device_ns, t_host_ns : (n,) int ndarray
        The raw samples the estimates derive from.
    kinematics : EjaemResult
        Has the arrays of :data:`KINEMATICS_FIELDS` (SI units, names say which); ``rows`` of them
        (n of them) belong to this batch.
    flags : (n,) uint32 ndarray
        ``EstimateFlag`` bits (the chain's, with the service's gap flags or-ed in).
    rows : slice
        The rows of the chain's arrays that belong to this batch (several batches may share one call).
    """
    n = int(seq.shape[0])
    body = kinematics_body(
        samples=samples_wire(device_session, seq, t_device_ns, t_host_ns),
        kinematics=kinematics,
        flags=flags,
        rows=rows,
        n=n,
    )
    return _parsed(pb.KinematicsBatch, ward, bed, mode, batch_seq, body)


def muscle_batch(
    *,
    ward: str,
    bed: str,
    mode: int,
    batch_seq: int,
    device_session: int,
    seq: np.ndarray,
    t_device_ns: np.ndarray,
    t_host_ns: np.ndarray,
    muscles: Any,
    flags: np.ndarray,
    names: Sequence[str] = MUSCLE_NAMES,
    rows: slice = slice(None),
) -> pb.MuscleBatch:
    """The MuscleBatch of n samples: one :class:`pb.MuscleSeries` per muscle, in ``names`` order.

    Parameters
    ----------
    ward, bed : str
        Ids for the header.
    mode : int
        ``GenerationMode`` of the input, carried over (replayed in, replayed out).
    batch_seq : int
        This publisher's message counter on the key.
    device_session : int
        The raw batch's device session.
    seq, t_device_ns, t_host_ns : (n,) int ndarray
        The raw samples the estimates derive from.
    names : sequence of str
        Muscle names, in the order of the arrays' columns (TRClg … BICs).
    muscles : MuscleStates
        Has the (n, 7) arrays of :data:`MUSCLE_FIELDS` and the (n,) arrays ``solver_status``
        (``SolverStatus``) and ``moment_residual_nm`` (N·m); ``rows`` of them belong to this batch.
    flags : (n,) uint32 ndarray
        ``EstimateFlag`` bits.
    rows : slice
        As for :func:`kinematics_batch`.
    """
    n = int(seq.shape[0])
    body = muscle_body(
        samples=samples_wire(device_session, seq, t_device_ns, t_host_ns),
        muscles=muscles,
        flags=flags,
        names=names,
        rows=rows,
        n=n,
    )
    return _parsed(pb.MuscleBatch, ward, bed, mode, batch_seq, body)


_MUSCLES_FIELD = pb.MuscleBatch.DESCRIPTOR.fields_by_name["muscles"].number
_SERIES_NUMBERS = tuple(
    pb.MuscleSeries.DESCRIPTOR.fields_by_name[f].number for f in MUSCLE_FIELDS + OPTIONAL_MUSCLE_FIELDS
)


@functools.lru_cache(maxsize=64)
def _series_layout(names: tuple[str, ...], n: int) -> tuple[np.ndarray, np.ndarray, tuple[int, ...], int]:
    """For n samples: each field's head (tag and byte length, (fields, h) uint8), the ``muscles`` entries
    with only their prefixes written (the ``muscles`` tag, the series' length, its ``name``; (bytes,)
    uint8), where each series' fields start in it, and their length. Every field of a series has the
    same length, so a series is its prefix and then, per field, the head and the field's 8 n bytes."""
    row = 8 * n
    size = _varint(row)
    heads = np.array([list(_varint((num << 3) | 2) + size) for num in _SERIES_NUMBERS], dtype=np.uint8)
    body = heads.shape[0] * (heads.shape[1] + row) if n else 0
    template = bytearray()
    starts = []
    for name in names:
        raw = name.encode("utf-8")
        series = len(raw) + len(_varint(len(raw))) + 1 + body
        template += _varint((_MUSCLES_FIELD << 3) | 2) + _varint(series) + b"\x0a" + _varint(len(raw)) + raw
        starts.append(len(template))
        template += bytes(body)
    return heads, np.frombuffer(bytes(template), dtype=np.uint8), tuple(starts), body


def _muscle_series_wire(stack: np.ndarray, names: Sequence[str]) -> bytes:
    """The ``muscles`` entries of a MuscleBatch in protobuf's wire format, for ``MergeFromString``.

    ``stack`` is (fields, n, muscles) in the order of :data:`_SERIES_NUMBERS`; every ``repeated double``
    packed as proto3 packs it (tag, byte length, the little-endian doubles; none when n = 0). numpy
    lays out all of it in a few calls and the library parses the result, so the message is the one
    ``muscles.add(...)`` would build (the same bytes when serialized, tests/test_estimator_beds.py).
    """
    return _series_rows(stack[None], names)[0].tobytes()


def _series_rows(stack: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """:func:`_muscle_series_wire` of several messages at once: ``stack`` (messages, fields, n, muscles),
    one (messages, bytes) uint8 row per message."""
    b, n_fields, n, m = stack.shape
    heads, template, starts, size = _series_layout(tuple(names), n)
    out = np.empty((b, template.shape[0]), dtype=np.uint8)
    out[:] = template
    if n == 0:
        return out
    h = heads.shape[1]
    body = np.empty((b, m, n_fields, h + 8 * n), dtype=np.uint8)
    body[:, :, :, :h] = heads
    body[:, :, :, h:] = (
        np.ascontiguousarray(stack.transpose(0, 3, 1, 2), dtype="<f8").view(np.uint8).reshape(b, m, n_fields, -1)
    )
    for j, start in enumerate(starts):
        out[:, start : start + size] = body[:, j].reshape(b, size)
    return out


def summary_messages(
    *, ward: str, bed: str, mode: int, first_batch_seq: int, summaries: Iterable[Any]
) -> list[pb.Summary]:
    """One :class:`pb.Summary` per completed repetition or set, in the chain's order.

    Accepts ``pb.RepetitionSummary``/``pb.SetSummary`` messages, ``pb.Summary`` messages, or objects
    with a ``to_pb()`` method returning one of those.
    """
    out: list[pb.Summary] = []
    for k, s in enumerate(summaries):
        item = s.to_pb() if hasattr(s, "to_pb") else s
        msg = pb.Summary(header=_header(pb.Summary, ward, bed, mode, first_batch_seq + k))
        if isinstance(item, pb.Summary):
            msg.MergeFrom(item)
            msg.header.CopyFrom(_header(pb.Summary, ward, bed, mode, first_batch_seq + k))
        elif isinstance(item, pb.RepetitionSummary):
            msg.repetition.CopyFrom(item)
        elif isinstance(item, pb.SetSummary):
            msg.set.CopyFrom(item)
        else:
            raise ChainOutputError(f"chain summary of type {type(item).__name__} is neither a repetition nor a set")
        out.append(msg)
    return out


OUTPUT_STREAMS: tuple[Stream, ...] = (Stream.KINEMATICS, Stream.MUSCLES, Stream.SUMMARY)
"""What the estimator publishes per bed."""
