"""Turn one chain result into the bus messages of a bed: KinematicsBatch, MuscleBatch, Summary and Cue.

Pure functions of the raw batch and the chain's result (no clock, no randomness), so that a replay of
the same raw stream gives byte-identical messages; the header's ``publish_time_ns`` and ``source`` are
provenance and filled in by the publisher (:mod:`musclemon.estimator.publishing`). Every message is
built through the protobuf API, by :mod:`musclemon.messages.batches` (one packed field per quantity,
docs/adr/0089-messages-v2-one-field-per-quantity.md).
"""

from __future__ import annotations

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


def _rows(obj: Any, name: str, n: int, rows: slice) -> np.ndarray:
    a = np.asarray(getattr(obj, name))[rows]
    if a.shape[0] != n:
        raise ChainOutputError(f"chain result {name} has {a.shape[0]} samples, the batch {n}")
    return a


def kinematics_block(kinematics: Any) -> np.ndarray:
    """The (quantities, N) block of an EJAEM result's :data:`KINEMATICS_FIELDS`: built once per chain call,
    sliced by the rows of each raw batch (:func:`kinematics_batch`)."""
    arrays = [np.asarray(getattr(kinematics, q), float) for q in KINEMATICS_FIELDS]
    try:
        block = np.stack(arrays)
    except ValueError:
        block = None
    if block is None or block.ndim != 2:
        n = arrays[0].shape[0] if arrays[0].ndim else 0
        for q, a in zip(KINEMATICS_FIELDS, arrays, strict=True):
            if a.shape != (n,):
                raise ChainOutputError(f"chain result {q} has shape {a.shape}, expected ({n},)")
    return block


def muscle_block(muscles: Any, names: Sequence[str] = MUSCLE_NAMES) -> np.ndarray:
    """The (quantities, N, muscles) block of a result's :data:`MUSCLE_FIELDS` (a missing optional field
    NaN): built once per chain call, sliced by the rows of each raw batch (:func:`muscle_batch`).

    Raises
    ------
    ChainOutputError
        A field does not have (N, muscles) values (names the field and its shape).
    """
    arrays: list[np.ndarray | None] = [getattr(muscles, q, None) for q in MUSCLE_FIELDS]
    shape = np.shape(arrays[0])
    for k, q in enumerate(MUSCLE_FIELDS):
        if arrays[k] is None and q in OPTIONAL_MUSCLE_FIELDS:
            arrays[k] = np.full(shape, np.nan)
    try:
        block = np.stack(arrays).astype(float, copy=False)
    except (ValueError, TypeError):
        block = None
    if block is None or block.ndim != 3 or block.shape[2] != len(names):
        n = shape[0] if shape else 0
        for q, a in zip(MUSCLE_FIELDS, arrays, strict=True):
            if np.shape(a) != (n, len(names)):
                raise ChainOutputError(f"chain result {q} has shape {np.shape(a)}, expected ({n}, {len(names)})")
    return block


def kinematics_batch(
    *,
    ward: str,
    bed: str,
    mode: int,
    batch_seq: int,
    samples: batches.Samples,
    kinematics: Any,
    flags: np.ndarray,
    rows: slice = slice(None),
    block: np.ndarray | None = None,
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
    samples : batches.Samples
        The raw samples the estimates derive from (device session, seq, device and host times).
    kinematics : EjaemResult
        Has the arrays of :data:`KINEMATICS_FIELDS` (SI units, names say which); ``rows`` of them
        (n of them) belong to this batch.
    flags : (n,) uint32 ndarray
        ``EstimateFlag`` bits (the chain's, with the service's gap flags or-ed in).
    rows : slice
        The rows of the chain's arrays that belong to this batch (several batches may share one call).
    block : ndarray, optional
        :func:`kinematics_block` of ``kinematics``, when the caller built it once for several batches.
    """
    values = (kinematics_block(kinematics) if block is None else block)[:, rows]
    if values.shape[1] != samples.n:
        raise ChainOutputError(f"chain result has {values.shape[1]} samples for the batch's {samples.n}")
    header = _header(pb.KinematicsBatch, ward, bed, mode, batch_seq)
    return batches.kinematics_batch_of_block(header=header, samples=samples, values=values, flags=flags)


def muscle_batch(
    *,
    ward: str,
    bed: str,
    mode: int,
    batch_seq: int,
    samples: batches.Samples,
    muscles: Any,
    flags: np.ndarray,
    names: Sequence[str] = MUSCLE_NAMES,
    rows: slice = slice(None),
    block: np.ndarray | None = None,
) -> pb.MuscleBatch:
    """The MuscleBatch of n samples: each quantity one packed field, muscle-major in ``names`` order.

    Parameters
    ----------
    ward, bed : str
        Ids for the header.
    mode : int
        ``GenerationMode`` of the input, carried over (replayed in, replayed out).
    batch_seq : int
        This publisher's message counter on the key.
    samples : batches.Samples
        The raw samples the estimates derive from (device session, seq, device and host times).
    muscles : MuscleStates
        Has the (n, 7) arrays of :data:`MUSCLE_FIELDS` and the (n,) arrays ``solver_status``
        (``SolverStatus``) and ``moment_residual_nm`` (N·m); ``rows`` of them belong to this batch.
        A missing field of :data:`OPTIONAL_MUSCLE_FIELDS` is NaN.
    flags : (n,) uint32 ndarray
        ``EstimateFlag`` bits.
    names : sequence of str
        Muscle names, in the order of the arrays' columns (TRClg … BICs).
    rows : slice
        As for :func:`kinematics_batch`.
    block : ndarray, optional
        :func:`muscle_block` of ``muscles``, when the caller built it once for several batches.

    Raises
    ------
    ChainOutputError
        A field of the result does not have (n, muscles) values.
    """
    n = samples.n
    values = (muscle_block(muscles, names) if block is None else block)[:, rows]
    if values.shape[1] != n:
        raise ChainOutputError(f"chain result has {values.shape[1]} samples for the batch's {n}")
    return batches.muscle_batch_of_block(
        header=_header(pb.MuscleBatch, ward, bed, mode, batch_seq),
        samples=samples,
        muscle_names=names,
        values=values,
        solver_status=_rows(muscles, "solver_status", n, rows),
        moment_residual_nm=_rows(muscles, "moment_residual_nm", n, rows),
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
