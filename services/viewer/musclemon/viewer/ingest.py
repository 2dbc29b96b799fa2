"""Decoded bus messages → Rerun: one :class:`WardRecorder` per ward, writing to an explicit recording.

Batches are buffered per bed and sent with ``send_columns`` every ``flush_period_s`` (one time column
shared by every entity of a bed), so the cost per message stays small when 40 beds stream at once
(docs/benchmarks.md, viewer section). Styling (series names and colours) is logged once per bed as
static data. The overview series and the 3-D arm are decimated on a time grid (:mod:`.downsample`);
the detail series keep ``detail_rate_hz`` (default 20 Hz; 0 keeps every sample).

Replayed data (header.mode == GENERATION_MODE_REPLAY) is shifted onto the present on the ``time``
timeline, so it plays alongside live beds, and keeps its recorded host time on ``recorded_time``
(ADR 0061); its tile says REPLAYED.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import rerun as rr

from musclemon.bedsetup import BedSetup
from musclemon.messages import musclemon_pb2 as pb
from musclemon.messages.batches import muscle_arrays
from musclemon.viewer import paths
from musclemon.viewer.alarms import AlarmChange
from musclemon.viewer.arm import ArmDrawer, activation_colors, activation_scale
from musclemon.viewer.config import RecorderSettings
from musclemon.viewer.downsample import Decimator
from musclemon.viewer.tiles import Latest, clock_color, clock_markdown, local_clock, status_markdown

__all__ = ["WardRecorder", "group_mean", "scalar_columns", "status_markdown"]

log = logging.getLogger(__name__)

_N_MUSCLES = len(paths.MUSCLES)
_MUSCLE_INDEX = {m: i for i, m in enumerate(paths.MUSCLES)}
_FLEXOR_MASK = np.array([m in paths.FLEXORS for m in paths.MUSCLES])
_EXTENSOR_MASK = np.array([m in paths.EXTENSORS for m in paths.MUSCLES])
_GROUP_MASKS = [np.array([m in paths.GROUPS[g] for m in paths.MUSCLES]) for g in sorted(paths.GROUPS)]
_KIN_FIELDS = [f for _, f, _, _, _ in paths.KINEMATICS_SERIES]
_MUSCLE_FIELDS = [f for _, f, _ in paths.MUSCLE_SERIES]
_ACTIVATION = _MUSCLE_FIELDS.index("activation")
MUSCLE_FORCE_ROW = _MUSCLE_FIELDS.index("force_n")
"""Row of :attr:`WardRecorder.last_muscle_values` holding F_mt, (7, n) in MUSCLES order."""


def muscle_values(msg: pb.MuscleBatch) -> np.ndarray:
    """A MuscleBatch as the viewer's (fields, muscles, n) array: rows in ``paths.MUSCLE_SERIES`` order,
    muscles in ``paths.MUSCLES`` order, matched by name (a muscle the batch lacks is NaN)."""
    n = len(msg.seq)
    vals = np.full((len(_MUSCLE_FIELDS), _N_MUSCLES, n), np.nan)
    arrays = muscle_arrays(msg, _MUSCLE_FIELDS)
    for k, name in enumerate(msg.muscle_names):
        j = _MUSCLE_INDEX.get(name)
        if j is not None:
            for i, f in enumerate(_MUSCLE_FIELDS):
                vals[i, j] = arrays[f][:, k]
    return vals


MODE_NAMES = {
    pb.GENERATION_MODE_UNSPECIFIED: "unknown",
    pb.GENERATION_MODE_LIVE: "live",
    pb.GENERATION_MODE_REPLAY: "replay",
    pb.GENERATION_MODE_DEMO: "demo",
    pb.GENERATION_MODE_TEST: "test",
}


@dataclass
class _BedState:
    bed: str
    mode: int = pb.GENERATION_MODE_UNSPECIFIED
    kin: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)  # (t_ns, values, power)
    mus: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # (t_ns, (fields, 7, n))
    kin_held: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)  # detail, not yet sent
    mus_held: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    velocity_held: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # (t_ns, (k, 4) groups)
    kin_detail: Decimator = field(default_factory=lambda: Decimator(0))
    mus_detail: Decimator = field(default_factory=lambda: Decimator(0))
    kin_overview: Decimator = field(default_factory=lambda: Decimator(0))
    mus_overview: Decimator = field(default_factory=lambda: Decimator(0))
    arm_decimator: Decimator = field(default_factory=lambda: Decimator(0))
    last_theta: tuple[int, float] | None = None  # (t_ns, θ rad)
    last_activation: np.ndarray = field(default_factory=lambda: np.full(_N_MUSCLES, np.nan))
    host_minus_device_ns: int | None = None
    arm: ArmDrawer | None = None
    setup_digest: str = ""
    last_rep: pb.RepetitionSummary | None = None
    last_set: pb.SetSummary | None = None
    cues: dict[int, pb.Cue] = field(default_factory=dict)  # standing set-end cues by kind
    status_text: str = ""
    state_color: tuple[int, int, int] | None = None
    latest: Latest | None = None  # the newest sample sent to Rerun (what the tiles show)
    samples: int = 0
    offset_ns: int = 0  # display time − recorded host time (0 unless replayed)
    path: dict[str, str] = field(default_factory=dict)  # entity paths of this bed, built once


RECORDED_TIMELINE = "recorded_time"
"""Second timeline of replayed beds: the host time the data was recorded at."""
REPLAY_RESYNC_NS = 30_000_000_000
"""A replayed stream whose shifted time strays this far from now (seek, loop, new file) is re-shifted."""


class _ArrowBatch:
    """A ready arrow array with its component descriptor (rerun's ComponentBatchLike protocol)."""

    __slots__ = ("_array", "_descriptor")

    def __init__(self, descriptor: object, array: pa.Array) -> None:
        self._descriptor = descriptor
        self._array = array

    def as_arrow_array(self) -> pa.Array:
        return self._array

    def component_descriptor(self) -> object:
        return self._descriptor


_SCALARS_DESCRIPTOR = next(iter(rr.Scalars.columns(scalars=np.zeros(1)))).component_descriptor()


def scalar_columns(values: np.ndarray) -> list[rr.ComponentColumn]:
    """``rr.Scalars.columns(scalars=values)`` for (n,) or (n, k) float arrays, without its per-call checks.

    Same arrow layout (one row of k float64 per sample); about 10x cheaper, which matters at 40 beds
    (docs/benchmarks.md, viewer section). tests/viewer/test_viewer_units.py checks it against rerun's own.
    """
    v = np.ascontiguousarray(values, dtype=np.float64)
    n = v.shape[0]
    k = 1 if v.ndim == 1 else int(np.prod(v.shape[1:]))
    offsets = np.arange(0, n * k + 1, k, dtype=np.int32)
    return [
        rr.ComponentColumn(
            _SCALARS_DESCRIPTOR, _ArrowBatch(_SCALARS_DESCRIPTOR, pa.array(v.reshape(-1))), offsets=offsets
        )
    ]


def _bed_paths(ward: str, bed: str) -> dict[str, str]:
    p = {"power": paths.power_path(ward, bed)}
    p.update({f"kin/{leaf}": paths.kinematics_path(ward, bed, leaf) for leaf, *_ in paths.KINEMATICS_SERIES})
    p.update({f"mus/{leaf}": paths.muscle_path(ward, bed, leaf) for leaf, *_ in paths.MUSCLE_SERIES})
    p["mus/group_power_w"] = paths.muscle_path(ward, bed, "group_power_w")
    p.update(
        {f"ov/{leaf}": paths.overview_path(ward, bed, leaf) for leaf in ("theta_deg", "rope_force_n", "group_velocity")}
    )
    p.update(
        {
            f"arm/{part}": paths.arm_path(ward, bed, part)
            for part in ("bones", "muscles", "band", "labels", "leaders", "scale")
        }
    )
    return p


def _times(t_ns: np.ndarray) -> rr.TimeColumn:
    return rr.TimeColumn(paths.TIMELINE, timestamp=np.asarray(t_ns, dtype=np.int64).astype("datetime64[ns]"))


def _indexes(t_ns: np.ndarray, offset_ns: int) -> list[rr.TimeColumn]:
    """``time`` (display) and, for shifted (replayed) data, ``recorded_time``."""
    idx = [_times(t_ns)]
    if offset_ns:
        idx.append(rr.TimeColumn(RECORDED_TIMELINE, timestamp=(t_ns - offset_ns).astype("datetime64[ns]")))
    return idx


class WardRecorder:
    """Writes one ward's beds into ``rec`` (an explicit ``rr.RecordingStream``, never the global one).

    Not thread-safe: call it from the viewer's one processing thread.
    """

    def __init__(self, rec: rr.RecordingStream, ward: str, settings: RecorderSettings | None = None) -> None:
        self.rec = rec
        self.ward = ward
        self.settings = settings or RecorderSettings()
        self._beds: dict[str, _BedState] = {}
        self.rows_sent = 0
        self.last_muscle_values = np.zeros((len(_MUSCLE_FIELDS), _N_MUSCLES, 0))
        """(fields, 7, n) values of the latest muscle batch (fields in MUSCLE_SERIES order)."""

    # ---- beds ------------------------------------------------------------------------------------

    @property
    def beds(self) -> list[str]:
        return list(self._beds)

    def has_bed(self, bed: str) -> bool:
        return bed in self._beds

    def mode_name(self, bed: str) -> str:
        b = self._beds.get(bed)
        return MODE_NAMES.get(b.mode, "unknown") if b else "unknown"

    def add_bed(self, bed: str) -> bool:
        """Start showing ``bed``: log its styling (static). Returns True if it is new."""
        if bed in self._beds:
            return False
        s = self.settings
        st = _BedState(
            bed=bed,
            kin_detail=Decimator.from_rate(s.detail_rate_hz),
            mus_detail=Decimator.from_rate(s.detail_rate_hz),
            kin_overview=Decimator.from_rate(s.overview_rate_hz),
            mus_overview=Decimator.from_rate(s.overview_rate_hz),
            arm_decimator=Decimator.from_rate(s.arm_rate_hz),
        )
        st.path = _bed_paths(self.ward, bed)
        self._beds[bed] = st
        self._log_styling(bed)
        return True

    def remove_bed(self, bed: str) -> None:
        """Stop showing ``bed`` (its recorded data stays in the recording)."""
        self.flush_bed(bed)
        self._beds.pop(bed, None)

    def _log_styling(self, bed: str) -> None:
        w, rec = self.ward, self.rec
        muscle_style = rr.SeriesLines(names=list(paths.MUSCLES), colors=list(paths.MUSCLE_COLORS))
        for leaf, _, _, title, color in paths.KINEMATICS_SERIES:
            rec.log(paths.kinematics_path(w, bed, leaf), rr.SeriesLines(names=[title], colors=[color]), static=True)
        rec.log(paths.power_path(w, bed), rr.SeriesLines(names=["band"], colors=[paths.POWER_COLORS[0]]), static=True)
        rec.log(
            paths.muscle_path(w, bed, "group_power_w"),
            rr.SeriesLines(names=list(paths.POWER_NAMES[1:]), colors=list(paths.POWER_COLORS[1:])),
            static=True,
        )
        for leaf, _, _ in paths.MUSCLE_SERIES:
            rec.log(paths.muscle_path(w, bed, leaf), muscle_style, static=True)
        rec.log(
            paths.overview_path(w, bed, "theta_deg"),
            rr.SeriesLines(names=["θ (deg)"], colors=[paths.ANGLE_COLOR], widths=[2.0]),
            static=True,
        )
        rec.log(
            paths.overview_path(w, bed, "rope_force_n"),
            rr.SeriesLines(names=["|F| (N)"], colors=[paths.FORCE_COLOR], widths=[2.0]),
            static=True,
        )
        groups = sorted(paths.GROUPS)
        rec.log(
            paths.overview_path(w, bed, "group_velocity"),
            rr.SeriesLines(
                names=[paths.GROUP_NAMES[g] for g in groups], colors=[paths.GROUP_COLORS[g] for g in groups]
            ),
            static=True,
        )
        pos, colors, labels = activation_scale()
        rec.log(
            paths.arm_path(w, bed, "scale"),
            rr.Points3D(pos, colors=colors, radii=[0.012], labels=labels, show_labels=True),
            static=True,
        )
        rec.log(
            paths.velocity_loss_path(w, bed),
            rr.SeriesPoints(names=["velocity loss (%)"], colors=[paths.VELOCITY_LOSS_COLOR], marker_sizes=[4.0]),
            static=True,
        )

    def _state(self, bed: str) -> _BedState:
        st = self._beds.get(bed)
        if st is None:
            self.add_bed(bed)
            st = self._beds[bed]
        return st

    def note_mode(self, bed: str, mode: int) -> bool:
        """Record the generation mode of the bed's latest message; True if it changed."""
        st = self._state(bed)
        if st.mode == mode:
            return False
        st.mode = int(mode)
        return True

    # ---- messages --------------------------------------------------------------------------------

    def display_offset_ns(self, bed: str) -> int:
        st = self._beds.get(bed)
        return st.offset_ns if st else 0

    def _shift(self, st: _BedState, t_host: np.ndarray, now_ns: int | None) -> np.ndarray:
        if st.mode != pb.GENERATION_MODE_REPLAY or now_ns is None:
            st.offset_ns = 0
            return t_host
        if st.offset_ns == 0 or abs(int(t_host[-1]) + st.offset_ns - now_ns) > REPLAY_RESYNC_NS:
            st.offset_ns = now_ns - int(t_host[-1])
            for d in (st.kin_detail, st.mus_detail, st.kin_overview, st.mus_overview, st.arm_decimator):
                d.reset()
        return t_host + st.offset_ns

    def add_kinematics(self, bed: str, msg: pb.KinematicsBatch, now_ns: int | None = None) -> int:
        """Buffer a kinematics batch; returns its number of samples.

        ``now_ns`` (UTC ns) is needed for replayed data only: it anchors the shift onto the present.
        """
        st = self._state(bed)
        n = len(msg.seq)
        if n == 0:
            return 0
        t = self._shift(st, np.asarray(msg.t_host_ns, dtype=np.int64), now_ns)
        vals = np.empty((len(_KIN_FIELDS), n))
        for i, (f, (_, _, scale, _, _)) in enumerate(zip(_KIN_FIELDS, paths.KINEMATICS_SERIES, strict=True)):
            vals[i] = np.fromiter(getattr(msg, f), dtype=float, count=n) * scale
        power = np.fromiter(msg.rope_power_w, dtype=float, count=n)
        st.kin.append((t, vals, power))
        st.last_theta = (int(t[-1]), float(msg.theta_rad[-1]))
        st.host_minus_device_ns = int(t[-1]) - int(msg.t_device_ns[-1])
        st.samples += n
        return n

    def add_muscles(self, bed: str, msg: pb.MuscleBatch, now_ns: int | None = None) -> int:
        """Buffer a muscle batch (muscles matched by name; a missing muscle is NaN)."""
        st = self._state(bed)
        n = len(msg.seq)
        if n == 0:
            return 0
        t = self._shift(st, np.asarray(msg.t_host_ns, dtype=np.int64), now_ns)
        vals = muscle_values(msg)
        st.mus.append((t, vals))
        self.last_muscle_values = vals
        act = vals[_ACTIVATION, :, -1]
        st.last_activation = np.where(np.isfinite(act), act, st.last_activation)
        return n

    def add_summary(self, bed: str, msg: pb.Summary) -> None:
        """A repetition's velocity loss goes to its series at the rep's end (host time)."""
        st = self._state(bed)
        kind = msg.WhichOneof("kind")
        if kind == "repetition":
            rep = msg.repetition
            st.last_rep = rep
            if st.host_minus_device_ns is not None:
                t_ns = rep.t_end_device_ns + st.host_minus_device_ns
            else:
                t_ns = msg.header.publish_time_ns + st.offset_ns
            self.rec.send_columns(
                paths.velocity_loss_path(self.ward, bed),
                indexes=[_times(np.array([t_ns]))],
                columns=scalar_columns(np.array([rep.velocity_loss_pct])),
            )
            self.rows_sent += 1
        elif kind == "set":
            st.last_set = msg.set

    def add_cue(self, bed: str, msg: pb.Cue) -> None:
        """A set-end cue raised (it stands on the tile) or cleared (it goes)."""
        st = self._state(bed)
        if msg.active:
            st.cues[msg.kind] = msg
        elif msg.kind in st.cues and st.cues[msg.kind].raised_t_device_ns == msg.raised_t_device_ns:
            del st.cues[msg.kind]

    def cues(self, bed: str) -> list[pb.Cue]:
        """The bed's standing set-end cues."""
        st = self._beds.get(bed)
        return list(st.cues.values()) if st else []

    def set_setup(self, bed: str, setup: BedSetup | None, digest: str = "") -> None:
        """The bed's setup (for the 3-D arm's geometry); a new digest rebuilds the arm."""
        st = self._state(bed)
        if st.arm is None or digest != st.setup_digest:
            st.arm = _arm_for(setup, digest)
            st.setup_digest = digest

    def arm_source(self, bed: str) -> str:
        st = self._beds.get(bed)
        return st.arm.source if st and st.arm else ""

    def log_alarm(self, change: AlarmChange, t_ns: int) -> None:
        """One alarm change as a TextLog row (level by priority) on the bed's alarm entity."""
        self.rec.send_columns(
            paths.alarms_path(self.ward, change.bed),
            indexes=[_times(np.array([t_ns]))],
            # The ward's local clock in the row (the table's time column is UTC), after the line's usual start.
            columns=rr.TextLog.columns(text=[f"{change.log_line()} (at {local_clock(t_ns)})"], level=[change.level]),
        )
        self.rows_sent += 1

    def log_ward(self, text: str, level: str, t_ns: int) -> None:
        self.rec.send_columns(
            paths.ward_log_path(self.ward),
            indexes=[_times(np.array([t_ns]))],
            columns=rr.TextLog.columns(text=[text], level=[level]),
        )

    def set_status(self, bed: str, markdown: str, t_ns: int) -> bool:
        """Write the tile's status document if its text changed; True if written."""
        st = self._state(bed)
        if markdown == st.status_text:
            return False
        st.status_text = markdown
        self.rec.set_time(paths.TIMELINE, timestamp=np.datetime64(int(t_ns), "ns"))
        self.rec.log(paths.status_path(self.ward, bed), rr.TextDocument(markdown, media_type="text/markdown"))
        return True

    def set_state_color(self, bed: str, color: tuple[int, int, int], t_ns: int) -> bool:
        """Fill the tile's state strip with ``color`` if it changed; True if written."""
        st = self._state(bed)
        if color == st.state_color:
            return False
        st.state_color = color
        self.rec.set_time(paths.TIMELINE, timestamp=np.datetime64(int(t_ns), "ns"))
        self.rec.log(paths.state_path(self.ward, bed), _solid(color))
        return True

    def log_clock(self, t_ns: int) -> None:
        """The station clock (words and colour code) at ``t_ns``: shows how far behind a browser is."""
        rec = self.rec
        rec.set_time(paths.TIMELINE, timestamp=np.datetime64(int(t_ns), "ns"))
        rec.log(paths.clock_path(self.ward, "text"), rr.TextDocument(clock_markdown(t_ns), media_type="text/markdown"))
        # An image keeps its exact colour (a bar's fill is blended): a test reads the second back from it.
        code = np.broadcast_to(np.asarray(clock_color(t_ns), dtype=np.uint8), (2, 16, 3)).copy()
        rec.log(paths.clock_path(self.ward, "code"), rr.Image(code, color_model="RGB"))

    def latest(self, bed: str) -> Latest | None:
        """The newest kinematics sample sent to Rerun for ``bed`` (display time, angle, force)."""
        st = self._beds.get(bed)
        return st.latest if st else None

    def last_rep(self, bed: str) -> pb.RepetitionSummary | None:
        st = self._beds.get(bed)
        return st.last_rep if st else None

    def last_set(self, bed: str) -> pb.SetSummary | None:
        st = self._beds.get(bed)
        return st.last_set if st else None

    # ---- flushing --------------------------------------------------------------------------------

    def flush(self, *, detail: bool = True) -> None:
        """Send what is buffered: the overview every call, the detail series only if ``detail`` (the
        browser pays per chunk it ingests, so the detail tabs' series may be sent less often)."""
        for bed in list(self._beds):
            self.flush_bed(bed, detail=detail)

    def flush_bed(self, bed: str, *, detail: bool = True) -> None:
        st = self._beds.get(bed)
        if st is None:
            return
        if st.kin:
            self._flush_kinematics(bed, st)
        if st.mus:
            self._flush_muscles(bed, st)
        if detail:
            self._send_kinematics_detail(st)
            self._send_muscles_detail(st)
            self._draw_arm(bed, st)

    def _flush_kinematics(self, bed: str, st: _BedState) -> None:
        t = np.concatenate([k[0] for k in st.kin])
        vals = np.concatenate([k[1] for k in st.kin], axis=1)
        power = np.concatenate([k[2] for k in st.kin])
        st.kin.clear()
        rec = self.rec
        st.latest = Latest(int(t[-1]), float(vals[0, -1]), float(vals[2, -1]))
        keep = st.kin_detail.select(t)
        if keep.size:
            st.kin_held.append((t[keep], vals[:, keep], power[keep]))
        ov = st.kin_overview.select(t)
        if ov.size:
            idx = _indexes(t[ov], st.offset_ns)
            rec.send_columns(st.path["ov/theta_deg"], indexes=idx, columns=scalar_columns(vals[0, ov]))
            rec.send_columns(st.path["ov/rope_force_n"], indexes=idx, columns=scalar_columns(vals[2, ov]))

    def _send_kinematics_detail(self, st: _BedState) -> None:
        if not st.kin_held:
            return
        t = np.concatenate([k[0] for k in st.kin_held])
        vals = np.concatenate([k[1] for k in st.kin_held], axis=1)
        power = np.concatenate([k[2] for k in st.kin_held])
        st.kin_held.clear()
        rec = self.rec
        idx = _indexes(t, st.offset_ns)
        for i, (leaf, _, _, _, _) in enumerate(paths.KINEMATICS_SERIES):
            rec.send_columns(st.path["kin/" + leaf], indexes=idx, columns=scalar_columns(vals[i]))
        rec.send_columns(st.path["power"], indexes=idx, columns=scalar_columns(power))
        self.rows_sent += int(t.size)

    def _flush_muscles(self, bed: str, st: _BedState) -> None:
        t = np.concatenate([m[0] for m in st.mus])
        vals = np.concatenate([m[1] for m in st.mus], axis=2)  # (fields, 7, n)
        st.mus.clear()
        keep = st.mus_detail.select(t)
        if keep.size:
            st.mus_held.append((t[keep], vals[:, :, keep]))
        ov = st.mus_overview.select(t)
        if ov.size:  # shown on no tile: sent with the detail series
            v = vals[_MUSCLE_FIELDS.index("fiber_velocity_m_s")][:, ov]
            st.velocity_held.append((t[ov], np.stack([group_mean(v, m) for m in _GROUP_MASKS]).T))

    def _send_muscles_detail(self, st: _BedState) -> None:
        if st.velocity_held:
            t = np.concatenate([v[0] for v in st.velocity_held])
            groups = np.concatenate([v[1] for v in st.velocity_held])
            st.velocity_held.clear()
            self.rec.send_columns(
                st.path["ov/group_velocity"], indexes=_indexes(t, st.offset_ns), columns=scalar_columns(groups)
            )
        if not st.mus_held:
            return
        t = np.concatenate([m[0] for m in st.mus_held])
        vals = np.concatenate([m[1] for m in st.mus_held], axis=2)
        st.mus_held.clear()
        rec = self.rec
        idx = _indexes(t, st.offset_ns)
        for i, (leaf, _, _) in enumerate(paths.MUSCLE_SERIES):
            rec.send_columns(st.path["mus/" + leaf], indexes=idx, columns=scalar_columns(vals[i].T))
        p = vals[_MUSCLE_FIELDS.index("active_power_w")] + vals[_MUSCLE_FIELDS.index("passive_power_w")]
        gp = np.stack([np.nansum(p[_FLEXOR_MASK], axis=0), np.nansum(p[_EXTENSOR_MASK], axis=0)])
        rec.send_columns(st.path["mus/group_power_w"], indexes=idx, columns=scalar_columns(gp.T))
        self.rows_sent += int(t.size)

    def _draw_arm(self, bed: str, st: _BedState) -> None:
        if st.last_theta is None:
            return
        t_ns, theta = st.last_theta
        if st.arm_decimator.select(np.array([t_ns])).size == 0:
            return
        if st.arm is None:
            st.arm = _arm_for(None, "")
        frame = st.arm.frame(theta)
        rec = self.rec
        rec.set_time(paths.TIMELINE, timestamp=np.datetime64(t_ns, "ns"))
        rec.log(st.path["arm/bones"], rr.LineStrips3D(frame.bones, colors=[paths.BONE_COLOR], radii=[0.008]))
        act = np.array([st.last_activation[_MUSCLE_INDEX[n]] for n in frame.muscle_names])
        colors = activation_colors(act)
        rec.log(st.path["arm/muscles"], rr.LineStrips3D(frame.muscles, colors=colors, radii=[0.005]))
        # Names in a column with leader lines: labels on the strips themselves pile up along the humerus.
        names = [f"{n} a={a:.2f}" if np.isfinite(a) else n for n, a in zip(frame.muscle_names, act, strict=True)]
        rec.log(
            st.path["arm/labels"],
            rr.Points3D(frame.label_at, colors=colors, radii=[0.006], labels=names, show_labels=True),
        )
        rec.log(st.path["arm/leaders"], rr.LineStrips3D(frame.leaders, colors=[(150, 150, 150)], radii=[0.001]))
        rec.log(st.path["arm/band"], rr.LineStrips3D([frame.band], colors=[paths.BAND_COLOR], radii=[0.003]))


def _solid(color: tuple[int, int, int]) -> rr.BarChart:
    """One bar filling its view in ``color``: a colour the web viewer draws with its plot painter (no font,
    no GPU view of its own, which software rendering pays for per frame)."""
    return rr.BarChart(np.array([1.0]), color=color)


_ARMS: dict[str, ArmDrawer] = {}


def _arm_for(setup: BedSetup | None, digest: str) -> ArmDrawer:
    """One drawer (and its frame cache) per distinct setup: beds with equal setups share it."""
    arm = _ARMS.get(digest)
    if arm is None:
        if len(_ARMS) > 256:
            _ARMS.clear()
        arm = _ARMS[digest] = ArmDrawer(setup)
    return arm


def group_mean(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Mean over the muscles of ``mask`` (Fig. 13: a group's velocity is its muscles' average).

    Parameters
    ----------
    values : (7, n) ndarray in MUSCLES order; NaN for a muscle the batch lacked.
    mask : (7,) bool ndarray selecting the group.

    Returns
    -------
    (n,) ndarray; NaN where every muscle of the group is NaN.
    """
    sel = values[mask]
    ok = np.isfinite(sel)
    cnt = ok.sum(axis=0)
    total = np.where(ok, sel, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, total / np.maximum(cnt, 1), np.nan)
