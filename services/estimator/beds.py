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
from musclemon.contract import STREAM_TOPICS
from musclemon.errors import SetupError
from musclemon.estimator import outputs
from musclemon.estimator.sequence import SequenceTracker
from musclemon.keys import Stream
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
    """One message to publish on one of the bed's output streams, in wire format but for its header.

    ``body`` is every field but the header (``outputs.kinematics_body`` …); the publisher adds the
    header with its publish time and source (provenance, so not part of what a replay reproduces).
    """

    stream: Stream
    ward: str
    bed: str
    mode: int
    batch_seq: int
    body: bytes
    input_publish_time_ns: int = 0

    @classmethod
    def of(cls, stream: Stream, message: Message, input_publish_time_ns: int = 0) -> Output:
        """An output from a protobuf message (its header gives ward, bed, mode and batch_seq)."""
        h = message.header  # type: ignore[attr-defined]
        rest = type(message)()
        rest.CopyFrom(message)
        rest.ClearField("header")
        body = rest.SerializeToString()
        return cls(stream, h.ward, h.bed, int(h.mode), int(h.batch_seq), body, input_publish_time_ns)

    def payload(self, *, source: str, publish_time_ns: int) -> bytes:
        """The message's bytes with its header stamped (what goes on the bus)."""
        head = outputs.header_wire(
            STREAM_TOPICS[self.stream].message,
            ward=self.ward,
            bed=self.bed,
            source=source,
            publish_time_ns=publish_time_ns,
            mode=self.mode,
            batch_seq=self.batch_seq,
        )
        return outputs.message_wire(head, self.body)

    @property
    def message(self) -> Message:
        """The message, parsed (publish time 0 and source empty: the publisher stamps those)."""
        return STREAM_TOPICS[self.stream].message.FromString(self.payload(source="", publish_time_ns=0))


@dataclass(frozen=True)
class _Kept:
    """The new samples of one raw batch (duplicates removed), with their gap flags."""

    seq: np.ndarray
    t_device_ns: np.ndarray
    t_host_ns: np.ndarray
    force_n: np.ndarray
    gap_before: np.ndarray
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
    """

    def __init__(
        self,
        ward: str,
        bed: str,
        chain_factory: ChainFactory,
        counters: Counters,
        *,
        max_pending_batches: int = 50,
    ) -> None:
        self.ward = ward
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
        if self.chain is not None and self._chain_used:
            self._tracker.mark_gap()  # estimates restart with the new setup
        self.chain = chain
        self._chain_rate = rate
        self._chain_used = False
        self.setup = setup
        self.setup_revision = rev
        self._setup_sha = sha
        self._revision_floor = rev
        self.phase = BedPhase.OFFLINE if self.alive is False else BedPhase.SERVING
        self._serving_status()
        pending = list(self._pending)
        self._pending.clear()
        return self._estimate(pending)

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
        """Take one raw batch; returns the messages to publish (empty while there is no setup)."""
        return self.on_raw_batches([msg])

    def on_raw_batches(self, msgs: list[pb.RawBatch]) -> list[Output]:
        """Take consecutive raw batches of this bed, estimated in as few chain calls as possible.

        The chain is batch-invariant, and one output message is still built per input batch, so what
        is published does not depend on how many batches a busy worker hands in at once.
        """
        for m in msgs:
            self._count("samples_in", len(m.seq))
        if self.chain is None:
            for m in msgs:
                self._pending.append(m)
            while len(self._pending) > self._max_pending:
                self._pending.popleft()
                self._count("unserved_batches")
                self._tracker.mark_gap()
            return []
        return self._estimate(msgs)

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

    # ---- estimation ------------------------------------------------------------------------------

    def _ensure_chain_rate(self, rate_hz: float) -> bool:
        """Rebuild the chain for the batch's nominal rate if it differs; False if that fails."""
        if self._chain_rate == rate_hz:
            return True
        assert self.setup is not None
        try:
            self.chain = self._factory(self.setup, rate_hz)
        except Exception as exc:
            self._reject(self.setup_revision or 0, self._setup_sha, f"no model at {rate_hz:g} Hz: {exc}", "rate")
            return False
        if self._chain_rate is not None and self._chain_used:
            self._tracker.mark_gap()
        self._chain_rate = rate_hz
        self._chain_used = False
        return True

    def _estimate(self, msgs: list[pb.RawBatch]) -> list[Output]:
        out: list[Output] = []
        group: list[tuple[pb.RawBatch, _Kept]] = []
        rate: float | None = None
        for msg in msgs:
            if len(msg.seq) == 0:
                self._counters.add("empty_batches")
                continue
            r = float(msg.nominal_rate_hz) if msg.nominal_rate_hz > 0 else None
            if group and r is not None and r != rate:
                out.extend(self._run_group(group, rate))
                group = []
            if r is not None:
                rate = r
            elif rate is None:
                rate = self._chain_rate
            kept = self._split(msg)
            if kept is not None:
                group.append((msg, kept))
        if group:
            out.extend(self._run_group(group, rate))
        return out

    def _split(self, msg: pb.RawBatch) -> _Kept | None:
        n = len(msg.seq)
        seq = np.fromiter(msg.seq, dtype=np.uint64, count=n)
        raw_flags = np.fromiter(msg.flags, dtype=np.uint32, count=n)
        seg = self._tracker.split(int(msg.device_session), seq, raw_flags)
        self._count("duplicate_samples", seg.n_duplicates)
        every = seg.n_duplicates == 0
        if not every and not seg.keep.any():
            return None
        self._count("gaps", seg.n_gaps)
        keep = seg.keep
        t_dev = np.fromiter(msg.t_device_ns, dtype=np.int64, count=n)
        t_host = np.fromiter(msg.t_host_ns, dtype=np.int64, count=n)
        force = np.fromiter(msg.force_n, dtype=float, count=n)
        kept_flags = raw_flags if every else raw_flags[keep]
        return _Kept(
            seq=seq if every else seq[keep],
            t_device_ns=t_dev if every else t_dev[keep],
            t_host_ns=t_host if every else t_host[keep],
            force_n=force if every else force[keep],
            gap_before=seg.gap_before if every else seg.gap_before[keep],
            uncalibrated=bool(np.logical_and.reduce((kept_flags & pb.RAW_FLAG_UNCALIBRATED) != 0)),
        )

    def _run_group(self, group: list[tuple[pb.RawBatch, _Kept]], rate: float | None) -> list[Output]:
        if rate is not None and not self._ensure_chain_rate(rate):
            return []
        if self.chain is None:
            return []
        staged = _Staged.of(group)
        try:
            result = self.chain.process(staged.seq, staged.t_device_ns, staged.force_n, gap_before=staged.gap_before)
        except Exception as exc:  # isolation: this bed's failure is counted, reported and contained
            return self.finish(staged, exc)
        return self.finish(staged, result)

    # ---- a round of several beds (the service's stacked chain call) ---------------------------------

    def stage(self, msgs: list[pb.RawBatch]) -> _Staged | None:
        """Take consecutive raw batches for a chain call shared with other beds (:meth:`finish` completes it).

        None when they need :meth:`on_raw_batches` instead (no chain yet, an empty batch, a new nominal
        rate): nothing is taken then. A staged bed must be finished, with the chain's result or its error.
        """
        if self.chain is None or any(len(m.seq) == 0 for m in msgs):
            return None
        if any(m.nominal_rate_hz > 0 and float(m.nominal_rate_hz) != self._chain_rate for m in msgs):
            return None
        for m in msgs:
            self._count("samples_in", len(m.seq))
        group = [(m, k) for m in msgs if (k := self._split(m)) is not None]
        return _Staged.of(group)

    def finish(self, staged: _Staged, result: Any, bodies: list[tuple[bytes, bytes]] | None = None) -> list[Output]:
        """The messages of a staged call from the chain's result, or the failure handling of its exception.

        ``bodies``: the messages' bodies when :func:`round_bodies` built them with the other beds' (else
        built here).
        """
        if not staged.group:
            return []
        if isinstance(result, Exception):
            self._chain_failed(int(staged.seq[0]), result)
            return []
        self._chain_used = True
        try:
            built = self._messages(staged.group, result, bodies)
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

    @staticmethod
    def _flags(group: list[tuple[pb.RawBatch, _Kept]], result: Any) -> tuple[np.ndarray, np.ndarray]:
        """The (n,) flags of the kinematics and the muscles: the chain's, with the service's gap flags."""
        gap = group[0][1].gap_before if len(group) == 1 else np.concatenate([k.gap_before for _, k in group])
        gap_bits = np.where(gap, GAP_FLAG, 0).astype(np.uint32)
        kin_flags = np.asarray(result.kinematics.flags, dtype=np.uint32) | gap_bits
        mus_flags = np.asarray(result.muscles.flags, dtype=np.uint32) | gap_bits
        return kin_flags, mus_flags

    @staticmethod
    def _samples(msg: pb.RawBatch, kept: _Kept) -> bytes:
        return outputs.samples_wire(int(msg.device_session), kept.seq, kept.t_device_ns, kept.t_host_ns)

    def _bodies(self, group: list[tuple[pb.RawBatch, _Kept]], result: Any) -> list[tuple[bytes, bytes]]:
        """Each raw batch's (KinematicsBatch, MuscleBatch) body, from its rows of the chain's result."""
        kin = result.kinematics
        mus = result.muscles
        kin_flags, mus_flags = self._flags(group, result)
        names = self._names(result)
        out: list[tuple[bytes, bytes]] = []
        lo = 0
        for msg, kept in group:
            n = int(kept.seq.shape[0])
            rows = slice(lo, lo + n)
            samples = self._samples(msg, kept)
            kin_body = outputs.kinematics_body(samples=samples, kinematics=kin, flags=kin_flags[rows], rows=rows, n=n)
            mus_body = outputs.muscle_body(
                samples=samples, muscles=mus, flags=mus_flags[rows], names=names, rows=rows, n=n
            )
            out.append((kin_body, mus_body))
            lo += n
        return out

    def _messages(
        self, group: list[tuple[pb.RawBatch, _Kept]], result: Any, bodies: list[tuple[bytes, bytes]] | None = None
    ) -> list[Output]:
        if bodies is None:
            bodies = self._bodies(group, result)
        k_seq = self._out_seq[Stream.KINEMATICS]
        m_seq = self._out_seq[Stream.MUSCLES]
        out: list[Output] = []
        for i, ((msg, _), (kin_body, mus_body)) in enumerate(zip(group, bodies, strict=True)):
            mode = int(msg.header.mode)
            t_pub = int(msg.header.publish_time_ns)
            out.append(Output(Stream.KINEMATICS, self.ward, self.bed, mode, k_seq + i, kin_body, t_pub))
            out.append(Output(Stream.MUSCLES, self.ward, self.bed, mode, m_seq + i, mus_body, t_pub))
        last = group[-1][0]
        self._last_mode = int(last.header.mode)
        summaries = self._summaries(
            getattr(result, "summaries", ()) or (), mode=self._last_mode, t_pub=int(last.header.publish_time_ns)
        )
        failed = int(np.count_nonzero(np.asarray(result.muscles.solver_status) == pb.SOLVER_STATUS_FAILED))
        # Only now, when every message is built, advance the counters (a failure above publishes nothing).
        self._out_seq[Stream.KINEMATICS] += len(group)
        self._out_seq[Stream.MUSCLES] += len(group)
        self._count("solver_failures", failed)
        return out + summaries

    def _summaries(self, summaries: Any, *, mode: int, t_pub: int) -> list[Output]:
        msgs = outputs.summary_messages(
            ward=self.ward, bed=self.bed, mode=mode, first_batch_seq=self._out_seq[Stream.SUMMARY], summaries=summaries
        )
        self._out_seq[Stream.SUMMARY] += len(msgs)
        self._count("summaries", len(msgs))
        return [Output.of(Stream.SUMMARY, m, t_pub) for m in msgs]

    def _chain_failed(self, seq0: int, exc: Exception) -> None:
        self._count("chain_errors")
        where = f"batch from seq {seq0}" if seq0 >= 0 else "closing the set"
        self._chain_error_text = f"{where}: {type(exc).__name__}: {exc}"[:300]
        log.warning("bed %s: estimation failed on %s; restarting its chain", self.bed, self._chain_error_text)
        self._tracker.mark_gap()
        assert self.setup is not None
        try:
            self.chain = self._factory(self.setup, self._chain_rate)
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


def round_bodies(items: list[tuple[BedState, _Staged, Any]]) -> list[list[tuple[bytes, bytes]] | None]:
    """The message bodies of a round's beds, (bed, staged, chain result or exception) each, built together.

    The beds with one raw batch of the same size and muscles (a round of a ward, nearly always) get their
    doubles laid out in one array pass for all of them (:func:`outputs.kinematics_bodies`); the bodies are
    the bytes :meth:`BedState.finish` would build bed by bed. None for a bed left to ``finish``: a failed
    chain, several batches, or a result that does not fit (its error then raised where it belongs).
    """
    out: list[list[tuple[bytes, bytes]] | None] = [None] * len(items)
    by_layout: dict[tuple[int, tuple[str, ...]], list[int]] = {}
    for i, (bed, staged, result) in enumerate(items):
        if isinstance(result, Exception) or len(staged.group) != 1:
            continue
        try:
            by_layout.setdefault((int(staged.seq.shape[0]), bed._names(result)), []).append(i)
        except Exception:  # e.g. a result without muscles: finish reports it
            continue
    for (n, names), idx in by_layout.items():
        if len(idx) < 2 or n == 0:
            continue
        try:
            flags = [BedState._flags(items[i][1].group, items[i][2]) for i in idx]
            samples = [BedState._samples(*items[i][1].group[0]) for i in idx]
            kin = outputs.kinematics_bodies(
                samples=samples, kinematics=[items[i][2].kinematics for i in idx], flags=[f[0] for f in flags], n=n
            )
            mus = outputs.muscle_bodies(
                samples=samples,
                muscles=[items[i][2].muscles for i in idx],
                flags=[f[1] for f in flags],
                names=names,
                n=n,
            )
        except Exception:  # each bed alone then: its own error, in its own status
            continue
        for i, k, m in zip(idx, kin, mus, strict=True):
            out[i] = [(k, m)]
    return out
