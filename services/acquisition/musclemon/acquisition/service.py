"""The acquisition's service: one thread reads the serial port, batches, publishes and answers queries.

:func:`serve` opens the session, declares the bed's bus (:class:`~.publisher.BedBus`) and runs
:meth:`Acquisition.step` until stop; setup and commands are :mod:`.commands`, the status a
:class:`~musclemon.bus.service.Periodic`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from musclemon.acquisition.clock import ClockMapper, WallAnchor
from musclemon.acquisition.commands import BedCommands
from musclemon.acquisition.config import MODES, AcquisitionConfig
from musclemon.acquisition.publisher import SERVICE, BedBus, cache_messages
from musclemon.acquisition.serial_link import SerialLink
from musclemon.acquisition.setup_store import SetupStore
from musclemon.acquisition.stream import Processed, SequenceTracker, convert_counts
from musclemon.bus.service import Counters, Periodic, make_status, mark_stopping
from musclemon.bus.session import open_session
from musclemon.messages import musclemon_pb2 as pb
from musclemon.serial_protocol import (
    MAX_RATE_HZ,
    PROTOCOL_VERSION,
    Ack,
    DeviceError,
    Hello,
    LineParser,
    format_command,
)

log = logging.getLogger("musclemon.acquisition")


def serve(config: AcquisitionConfig, stop: threading.Event) -> int:
    """Run until ``stop`` is set; returns 0 (every fault on the way is counted, not raised)."""
    store = SetupStore(config.setup_path, state_dir=config.state_dir)
    acq = Acquisition(config, store, stop)
    session = open_session(config.zenoh_config, stop, what="musclemon acquisition")
    if session is None:
        return 0  # stopped before the router answered
    with session, acq.bus_for(session) as bus, acq.link as link:
        acq.bus = acq.commands.bus = bus
        acq.commands.announce_setup()
        periodic = Periodic(config.status_period_s, acq.publish_status, stop, acq.counters).start()
        print(
            f"acquisition ready: ward {config.ward} bed {config.bed} port {config.port} raw {bus.raw_key}",
            flush=True,
        )
        try:
            while not stop.is_set():
                try:
                    acq.step(link)
                except Exception:  # a bug must not take the bed off the bus: count, log, go on
                    acq.counters.add("loop_errors")
                    log.exception("acquisition loop step failed")
                    stop.wait(0.05)
        finally:
            acq.flush()
            periodic.join()
            mark_stopping(acq.counters)  # a planned stop: stations show the bed stopped, not offline
            acq.publish_status()
    return 0


class Acquisition:
    """The service's state and its loop step (one thread; queries answered here, never in callbacks)."""

    def __init__(self, config: AcquisitionConfig, store: SetupStore, stop: threading.Event) -> None:
        self.cfg, self.store, self.stop = config, store, stop
        self.counters = Counters()
        self.started_ns = time.monotonic_ns()
        self.anchor = WallAnchor()
        self.parser = LineParser()
        self.tracker = SequenceTracker(first_session=store.first_device_session())
        self.clock = ClockMapper()
        self.clock_session: int | None = None
        self.link = SerialLink(
            config.port,
            baud=config.baud,
            stop=stop,
            read_timeout_s=min(0.01, config.batch_max_latency_s / 4),
            backoff_max_s=config.backoff_max_s,
            port_globs=config.port_globs,
            device_id=config.device_id,
            probe_timeout_s=config.probe_timeout_s,
            autobaud=config.autobaud,
        )
        self.bus: BedBus | None = None
        self.mode = MODES[config.mode]
        self.hello: Hello | None = None
        self.device_id = config.device_id or ""
        self.rate_hz = config.rate_hz or config.expected_rate_hz
        self.adc = "HX711"
        self._epoch = 0
        self._batch: list[Processed] = []
        self._batch_host: list[np.ndarray] = []
        self._batch_arrival: list[np.ndarray] = []
        # Host latency of recent samples: line read from the port → batch handed to zenoh, ns.
        self._latency_ns: deque[np.ndarray] = deque(maxlen=256)
        self._batch_n = 0
        self._batch_first_ns = 0
        self._last_byte_ns = time.monotonic_ns()
        self._last_valid_ns = time.monotonic_ns()
        self._poked = False
        self._rate_acked = False  # the device accepted our --rate-hz on this connection
        self.commands = BedCommands(config, store, self.counters)
        self._last_status_samples = 0
        self._last_status_ns = time.monotonic_ns()
        self.last_device_error = ""

    def bus_for(self, session: Any) -> BedBus:
        n = cache_messages(
            self.cfg.cache_s,
            max(self.rate_hz, MAX_RATE_HZ if self.cfg.rate_hz is None else self.cfg.rate_hz),
            self.cfg.batch_max_samples,
            self.cfg.batch_max_latency_s,
        )
        self.counters.set_gauge("cache_messages", n)
        return BedBus(
            session,
            ward=self.cfg.ward,
            bed=self.cfg.bed,
            instance=self.cfg.instance,
            cache_samples=n,
            heartbeat_s=self.cfg.heartbeat_s,
            mode=self.mode,
        )

    # ---- the loop --------------------------------------------------------------------------------

    def step(self, link: SerialLink) -> None:
        data, t_arr = link.read()
        if link.epoch != self._epoch:
            self._on_connect(link)
        now = time.monotonic_ns()
        if data:
            self._last_byte_ns = now
            self._poked = False
            self._ingest(data, t_arr)
        elif link.connected:
            self._check_stall(link, now)
        if link.connected and data and now - self._last_valid_ns > self.cfg.garbage_timeout_s * 1e9:
            self.counters.add("wrong_baud_suspected")
            link.drop(f"only invalid bytes for {self.cfg.garbage_timeout_s:g} s (wrong baud rate?)", next_baud=True)
            self._last_valid_ns = now
        if self._batch_n and (
            self._batch_n >= self.cfg.batch_max_samples
            or now - self._batch_first_ns >= self.cfg.batch_max_latency_s * 1e9
        ):
            self.flush()
        self.commands.serve(now)

    def _on_connect(self, link: SerialLink) -> None:
        self._epoch = link.epoch
        self.parser.reset()
        self.tracker.expect_reset()
        now = time.monotonic_ns()
        self._last_byte_ns = self._last_valid_ns = now
        self._poked = False
        self._rate_acked = False
        link.write(format_command("HELLO"))
        if self.cfg.rate_hz is not None:
            link.write(format_command("RATE", self.cfg.rate_hz))
        link.write(format_command("START"))

    def _check_stall(self, link: SerialLink, now: int) -> None:
        quiet_s = (now - self._last_byte_ns) / 1e9
        if quiet_s > self.cfg.stall_s and not self._poked:
            self.counters.add("stalls")
            self._poked = True
            link.write(format_command("HELLO"))
            link.write(format_command("START"))
        elif quiet_s > 2 * self.cfg.stall_s:
            # the same words each time, so repeated stalls are summarised, not logged one by one
            link.drop(f"no data for more than {2 * self.cfg.stall_s:g} s, even after a HELLO")
            self._last_byte_ns = now

    def _ingest(self, data: bytes, t_arr: int) -> None:
        res = self.parser.feed(data)
        if len(res) or res.events:
            self._last_valid_ns = t_arr
        start = 0
        for pos, ev in res.events:
            if pos > start:
                self._add_samples(res.seq[start:pos], res.t_us[start:pos], res.counts[start:pos], t_arr)
                start = pos
            self._on_event(ev)
        if start < len(res):
            self._add_samples(res.seq[start:], res.t_us[start:], res.counts[start:], t_arr)

    def _on_event(self, ev: Hello | Ack | DeviceError) -> None:
        if isinstance(ev, Hello):
            self.counters.add("hellos")
            if ev.protocol != PROTOCOL_VERSION:
                self.counters.add("protocol_mismatches")
                self.link.drop(f"device speaks protocol {ev.protocol}, this host {PROTOCOL_VERSION}")
                return
            if self.hello is not None and ev.device_id != self.hello.device_id:
                # Another device on this port: a new session.
                self.flush()
                self.tracker.new_session()
            else:
                self.tracker.expect_reset()  # a boot hello: a step back after it is a reset
            self.hello = ev
            self.device_id = ev.device_id
            self.rate_hz = ev.rate_hz
            if self._rate_acked and self.cfg.rate_hz is not None and ev.rate_hz != self.cfg.rate_hz:
                # It took our rate, and now boots at its own: it was reset. Ask again.
                self._rate_acked = False
                self.counters.add("rate_reasserted")
                self.link.write(format_command("RATE", self.cfg.rate_hz))
            self.adc = ev.adc
            if ev.firmware.startswith("sim") and self.mode == pb.GENERATION_MODE_LIVE:
                self.mode = pb.GENERATION_MODE_DEMO
                if self.bus is not None:
                    self.bus.mode = self.mode
                log.warning("device %s is simulated (firmware %s): data marked demo", ev.device_id, ev.firmware)
        elif isinstance(ev, Ack):
            self.counters.add("acks" if ev.ok else "nacks")
            if ev.verb == "RATE" and ev.ok:
                self._rate_acked = True
                try:
                    self.rate_hz = float(ev.detail)
                except ValueError:
                    pass
        else:
            self.counters.add("device_errors")
            self.last_device_error = f"{ev.code}: {ev.text}"

    def _add_samples(self, seq: np.ndarray, t_us: np.ndarray, counts: np.ndarray, t_arr: int) -> None:
        for run in self.tracker.process(seq, t_us, counts):
            if run.session != self.clock_session:
                self.flush()
                self.clock.restart()
                self.clock_session = run.session
                self.store.note_device_session(run.session)
            if self._batch and self._batch[0].session != run.session:
                self.flush()
            host = self.clock.map(run.t_device_ns, t_arr)
            self.commands.note_counts(run.counts)
            if not self._batch_n:
                self._batch_first_ns = t_arr
            self._batch.append(run)
            self._batch_host.append(host)
            self._batch_arrival.append(np.full(len(run), t_arr, dtype=np.int64))
            self._batch_n += len(run)
            if self._batch_n >= self.cfg.batch_max_samples:
                self.flush()

    def flush(self) -> None:
        """Publish the pending samples as one RawBatch (in pieces of at most batch_max_samples)."""
        if not self._batch_n or self.bus is None:
            return
        seq = np.concatenate([r.seq for r in self._batch])
        t_dev = np.concatenate([r.t_device_ns for r in self._batch])
        counts = np.concatenate([r.counts for r in self._batch])
        flags = np.concatenate([r.flags for r in self._batch])
        host = np.concatenate(self._batch_host)
        arrival = np.concatenate(self._batch_arrival)
        self._batch_arrival = []
        session = self._batch[0].session
        self._batch, self._batch_host, self._batch_n = [], [], 0
        force, flags = convert_counts(counts, flags, self.store.setup.loadcell, adc=self.adc)
        n_sat = int(np.count_nonzero(flags & pb.RAW_FLAG_SATURATED))
        if n_sat:
            self.counters.add("saturated", n_sat)
        host_utc = self.anchor.utc_ns(host)
        step = self.cfg.batch_max_samples
        for i in range(0, seq.shape[0], step):
            sl = slice(i, i + step)
            msg = pb.RawBatch(device_id=self.device_id, nominal_rate_hz=self.rate_hz, device_session=session)
            msg.seq.extend(seq[sl].tolist())
            msg.t_device_ns.extend(t_dev[sl].tolist())
            msg.t_host_ns.extend(host_utc[sl].tolist())
            msg.adc_counts.extend(counts[sl].tolist())
            msg.force_n.extend(force[sl].tolist())
            msg.flags.extend(flags[sl].tolist())
            self.bus.publish_raw(msg)
            self._latency_ns.append(time.monotonic_ns() - arrival[sl])
            self.counters.add("batches")
            self.counters.add("samples", int(msg.seq.__len__()))

    # ---- status ----------------------------------------------------------------------------------

    def counter_values(self) -> dict[str, int]:
        """Every counter of every stage, by name (what the status message carries)."""
        own, _ = self.counters.snapshot()
        vals: dict[str, int] = dict(own)
        for k, v in self.parser.counters.as_dict().items():
            vals[k if k != "samples" else "parsed_samples"] = v
        for k, v in self.tracker.counters.__dict__.items():
            vals[k] = v
        for k, v in self.link.counters.__dict__.items():
            vals[k] = v
        vals["device_session"] = self.tracker.session
        vals["setup_revision"] = self.store.revision
        vals["clock_drift_clamped"] = self.clock.drift_clamped
        return vals

    def publish_status(self) -> None:
        if self.bus is None:
            return
        vals = self.counter_values()
        c = Counters()
        for k, v in vals.items():
            c.add(k, int(v))
        now = time.monotonic_ns()
        samples = vals.get("samples", 0)
        dt = (now - self._last_status_ns) / 1e9
        rate = (samples - self._last_status_samples) / dt if dt > 0 else 0.0
        self._last_status_samples, self._last_status_ns = samples, now
        _, gauges = self.counters.snapshot()
        for k, v in gauges.items():
            c.set_gauge(k, v)
        c.set_gauge("samples_per_s", rate)
        c.set_gauge("connected", 1.0 if self.link.connected else 0.0)
        c.set_gauge("nominal_rate_hz", self.rate_hz)
        c.set_gauge("baud", self.link.current_baud)
        c.set_gauge("clock_drift_ppm", self.clock.drift * 1e6)
        if self._latency_ns:
            lat = np.concatenate(list(self._latency_ns)) / 1e6
            c.set_gauge("latency_p50_ms", float(np.percentile(lat, 50)))
            c.set_gauge("latency_p99_ms", float(np.percentile(lat, 99)))
        level, text = self._health()
        msg = make_status(
            ward=self.cfg.ward,
            bed=self.cfg.bed,
            service=SERVICE,
            instance=self.cfg.instance,
            counters=c,
            started_ns=self.started_ns,
            level=level,
            text=text,
            beds=[self.cfg.bed],
            batch_seq=self.bus.status_seq,
            mode=self.mode,
        )
        self.bus.publish_status(msg)

    def _health(self) -> tuple[int, str]:
        if not self.link.connected:
            text = f"serial disconnected: {self.link.last_error or 'connecting'}"
            ep = self.link.failures.active("open")
            if ep is not None and ep.total > 1:
                text += f" ({ep.total} attempts over {time.monotonic() - ep.first_s:.0f} s)"
            return pb.LEVEL_ERROR, text
        parts = [
            f"streaming from {self.device_id or 'unknown device'} on {self.link.port_name} at {self.rate_hz:g} Hz"
            f" ({self.link.current_baud} baud)"
        ]
        level = pb.LEVEL_INFO
        if self.store.setup.loadcell is None:
            level = pb.LEVEL_WARNING
            parts.append("no load-cell calibration: force_n is NaN")
        if self.last_device_error:
            parts.append(f"device error {self.last_device_error}")
        return level, "; ".join(parts)
