"""Sequence tracking of one bed's raw stream: which samples are new, and where the stream has gaps.

The estimator differentiates θ over device time (eq. 4). Across a gap (skipped sequence numbers, a device
reset, a clock step, a drop in the estimator's own queue) the derivative would be wrong, so the chain is
told to restart its derivatives at the first sample after it (``gap_before``) and the sample carries
``ESTIMATE_FLAG_GAP_BEFORE`` (docs/adr/0071-estimator-gaps-restarts-history.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from musclemon.messages import musclemon_pb2 as pb

GAP_RAW_FLAGS = pb.RAW_FLAG_GAP_BEFORE | pb.RAW_FLAG_DEVICE_RESET | pb.RAW_FLAG_CLOCK_STEP
"""Raw flags after which the chain must not differentiate across the previous sample."""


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
        """Classify the samples of one batch and advance the tracker.

        Parameters
        ----------
        device_session : int
            ``RawBatch.device_session``.
        seq : (n,) uint64 ndarray
            Device sequence numbers.
        raw_flags : (n,) uint32 ndarray
            ``RawFlag`` bits per sample.
        """
        n = int(seq.shape[0])
        if n and self.session == int(device_session) and not self._pending_gap and self.last_seq is not None:
            # the usual batch: the next n numbers of the same session, no flags (the general path below
            # gives the same Segment, with ten numpy calls more)
            first = int(seq[0])
            if (
                first == self.last_seq + 1
                and int(seq[-1]) == first + n - 1
                and (n < 3 or bool(np.logical_and.reduce(seq[1:] - seq[:-1] == 1)))  # slicing: no np.diff wrapper
                and not bool(np.logical_or.reduce(raw_flags & GAP_RAW_FLAGS))
            ):
                self.last_seq = first + n - 1
                return Segment(np.ones(n, bool), np.zeros(n, bool), 0, 0, False)
        seq_i = seq.astype(np.int64, copy=False)
        session_changed = self.session is not None and int(device_session) != self.session
        prev = -1 if (self.last_seq is None or session_changed) else self.last_seq
        # highest sequence number seen before each sample (-1: nothing yet in this segment)
        before = np.maximum.accumulate(np.concatenate(([prev], seq_i[:-1]))) if n else seq_i
        keep = seq_i > before
        gap = keep & (before >= 0) & (seq_i > before + 1)
        gap |= keep & ((raw_flags.astype(np.uint32, copy=False) & GAP_RAW_FLAGS) != 0)
        if keep.any():
            first_kept = int(np.argmax(keep))
            if session_changed or self._pending_gap:
                gap[first_kept] = True
            self._pending_gap = False
            self.last_seq = int(seq_i[keep].max())
        self.session = int(device_session)
        return Segment(
            keep=keep,
            gap_before=gap,
            n_gaps=int(np.count_nonzero(gap)),
            n_duplicates=int(n - np.count_nonzero(keep)),
            session_changed=bool(session_changed),
        )
