"""What a session's recordings hold for the report and the progress page, read once into arrays.

Messages are read with :func:`musclemon.recording.read_messages` (only the topics used here) and decoded
by :meth:`RecordedMessage.decode`; the numeric batches are turned into arrays by
:mod:`musclemon.messages.batches`, and each quantity is concatenated once per bed at the end (the old
report concatenated every series again for every plot, docs/adr/0092-report-for-a-person.md). Estimates
a recording policy left out are recomputed as columns, not messages, while the file is read
(:func:`musclemon.recording.estimates.start_columns`, docs/adr/0097-recomputed-estimates-as-columns.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from musclemon import keys
from musclemon.bedsetup import parse_setup
from musclemon.errors import DecodeError, KeyParseError, SetupError
from musclemon.messages import musclemon_pb2 as pb
from musclemon.messages.batches import muscle_arrays
from musclemon.recording import METADATA_NAME, SETUP_METADATA_PREFIX, read_metadata
from musclemon.recording.estimates import BedEstimates, Recomputation, notify_stderr, start_columns
from musclemon.recording.reader import RecordedMessage, read_messages, unique

KIN_FIELDS = {
    "theta": "theta_rad",
    "omega": "omega_rad_s",
    "force": "rope_force_n",
    "band_rate": "band_rate_m_s",
    "power": "rope_power_w",
}
"""The report's kinematics columns and the KinematicsBatch fields they come from."""
MUSCLE_FIELDS = {
    "active": "active_n",
    "passive": "passive_n",
    "velocity": "fiber_velocity_m_s",
    "active_power": "active_power_w",
    "passive_power": "passive_power_w",
    "length_change": "fiber_length_change_m",
}
"""The report's per-muscle columns and the MuscleBatch fields they come from."""
_STREAMS = {keys.Stream.KINEMATICS, keys.Stream.MUSCLES, keys.Stream.SUMMARY, keys.Stream.SETUP, keys.Stream.ALARM}


@dataclass(frozen=True)
class SetupSeen:
    """A setup revision of a bed as recorded: when it came (log time, UTC ns), its digest and patient id."""

    log_time_ns: int
    sha256: str
    revision: int
    patient_id: str
    error: str = ""  # why its TOML did not parse ("" if it did)


@dataclass
class BedData:
    """One bed's recorded estimates. Arrays are in log-time order; times in ns."""

    bed: str
    kin_t_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    kin_host_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    kin_log_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """Each kinematics sample's time on the recording's clock (its batch's log time, less the time to the
    batch's last sample): what relates a sample to the other messages. A replayed session keeps its
    samples' host times but is logged at replay time."""
    kin: dict[str, np.ndarray] = field(default_factory=dict)
    muscle_names: tuple[str, ...] = ()
    mus_t_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    muscles: dict[str, np.ndarray] = field(default_factory=dict)  # column -> (n, muscles)
    reps: list[pb.RepetitionSummary] = field(default_factory=list)
    sets: list[pb.SetSummary] = field(default_factory=list)
    set_log_ns: dict[int, int] = field(default_factory=dict)  # set index -> log time of its summary
    setups: list[SetupSeen] = field(default_factory=list)
    alarms: list[tuple[int, pb.Alarm]] = field(default_factory=list)
    modes: set[int] = field(default_factory=set)

    @property
    def patient_ids(self) -> list[str]:
        """The patient ids of the bed's setups, in order of appearance, without repeats ("" = none given)."""
        out: list[str] = []
        for s in self.setups:
            if s.patient_id not in out:
                out.append(s.patient_id)
        return out

    @property
    def setup_changed(self) -> bool:
        """More than one setup was in force during the recording."""
        return len({s.sha256 for s in self.setups}) > 1

    def _mapped(self, t_device_ns: int, clock: np.ndarray) -> int | None:
        if not len(self.kin_t_ns):
            return None
        k = int(np.argmin(np.abs(self.kin_t_ns - t_device_ns)))
        return int(clock[k] + (t_device_ns - self.kin_t_ns[k]))

    def host_time_ns(self, t_device_ns: int) -> int | None:
        """UTC time the bed sampled at a device time (the nearest recorded kinematics sample), None if none."""
        return self._mapped(t_device_ns, self.kin_host_ns)

    def log_time_ns(self, t_device_ns: int) -> int | None:
        """The recording's log time of a device time (see :attr:`kin_log_ns`), None if none."""
        return self._mapped(t_device_ns, self.kin_log_ns)

    def patient_at(self, t_device_ns: int) -> str:
        """The patient id of the setup in force at a device time ("" if the setup names none)."""
        if not self.setups:
            return ""
        t = self.log_time_ns(t_device_ns)
        pid = self.setups[0].patient_id
        for s in self.setups:
            if t is not None and s.log_time_ns <= t:
                pid = s.patient_id
        return pid


@dataclass
class _Parts:
    t: list[np.ndarray] = field(default_factory=list)
    host: list[np.ndarray] = field(default_factory=list)
    log: list[np.ndarray] = field(default_factory=list)
    cols: dict[str, list[np.ndarray]] = field(default_factory=dict)


@dataclass
class Session:
    """Everything the report shows, from one or several recordings (merged by log time)."""

    files: list[Path]
    ward: str = ""
    beds: dict[str, BedData] = field(default_factory=dict)
    events: list[tuple[int, pb.Event]] = field(default_factory=list)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    start_ns: int | None = None
    end_ns: int | None = None
    decode_errors: int = 0
    recomputed: list[Recomputation] = field(default_factory=list)  # estimates a recording policy left out


def _array(values, dtype) -> np.ndarray:
    # fromiter with a count: a third of np.asarray's time on a protobuf repeated field
    return np.fromiter(values, dtype=dtype, count=len(values))


def _keep(topic: str, cache: dict[str, keys.ParsedKey | None], streams: set[keys.Stream]) -> bool:
    if topic not in cache:
        try:
            p = keys.parse_key(topic)
        except KeyParseError:
            p = None
        if p is not None and not (p.kind == "service_event" or (p.kind == "stream" and p.stream in streams)):
            p = None
        cache[topic] = p
    return cache[topic] is not None


def _setup_seen(log_ns: int, msg_toml: str, sha: str, revision: int, bed: str) -> SetupSeen:
    try:
        pid = parse_setup(msg_toml, source=f"setup revision {revision} of bed {bed}").patient.id
        return SetupSeen(log_ns, sha, revision, pid)
    except SetupError as exc:
        return SetupSeen(log_ns, sha, revision, "", str(exc))


SET_MARGIN_NS = 2 * 10**9
"""Muscle batches are decoded from this long before a set's (or repetition's) start to after its end."""


def _set_windows(bed: BedData) -> tuple[np.ndarray, np.ndarray] | None:
    """(lo, hi) log times (ns) around the bed's sets and repetitions, where the report plots the muscles."""
    spans = [(int(x.t_start_device_ns), int(x.t_end_device_ns)) for x in (*bed.sets, *bed.reps)]
    windows = []
    for a, b in spans:
        ha, hb = bed.log_time_ns(a), bed.log_time_ns(b)
        if ha is not None and hb is not None:
            windows.append((ha - SET_MARGIN_NS, hb + SET_MARGIN_NS))
    if not windows:
        return None
    return np.array([w[0] for w in windows]), np.array([w[1] for w in windows])


def _muscles_in_sets(bed: BedData, msgs: list[RecordedMessage], columns: list[BedEstimates]) -> int:
    """Take the bed's muscle batches that fall in its sets (the report plots the muscles only there), from
    messages and from recomputed columns; returns how many messages could not be decoded."""
    windows = _set_windows(bed)
    if windows is None:
        return 0
    lo, hi = windows
    parts = _Parts()
    bad = 0
    for m in msgs:
        if not ((lo <= m.log_time_ns) & (m.log_time_ns <= hi)).any():
            continue
        try:
            msg = m.decode()
        except DecodeError:
            bad += 1
            continue
        if not bed.muscle_names:
            bed.muscle_names = tuple(msg.muscle_names)
        if tuple(msg.muscle_names) != bed.muscle_names:
            bad += 1  # another muscle set on the same bed: not mixed into its columns
            continue
        parts.t.append(_array(msg.t_device_ns, np.int64))
        parts.log.append(np.full(len(msg.seq), m.log_time_ns, np.int64))
        arrays = muscle_arrays(msg, tuple(MUSCLE_FIELDS.values()))
        for col, q in MUSCLE_FIELDS.items():
            parts.cols.setdefault(col, []).append(arrays[q])
    for est in columns:
        bed.muscle_names = bed.muscle_names or est.muscle_names
        if est.muscle_names != bed.muscle_names or not len(est.arrays["batch_log_time_ns"]):
            continue
        t_batch = est.arrays["batch_log_time_ns"]
        in_sets = ((lo[None, :] <= t_batch[:, None]) & (t_batch[:, None] <= hi[None, :])).any(axis=1)
        rows = in_sets[est.batch_of_rows()]
        parts.t.append(est.arrays["t_device_ns"][rows])
        parts.log.append(t_batch[est.batch_of_rows()][rows])
        for col, q in MUSCLE_FIELDS.items():
            parts.cols.setdefault(col, []).append(est.arrays[q][rows])
    if parts.t:
        order = _log_order(parts.log) if msgs and columns else slice(None)
        bed.mus_t_ns = np.concatenate(parts.t)[order]
        bed.muscles = {c: np.concatenate(v, axis=0)[order] for c, v in parts.cols.items()}
    return bad


def _log_order(log_parts: list[np.ndarray]) -> np.ndarray:
    """Rows in log-time order when recorded and recomputed estimates of one bed are joined (mixed policies)."""
    return np.argsort(np.concatenate(log_parts), kind="stable")


def _add_kinematics(parts: _Parts, est: BedEstimates, series: bool) -> None:
    """A bed's recomputed kinematics columns, each sample placed on the recording's clock as its message's."""
    a = est.arrays
    t_dev = a["t_device_ns"]
    batch = est.batch_of_rows()
    last = a["batch_rows"][1:] - 1
    parts.t.append(t_dev)
    parts.host.append(a["t_host_ns"])
    parts.log.append(a["batch_log_time_ns"][batch] - (t_dev[last][batch] - t_dev))
    for col, q in KIN_FIELDS.items() if series else ():
        parts.cols.setdefault(col, []).append(a[q])


def load_session(files: list[Path], *, series: bool = True) -> Session:
    """Read ``files`` (one session, or rotated files of one) into a :class:`Session`.

    ``series=False`` keeps only the kinematics' times (no muscle batches, no curves): what the progress
    page needs (summaries, setups, when the data ran)."""
    parsed: dict[str, keys.ParsedKey | None] = {}
    kin_parts: dict[str, _Parts] = {}
    held: dict[str, list[RecordedMessage]] = {}
    streams = _STREAMS if series else _STREAMS - {keys.Stream.MUSCLES}

    def keep(topic: str) -> bool:
        return _keep(topic, parsed, streams)

    # estimates a file's recording policy left out are recomputed as columns while the file is read (and
    # said so on the page)
    wanted = tuple(MUSCLE_FIELDS.values()) if series else ()
    run = start_columns(files, wanted, topic_filter=keep)
    s = Session(files=list(files))
    try:
        for f in files:
            s.metadata += read_metadata(f)
        for name, data in s.metadata:
            if name == METADATA_NAME and data.get("ward"):
                s.ward = s.ward or data["ward"]
        _read_stored(s, files, keep, parsed, kin_parts, held, series)
    except BaseException:
        if run is not None:
            run.cancel()
        raise
    columns: dict[str, list[BedEstimates]] = {}
    if run is not None:
        rc, recomputed = run.result()
        s.recomputed.append(rc)
        notify_stderr(rc.notice())
        for est in recomputed:
            _take_columns(s, est, kin_parts, series)
            columns.setdefault(est.bed, []).append(est)
    for b, parts in kin_parts.items():
        bed = s.beds[b]
        order = _log_order(parts.log) if b in columns and len(parts.log) > len(columns[b]) else slice(None)
        bed.kin_t_ns = np.concatenate(parts.t)[order]
        bed.kin_host_ns = np.concatenate(parts.host)[order]
        bed.kin_log_ns = np.concatenate(parts.log)[order]
        bed.kin = {c: np.concatenate(v)[order] for c, v in parts.cols.items()}
    for b in {*held, *columns}:
        bed = s.beds.setdefault(b, BedData(b))
        s.decode_errors += _muscles_in_sets(bed, held.get(b, []), columns.get(b, []))
    for name, data in s.metadata:  # a bed whose setup message was not recorded: the file's setup record
        if name.startswith(SETUP_METADATA_PREFIX):
            b = name[len(SETUP_METADATA_PREFIX) :]
            if b in s.beds and not s.beds[b].setups:
                rev = int(data.get("revision", "0") or 0)
                s.beds[b].setups.append(
                    _setup_seen(s.start_ns or 0, data.get("toml", ""), data.get("sha256", ""), rev, b)
                )
    return s


def _take_columns(s: Session, est: BedEstimates, kin_parts: dict[str, _Parts], series: bool) -> None:
    """One bed's recomputed estimates into the session: its kinematics, modes and time span."""
    t_batch = est.arrays["batch_log_time_ns"]
    if not len(t_batch):
        return
    s.ward = s.ward or est.ward
    bed = s.beds.get(est.bed)
    if bed is None:
        bed = s.beds[est.bed] = BedData(est.bed)
    bed.modes.update(int(m) for m in np.unique(est.arrays["batch_mode"]))
    lo, hi = int(t_batch.min()), int(t_batch.max())
    s.start_ns = lo if s.start_ns is None else min(s.start_ns, lo)
    s.end_ns = hi if s.end_ns is None else max(s.end_ns, hi)
    _add_kinematics(kin_parts.setdefault(est.bed, _Parts()), est, series)


def _read_stored(
    s: Session,
    files: list[Path],
    keep,
    parsed: dict[str, keys.ParsedKey | None],
    kin_parts: dict[str, _Parts],
    held: dict[str, list[RecordedMessage]],
    series: bool,
) -> None:
    """The messages the files hold (the muscle batches kept in ``held``, decoded later within the sets)."""
    for m in unique(read_messages(files, topic_filter=keep)):
        p = parsed[m.topic]
        assert p is not None
        t_log = m.log_time_ns
        s.start_ns = t_log if s.start_ns is None else min(s.start_ns, t_log)
        s.end_ns = t_log if s.end_ns is None else max(s.end_ns, t_log)
        if p.kind == "stream" and p.stream == keys.Stream.MUSCLES:
            held.setdefault(p.bed, []).append(m)  # decoded below, only within the sets
            continue
        try:
            msg = m.decode()
        except DecodeError:
            s.decode_errors += 1
            continue
        if p.kind == "service_event":
            s.events.append((t_log, msg))
            continue
        s.ward = s.ward or p.ward
        bed = s.beds.get(p.bed)
        if bed is None:
            bed = s.beds[p.bed] = BedData(p.bed)
        bed.modes.add(int(msg.header.mode))
        if p.stream == keys.Stream.KINEMATICS:
            parts = kin_parts.setdefault(p.bed, _Parts())
            t_dev = _array(msg.t_device_ns, np.int64)
            parts.t.append(t_dev)
            parts.host.append(_array(msg.t_host_ns, np.int64))
            parts.log.append(t_log - (t_dev[-1] - t_dev) if len(t_dev) else t_dev)
            for col, q in KIN_FIELDS.items() if series else ():
                parts.cols.setdefault(col, []).append(_array(getattr(msg, q), float))
        elif p.stream == keys.Stream.SUMMARY:
            kind = msg.WhichOneof("kind")
            if kind == "repetition":
                bed.reps.append(msg.repetition)
            elif kind == "set":
                bed.sets.append(msg.set)
                bed.set_log_ns[int(msg.set.set_index)] = t_log
        elif p.stream == keys.Stream.SETUP:
            if not bed.setups or bed.setups[-1].sha256 != msg.sha256:
                bed.setups.append(_setup_seen(t_log, msg.toml, msg.sha256, int(msg.revision), p.bed))
        elif p.stream == keys.Stream.ALARM:
            bed.alarms.append((t_log, msg))
