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
from musclemon.errors import SetupError
from musclemon.estimator import outputs
from musclemon.estimator.sequence import Segment, SequenceTracker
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

    def stage(self, msgs: list[pb.RawBatch]) -> tuple[_Staged | None, list[pb.RawBatch]]:
        """Take raw batches for this bed's chain call of a round; :meth:`finish` completes it.

        Returns the call (None: nothing to estimate: no chain yet, so the batches wait; or every sample
        a duplicate) and the batches left for the next round: those from a change of nominal rate on,
        which needs the chain rebuilt after this call.
        """
        if self.chain is None:
            self._pending.extend(msgs)
            while len(self._pending) > self._max_pending:
                self._pending.popleft()
                self._count("unserved_batches")
                self._tracker.mark_gap()
            return None, []
        group: list[tuple[pb.RawBatch, _Kept]] = []
        run: list[pb.RawBatch] = []  # consecutive batches of one device session, split together
        for i, m in enumerate(msgs):
            n = len(m.seq)
            if n == 0:
                self._counters.add("empty_batches")
                continue
            rate = float(m.nominal_rate_hz)
            if rate > 0 and rate != self._chain_rate:
                group += self._split_run(run)
                run = []
                if group:
                    return _Staged.of(group), msgs[i:]
                if not self._ensure_chain_rate(rate):
                    return None, []
            if run and run[0].device_session != m.device_session:
                group += self._split_run(run)
                run = []
            run.append(m)
        group += self._split_run(run)
        return (_Staged.of(group) if group else None), []

    def _split_run(self, msgs: list[pb.RawBatch]) -> list[tuple[pb.RawBatch, _Kept]]:
        """The new samples of consecutive non-empty batches of one device session, per batch.

        The tracker classifies their samples in one call: over one device session, a sample is new and
        follows a gap the same way whether its batch is split alone or after the others.
        """
        if len(msgs) < 2:
            return [(m, k) for m in msgs if (k := self._split(m, *self._fields(m))) is not None]
        counts = [len(m.seq) for m in msgs]
        n = sum(counts)

        def joined(name: str, dtype: type) -> np.ndarray:
            return np.fromiter(itertools.chain.from_iterable(getattr(m, name) for m in msgs), dtype=dtype, count=n)

        seq, flags = joined("seq", np.uint64), joined("flags", np.uint32)
        seg = self._tracker.split(int(msgs[0].device_session), seq, flags)
        t_dev, t_host, force = joined("t_device_ns", np.int64), joined("t_host_ns", np.int64), joined("force_n", float)
        out = []
        lo = 0
        for m, c in zip(msgs, counts, strict=True):
            rows = slice(lo, lo + c)
            lo += c
            keep, gap = seg.keep[rows], seg.gap_before[rows]
            part = Segment(keep, gap, int(np.count_nonzero(gap)), c - int(np.count_nonzero(keep)), False)
            fields = (seq[rows], flags[rows], t_dev[rows], t_host[rows], force[rows])
            kept = self._kept(part, *fields)
            if kept is not None:
                out.append((m, kept))
        return out

    @staticmethod
    def _fields(msg: pb.RawBatch) -> tuple[np.ndarray, ...]:
        """(seq, flags, t_device_ns, t_host_ns, force_n) of one raw batch."""
        n = len(msg.seq)
        return (
            np.fromiter(msg.seq, dtype=np.uint64, count=n),
            np.fromiter(msg.flags, dtype=np.uint32, count=n),
            np.fromiter(msg.t_device_ns, dtype=np.int64, count=n),
            np.fromiter(msg.t_host_ns, dtype=np.int64, count=n),
            np.fromiter(msg.force_n, dtype=float, count=n),
        )

    def _split(self, msg: pb.RawBatch, seq, raw_flags, t_dev, t_host, force) -> _Kept | None:
        seg = self._tracker.split(int(msg.device_session), seq, raw_flags)
        return self._kept(seg, seq, raw_flags, t_dev, t_host, force)

    def _kept(self, seg: Segment, seq, raw_flags, t_dev, t_host, force) -> _Kept | None:
        """A batch's new samples from its part of the tracker's classification (its duplicates and gaps
        counted; a gap is only ever before a kept sample)."""
        n = int(seq.shape[0])
        keep = seg.keep
        n_dup = seg.n_duplicates
        self._count("duplicate_samples", n_dup)
        every = n_dup == 0
        if not every and n_dup == n:
            return None
        gap = seg.gap_before if every else seg.gap_before[keep]
        gaps = seg.n_gaps
        self._count("gaps", gaps)
        kept_flags = raw_flags if every else raw_flags[keep]
        return _Kept(
            seq=seq if every else seq[keep],
            t_device_ns=t_dev if every else t_dev[keep],
            t_host_ns=t_host if every else t_host[keep],
            force_n=force if every else force[keep],
            gap_before=gap,
            gaps=gaps,
            uncalibrated=bool(np.logical_and.reduce((kept_flags & pb.RAW_FLAG_UNCALIBRATED) != 0)),
        )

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

    Each bed stages its batches (:meth:`BedState.stage`: sequence tracking, duplicates, gaps), the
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
        for k, (bed, msgs) in todo:
            try:
                staged, rest = bed.stage(msgs)
            except Exception as exc:  # this bed's failure only
                out[k] = exc
                continue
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
