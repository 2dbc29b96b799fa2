"""``musclemon acquisition``: read one bed's Arduino over serial and publish its force samples.

Pipeline (each step its own module): :mod:`.serial_link` (port, reconnect, ``--port auto``) →
:class:`musclemon.serial_protocol.LineParser` (frames, checksums, every dropped byte counted) →
:mod:`.stream` (sequence and time unwrapping, gaps, resets, newtons) → :mod:`.clock` (device → host
time) → batches → :mod:`.publisher` (AdvancedPublisher with cache, liveliness, status, setup,
commands). Flags, units and keys: services/acquisition/README.md.
"""

from __future__ import annotations

import argparse
import gc
import logging
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from musclemon import keys
from musclemon.acquisition.clock import ClockMapper, WallAnchor
from musclemon.acquisition.publisher import SERVICE, BedBus, cache_messages
from musclemon.acquisition.serial_link import DEFAULT_PORT_GLOBS, SerialLink
from musclemon.acquisition.setup_store import SetupStore
from musclemon.acquisition.stream import Processed, SequenceTracker, convert_counts
from musclemon.bus.config import add_bus_args, config_from_parsed
from musclemon.bus.service import (
    Counters,
    Periodic,
    default_instance,
    install_stop_handlers,
    make_status,
    mark_stopping,
)
from musclemon.bus.session import open_session
from musclemon.errors import DecodeError, InvalidIdError, MusclemonError, SetupError
from musclemon.ids import validate_id
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.serial_protocol import (
    DEFAULT_BAUD,
    MAX_RATE_HZ,
    MIN_RATE_HZ,
    PROTOCOL_VERSION,
    Ack,
    DeviceError,
    Hello,
    LineParser,
    format_command,
)

log = logging.getLogger("musclemon.acquisition")

DEFAULT_BATCH_MAX_SAMPLES = 10
DEFAULT_BATCH_MAX_LATENCY_MS = 50.0
DEFAULT_CACHE_S = 60.0
_MODES = {"live": pb.GENERATION_MODE_LIVE, "demo": pb.GENERATION_MODE_DEMO, "test": pb.GENERATION_MODE_TEST}


@dataclass
class AcquisitionConfig:
    """Everything :func:`run` needs (built by :func:`main` from the flags; tests build it directly)."""

    ward: str
    bed: str
    port: str
    setup_path: Path
    zenoh_config: Any
    baud: int = DEFAULT_BAUD
    rate_hz: float | None = None
    batch_max_samples: int = DEFAULT_BATCH_MAX_SAMPLES
    batch_max_latency_s: float = DEFAULT_BATCH_MAX_LATENCY_MS / 1e3
    cache_s: float = DEFAULT_CACHE_S
    heartbeat_s: float = 0.5
    status_period_s: float = 1.0
    retare_window_s: float = 1.0
    retare_max_spread_n: float = 2.0
    stall_s: float = 2.0
    garbage_timeout_s: float = 3.0
    backoff_max_s: float = 2.0
    port_globs: tuple[str, ...] = DEFAULT_PORT_GLOBS
    device_id: str | None = None
    probe_timeout_s: float = 2.5
    autobaud: bool = True
    state_dir: Path | None = None  # None: musclemon.acquisition.setup_store.default_state_dir()
    instance: str = field(default_factory=default_instance)
    mode: str = "live"
    expected_rate_hz: float = 80.0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="musclemon acquisition",
        description="Read one bed's Arduino (HX711 load cell) over serial and publish its force samples on the bus.",
    )
    p.add_argument("--ward", required=True, help="ward id")
    p.add_argument("--bed", required=True, help="bed id")
    p.add_argument(
        "--port", required=True, help="serial device (e.g. /dev/ttyACM0), or 'auto' to find it by USB id / hello line"
    )
    p.add_argument("--setup", required=True, type=Path, help="the bed's setup TOML (kept up to date by push/retare)")
    p.add_argument(
        "--state-dir",
        type=Path,
        default=None,
        help="folder of the setup's state file (revision, device sessions); default $MUSCLEMON_STATE_DIR,"
        " systemd's $STATE_DIRECTORY, $XDG_STATE_HOME/musclemon or ~/.local/state/musclemon",
    )
    p.add_argument("--baud", type=int, default=DEFAULT_BAUD, help=f"baud rate, bit/s (default {DEFAULT_BAUD})")
    p.add_argument(
        "--no-autobaud",
        action="store_true",
        help="keep --baud even when the port yields only garbage (default: try common rates in turn)",
    )
    p.add_argument(
        "--rate-hz", type=float, default=None, help="ask the device for this sample rate, Hz (default: keep its own)"
    )
    p.add_argument(
        "--batch-max-samples",
        type=int,
        default=DEFAULT_BATCH_MAX_SAMPLES,
        help=f"publish a batch when it holds this many samples (default {DEFAULT_BATCH_MAX_SAMPLES})",
    )
    p.add_argument(
        "--batch-max-latency-ms",
        type=float,
        default=DEFAULT_BATCH_MAX_LATENCY_MS,
        help=f"publish a batch when its oldest sample waited this long, ms (default {DEFAULT_BATCH_MAX_LATENCY_MS:g})",
    )
    p.add_argument(
        "--cache-s",
        type=float,
        default=DEFAULT_CACHE_S,
        help=f"publisher cache for late or recovering subscribers, s of samples (default {DEFAULT_CACHE_S:g})",
    )
    p.add_argument("--heartbeat-s", type=float, default=0.5, help="sample-miss heartbeat period, s (default 0.5)")
    p.add_argument("--status-period-s", type=float, default=1.0, help="status report period, s (default 1)")
    p.add_argument("--retare-window-s", type=float, default=1.0, help="re-tare averaging window, s (default 1)")
    p.add_argument(
        "--retare-max-spread-n",
        type=float,
        default=2.0,
        help="refuse a re-tare when the force varies more than this over the window, N (default 2)",
    )
    p.add_argument(
        "--stall-s", type=float, default=2.0, help="no byte for this long: poke the device, then reconnect, s"
    )
    p.add_argument(
        "--garbage-timeout-s",
        type=float,
        default=3.0,
        help="bytes but no valid line for this long (wrong baud?): reconnect, s (default 3)",
    )
    p.add_argument("--backoff-max-s", type=float, default=2.0, help="longest reconnect backoff, s (default 2)")
    p.add_argument(
        "--port-glob",
        action="append",
        default=None,
        help=f"with --port auto: paths to probe, repeatable (default {' '.join(DEFAULT_PORT_GLOBS)})",
    )
    p.add_argument("--device-id", default=None, help="with --port auto: accept only this device id")
    p.add_argument(
        "--probe-timeout-s",
        type=float,
        default=2.5,
        help="with --port auto: wait this long for a candidate's hello (an Uno reboots on open), s (default 2.5)",
    )
    p.add_argument("--instance", default=None, help="instance id in message sources (default <host>-<pid>)")
    p.add_argument(
        "--data-mode",
        choices=sorted(_MODES),
        default="live",
        help="generation mode stamped on messages (a simulated device forces demo)",
    )
    p.add_argument("--log-level", default="INFO", help="logging level (default INFO)")
    add_bus_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    try:
        validate_id(args.ward, what="ward")
        validate_id(args.bed, what="bed")
        if args.instance:
            validate_id(args.instance, what="instance")
        if args.device_id:
            validate_id(args.device_id, what="device")
    except InvalidIdError as exc:
        parser.error(str(exc))
    if args.rate_hz is not None and not MIN_RATE_HZ <= args.rate_hz <= MAX_RATE_HZ:
        parser.error(f"--rate-hz {args.rate_hz:g} is outside {MIN_RATE_HZ:g}-{MAX_RATE_HZ:g} Hz")
    if args.batch_max_samples < 1:
        parser.error(f"--batch-max-samples must be at least 1, got {args.batch_max_samples}")
    for name in ("batch_max_latency_ms", "cache_s", "heartbeat_s", "status_period_s", "retare_window_s", "stall_s",
                 "garbage_timeout_s", "backoff_max_s", "probe_timeout_s"):
        if not getattr(args, name) > 0:
            parser.error(f"--{name.replace('_', '-')} must be positive, got {getattr(args, name):g}")
    conf = config_from_parsed(parser, args)
    try:
        SetupStore(args.setup, state_dir=args.state_dir)  # fail early, with every problem, before opening anything
    except SetupError as exc:
        print(f"musclemon acquisition: {exc}", file=sys.stderr)
        return 2
    cfg = AcquisitionConfig(
        ward=args.ward,
        bed=args.bed,
        port=args.port,
        setup_path=args.setup,
        state_dir=args.state_dir,
        zenoh_config=conf,
        baud=args.baud,
        rate_hz=args.rate_hz,
        batch_max_samples=args.batch_max_samples,
        batch_max_latency_s=args.batch_max_latency_ms / 1e3,
        cache_s=args.cache_s,
        heartbeat_s=args.heartbeat_s,
        status_period_s=args.status_period_s,
        retare_window_s=args.retare_window_s,
        retare_max_spread_n=args.retare_max_spread_n,
        stall_s=args.stall_s,
        garbage_timeout_s=args.garbage_timeout_s,
        backoff_max_s=args.backoff_max_s,
        port_globs=tuple(args.port_glob) if args.port_glob else DEFAULT_PORT_GLOBS,
        device_id=args.device_id,
        probe_timeout_s=args.probe_timeout_s,
        autobaud=not args.no_autobaud,
        instance=args.instance or default_instance(),
        mode=args.data_mode,
    )
    stop = threading.Event()
    install_stop_handlers(stop)
    # Everything allocated so far lives as long as the process: keep the collector off it, so a
    # full collection in the loop costs less (tail latency, docs/benchmarks.md).
    gc.collect()
    gc.freeze()
    return run(cfg, stop)


def run(config: AcquisitionConfig, stop: threading.Event) -> int:
    """Run until ``stop`` is set; returns 0 (every fault on the way is counted, not raised)."""

    store = SetupStore(config.setup_path, state_dir=config.state_dir)
    acq = _Acquisition(config, store, stop)
    session = open_session(config.zenoh_config, stop, what="musclemon acquisition")
    if session is None:
        return 0  # stopped before the router answered
    with session, acq.bus_for(session) as bus, acq.link as link:
        acq.bus = bus
        acq.announce_setup()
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


@dataclass
class _Retare:
    query: Any
    deadline_ns: int
    counts: list[np.ndarray] = field(default_factory=list)


class _Acquisition:
    """The service's state and its loop step (one thread; queries answered here, never in callbacks)."""

    def __init__(self, config: AcquisitionConfig, store: SetupStore, stop: threading.Event) -> None:
        self.cfg = config
        self.store = store
        self.stop = stop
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
        self.mode = _MODES[config.mode]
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
        self._retare: _Retare | None = None
        self._last_status_samples = 0
        self._last_status_ns = time.monotonic_ns()
        self.last_device_error = ""

    def bus_for(self, session: Any) -> BedBus:
        n = cache_messages(
            self.cfg.cache_s, max(self.rate_hz, MAX_RATE_HZ if self.cfg.rate_hz is None else self.cfg.rate_hz),
            self.cfg.batch_max_samples, self.cfg.batch_max_latency_s,
        )
        self.counters.set_gauge("cache_messages", n)
        return BedBus(
            session, ward=self.cfg.ward, bed=self.cfg.bed, instance=self.cfg.instance, cache_samples=n,
            heartbeat_s=self.cfg.heartbeat_s, mode=self.mode,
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
        self._serve_queries()
        self._retare_progress(now)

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
            if self._retare is not None:
                self._retare.counts.append(run.counts)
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

    # ---- setup, commands -------------------------------------------------------------------------

    def _setup_msg(self) -> pb.Setup:
        assert self.bus is not None
        return self.bus.setup_message(
            self.store.text, sha256=self.store.sha256, revision=self.store.revision, origin=self.store.origin
        )

    def announce_setup(self) -> None:
        assert self.bus is not None
        self.bus.publish_setup(self._setup_msg())

    def _serve_queries(self) -> None:
        bus = self.bus
        if bus is None:
            return
        while (q := bus.setup_queries.try_recv()) is not None:
            self._answer(q, self._setup_msg())
        while (q := bus.setup_cmd_queries.try_recv()) is not None:
            self._on_setup_command(q)
        while (q := bus.retare_queries.try_recv()) is not None:
            self._on_retare_command(q)

    def _answer(self, query: Any, msg: Any) -> None:
        assert self.bus is not None
        try:
            self.bus.reply(query, msg)
        except Exception as exc:  # the querier may be gone; never let that end the service
            self.counters.add("reply_errors")
            log.warning("reply on %s failed: %s", query.key_expr, exc)
        finally:
            query.drop()

    def _decode_request(self, query: Any, verb: str) -> pb.CommandRequest | None:
        payload = query.payload
        key = str(query.key_expr)
        try:
            if payload is None:
                raise DecodeError("query without a payload", key=key, expected=pb.CommandRequest.DESCRIPTOR.full_name)
            req = codec.decode(payload.to_bytes(), pb.CommandRequest, key=key)
            if req.verb != verb:
                raise DecodeError(f"verb {req.verb!r} sent to the {verb!r} command", key=key)
        except DecodeError as exc:
            self.counters.add("decode_errors")
            assert self.bus is not None
            self._answer(query, self.bus.command_reply(ok=False, error=str(exc)))
            return None
        return req

    def _on_setup_command(self, query: Any) -> None:
        req = self._decode_request(query, keys.Verb.SETUP.value)
        if req is None:
            return
        assert self.bus is not None
        origin = f"push from {req.header.source or 'unknown'}"
        try:
            new = self.store.accept(req.setup_toml, origin=origin)
        except SetupError as exc:
            self.counters.add("setups_rejected")
            self._answer(query, self.bus.command_reply(ok=False, error="setup rejected: " + "; ".join(exc.problems)))
            return
        except OSError as exc:
            self.counters.add("setups_rejected")
            self._answer(query, self.bus.command_reply(ok=False, error=f"cannot write {self.store.path}: {exc}"))
            return
        self.counters.add("setups_accepted")
        self.announce_setup()
        detail = f"revision {self.store.revision}, saved to {self.store.path}"
        if new.loadcell is None:
            detail += "; warning: no [loadcell] calibration, forces will be NaN"
        for w in new.warnings:
            detail += f"; warning: {w}"
        self._answer(query, self.bus.command_reply(ok=True, detail=detail))

    def _on_retare_command(self, query: Any) -> None:
        req = self._decode_request(query, keys.Verb.RETARE.value)
        if req is None:
            return
        assert self.bus is not None
        if self._retare is not None:
            self._answer(query, self.bus.command_reply(ok=False, error="a re-tare is already running"))
            return
        if self.store.setup.loadcell is None:
            self._answer(
                query,
                self.bus.command_reply(
                    ok=False, error="no [loadcell] calibration to re-tare: run musclemon calibrate loadcell first"
                ),
            )
            return
        self._retare = _Retare(query, time.monotonic_ns() + int(self.cfg.retare_window_s * 1e9))

    def _retare_progress(self, now: int) -> None:
        rt = self._retare
        if rt is None or now < rt.deadline_ns:
            return
        self._retare = None
        assert self.bus is not None
        counts = np.concatenate(rt.counts) if rt.counts else np.zeros(0)
        lc = self.store.setup.loadcell
        if lc is None:
            self._answer(rt.query, self.bus.command_reply(ok=False, error="the load-cell calibration was removed"))
            return
        if counts.size < 3:
            self.counters.add("retares_rejected")
            self._answer(
                rt.query,
                self.bus.command_reply(
                    ok=False,
                    error=f"only {counts.size} samples in {self.cfg.retare_window_s:g} s: is the device connected?",
                ),
            )
            return
        spread_n = float(np.ptp(counts)) / abs(lc.scale_counts_per_n)
        if spread_n > self.cfg.retare_max_spread_n:
            self.counters.add("retares_rejected")
            self._answer(
                rt.query,
                self.bus.command_reply(
                    ok=False,
                    error=f"band not at rest: force varied by {spread_n:.2f} N over {self.cfg.retare_window_s:g} s"
                    f" (limit {self.cfg.retare_max_spread_n:g} N); nothing changed",
                ),
            )
            return
        mean = float(counts.mean())
        old = lc.offset_counts
        try:
            self.store.retare(mean, origin="retare over the bus")
        except (SetupError, OSError) as exc:
            self.counters.add("retares_rejected")
            self._answer(rt.query, self.bus.command_reply(ok=False, error=str(exc)))
            return
        self.counters.add("retares")
        self.announce_setup()
        self._answer(
            rt.query,
            self.bus.command_reply(
                ok=True,
                detail=f"offset {old:.1f} -> {mean:.1f} counts (n={counts.size}, spread {spread_n:.3f} N),"
                f" revision {self.store.revision}",
            ),
        )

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
            ward=self.cfg.ward, bed=self.cfg.bed, service=SERVICE, instance=self.cfg.instance, counters=c,
            started_ns=self.started_ns, level=level, text=text, beds=[self.cfg.bed], batch_seq=self.bus.status_seq,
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


__all__ = ["AcquisitionConfig", "MusclemonError", "build_parser", "main", "run"]
