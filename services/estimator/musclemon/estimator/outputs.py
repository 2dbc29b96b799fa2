"""Turn one chain result into the bus messages of a bed: KinematicsBatch, MuscleBatch, Summary and Cue.

Pure functions of the raw batch and the chain's result (no clock, no randomness), so that a replay of
the same raw stream gives byte-identical messages; the header's ``publish_time_ns`` and ``source`` are
provenance and filled in by the publisher (:mod:`musclemon.estimator.publishing`). Every message is
built through the protobuf API, by :mod:`musclemon.messages.batches` (one packed field per quantity,
docs/adr/0089-messages-v2-one-field-per-quantity.md).
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from google.protobuf.message import Message

from musclemon.errors import MusclemonError
from musclemon.keys import Stream
from musclemon.messages import batches, codec
from musclemon.messages import musclemon_pb2 as pb

MUSCLE_NAMES: tuple[str, ...] = ("TRClg", "TRClt", "TRCm", "BRA", "BRD", "BICl", "BICs")
"""The paper's seven muscle parts (Table 1), in the order of the chain's (n, 7) arrays."""

KINEMATICS_FIELDS = batches.KINEMATICS_QUANTITIES
MUSCLE_FIELDS = batches.MUSCLE_QUANTITIES
OPTIONAL_MUSCLE_FIELDS: tuple[str, ...] = ("fiber_length_change_m",)
"""NaN when the chain does not provide them."""

OUTPUT_STREAMS: tuple[Stream, ...] = (Stream.KINEMATICS, Stream.MUSCLES, Stream.SUMMARY, Stream.CUE)
"""What the estimator publishes per bed."""


class ChainOutputError(MusclemonError):
    """The chain returned arrays of the wrong shape (names the field and the shapes)."""


def _header(cls: type[Message], ward: str, bed: str, mode: int, batch_seq: int) -> pb.Header:
    # publish_time_ns 0 and source "" here: the publisher stamps both (provenance, not data).
    return codec.make_header(cls, ward=ward, bed=bed, source="", mode=mode, batch_seq=batch_seq, publish_time_ns=0)


@functools.lru_cache(maxsize=4096)
def _header_base(cls: type[Message], ward: str, bed: str) -> dict[str, object]:
    """A bed's header fields for messages of type ``cls`` but for ``mode`` and ``batch_seq`` (the same for
    every batch of the bed; read only: :func:`_headers` copies it)."""
    return codec.header_fields(cls, ward=ward, bed=bed, source="", publish_time_ns=0)


def _headers(
    cls: type[Message], ward: str, bed: str, modes: Sequence[int], first_batch_seq: int
) -> list[dict[str, object]]:
    """The headers of consecutive messages as :func:`_header`'s, as field dicts (the message constructor
    takes those for its header, so no Header object is built only to be copied)."""
    base = _header_base(cls, ward, bed)
    return [{**base, "mode": mode, "batch_seq": first_batch_seq + i} for i, mode in enumerate(modes)]


_OPTIONAL_AT: tuple[int, ...] = tuple(MUSCLE_FIELDS.index(q) for q in OPTIONAL_MUSCLE_FIELDS)


def kinematics_block(kinematics: Any) -> np.ndarray:
    """The (quantities, N) block of an EJAEM result's :data:`KINEMATICS_FIELDS`: built once per chain call,
    sliced by the rows of each raw batch (:func:`kinematics_batches`)."""
    try:
        block = np.array([getattr(kinematics, q) for q in KINEMATICS_FIELDS], dtype=float)
    except (ValueError, TypeError):
        block = None
    if block is None or block.ndim != 2:
        arrays = [np.asarray(getattr(kinematics, q), float) for q in KINEMATICS_FIELDS]
        n = arrays[0].shape[0] if arrays[0].ndim else 0
        for q, a in zip(KINEMATICS_FIELDS, arrays, strict=True):
            if a.shape != (n,):
                raise ChainOutputError(f"chain result {q} has shape {a.shape}, expected ({n},)")
    return block


def muscle_block(muscles: Any, names: Sequence[str] = MUSCLE_NAMES) -> np.ndarray:
    """The (quantities, N, muscles) block of a result's :data:`MUSCLE_FIELDS` (a missing optional field
    NaN): built once per chain call, sliced by the rows of each raw batch (:func:`muscle_batches`).

    Raises
    ------
    ChainOutputError
        A field does not have (N, muscles) values (names the field and its shape).
    """
    arrays: list[Any] = [getattr(muscles, q, None) for q in MUSCLE_FIELDS]
    shape = np.shape(arrays[0])
    for k in _OPTIONAL_AT:
        if arrays[k] is None:
            arrays[k] = np.full(shape, np.nan)
    try:
        block = np.array(arrays, dtype=float)
    except (ValueError, TypeError):
        block = None
    if block is None or block.ndim != 3 or block.shape[2] != len(names):
        n = shape[0] if shape else 0
        for q, a in zip(MUSCLE_FIELDS, arrays, strict=True):
            if np.shape(a) != (n, len(names)):
                raise ChainOutputError(f"chain result {q} has shape {np.shape(a)}, expected ({n}, {len(names)})")
    return block


def kinematics_batches(
    *,
    ward: str,
    bed: str,
    modes: Sequence[int],
    first_batch_seq: int,
    samples: Sequence[batches.Samples],
    kinematics: Any,
    flags: np.ndarray,
) -> list[pb.KinematicsBatch]:
    """The KinematicsBatch of each raw batch of one chain call, from the EJAEM part of its result.

    Parameters
    ----------
    ward, bed : str
        Ids for the headers.
    modes : sequence of int
        ``GenerationMode`` of each input batch, carried over (replayed in, replayed out).
    first_batch_seq : int
        This publisher's message counter on the key for the first batch (the next ones follow).
    samples : sequence of batches.Samples
        The raw samples of each batch (device session, seq, device and host times); their rows follow
        one another in the result's arrays.
    kinematics : EjaemResult
        Has the (N,) arrays of :data:`KINEMATICS_FIELDS` (SI units, names say which).
    flags : (N,) uint32 ndarray
        ``EstimateFlag`` bits (the chain's, with the service's gap flags or-ed in).
    """
    headers = _headers(pb.KinematicsBatch, ward, bed, modes, first_batch_seq)
    values = kinematics_block(kinematics)
    return batches.kinematics_batches_of_block(headers=headers, samples=samples, values=values, flags=flags)


def muscle_batches(
    *,
    ward: str,
    bed: str,
    modes: Sequence[int],
    first_batch_seq: int,
    samples: Sequence[batches.Samples],
    muscles: Any,
    flags: np.ndarray,
    names: Sequence[str] = MUSCLE_NAMES,
) -> list[pb.MuscleBatch]:
    """The MuscleBatch of each raw batch of one chain call: each quantity one packed field, muscle-major
    in ``names`` order.

    Parameters
    ----------
    ward, bed, modes, first_batch_seq, samples
        As for :func:`kinematics_batches`.
    muscles : MuscleStates
        Has the (N, 7) arrays of :data:`MUSCLE_FIELDS` and the (N,) arrays ``solver_status``
        (``SolverStatus``) and ``moment_residual_nm`` (N·m). A missing field of
        :data:`OPTIONAL_MUSCLE_FIELDS` is NaN.
    flags : (N,) uint32 ndarray
        ``EstimateFlag`` bits.
    names : sequence of str
        Muscle names, in the order of the arrays' columns (TRClg … BICs).

    Raises
    ------
    ChainOutputError
        A field of the result does not have (N, muscles) values.
    batches.BatchShapeError
        The result's arrays do not have the call's N samples.
    """
    return batches.muscle_batches_of_block(
        headers=_headers(pb.MuscleBatch, ward, bed, modes, first_batch_seq),
        samples=samples,
        muscle_names=names,
        values=muscle_block(muscles, names),
        solver_status=muscles.solver_status,
        moment_residual_nm=muscles.moment_residual_nm,
        flags=flags,
    )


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


def cue_messages(*, ward: str, bed: str, mode: int, first_batch_seq: int, cues: Iterable[pb.Cue]) -> list[pb.Cue]:
    """The chain's set-end cue events (:mod:`musclemon.model.cues`) with their headers, in order."""
    out: list[pb.Cue] = []
    for k, c in enumerate(cues):
        msg = pb.Cue()
        msg.CopyFrom(c)
        msg.header.CopyFrom(_header(pb.Cue, ward, bed, mode, first_batch_seq + k))
        out.append(msg)
    return out
