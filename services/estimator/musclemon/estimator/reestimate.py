"""The estimates a recording left out, recomputed: ``python -m musclemon.estimator.reestimate --out E.mcap FILE...``.

A recording made with the ``recompute`` policy (docs/adr/0091-recording-policy.md) holds the raw streams and
the setups but not the kinematics and muscle batches. This module runs the recorded raw batches and setups
through the estimator's own bed path (:class:`musclemon.estimator.beds.BedState`, :func:`estimate_round`:
sequence tracking, gaps, the model chain, the messages built as the live estimator builds them) and writes
the KinematicsBatch and MuscleBatch messages into ``--out``, each logged at its raw batch's log time.
Summaries are not written: the recording holds the live estimator's.

It runs in a process of its own, called by :mod:`musclemon.recording.estimates` (shared code does not import a
service), and prints one JSON line: the model version it used, the beds and the message count.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from google.protobuf.message import Message

from musclemon import keys
from musclemon.bus.service import Counters
from musclemon.errors import DecodeError, KeyParseError, MusclemonError, RecordingError
from musclemon.estimator.beds import BedState, EstimateRows, Output, estimate_round
from musclemon.estimator.config import real_chain_factory
from musclemon.keys import Stream
from musclemon.messages import musclemon_pb2 as pb
from musclemon.messages.batches import KINEMATICS_QUANTITIES, MUSCLE_QUANTITIES
from musclemon.model.version import model_version
from musclemon.recording import METADATA_NAME, SETUP_METADATA_PREFIX, RecordingWriter, read_messages, read_metadata
from musclemon.recording.policy import ESTIMATE_STREAMS
from musclemon.recording.reader import unique

SOURCE = "estimator/recomputed"
ROUND_BATCHES = 512
"""Raw batches of one bed per round: the chain is batch-invariant, so a long round only runs faster."""
MAX_REMEMBERED_SAMPLES = 400_000
"""Samples whose raw batch's log time is remembered for their estimates (beyond, the oldest are forgotten)."""
MAX_PENDING_BATCHES = 1_000_000
"""Raw batches before a bed's first setup are kept (a file may hold them before the setup's message)."""


@dataclass
class BedColumns:
    """One bed's recomputed estimates as columns, chain call by chain call, with each raw batch's log time."""

    rows: list[EstimateRows] = field(default_factory=list)
    batch_log_time_ns: list[np.ndarray] = field(default_factory=list)  # per call: (batches,) log times


class _Bed:
    """One bed's estimator state, its raw batches waiting for a round, and their log times."""

    def __init__(self, ward: str, bed: str, counters: Counters, *, columns: bool = False) -> None:
        self.ward = ward
        self.new_rows: list[EstimateRows] = []  # the calls of the last round, their log times not yet known
        self.columns = BedColumns() if columns else None
        sink = self.new_rows.append if columns else None
        self.state = BedState(
            ward, bed, real_chain_factory, counters, max_pending_batches=MAX_PENDING_BATCHES, rows_sink=sink
        )
        self.waiting: list[tuple[pb.RawBatch, int]] = []  # (raw batch, its log time)
        self.log_time_of: dict[tuple[int, int], int] = {}  # (device session, seq) -> log time of its raw batch

        self.log_time_of_batch: dict[int, tuple[pb.RawBatch, int]] = {}  # id(raw batch) -> (it, its log time)

    def remember(self, batches: list[tuple[pb.RawBatch, int]]) -> None:
        """The log times of raw batches about to be estimated: per sample for the messages (an output
        message is logged at the raw batch of its last sample), per batch for the columns."""
        if self.columns is not None:
            self.log_time_of_batch.update((id(m), (m, t)) for m, t in batches)
            return
        for m, t in batches:
            for s in m.seq:
                self.log_time_of[(int(m.device_session), int(s))] = t

    def batch_log_time(self, msg: pb.RawBatch, default_ns: int) -> int:
        """The log time of a raw batch the columns hold (forgotten once asked for)."""
        got = self.log_time_of_batch.pop(id(msg), None)
        return got[1] if got is not None and got[0] is msg else default_ns


class Reestimator:
    """Raw batches and setups in recorded order in, the recomputed estimate messages out (via ``write``)."""

    def __init__(self, write: Callable[[str, type[Message], bytes, int], int] | None) -> None:
        """``write(key, message class, bytes, log time ns)`` stores one message and returns 1 (0 if skipped);
        None: no messages, each bed's estimates are kept as columns (:attr:`columns`) instead."""
        self._write = write
        self._beds: dict[tuple[str, str], _Bed] = {}
        self.counters = Counters()
        self.messages = 0

    def bed(self, ward: str, bed: str) -> _Bed:
        b = self._beds.get((ward, bed))
        if b is None:
            b = self._beds[(ward, bed)] = _Bed(ward, bed, self.counters, columns=self._write is None)
        return b

    @property
    def columns(self) -> dict[tuple[str, str], BedColumns]:
        """(ward, bed) -> its estimates as columns (only without ``write``)."""
        return {k: b.columns for k, b in self._beds.items() if b.columns is not None}

    @property
    def beds(self) -> list[str]:
        return sorted(f"{w}/{b}" for w, b in self._beds)

    def setup(self, ward: str, bed: str, msg: pb.Setup, log_time_ns: int) -> None:
        b = self.bed(ward, bed)
        self.flush()
        self._emit(b, b.state.on_setup(msg, via="the recording"), log_time_ns)

    def raw(self, ward: str, bed: str, msg: pb.RawBatch, log_time_ns: int) -> None:
        b = self.bed(ward, bed)
        b.waiting.append((msg, log_time_ns))
        if len(b.waiting) >= ROUND_BATCHES:
            self.flush()

    def flush(self) -> None:
        """Every bed's waiting batches in one round (:func:`estimate_round`: the beds' chains stacked, each
        bed's results independent of the others), as the live service runs its rounds."""
        work: list[tuple[_Bed, list[pb.RawBatch], int]] = []
        for b in self._beds.values():
            if not b.waiting:
                continue
            b.remember(b.waiting)
            msgs = [m for m, _ in b.waiting]
            b.state.received(msgs)
            work.append((b, msgs, b.waiting[-1][1]))
            b.waiting = []
        if not work:
            return
        results = estimate_round([(b.state, msgs) for b, msgs, _ in work])
        for (b, _, last_t), got in zip(work, results, strict=True):
            if isinstance(got, Exception):
                raise got
            self._emit(b, got, last_t)

    def finish(self) -> None:
        self.flush()

    def _emit(self, b: _Bed, outputs: list[Output], default_log_time_ns: int) -> None:
        self._keep_rows(b, default_log_time_ns)
        for out in outputs:
            if out.stream not in ESTIMATE_STREAMS:
                continue  # the summaries: the recording holds the live estimator's
            msg = out.message
            seq = list(msg.seq)  # type: ignore[attr-defined]
            key = (int(msg.device_session), int(seq[-1])) if seq else None  # type: ignore[attr-defined]
            t = b.log_time_of.get(key, default_log_time_ns) if key is not None else default_log_time_ns
            data = out.payload(source=SOURCE, publish_time_ns=out.input_publish_time_ns or t)
            assert self._write is not None  # without it, no estimate messages are built
            self.messages += self._write(keys.bed_stream_key(b.ward, b.state.bed, out.stream), type(msg), data, t)
        if len(b.log_time_of) > MAX_REMEMBERED_SAMPLES:  # the oldest first (a dict keeps insertion order)
            for k in list(itertools.islice(b.log_time_of, len(b.log_time_of) - MAX_REMEMBERED_SAMPLES // 2)):
                del b.log_time_of[k]

    def _keep_rows(self, b: _Bed, default_log_time_ns: int) -> None:
        """The last round's columns with their raw batches' log times (what the messages would be logged at)."""
        if b.columns is None or not b.new_rows:
            return
        for rows in b.new_rows:
            t = [b.batch_log_time(m, default_log_time_ns) for m in rows.raw]
            b.columns.rows.append(rows)
            b.columns.batch_log_time_ns.append(np.array(t, np.int64))
        b.new_rows.clear()


def _first_setups(files: list[Path]) -> dict[str, pb.Setup]:
    """Each bed's first setup among the files' ``setup/<bed>`` metadata records."""
    out: dict[str, pb.Setup] = {}
    for f in files:
        for name, data in read_metadata(f):
            bed = name[len(SETUP_METADATA_PREFIX) :]
            if not name.startswith(SETUP_METADATA_PREFIX) or bed in out:
                continue
            rev = data.get("revision", "0") or "0"
            if not rev.isdigit():
                raise RecordingError(f"{f}: metadata {name}.revision {rev!r} is not a revision number")
            out[bed] = pb.Setup(
                toml=data.get("toml", ""),
                sha256=data.get("sha256", ""),
                revision=int(rev),
                origin=data.get("origin", ""),
            )
    return out


def _ward_of(files: list[Path]) -> str:
    for f in files:
        for name, data in read_metadata(f):
            if name == METADATA_NAME and data.get("ward"):
                return data["ward"]
    return ""


def _feed(r: Reestimator, files: list[Path], warmup_from_ns: int) -> int:
    """The files' setups and raw batches into ``r`` in recorded order; returns the undecodable ones' count."""
    wanted = {Stream.RAW, Stream.SETUP}
    parsed: dict[str, keys.ParsedKey | None] = {}  # a file has few topics and many messages: each parsed once

    def keep(topic: str) -> bool:
        if topic not in parsed:
            try:
                p: keys.ParsedKey | None = keys.parse_key(topic)
            except KeyParseError:
                p = None
            parsed[topic] = p if p is not None and p.kind == "stream" and p.stream in wanted else None
        return parsed[topic] is not None

    decode_errors = 0
    ward = _ward_of(files)
    first_setups = _first_setups(files)
    seeded = False
    for m in unique(read_messages(files, topic_filter=keep)):
        p = parsed.get(m.topic) or keys.parse_key(m.topic)
        if not seeded:
            seeded = True
            for bed, setup in first_setups.items():
                r.setup(ward or p.ward, bed, setup, m.log_time_ns)
        if p.stream == Stream.RAW and m.log_time_ns < warmup_from_ns:
            continue  # older than the warm-up needs
        try:
            msg = m.decode()
        except DecodeError:
            decode_errors += 1
            continue
        assert p.bed is not None
        if p.stream == Stream.SETUP:
            r.setup(p.ward, p.bed, msg, m.log_time_ns)
        else:
            r.raw(p.ward, p.bed, msg, m.log_time_ns)
    r.finish()
    return decode_errors


def _summary(r: Reestimator, version: str, decode_errors: int) -> dict:
    return {
        "model_version": version,
        "beds": r.beds,
        "messages": r.messages,
        "decode_errors": decode_errors,
        "chain_errors": r.counters.get("chain_errors"),
    }


def reestimate(
    files: list[Path], out: Path, *, warmup: Sequence[Path] = (), from_ns: int = 0, warmup_from_ns: int = 0
) -> dict:
    """Recompute the estimates of ``files`` into ``out``; the JSON summary of what was done.

    ``warmup`` files (the ones before ``files``) are read first for the beds' state only: nothing logged
    before ``from_ns`` (UTC ns) is written, and no raw batch logged before ``warmup_from_ns`` is estimated.
    """
    files = [*warmup, *files]
    version = model_version()
    with RecordingWriter(out, chunk_duration_s=3600.0, chunk_size_bytes=4 * 1024 * 1024) as w:
        w.add_metadata(METADATA_NAME, {"model_version": version, "recomputed_from": ",".join(f.name for f in files)})

        def write(key: str, cls, data: bytes, t: int) -> int:
            if t < from_ns:
                return 0  # a warm-up file's estimate: it only brought the state up
            w.write(key, cls, data, log_time_ns=t, publish_time_ns=t)
            return 1

        r = Reestimator(write)
        decode_errors = _feed(r, files, warmup_from_ns)
    return _summary(r, version, decode_errors)


def column_arrays(cols: BedColumns, from_ns: int, muscle_quantities: Sequence[str]) -> dict[str, np.ndarray]:
    """One bed's columns joined into arrays (names as :data:`COLUMNS` says), the batches logged before
    ``from_ns`` left out."""
    keep_batches = [t >= from_ns for t in cols.batch_log_time_ns]
    out: dict[str, list[np.ndarray]] = {}
    names: tuple[str, ...] = ()
    offset = 0
    for rows, t, keep in zip(cols.rows, cols.batch_log_time_ns, keep_batches, strict=True):
        if not keep.any():
            continue
        if names and rows.names != names:
            raise RecordingError(f"the muscles of a bed changed from {', '.join(names)} to {', '.join(rows.names)}")
        names = rows.names
        lo = int(rows.batch_rows[int(np.argmax(keep))])  # warm-up batches are the first ones of a call
        sel = slice(lo, None)
        counts = np.diff(rows.batch_rows)[keep]
        parts = {
            "batch_rows": offset + np.cumsum(counts),
            "batch_log_time_ns": t[keep],
            "batch_mode": np.array([int(m.header.mode) for m, k in zip(rows.raw, keep, strict=True) if k], np.int32),
            "device_session": rows.device_session[sel],
            "seq": rows.seq[sel],
            "t_device_ns": rows.t_device_ns[sel],
            "t_host_ns": rows.t_host_ns[sel],
            "kin_flags": rows.kin_flags[sel],
            "mus_flags": rows.mus_flags[sel],
            "solver_status": np.asarray(rows.muscles.solver_status)[sel],
            "moment_residual_nm": np.asarray(rows.muscles.moment_residual_nm)[sel],
        }
        for q in KINEMATICS_QUANTITIES:
            parts[q] = np.asarray(getattr(rows.kinematics, q), float)[sel]
        for q in muscle_quantities:
            parts[q] = np.asarray(getattr(rows.muscles, q), float)[sel]
        offset += int(counts.sum())
        for k, v in parts.items():
            out.setdefault(k, []).append(v)
    joined = {k: np.concatenate(v) for k, v in out.items()}
    if joined:
        joined["batch_rows"] = np.concatenate([[0], joined["batch_rows"]]).astype(np.int64)
        joined["muscle_names"] = np.array(names)
    return joined


def reestimate_columns(
    files: list[Path],
    out: Path,
    *,
    warmup: Sequence[Path] = (),
    from_ns: int = 0,
    warmup_from_ns: int = 0,
    muscle_quantities: Sequence[str] = MUSCLE_QUANTITIES,
) -> dict:
    """Recompute the estimates of ``files`` as columns into the ``.npz`` file ``out`` (one array per bed and
    quantity, named ``<ward>/<bed>:<quantity>``; no message built); the JSON summary of what was done.
    ``warmup``, ``from_ns`` and ``warmup_from_ns`` as for :func:`reestimate`."""
    files = [*warmup, *files]
    version = model_version()
    r = Reestimator(None)
    decode_errors = _feed(r, files, warmup_from_ns)
    arrays: dict[str, np.ndarray] = {}
    for (ward, bed), cols in r.columns.items():
        got = column_arrays(cols, from_ns, muscle_quantities)
        r.messages += 2 * max(0, len(got.get("batch_rows", ())) - 1)  # the messages these columns stand for
        arrays.update({f"{ward}/{bed}:{k}": v for k, v in got.items()})
    with open(out, "wb") as f:
        np.savez(f, **arrays)  # uncompressed: read back at once by the caller
    return _summary(r, version, decode_errors)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m musclemon.estimator.reestimate", description=__doc__.splitlines()[0])
    p.add_argument("files", nargs="+", metavar="FILE.mcap")
    p.add_argument("--out", required=True, metavar="E.mcap", help="where the recomputed estimates go (a new file)")
    p.add_argument(
        "--warmup", action="append", default=[], metavar="FILE", help="an earlier file read for the state only"
    )
    p.add_argument("--from-ns", type=int, default=0, help="write nothing logged before this UTC time (ns)")
    p.add_argument("--warmup-from-ns", type=int, default=0, help="estimate no raw batch logged before this (ns)")
    p.add_argument(
        "--columns",
        action="store_true",
        help="write the estimates as columns into an .npz file (one array per bed and quantity), not as messages",
    )
    p.add_argument(
        "--muscle-quantities",
        default=",".join(MUSCLE_QUANTITIES),
        help="with --columns: the muscle quantities written (comma-separated; default all)",
    )
    args = p.parse_args(argv)
    wanted = [q for q in args.muscle_quantities.split(",") if q]
    unknown = sorted(set(wanted) - set(MUSCLE_QUANTITIES))
    if unknown:
        p.error(f"--muscle-quantities: unknown {', '.join(unknown)} (known: {', '.join(MUSCLE_QUANTITIES)})")
    try:
        warm = [Path(f) for f in args.warmup]
        common = {"warmup": warm, "from_ns": args.from_ns, "warmup_from_ns": args.warmup_from_ns}
        files = [Path(f) for f in args.files]
        if args.columns:
            summary = reestimate_columns(files, Path(args.out), muscle_quantities=wanted, **common)
        else:
            summary = reestimate(files, Path(args.out), **common)
    except MusclemonError as exc:
        print(f"musclemon re-estimation: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
