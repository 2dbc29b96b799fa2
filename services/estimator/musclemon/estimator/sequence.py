"""Sequence tracking of the beds' raw streams: which samples are new, and where a stream has gaps.

The estimator differentiates θ over device time (eq. 4). Across a gap (skipped sequence numbers, a device
reset, a clock step, a drop in the estimator's own queue) the derivative would be wrong, so the chain is
told to restart its derivatives at the first sample after it (``gap_before``) and the sample carries
``ESTIMATE_FLAG_GAP_BEFORE`` (docs/adr/0071-estimator-gaps-restarts-history.md).

Each bed has its :class:`SequenceTracker`; a round classifies every batch of every bed in one compiled
pass (:func:`split_batches`), a bed's batches in their order, and :meth:`SequenceTracker.split` is that
pass over one batch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from musclemon.messages import musclemon_pb2 as pb

GAP_RAW_FLAGS = pb.RAW_FLAG_GAP_BEFORE | pb.RAW_FLAG_DEVICE_RESET | pb.RAW_FLAG_CLOCK_STEP
"""Raw flags after which the chain must not differentiate across the previous sample."""

_GAP_RAW_FLAGS = np.uint32(GAP_RAW_FLAGS)


@dataclass(frozen=True)
class Segment:
    """What to do with one raw batch.

    Attributes
    ----------
    keep : (n,) bool ndarray
        Samples that are new (sequence number above every one seen in this device session).
    gap_before : (n,) bool ndarray
        For kept samples: a gap lies between this sample and the previous kept one.
    n_gaps : int
        Number of gaps (True entries of ``gap_before`` among kept samples).
    n_duplicates : int
        Samples dropped because their sequence number was already seen (recovery or history overlap).
    session_changed : bool
        The batch's ``device_session`` differs from the previous batch's.
    """

    keep: np.ndarray
    gap_before: np.ndarray
    n_gaps: int
    n_duplicates: int
    session_changed: bool


class SequenceTracker:
    """The last sample seen of one bed, per device session.

    Within a device session sequence numbers increase by one per sample. A sample whose number is not
    above the highest seen is a duplicate (dropped, counted); one above it by more than one follows a gap.
    A change of ``device_session`` starts a new segment with a gap before its first sample.
    """

    __slots__ = ("_pending_gap", "last_seq", "session")

    def __init__(self) -> None:
        self.session: int | None = None
        self.last_seq: int | None = None
        self._pending_gap = False

    def reset(self) -> None:
        """Forget the stream (the acquisition restarted): the next sample starts fresh, without a gap."""
        self.session = None
        self.last_seq = None
        self._pending_gap = False

    def mark_gap(self) -> None:
        """Force a gap before the next kept sample (a batch of this bed was dropped or refused)."""
        self._pending_gap = True

    def split(self, device_session: int, seq: np.ndarray, raw_flags: np.ndarray) -> Segment:
        """Classify the samples of one batch and advance the tracker (:func:`split_batches` of one batch).

        Parameters
        ----------
        device_session : int
            ``RawBatch.device_session``.
        seq : (n,) uint64 ndarray
            Device sequence numbers.
        raw_flags : (n,) uint32 ndarray
            ``RawFlag`` bits per sample.
        """
        n = int(np.shape(seq)[0])
        split = split_batches([self], [0], [int(device_session)], seq, raw_flags, np.array([0, n], np.intp))
        return Segment(
            keep=split.keep,
            gap_before=split.gap_before,
            n_gaps=int(split.counts[0, 1]),
            n_duplicates=n - int(split.counts[0, 0]),
            session_changed=bool(split.counts[0, 2]),
        )


def warm_up() -> None:
    """Classify one batch, so that the compiled pass is compiled or loaded from numba's cache now, before
    the service says it is ready, not on a ward's first batch (as ``musclemon.model.chain.warm_up``)."""
    SequenceTracker().split(0, np.arange(2, dtype=np.uint64), np.zeros(2, np.uint32))


@dataclass(frozen=True)
class Split:
    """The classification of a round's batches (:func:`split_batches`).

    Attributes
    ----------
    keep, gap_before : (N,) bool ndarrays
        As :class:`Segment`'s, over every batch's rows in turn.
    counts : (batches, 4) int64 ndarray
        Per batch: samples kept, gaps, 1 where its device session differs from its bed's previous one, and
        the raw flags every kept sample has (their bitwise and; all ones when none is kept).
    """

    keep: np.ndarray
    gap_before: np.ndarray
    counts: np.ndarray


def split_batches(
    trackers: Sequence[SequenceTracker],
    tracker_of_batch: Sequence[int],
    device_session: Sequence[int],
    seq: np.ndarray,
    raw_flags: np.ndarray,
    bounds: np.ndarray,
) -> Split:
    """Classify the samples of several beds' batches in one pass and advance their trackers.

    Batch ``b`` is rows ``bounds[b]:bounds[b + 1]`` of ``seq`` and ``raw_flags``, from device session
    ``device_session[b]``, of the bed whose tracker is ``trackers[tracker_of_batch[b]]``. A bed's batches
    are classified in their order, each after the previous one as :meth:`SequenceTracker.split` would
    take them; beds do not affect one another.

    Parameters
    ----------
    trackers : the beds' trackers (each once).
    tracker_of_batch : (batches,) index into ``trackers`` per batch.
    device_session : (batches,) ``RawBatch.device_session`` per batch.
    seq : (N,) uint64 device sequence numbers of every batch in turn.
    raw_flags : (N,) uint32 ``RawFlag`` bits.
    bounds : (batches + 1,) row offsets of the batches.
    """
    nt = len(trackers)
    session = np.zeros(nt, np.uint64)
    state = np.zeros((nt, 3), np.int64)  # has a session, last seq (-1: none), a gap pending
    for k, t in enumerate(trackers):
        if t.session is not None:
            session[k] = t.session
            state[k, 0] = 1
        state[k, 1] = -1 if t.last_seq is None else t.last_seq
        state[k, 2] = t._pending_gap
    n = int(bounds[-1])
    keep = np.empty(n, np.bool_)
    gap = np.empty(n, np.bool_)
    counts = np.empty((len(tracker_of_batch), 4), np.int64)
    _classify(
        np.ascontiguousarray(seq, np.uint64),
        np.ascontiguousarray(raw_flags, np.uint32),
        np.ascontiguousarray(bounds, np.intp),
        np.asarray(tracker_of_batch, np.intp),
        np.asarray(device_session, np.uint64),
        session,
        state,
        keep,
        gap,
        counts,
    )
    for k, t in enumerate(trackers):
        if state[k, 0]:
            t.session = int(session[k])
        if state[k, 1] >= 0:
            t.last_seq = int(state[k, 1])
        t._pending_gap = bool(state[k, 2])
    return Split(keep, gap, counts)


@numba.njit(cache=True)
def _classify(
    seq, raw_flags, bounds, tracker_of, batch_session, session, state, keep, gap, counts
):  # pragma: no cover - compiled
    """The tracker's rule, batch by batch: a sample is kept when its number is above the highest seen in
    its device session; a kept sample follows a gap when numbers were skipped before it, when it has a
    gap raw flag, or when it is the first kept after a session change or a marked gap."""
    for b in range(bounds.shape[0] - 1):
        k = tracker_of[b]
        changed = state[k, 0] != 0 and batch_session[b] != session[k]
        best = -1 if changed else state[k, 1]
        pending = state[k, 2] != 0 or changed
        kept = 0
        gaps = 0
        common = np.int64(0xFFFFFFFF)
        for i in range(bounds[b], bounds[b + 1]):
            q = np.int64(seq[i])
            if q > best:
                g = (best >= 0 and q > best + 1) or (raw_flags[i] & _GAP_RAW_FLAGS) != 0 or pending
                pending = False
                best = q
                kept += 1
                keep[i] = True
                gap[i] = g
                gaps += g
                common &= np.int64(raw_flags[i])
            else:
                keep[i] = False
                gap[i] = False
        session[k] = batch_session[b]
        state[k, 0] = 1
        state[k, 1] = best
        state[k, 2] = pending
        counts[b, 0] = kept
        counts[b, 1] = gaps
        counts[b, 2] = changed
        counts[b, 3] = common
