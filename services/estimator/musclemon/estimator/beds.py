"""One bed as the estimator sees it: a small state machine around that bed's model chain.

::

    WAITING_SETUP ──valid setup──► SERVING ──invalid setup──► SETUP_INVALID
          ▲  │                      │   ▲                         │
          │  └──────invalid setup───┼───┼─────────────────────────┘ (a later valid setup serves again)
          │                         ▼   │
          └───────────────────── OFFLINE (acquisition's liveliness token gone; data still served)

A bed never gets a guessed setup: until a valid one arrives its raw batches wait in a bounded buffer
(the oldest dropped and counted beyond ``max_pending_batches``) and its status says why it is not
served. A chain that raises is replaced by a fresh one and the failure is counted and reported on the
bed's status; nothing of it reaches another bed (docs/adr/0070-estimator-bed-lifecycle.md).

Everything here is a pure function of the messages handed in (no clock, no zenoh), which is what makes
the estimator's outputs reproducible.
"""

from __future__ import annotations

import hashlib
import itertools
import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

import numpy as np
from google.protobuf.message import Message

from musclemon.bedsetup import BedSetup, parse_setup
from musclemon.bus.service import Counters
from musclemon.errors import MusclemonError, SetupError
from musclemon.estimator import outputs
from musclemon.estimator.sequence import SequenceTracker, Split, split_batches
from musclemon.keys import Stream
from musclemon.messages import batches, codec
from musclemon.messages import musclemon_pb2 as pb

log = logging.getLogger(__name__)

GAP_FLAG = int(pb.ESTIMATE_FLAG_GAP_BEFORE)
_OFFLINE_SUFFIX = "; acquisition offline (liveliness token gone)"


class Chain(Protocol):
    """What the estimator needs of a bed's model chain (``musclemon.model.chain.BedChain``)."""

    def process(
        self, seq: np.ndarray, t_device_ns: np.ndarray, force_n: np.ndarray, gap_before: np.ndarray | None = None
    ) -> Any: ...


ChainFactory = Callable[[BedSetup, float | None], Chain]
"""``(setup, nominal_rate_hz) -> Chain``; the rate is None before the bed's first raw batch."""


class BedPhase(StrEnum):
    WAITING_SETUP = "waiting_setup"
    SERVING = "serving"
    SETUP_INVALID = "setup_invalid"
    OFFLINE = "offline"


@dataclass(frozen=True)
class Output:
    """One message to publish on one of the bed's output streams.

    ``message`` has its header filled but for ``publish_time_ns`` and ``source``: the publisher stamps
    those (provenance, so not part of what a replay reproduces). ``input_publish_time_ns`` is the raw
    batch's publish time, for the latency figure.
    """

    stream: Stream
    message: Message
    input_publish_time_ns: int = 0

    def payload(self, *, source: str, publish_time_ns: int) -> bytes:
        """The message's bytes with its header stamped (what goes on the bus)."""
        h = self.message.header  # type: ignore[attr-defined]
        h.source = source
        h.publish_time_ns = publish_time_ns
        return codec.encode(self.message)


@dataclass(frozen=True)
class _Kept:
    """The new samples of one raw batch (duplicates removed), with their gap flags."""

    seq: np.ndarray
    t_device_ns: np.ndarray
    t_host_ns: np.ndarray
    force_n: np.ndarray
    gap_before: np.ndarray
    gaps: int  # samples of gap_before set
    uncalibrated: bool


@dataclass(frozen=True)
class _Staged:
    """The kept samples of consecutive raw batches of one bed, concatenated for one chain call."""

    group: list[tuple[pb.RawBatch, _Kept]]
    seq: np.ndarray
    t_device_ns: np.ndarray
    force_n: np.ndarray
    gap_before: np.ndarray

    @classmethod
    def of(cls, group: list[tuple[pb.RawBatch, _Kept]]) -> _Staged:
        parts = [k for _, k in group]
        if len(parts) == 1:
            k = parts[0]
            return cls(group, k.seq, k.t_device_ns, k.force_n, k.gap_before)
        if not parts:
            empty = np.zeros(0)
            return cls(group, empty.astype(np.uint64), empty.astype(np.int64), empty, empty.astype(bool))
        return cls(
            group,
            np.concatenate([k.seq for k in parts]),
            np.concatenate([k.t_device_ns for k in parts]),
            np.concatenate([k.force_n for k in parts]),
            np.concatenate([k.gap_before for k in parts]),
        )

    @property
    def batch(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(seq, t_device_ns, force_n, gap_before), as ``Chain.process`` takes them."""
        return self.seq, self.t_device_ns, self.force_n, self.gap_before


class RawBatchError(MusclemonError):
    """A raw batch the estimator cannot take (names the batch, the bed and the field)."""


@dataclass(frozen=True)
class _RoundRows:
    """The samples of every raw batch a round's pass takes, all beds' in turn, and their classification
    (:func:`musclemon.estimator.sequence.split_batches`): batch ``b`` is rows ``bounds[b]:bounds[b + 1]``."""

    bounds: np.ndarray
    seq: np.ndarray
    t_device_ns: np.ndarray
    t_host_ns: np.ndarray
    force_n: np.ndarray
    split: Split

    @classmethod
    def of(cls, trackers: list[SequenceTracker], taken: list[list[pb.RawBatch]]) -> _RoundRows:
        """Each field of every batch read in one call (not one per batch and field), then one
        classification pass over them, each bed's batches after its tracker's state."""
        msgs = [m for t in taken for m in t]
        counts = [len(m.seq) for m in msgs]
        n = sum(counts)

        def joined(name: str, dtype: type) -> np.ndarray:
            return np.fromiter(itertools.chain.from_iterable(getattr(m, name) for m in msgs), dtype=dtype, count=n)

        bounds = np.array([0, *itertools.accumulate(counts)], np.intp)
        seq = joined("seq", np.uint64)
        split = split_batches(
            trackers,
            [k for k, t in enumerate(taken) for _ in t],
            [m.device_session for m in msgs],
            seq,
            joined("flags", np.uint32),
            bounds,
        )
        return cls(
            bounds, seq, joined("t_device_ns", np.int64), joined("t_host_ns", np.int64), joined("force_n", float), split
        )


def _rows_of(a: np.ndarray, rows: slice, keep: np.ndarray | None) -> np.ndarray:
    """Rows ``rows`` of a round's array, only those of ``keep`` if given (a view when not)."""
    return a[rows] if keep is None else a[rows][keep]


@dataclass(frozen=True)
class EstimateRows:
    """One chain call's estimates as columns, one row per kept sample, for a reader that wants arrays
    rather than one KinematicsBatch and MuscleBatch per raw batch (the re-estimation of a recording,
    docs/adr/0097-recomputed-estimates-as-columns.md). The values are the ones the messages would carry.

    ``batch_rows`` (batches + 1,) are the row offsets of the call's raw batches; ``raw`` the batches.
    """

    raw: list[pb.RawBatch]
    batch_rows: np.ndarray
    device_session: np.ndarray
    seq: np.ndarray
    t_device_ns: np.ndarray
    t_host_ns: np.ndarray
    kinematics: Any  # the chain's EjaemResult
    kin_flags: np.ndarray
    muscles: Any  # the chain's MuscleStates
    mus_flags: np.ndarray
    names: tuple[str, ...]


RowsSink = Callable[[EstimateRows], None]


@dataclass
class BedStatus:
    level: int
    text: str
    counters: dict[str, int] = field(default_factory=dict)


class BedState:
    """State of one bed: setup, chain, sequence tracking, pending batches and status.

    Parameters
    ----------
    ward, bed : str
        Ids of the bed.
    chain_factory : callable
        ``BedSetup -> Chain``; the service passes ``musclemon.model.chain.BedChain``.
    counters : Counters
        The service's counters; this bed adds to them (samples_in, gaps, solver_failures, ...).
    max_pending_batches : int
        Raw batches kept while the bed has no usable setup; older ones are dropped and counted
        (``unserved_batches``).
    rows_sink : callable, optional
        Takes each chain call's :class:`EstimateRows` in place of the per-batch KinematicsBatch and
        MuscleBatch outputs (summaries and cues are still returned as outputs).
    """

    def __init__(
        self,
        ward: str,
        bed: str,
        chain_factory: ChainFactory,
        counters: Counters,
        *,
        max_pending_batches: int = 50,
        rows_sink: RowsSink | None = None,
    ) -> None:
        self.ward = ward
        self._rows_sink = rows_sink
        self._carried: list[Output] = []  # summaries of a set closed while staging, published with the round
        self.bed = bed
        self._factory = chain_factory
        self._counters = counters
        self._pending: deque[pb.RawBatch] = deque()
        self._max_pending = max(0, int(max_pending_batches))
        self._tracker = SequenceTracker()
        self._out_seq = {s: 0 for s in outputs.OUTPUT_STREAMS}
        self.phase = BedPhase.WAITING_SETUP
        self.setup: BedSetup | None = None
        self.setup_revision: int | None = None
        self._setup_sha: str | None = None
        self._revision_floor = 0
        self.chain: Chain | None = None
        self._chain_rate: float | None = None
        self._chain_used = False
        self._last_mode = int(pb.GENERATION_MODE_UNSPECIFIED)
        self.alive: bool | None = None
        self._offline_seen = False
        self.counts: dict[str, int] = {
            "samples_in": 0,
            "samples_out": 0,
            "gaps": 0,
            "duplicate_samples": 0,
            "chain_errors": 0,
            "solver_failures": 0,
            "unserved_batches": 0,
            "setups_rejected": 0,
            "summaries": 0,
        }
        self._chain_error_text = ""
        self._uncalibrated = False
        self.status = BedStatus(pb.LEVEL_WARNING, "not estimated: no setup yet, waiting for the acquisition's answer")
        self.status_changed = True

    # ---- status ----------------------------------------------------------------------------------

    def _set_status(self, level: int, text: str) -> None:
        if level != self.status.level or text != self.status.text:
            self.status = BedStatus(level, text)
            self.status_changed = True

    def _count(self, name: str, n: int = 1) -> None:
        if n:
            self.counts[name] = self.counts.get(name, 0) + n
            self._counters.add(name, n)

    def _serving_status(self) -> None:
        rev = self.setup_revision
        sha = (self._setup_sha or "")[:12]
        text = f"serving: setup revision {rev} (sha256 {sha}…)"
        level = pb.LEVEL_INFO
        if self._uncalibrated:
            level = pb.LEVEL_WARNING
            text = (
                "force is NaN: the bed's load cell is not calibrated (run `musclemon calibrate loadcell`);"
                f" samples are published flagged, without estimates; setup revision {rev}"
            )
        if self.alive is False:
            text += _OFFLINE_SUFFIX
        if self.counts["chain_errors"]:
            text += f"; {self.counts['chain_errors']} estimation failures so far (last: {self._chain_error_text})"
        self._set_status(level, text)

    # ---- events ----------------------------------------------------------------------------------

    def on_alive(self, alive: bool) -> list[Output]:
        """The acquisition's liveliness token appeared (True) or went away (False).

        Going away closes the bed's open set: its summary is returned for publication.
        """
        out = self.flush() if (not alive and self.alive is not False) else []
        if alive and self._offline_seen:
            # The acquisition came back: its sequence numbers and device session may start again at 0.
            self._tracker.reset()
            self._tracker.mark_gap()
            self._revision_floor = 0
            self._offline_seen = False
        if not alive:
            self._offline_seen = True
        self.alive = alive
        if self.phase in (BedPhase.SERVING, BedPhase.OFFLINE):
            self.phase = BedPhase.SERVING if alive else BedPhase.OFFLINE
            self._serving_status()
        else:
            base = self.status.text.removesuffix(_OFFLINE_SUFFIX)
            self._set_status(self.status.level, base if alive else base + _OFFLINE_SUFFIX)
        return out

    def on_setup_unavailable(self, reason: str) -> None:
        """A setup query ended without a usable answer (``reason`` says why, for the status)."""
        if self.phase == BedPhase.WAITING_SETUP:
            self._set_status(pb.LEVEL_WARNING, f"not estimated: no setup ({reason})")

    def on_setup(self, msg: pb.Setup, *, via: str) -> list[Output]:
        """Take a Setup message (query reply or update); returns outputs of any pending batches."""
        text = msg.toml
        sha = hashlib.sha256(text.encode("utf-8")).hexdigest()
        rev = int(msg.revision)
        if msg.sha256 and msg.sha256 != sha:
            # not recorded as seen: the same TOML with a correct digest must still be taken
            self._reject(rev, None, f"its sha256 {msg.sha256[:12]}… does not match its TOML ({sha[:12]}…)", via)
            return []
        if sha == self._setup_sha:
            return []  # the same setup again (a query reply and an update crossing)
        if rev < self._revision_floor:
            self._counters.add("stale_setups")
            return []
        try:
            setup = parse_setup(text, source=f"setup revision {rev} of bed {self.bed}")
        except SetupError as exc:
            self._reject(rev, sha, str(exc), via)
            return []
        rate = self._chain_rate
        if rate is None and self._pending:
            rate = float(self._pending[-1].nominal_rate_hz) or None
        try:
            chain = self._factory(setup, rate)
        except Exception as exc:  # any failure to build the model is this bed's problem only
            self._reject(rev, sha, f"the model cannot be built for it: {type(exc).__name__}: {exc}", via)
            return []
        closed = self._replace_chain(chain)  # estimates restart with the new setup; the open set ends here
        self._chain_rate = rate
        self.setup = setup
        self.setup_revision = rev
        self._setup_sha = sha
        self._revision_floor = rev
        self.phase = BedPhase.OFFLINE if self.alive is False else BedPhase.SERVING
        self._serving_status()
        pending = list(self._pending)
        self._pending.clear()
        if not pending:
            return closed
        got = estimate_round([(self, pending)])[0]  # counted as they arrived
        if isinstance(got, Exception):
            raise got
        return closed + got

    def _replace_chain(self, chain: Chain) -> list[Output]:
        """Serve with ``chain`` from now on. A used chain's open set is closed first (its summaries and cues
        are returned for publication) and the new chain numbers its sets after the old one's, so a setup
        pushed mid-set neither loses that set nor restarts a session's set numbers
        (docs/adr/0098-a-setup-change-closes-the-open-set.md)."""
        old, used = self.chain, self._chain_used
        closed = self.flush() if old is not None and used else []
        if old is not None and hasattr(chain, "follow") and type(old) is type(chain):
            chain.follow(old)  # type: ignore[attr-defined]
        if old is not None and used:
            self._tracker.mark_gap()
        self.chain = chain
        self._chain_used = False
        return closed

    def _reject(self, rev: int, sha: str | None, why: str, via: str) -> None:
        self._count("setups_rejected")
        self.phase = BedPhase.SETUP_INVALID
        self.chain = None
        self.setup = None
        self.setup_revision = rev
        self._setup_sha = sha
        self._revision_floor = rev
        self._tracker.mark_gap()
        self._set_status(pb.LEVEL_ERROR, f"not estimated: setup revision {rev} ({via}) is not usable: {why}")

    def on_raw(self, msg: pb.RawBatch) -> list[Output]:
        """Take one raw batch: a round of one (:func:`estimate_round`); the messages to publish."""
        return self.on_raw_batches([msg])

    def on_raw_batches(self, msgs: list[pb.RawBatch]) -> list[Output]:
        """Take consecutive raw batches of this bed as a round of one (:func:`estimate_round`).

        The chain is batch-invariant, and one output message is still built per input batch, so what
        is published does not depend on how many batches a busy worker hands in at once.
        """
        self.received(msgs)
        got = estimate_round([(self, msgs)])[0]
        if isinstance(got, Exception):
            raise got
        return got

    def received(self, msgs: list[pb.RawBatch]) -> None:
        """Count raw batches as they arrive (``samples_in``), before their round (:func:`estimate_round`)."""
        for m in msgs:
            self._count("samples_in", len(m.seq))

    def mark_gap(self) -> None:
        """A batch of this bed was lost before it reached us (queue overflow): flag the next sample."""
        self._tracker.mark_gap()

    def flush(self) -> list[Output]:
        """The bed went offline: close its open set (the chain's ``flush``) and return those summaries."""
        if self.chain is None or not hasattr(self.chain, "flush"):
            return []
        try:
            summaries = self.chain.flush()
            return self._summaries(summaries, mode=self._last_mode, t_pub=0)
        except Exception as exc:
            self._chain_failed(-1, exc)
            return []

    # ---- estimation: a bed's part of a round (estimate_round) ---------------------------------------

    def _ensure_chain_rate(self, rate_hz: float) -> bool:
        """Rebuild the chain for the batch's nominal rate if it differs; False if that fails."""
        if self._chain_rate == rate_hz:
            return True
        assert self.setup is not None
        try:
            chain = self._factory(self.setup, rate_hz)
        except Exception as exc:
            self._reject(self.setup_revision or 0, self._setup_sha, f"no model at {rate_hz:g} Hz: {exc}", "rate")
            return False
        self._carried += self._replace_chain(chain)  # published with this round's outputs
        self._chain_rate = rate_hz
        return True

    def select(self, msgs: list[pb.RawBatch]) -> tuple[list[pb.RawBatch], list[pb.RawBatch]]:
        """This bed's part of a round's staging (:func:`stage_round`): the raw batches its chain call takes,
        and those left for the next pass of the round: from a change of nominal rate on, which needs the
        chain rebuilt after this call. None are taken while the bed has no chain (they wait, bounded);
        an empty batch is counted and skipped.

        Raises
        ------
        RawBatchError
            A batch's per-sample fields do not all have one element per sample (names the field).
        """
        if self.chain is None:
            self._pending.extend(msgs)
            while len(self._pending) > self._max_pending:
                self._pending.popleft()
                self._count("unserved_batches")
                self._tracker.mark_gap()
            return [], []
        taken: list[pb.RawBatch] = []
        for i, m in enumerate(msgs):
            n = len(m.seq)
            if n == 0:
                self._counters.add("empty_batches")
                continue
            rate = float(m.nominal_rate_hz)
            if rate > 0 and rate != self._chain_rate:
                if taken:
                    return taken, msgs[i:]
                if not self._ensure_chain_rate(rate):
                    return [], []
            if (uneven := codec.uneven_sample_array(m)) is not None:  # decoded messages are even
                name, got, _ = uneven
                raise RawBatchError(
                    f"raw batch {m.header.batch_seq} of bed {self.bed}: {name} has {got} elements, seq has {n}"
                )
            taken.append(m)
        return taken, []

    def staged(self, taken: list[pb.RawBatch], rows: _RoundRows, first: int) -> _Staged | None:
        """This bed's chain call from its batches' rows of the round (``taken`` are batches ``first``,
        ``first + 1``, … of ``rows``): their new samples, duplicates and gaps counted; None when every
        sample is a duplicate."""
        group: list[tuple[pb.RawBatch, _Kept]] = []
        for j, m in enumerate(taken):
            b = first + j
            lo, hi = int(rows.bounds[b]), int(rows.bounds[b + 1])
            kept, gaps, _, common = rows.split.counts[b].tolist()
            n_dup = hi - lo - kept
            self._count("duplicate_samples", n_dup)
            if kept == 0:
                continue
            self._count("gaps", gaps)
            sl = slice(lo, hi)
            keep = rows.split.keep[sl] if n_dup else None
            group.append(
                (
                    m,
                    _Kept(
                        seq=_rows_of(rows.seq, sl, keep),
                        t_device_ns=_rows_of(rows.t_device_ns, sl, keep),
                        t_host_ns=_rows_of(rows.t_host_ns, sl, keep),
                        force_n=_rows_of(rows.force_n, sl, keep),
                        gap_before=_rows_of(rows.split.gap_before, sl, keep),
                        gaps=gaps,
                        uncalibrated=bool(common & pb.RAW_FLAG_UNCALIBRATED),
                    ),
                )
            )
        return _Staged.of(group) if group else None

    def finish(self, staged: _Staged, result: Any) -> list[Output]:
        """The messages of a staged call from the chain's result, or the failure handling of its exception
        (after the summaries of a set closed by a rebuild of the chain while staging)."""
        carried, self._carried = self._carried, []
        return carried + self._finish(staged, result)

    def _finish(self, staged: _Staged, result: Any) -> list[Output]:
        if isinstance(result, Exception):
            self._chain_failed(int(staged.seq[0]), result)
            return []
        self._chain_used = True
        try:
            built = self._messages(staged.group, result)
        except Exception as exc:  # isolation: this bed's failure is counted, reported and contained
            self._chain_failed(int(staged.seq[0]), exc)
            return []
        self._uncalibrated = staged.group[-1][1].uncalibrated
        self._count("samples_out", int(staged.seq.shape[0]))
        if self.phase in (BedPhase.SERVING, BedPhase.OFFLINE):
            self._serving_status()
        return built

    def _names(self, result: Any) -> tuple[str, ...]:
        """The muscle names of the chain's (n, 7) arrays, in column order."""
        return tuple(
            getattr(self.chain, "names", None) or getattr(result.muscles, "names", None) or outputs.MUSCLE_NAMES
        )

    def _messages(self, group: list[tuple[pb.RawBatch, _Kept]], result: Any) -> list[Output]:
        """One KinematicsBatch and one MuscleBatch per raw batch of the call, then its summaries."""
        kin, mus = result.kinematics, result.muscles
        kin_flags = np.asarray(kin.flags, dtype=np.uint32)
        mus_flags = np.asarray(mus.flags, dtype=np.uint32)
        if any(k.gaps for _, k in group):  # most calls have none
            gap = group[0][1].gap_before if len(group) == 1 else np.concatenate([k.gap_before for _, k in group])
            gap_bits = np.where(gap, GAP_FLAG, 0).astype(np.uint32)
            kin_flags = kin_flags | gap_bits
            mus_flags = mus_flags | gap_bits
        names = self._names(result)
        out: list[Output] = []
        if self._rows_sink is not None:
            self._rows_sink(self._rows(group, result, kin_flags, mus_flags, names))
        else:
            # the whole call at once: its blocks, shape checks and conversions are shared by its batches
            raw = [msg for msg, _ in group]
            where = {
                "ward": self.ward,
                "bed": self.bed,
                "modes": [int(msg.header.mode) for msg in raw],
                "samples": [
                    batches.Samples(int(msg.device_session), kept.seq, kept.t_device_ns, kept.t_host_ns)
                    for msg, kept in group
                ],
            }
            k_msgs = outputs.kinematics_batches(
                first_batch_seq=self._out_seq[Stream.KINEMATICS], kinematics=kin, flags=kin_flags, **where
            )
            m_msgs = outputs.muscle_batches(
                first_batch_seq=self._out_seq[Stream.MUSCLES], muscles=mus, flags=mus_flags, names=names, **where
            )
            for msg, k, m in zip(raw, k_msgs, m_msgs, strict=True):
                t_pub = int(msg.header.publish_time_ns)
                out.append(Output(Stream.KINEMATICS, k, t_pub))
                out.append(Output(Stream.MUSCLES, m, t_pub))
        last = group[-1][0]
        self._last_mode = int(last.header.mode)
        summaries = self._summaries(
            getattr(result, "summaries", ()) or (), mode=self._last_mode, t_pub=int(last.header.publish_time_ns)
        )
        failed = int(np.count_nonzero(np.asarray(mus.solver_status) == pb.SOLVER_STATUS_FAILED))
        # Only now, when every message is built, advance the counters (a failure above publishes nothing).
        self._out_seq[Stream.KINEMATICS] += len(group)
        self._out_seq[Stream.MUSCLES] += len(group)
        self._count("solver_failures", failed)
        return out + summaries

    @staticmethod
    def _rows(
        group: list[tuple[pb.RawBatch, _Kept]],
        result: Any,
        kin_flags: np.ndarray,
        mus_flags: np.ndarray,
        names: tuple[str, ...],
    ) -> EstimateRows:
        counts = np.array([k.seq.shape[0] for _, k in group], np.int64)
        n = int(counts.sum())
        if np.shape(result.kinematics.theta_rad)[0] != n or np.shape(result.muscles.force_n)[0] != n:
            raise outputs.ChainOutputError(f"chain result has not the call's {n} samples")
        sessions = np.array([int(m.device_session) for m, _ in group], np.uint64)
        return EstimateRows(
            raw=[m for m, _ in group],
            batch_rows=np.concatenate([[0], np.cumsum(counts)]),
            device_session=np.repeat(sessions, counts),
            seq=np.concatenate([k.seq for _, k in group]),
            t_device_ns=np.concatenate([k.t_device_ns for _, k in group]),
            t_host_ns=np.concatenate([k.t_host_ns for _, k in group]),
            kinematics=result.kinematics,
            kin_flags=kin_flags,
            muscles=result.muscles,
            mus_flags=mus_flags,
            names=names,
        )

    def _summaries(self, summaries: Any, *, mode: int, t_pub: int) -> list[Output]:
        """The chain's summaries on the summary key and its set-end cues on the cue key."""
        if not summaries:
            return []
        items = list(summaries)
        cues = [c for c in items if isinstance(c, pb.Cue)]
        msgs = outputs.summary_messages(
            ward=self.ward,
            bed=self.bed,
            mode=mode,
            first_batch_seq=self._out_seq[Stream.SUMMARY],
            summaries=[s for s in items if not isinstance(s, pb.Cue)] if cues else items,
        )
        cue_msgs = outputs.cue_messages(
            ward=self.ward, bed=self.bed, mode=mode, first_batch_seq=self._out_seq[Stream.CUE], cues=cues
        )
        self._out_seq[Stream.SUMMARY] += len(msgs)
        self._out_seq[Stream.CUE] += len(cue_msgs)
        self._count("summaries", len(msgs))
        self._count("cues", len(cue_msgs))
        return [Output(Stream.SUMMARY, m, t_pub) for m in msgs] + [Output(Stream.CUE, m, t_pub) for m in cue_msgs]

    def _chain_failed(self, seq0: int, exc: Exception) -> None:
        self._count("chain_errors")
        where = f"batch from seq {seq0}" if seq0 >= 0 else "closing the set"
        self._chain_error_text = f"{where}: {type(exc).__name__}: {exc}"[:300]
        log.warning("bed %s: estimation failed on %s; restarting its chain", self.bed, self._chain_error_text)
        self._tracker.mark_gap()
        assert self.setup is not None
        try:
            chain = self._factory(self.setup, self._chain_rate)
            if hasattr(chain, "follow") and type(chain) is type(self.chain):
                chain.follow(self.chain)  # type: ignore[attr-defined]  # the failed chain's set is lost, not its number
            self.chain = chain
            self._chain_used = False
        except Exception as exc2:
            why = f"the model cannot be rebuilt: {exc2}"
            self._reject(self.setup_revision or 0, self._setup_sha, why, "restart")
            return
        self._set_status(
            pb.LEVEL_ERROR,
            f"estimation failed on {self._chain_error_text}; chain restarted"
            f" ({self.counts['chain_errors']} failures so far)",
        )

    # ---- reporting -------------------------------------------------------------------------------

    @property
    def tracker(self) -> SequenceTracker:
        """The bed's sequence tracking (its state is advanced by :func:`stage_round`)."""
        return self._tracker

    @property
    def pending_batches(self) -> int:
        return len(self._pending)

    @property
    def served(self) -> bool:
        return self.chain is not None


def run_chains(chains: list[Any], calls: list[tuple]) -> list[Any]:
    """Each chain's result of its call, or its exception: the model's chains (``BedChain``) in one
    :func:`musclemon.model.chain.process_many` (a bed's results do not depend on the others), any other
    chain (a test's double) by its own ``process``."""
    from musclemon.model.chain import BedChain, process_many

    out: list[Any] = [None] * len(chains)
    model = [k for k, c in enumerate(chains) if type(c) is BedChain]
    if model:
        for k, r in zip(model, process_many([chains[k] for k in model], [calls[k] for k in model]), strict=True):
            out[k] = r
    for k, c in enumerate(chains):
        if out[k] is None and type(c) is not BedChain:
            seq, t_ns, force, gap = calls[k]
            try:
                out[k] = c.process(seq, t_ns, force, gap_before=gap)
            except Exception as exc:  # this bed's failure only
                out[k] = exc
    return out


def estimate_round(work: list[tuple[BedState, list[pb.RawBatch]]]) -> list[list[Output] | Exception]:
    """The one round path of the estimator: the raw batches of several beds, estimated together.

    The beds stage their batches together (:func:`stage_round`: sequence tracking, duplicates, gaps), the
    staged beds' chains run in one :func:`run_chains` call, and each bed builds its messages from its
    result (:meth:`BedState.finish`). A bed whose batches change nominal rate goes on in a next pass
    with the rest. One bed is a round of one: every estimate goes this way
    (docs/adr/0090-estimator-one-round-path.md).

    Returns, per bed of ``work``, its messages to publish in order, or the exception that stopped it
    (that bed only: the others are unaffected).
    """
    out: list[list[Output] | Exception] = [[] for _ in work]
    todo = list(enumerate(work))
    while todo:
        calls: list[tuple[int, BedState, _Staged]] = []
        later: list[tuple[int, tuple[BedState, list[pb.RawBatch]]]] = []
        for k, bed, got in stage_round([w for _, w in todo], [k for k, _ in todo]):
            if isinstance(got, Exception):  # this bed's failure only
                out[k] = got
                continue
            staged, rest = got
            if staged is not None:
                calls.append((k, bed, staged))
            if rest:
                later.append((k, (bed, rest)))
        results = run_chains([bed.chain for _, bed, _ in calls], [st.batch for _, _, st in calls])
        for (k, bed, st), result in zip(calls, results, strict=True):
            done = out[k]
            if isinstance(done, Exception):
                continue
            try:
                done.extend(bed.finish(st, result))
            except Exception as exc:
                out[k] = exc
        todo = [(k, w) for k, w in later if not isinstance(out[k], Exception)]
    return out


def stage_round(
    work: list[tuple[BedState, list[pb.RawBatch]]], tags: list[int]
) -> list[tuple[int, BedState, tuple[_Staged | None, list[pb.RawBatch]] | Exception]]:
    """A pass of a round's staging: per bed (``tags`` say which), its chain call (None: nothing to estimate)
    and the batches left for the next pass (:meth:`BedState.select`), or the exception that stopped it.

    The beds' batches are read and classified together (:class:`_RoundRows`: sequence tracking,
    duplicates, gaps); if that raises, each bed is staged alone, so that only the bed at fault gets the
    exception.
    """
    out: list[tuple[int, BedState, tuple[_Staged | None, list[pb.RawBatch]] | Exception]] = []
    chosen: list[tuple[int, BedState, list[pb.RawBatch], list[pb.RawBatch]]] = []
    for tag, (bed, msgs) in zip(tags, work, strict=True):
        try:
            taken, rest = bed.select(msgs)
        except Exception as exc:
            out.append((tag, bed, exc))
            continue
        if taken:
            chosen.append((tag, bed, taken, rest))
        else:
            out.append((tag, bed, (None, rest)))
    if not chosen:
        return out
    try:
        parts = [(chosen, _RoundRows.of([bed.tracker for _, bed, _, _ in chosen], [t for _, _, t, _ in chosen]))]
    except Exception:
        parts = []
        for c in chosen:
            tag, bed, taken, _ = c
            try:
                parts.append(([c], _RoundRows.of([bed.tracker], [taken])))
            except Exception as exc:
                out.append((tag, bed, exc))
    for group, rows in parts:
        first = 0
        for tag, bed, taken, rest in group:
            try:
                out.append((tag, bed, (bed.staged(taken, rows, first), rest)))
            except Exception as exc:
                out.append((tag, bed, exc))
            first += len(taken)
    return out
