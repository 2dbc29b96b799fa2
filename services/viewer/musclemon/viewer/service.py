"""The viewer's bus side: subscribers that only enqueue, and one thread that decodes, records and alarms.

Callbacks put ``(what, key, payload, deleted, t_recv_ns)`` in one bounded
:class:`~musclemon.bus.worker.Inbox` that counts drops when it is full; they never block and never call
zenoh. :meth:`ViewerService.work` drains it (a :class:`~musclemon.bus.worker.Worker`), decodes each payload
with :func:`musclemon.contract.decode_for_key` (a :class:`DecodeError` is counted, logged on the ward's
Rerun log and skipped), feeds :class:`WardRecorder` and :class:`AlarmMonitor`, and on timers flushes to
Rerun, evaluates alarms, publishes them, refreshes tiles and the blueprint and reports its status.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from contextlib import ExitStack
from typing import Any

import numpy as np
import rerun as rr

from musclemon import keys
from musclemon.bedsetup import parse_setup
from musclemon.bus.service import Counters, make_status
from musclemon.bus.worker import Inbox, Worker
from musclemon.contract import decode_for_key, topic_for_key
from musclemon.errors import DecodeError, KeyParseError, SetupError
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.viewer import blueprint as bp
from musclemon.viewer import paths
from musclemon.viewer.alarms import AlarmChange, AlarmMonitor
from musclemon.viewer.config import ViewerConfig
from musclemon.viewer.ingest import MUSCLE_FORCE_ROW, WardRecorder
from musclemon.viewer.sinks import Sinks
from musclemon.viewer.tiles import status_markdown, tile_state

log = logging.getLogger("musclemon.viewer")

SERVICE = "viewer"
ACQUISITION = "acquisition"
ESTIMATOR = "estimator"


def max_forces_n() -> dict[str, float]:
    """F0 of each muscle (N), the paper's Table 1 as the model carries it."""
    from musclemon.model.patient_model import build_patient_model

    return {m.name: m.f0_n for m in build_patient_model(None).muscles}


class ViewerService:
    def __init__(self, session: Any, config: ViewerConfig, stop: threading.Event) -> None:
        self.session = session
        self.config = config
        self.stop = stop
        self.counters = Counters()
        self.started_ns = time.monotonic_ns()
        self.rec = rr.RecordingStream(config.application_id, recording_id=config.recording_id)
        self.recorder = WardRecorder(self.rec, config.ward, config.recorder)
        self.monitor = AlarmMonitor(config.alarms, max_forces_n())
        self.sinks = Sinks(config.sinks, self.rec)
        self.inbox: Inbox[tuple] = Inbox(config.queue_max, self.counters)
        self._worker = Worker(self.inbox, self._handle_item, stop, tick=self._timers, batch=2000, name="viewer")
        self._next_flush = self._next_detail = self._next_eval = self._next_status = self._next_tiles = 0.0
        self._shown: list[str] = []  # beds on the blueprint, in join order
        self._blueprint_key: tuple | None = None
        self._blueprint_due: float | None = None
        self._last_seen: dict[str, int] = {}  # bed -> monotonic ns of its latest data
        self._setup_asked: dict[str, float] = {}  # bed -> when its setup was last asked for (monotonic s)
        self._setup_known: set[str] = set()
        self._status_seq = 0
        self._alarm_seq = 0
        self.alarm_log: deque[AlarmChange] = deque(maxlen=1000)  # the latest changes (bounded over a shift)
        self._dirty_tiles: set[str] = set()
        if config.beds is not None:
            now = time.monotonic_ns()
            for b in config.beds:
                self._join(b, now, expected=True)

    # ---- set-up ----------------------------------------------------------------------------------

    def open_sinks(self) -> list[str]:
        self._blueprint_key = self._bp_key()
        lines = self.sinks.open(default_blueprint=self._blueprint())
        return lines

    def declare(self, stack: ExitStack) -> None:
        w, s = self.config.ward, self.session
        streams = (keys.Stream.KINEMATICS, keys.Stream.MUSCLES, keys.Stream.SUMMARY, keys.Stream.SETUP)
        for stream in streams:
            stack.enter_context(s.declare_subscriber(keys.stream_expr(w, stream), self._on_sample("data")))
        # A cue stands until it is cleared: a station opened late takes the cues still in the estimator's
        # publisher cache (raise, then clear, in their order), so a standing cue is on the tile at once.
        import zenoh.ext as zx

        stack.enter_context(
            zx.declare_advanced_subscriber(
                s,
                keys.stream_expr(w, keys.Stream.CUE),
                self._on_sample("data"),
                history=zx.HistoryConfig(detect_late_publishers=True),
            )
        )
        stack.enter_context(s.declare_subscriber(keys.bed_status_expr(w, ACQUISITION), self._on_sample("bed_status")))
        stack.enter_context(s.declare_subscriber(keys.service_status_expr(w, ESTIMATOR), self._on_sample("svc_status")))
        lv = s.liveliness()
        stack.enter_context(
            lv.declare_subscriber(keys.bed_alive_expr(w, ACQUISITION), self._on_sample("bed_alive"), history=True)
        )
        stack.enter_context(
            lv.declare_subscriber(keys.service_alive_expr(w, ESTIMATOR), self._on_sample("svc_alive"), history=True)
        )
        stack.enter_context(lv.declare_token(keys.service_alive_key(w, SERVICE, self.config.instance)))

    def close(self) -> None:
        try:
            self.recorder.flush()
        finally:
            self.sinks.close()

    # ---- callbacks (enqueue only) ----------------------------------------------------------------

    def _on_sample(self, what: str):
        import zenoh

        put = self.inbox.put

        def callback(sample: Any) -> None:
            deleted = sample.kind == zenoh.SampleKind.DELETE
            payload = b"" if deleted else sample.payload.to_bytes()
            put((what, str(sample.key_expr), payload, deleted, time.monotonic_ns()))

        return self.inbox.guard(callback)

    def _reply(self, reply: Any) -> None:
        ok = reply.ok
        if ok is None:
            self.counters.add("setup_query_errors")
            return
        self.inbox.put(("data", str(ok.key_expr), ok.payload.to_bytes(), False, time.monotonic_ns()))

    # ---- the work loop ---------------------------------------------------------------------------

    def work(self) -> None:
        """Handle messages and run the timers until ``stop``; then a last flush and evaluation."""
        while not self.stop.is_set():
            self._worker.step(0.02)
        self.recorder.flush()
        self._evaluate()

    def _timers(self) -> None:
        cfg, now = self.config, time.monotonic()
        if now >= self._next_flush:
            detail = now >= self._next_detail
            self.recorder.flush(detail=detail)
            self._next_flush = now + cfg.recorder.flush_period_s
            if detail:
                self._next_detail = now + cfg.recorder.detail_period_s
        if now >= self._next_tiles:  # the tiles' numbers and data age move on even when nothing else changes
            self._dirty_tiles.update(self._shown)
            self.recorder.log_clock(time.time_ns())
            self._next_tiles = now + cfg.tile_period_s
        if now >= self._next_eval:
            self._evaluate()
            self._next_eval = now + cfg.evaluate_period_s
            self._ask_missing_setups(now)
        if self._blueprint_due is not None and now >= self._blueprint_due:
            self._send_blueprint()
        if now >= self._next_status:
            self._publish_status()
            self._next_status = now + cfg.status_period_s
            dead = self.sinks.check()
            if dead:
                log.error("%s", dead)
                self.counters.add("sink_failures")

    def _handle_safely(self, item: tuple) -> None:
        """One message; a failure is counted and logged (first ten, then every 1000th), never fatal."""
        self._worker.handle(item)

    def _handle_item(self, item: tuple) -> None:
        self._handle(*item)

    def _handle(self, what: str, key: str, payload: bytes, deleted: bool, t_recv: int) -> None:
        self.counters.add("messages")
        try:
            parsed = keys.parse_key(key)
        except KeyParseError:
            self.counters.add("foreign_keys")
            return
        bed = parsed.bed
        if what in ("bed_alive", "svc_alive"):
            if what == "bed_alive" and bed is not None and self._wanted(bed):
                self._join(bed, t_recv)
                self.monitor.on_alive(bed, not deleted, t_recv)
                self._tile_dirty(bed)
            elif what == "svc_alive" and deleted and parsed.instance:
                self.monitor.on_estimator_gone(parsed.instance)
            return
        try:
            msg = decode_for_key(key, payload)
        except DecodeError as exc:
            self._decode_error(exc)
            return
        if what == "svc_status":
            self.monitor.on_estimator_status(parsed.instance or "?", list(msg.beds), t_recv)
            return
        if bed is None or not self._wanted(bed):
            return
        self._join(bed, t_recv)
        if what == "bed_status":
            self.monitor.on_bed_status(bed, msg, t_recv)
            return
        mode = msg.header.mode
        data_stream = parsed.stream in (keys.Stream.KINEMATICS, keys.Stream.MUSCLES, keys.Stream.SUMMARY)
        if data_stream and self.recorder.note_mode(bed, mode):
            self.monitor.on_mode(bed, mode, t_recv)
            self._blueprint_changed()
            self._tile_dirty(bed)
        now_wall = time.time_ns()
        if parsed.stream == keys.Stream.KINEMATICS:
            self.counters.add("samples", self.recorder.add_kinematics(bed, msg, now_wall))
            self.monitor.on_kinematics(bed, np.asarray(msg.flags, dtype=np.uint32), t_recv)
            self._last_seen[bed] = t_recv
        elif parsed.stream == keys.Stream.MUSCLES:
            if self.recorder.add_muscles(bed, msg, now_wall):
                force = self.recorder.last_muscle_values[MUSCLE_FORCE_ROW]
                self.monitor.on_muscles(bed, paths.MUSCLES, force, np.asarray(msg.solver_status), t_recv)
            self._last_seen[bed] = t_recv
        elif parsed.stream == keys.Stream.SUMMARY:
            self.recorder.add_summary(bed, msg)
            self._tile_dirty(bed)
        elif parsed.stream == keys.Stream.SETUP:
            self._setup(bed, msg)
        elif parsed.stream == keys.Stream.CUE:
            self.recorder.add_cue(bed, msg)
            self._tile_dirty(bed)

    def _decode_error(self, exc: DecodeError) -> None:
        n = self.counters.get("decode_errors") + 1
        self.counters.add("decode_errors")
        if n <= 10 or n % 1000 == 0:
            log.warning("decode error %d: %s", n, exc)
            self.recorder.log_ward(f"decode error #{n}: {exc}", "WARN", time.time_ns())

    def _setup(self, bed: str, msg: pb.Setup) -> None:
        try:
            setup = parse_setup(msg.toml, source=f"setup of bed {bed}")
        except SetupError as exc:
            self.counters.add("bad_setups")
            log.warning("bed %s: setup refused: %s", bed, exc)
            self.recorder.log_ward(f"bed {bed}: setup refused: {exc}", "WARN", time.time_ns())
            return
        self.recorder.set_setup(bed, setup, msg.sha256 or setup.digest())
        self._setup_known.add(bed)

    # ---- beds ------------------------------------------------------------------------------------

    def _wanted(self, bed: str) -> bool:
        return self.config.beds is None or bed in self.config.beds

    def _join(self, bed: str, now_ns: int, *, expected: bool = False) -> None:
        self.monitor.add_bed(bed, now_ns, expected=expected)
        if self.recorder.add_bed(bed):
            self._shown.append(bed)
            self._blueprint_changed()
            self._tile_dirty(bed)
            self.recorder.log_ward(f"bed {bed} joined", "INFO", time.time_ns())
            self.counters.add("beds_joined")
        if bed not in self._setup_asked:
            self._ask_setup(bed)

    def _ask_setup(self, bed: str) -> None:
        if self.session is None:
            return
        self._setup_asked[bed] = time.monotonic()
        self.counters.add("setup_queries")
        try:
            self.session.get(
                keys.setup_key(self.config.ward, bed),
                self.inbox.guard(self._reply),
                timeout=self.config.setup_timeout_s,
            )
        except Exception as exc:  # a closed session during shutdown
            log.debug("setup query of bed %s failed: %s", bed, exc)

    def _ask_missing_setups(self, now: float) -> None:
        """A shown bed whose setup has not come is asked for again: one query can miss (a router that has
        not yet told this session of the acquisition's queryable); without it the arm has the default
        geometry, not the patient's."""
        for bed in self._shown:
            if bed not in self._setup_known and now - self._setup_asked.get(bed, 0.0) >= self.config.setup_retry_s:
                self._ask_setup(bed)

    def _forget(self, now_ns: int) -> None:
        if self.config.beds is not None:  # a listed bed stays, offline or not
            return
        limit = self.config.forget_after_s * 1e9
        for bed in list(self._shown):
            if self.monitor.online(bed):
                continue
            last = self._last_seen.get(bed, self.monitor.added_ns(bed, now_ns))
            if now_ns - last > limit:
                for change in self.monitor.remove_bed(bed):
                    self._announce(change)
                self.recorder.remove_bed(bed)
                self._shown.remove(bed)
                self._last_seen.pop(bed, None)
                self._setup_asked.pop(bed, None)
                self._setup_known.discard(bed)
                self.recorder.log_ward(f"bed {bed} left (offline and silent)", "INFO", time.time_ns())
                self.counters.add("beds_left")
                self._blueprint_changed()

    # ---- alarms, tiles, blueprint, status --------------------------------------------------------

    def _evaluate(self) -> None:
        now = time.monotonic_ns()
        self._forget(now)
        for change in self.monitor.evaluate(now):
            self._announce(change)
            self._tile_dirty(change.bed)
        for bed in list(self._dirty_tiles):
            self._write_tile(bed)
        self._dirty_tiles.clear()

    def _tile_dirty(self, bed: str) -> None:
        self._dirty_tiles.add(bed)

    @staticmethod
    def _bed_time_ns(bed: str) -> int:
        """Time of a bed's alarm and tile rows: now (replayed data is shifted onto now as well)."""
        return time.time_ns()

    def _announce(self, change: AlarmChange) -> None:
        self.alarm_log.append(change)
        self.counters.add("alarms_raised" if change.active else "alarms_cleared")
        (log.warning if change.active else log.info)("bed %s %s", change.bed, change.log_line())
        if self.recorder.has_bed(change.bed):
            self.recorder.log_alarm(change, self._bed_time_ns(change.bed))
        if self.config.publish_alarms and self.session is not None:
            msg = change.to_message(
                ward=self.config.ward, source=f"{SERVICE}/{self.config.instance}", batch_seq=self._alarm_seq
            )
            self._alarm_seq += 1
            key = keys.alarm_key(self.config.ward, change.bed)
            try:
                self.session.put(key, codec.encode(msg), encoding=topic_for_key(key).encoding)
                self.counters.add("alarms_published")
            except Exception as exc:
                self.counters.add("publish_errors")
                log.warning("cannot publish alarm on %s: %s", key, exc)

    def _write_tile(self, bed: str) -> None:
        if not self.recorder.has_bed(bed):
            return
        alarms = [(spec.priority.name, spec.title, text) for spec, text, _ in self.monitor.active(bed)]
        now = self._bed_time_ns(bed)
        facts = dict(
            mode=self.recorder.mode_name(bed),
            alarms=alarms,
            online=self.monitor.online(bed),
            stopped=self.monitor.stopped(bed),
            latest=self.recorder.latest(bed),
            now_ns=now,
            cues=self.recorder.cues(bed),
        )
        md = status_markdown(bed, rep=self.recorder.last_rep(bed), set_summary=self.recorder.last_set(bed), **facts)
        self.recorder.set_state_color(bed, tile_state(**facts).color, now)
        self.recorder.set_status(bed, md, now)

    def _bp_key(self) -> tuple:
        return tuple((b, self.recorder.mode_name(b)) for b in sorted(self._shown, key=bp.bed_sort_key))

    def _blueprint(self) -> Any:
        return bp.build_blueprint(
            self.config.ward, [bp.BedView(b, m) for b, m in self._bp_key()], tile_plots=self.config.tile_plots
        )

    def _blueprint_changed(self) -> None:
        if self._blueprint_due is None:
            self._blueprint_due = time.monotonic() + self.config.blueprint_debounce_s

    def _send_blueprint(self) -> None:
        self._blueprint_due = None
        key = self._bp_key()
        if key == self._blueprint_key:
            return
        self._blueprint_key = key
        self.rec.send_blueprint(self._blueprint(), make_active=True, make_default=True)
        self.counters.add("blueprints_sent")

    def shown_beds(self) -> list[str]:
        return sorted(self._shown, key=bp.bed_sort_key)

    def _publish_status(self) -> None:
        c = self.counters
        c.set_gauge("beds", len(self._shown))
        c.set_gauge("queue", self.inbox.qsize())
        active = sum(len(self.monitor.active(b)) for b in self._shown)
        c.set_gauge("active_alarms", active)
        level = pb.LEVEL_WARNING if c.get("queue_drops") or c.get("sink_failures") else pb.LEVEL_INFO
        msg = make_status(
            ward=self.config.ward,
            service=SERVICE,
            instance=self.config.instance,
            counters=c,
            started_ns=self.started_ns,
            level=level,
            beds=self.shown_beds(),
            batch_seq=self._status_seq,
            text=f"{len(self._shown)} beds shown, {active} active alarms",
        )
        self._status_seq += 1
        key = keys.service_status_key(self.config.ward, SERVICE, self.config.instance)
        try:
            self.session.put(key, codec.encode(msg), encoding=topic_for_key(key).encoding)
        except Exception as exc:
            log.debug("status not published: %s", exc)
