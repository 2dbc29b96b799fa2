"""``musclemon bench estimator``: N simulated beds over real zenoh into one estimator process.

For each N (default 1, 10, 100, then 150, 200, 300, ... until the estimator no longer keeps up):

- the bench process plays N beds the way the acquisition does (AdvancedPublisher with cache,
  sample-miss detection and publisher detection; the setup on a queryable; a liveliness token), each
  publishing RawBatch messages of ``--batch-samples`` samples at ``--rate-hz`` from the simulated
  patient of ``musclemon.simulate.patient``, the beds' publications spread evenly over the batch period;
- ``musclemon estimator`` runs as a subprocess pinned to one CPU (``--cpu``); the bench pins itself to
  the others;
- measured: sustained output samples/s, latency from the raw batch's ``header.publish_time_ns``
  (the acquisition's publish) to the estimator's MuscleBatch ``header.publish_time_ns`` (its last
  output of that batch; same host clock) as p50/p99; each sample's age when its estimate is
  published (the MuscleBatch's publish time minus the sample's ``t_host_ns``: what a nurse sees,
  the acquisition's batching included; the beds stamp a batch's samples one period apart up to its
  publish) as p50/p99; and the estimator's CPU and RSS every second.

"Keeps up" means: at least 99 % of the offered samples came out in the measurement window, no batch
was dropped, and p99 latency stayed below 1 s (the estimator is not falling behind). The latency
target of the issue (p99 < 20 ms) is reported separately.

Baseline in the same run: the model chain alone, in-process, on the same batches
(``BedChain.process``, median and p99 per batch from ``perf_counter_ns``), and the bed count it
predicts for one core.

Side by side (``--compare-python``, ``--compare-unstacked``): every N runs this tree and the other
estimator ``--pairs`` times each, in turn (A B, B A, A B, ...), and the paired CPU per batch is summed
up as the median of the ratios of each pair. Before and after every run the estimator's CPU is timed
on a fixed pure-Python loop (:func:`core_speed_ms`): a VM of this kind changes speed by up to 2.5x
within minutes, so a run's CPU per batch is read with the core's speed at that time (the loop does not
see every slowdown of a process with a ward's state: docs/benchmarks.md, "Estimator").
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from musclemon.argtypes import positive_int
from musclemon.bench.batching import add_batch_argument, resolve_batch
from musclemon.bench.machine import cpu_model
from musclemon.data import default_setup_path

WARD = "bench"
DEFAULT_STEPS = (1, 10, 100)
RAMP_AFTER = (150, 200, 300, 400, 600, 800, 1000)
N_SEEDS = 8


@dataclass
class StepResult:
    beds: int
    offered_samples_per_s: float
    sent_samples_per_s: float
    samples_per_s: float
    latency_p50_ms: float
    latency_p99_ms: float
    latency_max_ms: float
    cpu_pct_mean: float
    cpu_pct_max: float
    rss_mib_start: float
    rss_mib_end: float
    rss_slope_mib_per_min: float
    dropped_batches: int
    coalesced_batches: int
    bench_cpu_pct: float
    cpu_ms_per_batch: float
    capacity_beds_per_core: float
    keeps_up: bool
    meets_latency_target: bool
    duration_s: float
    stacked: bool = True
    estimator: str = "this tree"  # which installation's estimator ran (--compare-python)
    samples_over_time: list[tuple[float, float, float]] = field(default_factory=list)  # (t_s, cpu %, rss MiB)
    latency_windows: list[tuple[float, float, float]] = field(default_factory=list)  # (end t_s, p50 ms, p99 ms)
    worker_busy_pct: float = math.nan  # the worker's share of the time in rounds (its status), mean
    sample_age_p50_ms: float = math.nan  # a sample's age when its estimate is published (t_host_ns to muscles)
    sample_age_p99_ms: float = math.nan
    cpu_ms_per_batch_by_thread: dict[str, float] = field(default_factory=dict)  # worker, zenoh rx, tx, net, ...
    core_speed_ms: float = math.nan  # core_speed_ms() on the estimator's CPU, mean of before and after the run
    pair: int = 0  # which of the --pairs runs of this N
    steal_ms: float = math.nan  # time the hypervisor ran something else on the estimator's CPU in the window
    steal_over_time: list[tuple[float, float]] = field(default_factory=list)  # (t_s, steal ms since the start)

    @property
    def is_this_tree(self) -> bool:
        """This tree's estimator, stacked: the run the others are compared with."""
        return self.estimator == "this tree" and self.stacked


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="musclemon bench estimator", description=__doc__.split("\n\n")[0] if __doc__ else None
    )
    p.add_argument("--beds", default=None, help="comma-separated bed counts (default 1,10,100 then the ramp)")
    p.add_argument("--no-ramp", action="store_true", help="stop after the given counts")
    p.add_argument("--max-beds", type=int, default=1000, help="largest N of the ramp (default 1000)")
    p.add_argument("--rate-hz", type=float, default=100.0, help="samples per second per bed (default 100)")
    add_batch_argument(p)
    p.add_argument("--duration-s", type=float, default=20.0, help="measurement window per N (default 20 s)")
    p.add_argument("--warmup-s", type=float, default=5.0, help="run before measuring, after every bed is served")
    p.add_argument(
        "--cpu", type=int, default=0, help="CPU the estimator is pinned to (default 0; -1: not pinned, the OS decides)"
    )
    p.add_argument("--latency-target-ms", type=float, default=20.0, help="p99 latency target (default 20 ms)")
    p.add_argument("--json", default=None, metavar="FILE", help="write all results as JSON")
    p.add_argument("--baseline-batches", type=int, default=2000, help="chain calls of the in-process baseline")
    p.add_argument(
        "--gather-ms",
        type=float,
        default=None,
        help="the estimator's --gather-ms (wait this long after a round's first batch, so more beds share it)",
    )
    p.add_argument(
        "--compare-unstacked",
        action="store_true",
        help="run every N a second time with the estimator's --no-stacked (each bed's model alone): the"
        " baseline of the stacked round, side by side",
    )
    p.add_argument(
        "--compare-python",
        metavar="PYTHON",
        help="run every N a second time with the estimator of another installation, started by this"
        " interpreter (e.g. the previous commit: git worktree add /tmp/prev HEAD~1 && python3.11"
        " /tmp/prev/dev.py env, then --compare-python /tmp/prev/.venv/bin/python): side by side in one run",
    )
    p.add_argument(
        "--pairs",
        type=positive_int,
        default=1,
        help="with --compare-*: run each estimator this many times per N, in turn (A B, B A, ...), and report"
        " the median ratio of the pairs' CPU per batch (default 1)",
    )
    return p


# ---- simulated beds --------------------------------------------------------------------------------


def simulated_forces(setup: Any, n_samples: int, rate_hz: float) -> list[np.ndarray]:
    """Band force of :data:`N_SEEDS` simulated patients exercising without end, N (one array per seed)."""
    from musclemon.simulate.patient import ExercisePlan, PatientSimulator

    plan = ExercisePlan(sets=1000, lead_in_s=0.5, rest_between_sets_s=10.0)
    return [
        np.asarray(PatientSimulator(setup, plan, rate_hz=rate_hz, seed=s).block(n_samples).force_n, float)
        for s in range(N_SEEDS)
    ]


class _Beds:
    """N beds in the bench's session, publishing on a schedule from one thread."""

    def __init__(
        self,
        session: Any,
        n: int,
        setup_text: str,
        forces: list[np.ndarray],
        args: argparse.Namespace,
        *,
        package: str | None = None,
    ):
        import zenoh
        import zenoh.ext as zx

        from musclemon import keys
        from musclemon.contract import STREAM_TOPICS
        from musclemon.keys import Stream
        from musclemon.messages import codec

        self.n = n
        self.args = args
        self.package = package or codec.PACKAGE  # the estimator's schema (RawBatch and Setup are alike in v1, v2)
        self.forces = forces
        self.session = session
        self.setup_text = setup_text
        self.beds = [str(i + 1) for i in range(n)]
        self.sent_t: list[dict[int, int]] = [{} for _ in range(n)]
        self.samples_sent = 0
        self._stop = threading.Event()
        self._queries: queue.Queue = queue.Queue()
        cache = max(16, math.ceil(60.0 * args.rate_hz / args.batch_samples * 1.1))
        self.pubs = []
        self.qables = []
        self.tokens = []
        enc = STREAM_TOPICS[Stream.RAW].encoding
        for b in self.beds:
            self.pubs.append(
                zx.declare_advanced_publisher(
                    session,
                    keys.raw_key(WARD, b),
                    encoding=enc,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE,
                    cache=zx.CacheConfig(cache),
                    sample_miss_detection=zx.MissDetectionConfig(heartbeat=0.5),
                    publisher_detection=True,
                )
            )
            self.qables.append(session.declare_queryable(keys.setup_key(WARD, b), self._on_query))
            self.tokens.append(session.liveliness().declare_token(keys.bed_alive_key(WARD, b, "acquisition")))
        self._responder = threading.Thread(target=self._answer, daemon=True, name="bench-setup")
        self._responder.start()
        self._thread = threading.Thread(target=self._publish_loop, daemon=True, name="bench-beds")

    def _on_query(self, query: Any) -> None:
        self._queries.put(query)

    def _answer(self) -> None:
        import hashlib

        from musclemon.messages import codec
        from musclemon.messages import musclemon_pb2 as pb

        while not self._stop.is_set():
            try:
                q = self._queries.get(timeout=0.1)
            except queue.Empty:
                continue
            key = str(q.key_expr)
            bed = key.split("/")[3]
            msg = pb.Setup(
                header=codec.make_header(
                    pb.Setup, ward=WARD, bed=bed, source="acquisition/bench", package=self.package
                ),
                toml=self.setup_text,
                sha256=hashlib.sha256(self.setup_text.encode()).hexdigest(),
                revision=1,
                origin="bench",
            )
            try:
                q.reply(key, codec.encode(msg, package=self.package))
            finally:
                q.drop()

    def start(self) -> None:
        self._thread.start()

    def _publish_loop(self) -> None:
        from musclemon.messages import codec
        from musclemon.messages import musclemon_pb2 as pb

        a = self.args
        bs = a.batch_samples
        period_s = bs / a.rate_hz
        dt_ns = round(1e9 / a.rate_hz)
        t0 = time.monotonic()
        k = 0
        n_force = len(self.forces[0])
        while not self._stop.is_set():
            for i in range(self.n):
                target = t0 + k * period_s + i * period_s / self.n
                delay = target - time.monotonic()
                if delay > 0.0005 and self._stop.wait(delay):
                    return
                seq0 = k * bs
                f = self.forces[i % N_SEEDS]
                off = (i * 997 + seq0) % (n_force - bs)
                seq = list(range(seq0, seq0 + bs))
                t_dev = [s * dt_ns for s in seq]
                t_pub = time.time_ns()
                # the samples were taken up to now, one period each, as an acquisition publishes a
                # batch at its last sample: the sample age at the estimate includes the batching
                msg = pb.RawBatch(
                    device_id=f"bench-{i + 1}",
                    nominal_rate_hz=a.rate_hz,
                    device_session=0,
                    seq=seq,
                    t_device_ns=t_dev,
                    t_host_ns=[t_pub - (bs - 1 - j) * dt_ns for j in range(bs)],
                    adc_counts=[0] * bs,
                    force_n=f[off : off + bs].tolist(),
                    flags=[0] * bs,
                )
                msg.header.CopyFrom(
                    codec.make_header(
                        pb.RawBatch,
                        ward=WARD,
                        bed=self.beds[i],
                        source="acquisition/bench",
                        mode=pb.GENERATION_MODE_TEST,
                        batch_seq=k,
                        publish_time_ns=t_pub,
                        package=self.package,
                    )
                )
                self.sent_t[i][seq0] = t_pub
                self.pubs[i].put(codec.encode(msg, package=self.package))
                self.samples_sent += bs
            k += 1

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5)
        self._responder.join(2)
        for d in [*self.tokens, *self.qables, *self.pubs]:
            with contextlib.suppress(Exception):
                d.undeclare()


class _Outputs:
    """The estimator's MuscleBatch messages (its last output per batch) and status, timed."""

    def __init__(self, session: Any, beds: _Beds) -> None:
        from musclemon import keys
        from musclemon.keys import Stream

        self.beds = beds
        self.sample_ages_ns: list[np.ndarray] = []  # per MuscleBatch: its publish time − each sample's t_host_ns
        self._q: queue.Queue = queue.Queue()
        self.lock = threading.Lock()
        self.latencies_ns: list[int] = []
        self.latency_at_s: list[float] = []  # when each latency was measured (monotonic s)
        self.busy_pct: list[float] = []  # the estimator's worker_busy_pct of each status while measuring
        self.samples = 0
        self.served: set[str] = set()
        self.measuring = False
        self.status: Any = None
        self.sub = session.declare_subscriber(keys.stream_expr(WARD, Stream.MUSCLES), self._on)
        self.status_sub = session.declare_subscriber(keys.service_status_expr(WARD, "estimator"), self._on_status)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._work, daemon=True, name="bench-outputs")
        self._thread.start()

    def _on(self, sample: Any) -> None:
        self._q.put(sample.payload.to_bytes())

    def _on_status(self, sample: Any) -> None:
        from musclemon.messages import codec
        from musclemon.messages import musclemon_pb2 as pb

        with contextlib.suppress(Exception):
            self.status = codec.decode(sample.payload.to_bytes(), pb.Status, package=self.beds.package)
            if self.measuring and "worker_busy_pct" in self.status.gauges:
                self.busy_pct.append(float(self.status.gauges["worker_busy_pct"]))

    def _work(self) -> None:
        from musclemon.messages import musclemon_pb2 as pb

        while not self._stop.is_set():
            try:
                payload = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            m = pb.BatchSamples()  # header and samples alone: a MuscleBatch of either version
            m.ParseFromString(payload)
            bed = m.header.bed
            self.served.add(bed)
            if not self.measuring or not m.seq:
                continue
            i = int(bed) - 1
            t_in = self.beds.sent_t[i].pop(m.seq[0], None)
            with self.lock:
                self.samples += len(m.seq)
                if t_in is not None:
                    self.latencies_ns.append(m.header.publish_time_ns - t_in)
                    self.latency_at_s.append(time.monotonic())
                self.sample_ages_ns.append(m.header.publish_time_ns - np.asarray(m.t_host_ns, np.int64))

    def start_measuring(self) -> None:
        with self.lock:
            self.latencies_ns = []
            self.latency_at_s = []
            self.sample_ages_ns = []
            self.busy_pct = []
            self.samples = 0
        for d in self.beds.sent_t:
            d.clear()
        self.measuring = True

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.sub.undeclare()
        self.status_sub.undeclare()


# ---- one step --------------------------------------------------------------------------------------


def _schema_package(python: str | None) -> str:
    """The schema package (``musclemon.v2``) of the installation whose estimator runs."""
    if python is None:
        from musclemon.messages import codec

        return codec.PACKAGE
    out = subprocess.run(
        [python, "-c", "from musclemon.messages import musclemon_pb2 as pb; print(pb.DESCRIPTOR.package)"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return out.stdout.strip()


def _estimator_cmd(port: int, *extra: str, python: str | None = None) -> list[str]:
    return [
        python or sys.executable,
        "-m",
        "musclemon.cli",
        "estimator",
        "--ward",
        WARD,
        "--instance",
        "bench",
        "--status-period-s",
        "1",
        "--connect",
        f"tcp/127.0.0.1:{port}",
        "--listen",
        "tcp/127.0.0.1:0",
        "--log-level",
        "WARNING",
        *extra,
    ]


def _pin(cpu: int) -> None:
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setaffinity(0, {cpu})


_CORE_SPEED_LOOP = """
import time
best = float("inf")
for _ in range(3):
    t0 = time.process_time()
    s = 0
    for i in range(2_000_000):
        s += i
    best = min(best, time.process_time() - t0)
print(best * 1e3)
"""


def core_speed_ms(cpu: int) -> float:
    """CPU ms of a fixed pure-Python loop (two million additions, the best of three) on ``cpu`` (-1: where the
    OS runs it): how fast that core is now. NaN if the probe cannot run."""
    pin = (lambda: _pin(cpu)) if hasattr(os, "sched_setaffinity") and cpu >= 0 else None
    try:
        done = subprocess.run(
            [sys.executable, "-c", _CORE_SPEED_LOOP], capture_output=True, text=True, timeout=60, preexec_fn=pin
        )
        return float(done.stdout.strip())
    except (OSError, ValueError, subprocess.TimeoutExpired):
        return math.nan


def run_step(
    n: int,
    args: argparse.Namespace,
    session: Any,
    port: int,
    setup_text: str,
    forces,
    *,
    stacked: bool = True,
    python: str | None = None,
) -> StepResult:
    import psutil

    speed_before = core_speed_ms(args.cpu)
    proc = subprocess.Popen(
        _estimator_cmd(
            port,
            *(() if stacked else ("--no-stacked",)),
            *(() if args.gather_ms is None else ("--gather-ms", f"{args.gather_ms:g}")),
            python=python,
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        preexec_fn=(lambda: _pin(args.cpu)) if hasattr(os, "sched_setaffinity") and args.cpu >= 0 else None,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(line.rstrip() for line in proc.stdout), daemon=True)
    reader.start()
    beds = outs = None
    try:
        deadline = time.monotonic() + 30
        while not any("ready" in ln for ln in lines):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"estimator did not start: {lines}")
            time.sleep(0.05)
        beds = _Beds(session, n, setup_text, forces, args, package=_schema_package(python))
        outs = _Outputs(session, beds)
        time.sleep(0.5)  # let the estimator learn of the beds' publishers
        beds.start()
        deadline = time.monotonic() + 60
        while len(outs.served) < n:
            if time.monotonic() > deadline:
                raise RuntimeError(f"only {len(outs.served)} of {n} beds served after 60 s")
            time.sleep(0.1)
        time.sleep(args.warmup_s)
        p = psutil.Process(proc.pid)
        me = psutil.Process()
        p.cpu_percent(None)
        me.cpu_percent(None)
        drop0 = int(outs.status.counters.get("dropped_batches", 0)) if outs.status else 0
        coal0 = int(outs.status.counters.get("coalesced_batches", 0)) if outs.status else 0
        outs.start_measuring()
        ct0 = p.cpu_times()
        th0 = thread_cpu_s(proc.pid)
        steal0 = steal_s(args.cpu)
        sent0 = beds.samples_sent
        t_start = time.monotonic()
        over_time: list[tuple[float, float, float]] = []
        steal_at: list[tuple[float, float]] = []
        while (el := time.monotonic() - t_start) < args.duration_s:
            time.sleep(min(1.0, args.duration_s - el))
            over_time.append((time.monotonic() - t_start, p.cpu_percent(None), p.memory_info().rss / 2**20))
            steal_at.append((over_time[-1][0], 1e3 * (steal_s(args.cpu) - steal0)))
        elapsed = time.monotonic() - t_start
        ct1 = p.cpu_times()
        th1 = thread_cpu_s(proc.pid)
        steal = steal_s(args.cpu) - steal0
        cpu_s = (ct1.user + ct1.system) - (ct0.user + ct0.system)
        sent = beds.samples_sent - sent0
        bench_cpu = me.cpu_percent(None)
        if os.environ.get("MUSCLEMON_BENCH_DEBUG") and outs.status is not None:
            print(dict(outs.status.counters), dict(outs.status.gauges), flush=True)
        with outs.lock:
            lat = np.asarray(outs.latencies_ns, float) * 1e-6
            ages = np.concatenate(outs.sample_ages_ns) * 1e-6 if outs.sample_ages_ns else np.zeros(0)
            lat_at = np.asarray(outs.latency_at_s, float) - t_start
            busy = list(outs.busy_pct)
            got = outs.samples
        st = outs.status
        dropped = (int(st.counters.get("dropped_batches", 0)) - drop0) if st else -1
        coalesced = (int(st.counters.get("coalesced_batches", 0)) - coal0) if st else -1
    finally:
        if beds is not None:
            beds.close()
        if outs is not None:
            outs.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
    speed = float(np.nanmean([speed_before, core_speed_ms(args.cpu)]))
    offered = n * args.rate_hz
    rate_out = got / elapsed
    batches_out = got / args.batch_samples
    cpu_ms_per_batch = 1e3 * cpu_s / batches_out if batches_out else math.nan
    by_thread = {k: 1e3 * (v - th0.get(k, 0.0)) / batches_out for k, v in th1.items()} if batches_out else {}
    # beds one core could serve at this cost: 1 s of CPU per s over (batches per s per bed x CPU per batch)
    capacity = 1e3 / (cpu_ms_per_batch * args.rate_hz / args.batch_samples) if batches_out else math.nan
    p50 = float(np.percentile(lat, 50)) if lat.size else math.nan
    p99 = float(np.percentile(lat, 99)) if lat.size else math.nan
    cpu = np.array([c for _, c, _ in over_time])
    rss = np.array([r for _, _, r in over_time])
    ts = np.array([t for t, _, _ in over_time])
    half = ts >= ts[-1] / 2 if ts.size else ts
    slope = float(np.polyfit(ts[half] / 60.0, rss[half], 1)[0]) if half.sum() >= 3 else math.nan
    keeps = got >= 0.99 * min(sent, offered * elapsed) and dropped == 0 and p99 < 1000.0
    return StepResult(
        beds=n,
        offered_samples_per_s=offered,
        sent_samples_per_s=sent / elapsed,
        samples_per_s=rate_out,
        latency_p50_ms=p50,
        latency_p99_ms=p99,
        latency_max_ms=float(lat.max()) if lat.size else math.nan,
        cpu_pct_mean=float(cpu.mean()) if cpu.size else math.nan,
        cpu_pct_max=float(cpu.max()) if cpu.size else math.nan,
        rss_mib_start=float(rss[0]) if rss.size else math.nan,
        rss_mib_end=float(rss[-1]) if rss.size else math.nan,
        rss_slope_mib_per_min=slope,
        dropped_batches=dropped,
        coalesced_batches=coalesced,
        bench_cpu_pct=bench_cpu,
        cpu_ms_per_batch=cpu_ms_per_batch,
        capacity_beds_per_core=capacity,
        keeps_up=bool(keeps),
        meets_latency_target=bool(keeps and p99 < args.latency_target_ms),
        duration_s=elapsed,
        samples_over_time=over_time,
        latency_windows=latency_windows(lat_at, lat, LATENCY_WINDOW_S),
        worker_busy_pct=float(np.mean(busy)) if busy else math.nan,
        sample_age_p50_ms=float(np.percentile(ages, 50)) if ages.size else math.nan,
        sample_age_p99_ms=float(np.percentile(ages, 99)) if ages.size else math.nan,
        cpu_ms_per_batch_by_thread={k: v for k, v in sorted(by_thread.items(), key=lambda kv: -kv[1]) if v > 0},
        core_speed_ms=speed,
        steal_ms=1e3 * steal,
        steal_over_time=steal_at,
    )


LATENCY_WINDOW_S = 10.0
"""The windows of :attr:`StepResult.latency_windows`: where in a long run the tail comes from."""


def latency_windows(at_s: np.ndarray, lat_ms: np.ndarray, window_s: float) -> list[tuple[float, float, float]]:
    """(window end s, p50 ms, p99 ms) of the latencies measured in each ``window_s`` of the run."""
    out: list[tuple[float, float, float]] = []
    if not at_s.size:
        return out
    k = np.floor(at_s / window_s).astype(np.int64)
    for w in np.unique(k).tolist():
        sel = lat_ms[k == w]
        out.append(((w + 1) * window_s, float(np.percentile(sel, 50)), float(np.percentile(sel, 99))))
    return out


# ---- baseline --------------------------------------------------------------------------------------


def baseline(setup: Any, forces: list[np.ndarray], args: argparse.Namespace) -> dict[str, float]:
    """The chain alone, in this process: ns per ``BedChain.process`` call of one batch."""
    from musclemon.model.chain import BedChain

    chain = BedChain(setup, nominal_rate_hz=args.rate_hz)
    bs = args.batch_samples
    f = forces[0]
    dt_ns = round(1e9 / args.rate_hz)
    times = []
    warm = 100
    for k in range(args.baseline_batches + warm):
        lo = (k * bs) % (len(f) - bs)
        seq = np.arange(k * bs, k * bs + bs, dtype=np.uint64)
        t = seq.astype(np.int64) * dt_ns
        a = time.perf_counter_ns()
        chain.process(seq, t, f[lo : lo + bs])
        if k >= warm:
            times.append(time.perf_counter_ns() - a)
    arr = np.asarray(times, float) * 1e-3
    per_bed_s = (args.rate_hz / bs) * float(np.median(arr)) * 1e-6
    return {
        "chain_batch_median_us": float(np.median(arr)),
        "chain_batch_p99_us": float(np.percentile(arr, 99)),
        "beds_per_core_chain_only": 1.0 / per_bed_s,
    }


def round_path(args: argparse.Namespace, *, beds: int = 5, idle_ms: float = 0.0) -> dict:
    """The estimator's worker path in a process of its own (``musclemon.bench.estimator_hot_path``): CPU ms
    per raw batch in stacked rounds of ``beds`` beds and bed by bed (a service is run, not imported); hot
    (``idle_ms`` 0, with the stage breakdown) or sleeping ``idle_ms`` before each round, as the service's
    worker waits between its rounds."""
    cmd = [
        sys.executable,
        "-m",
        "musclemon.bench.estimator_hot_path",
        "--beds",
        str(beds),
        "--batches",
        str(args.baseline_batches),
        "--rate-hz",
        f"{args.rate_hz:g}",
        "--batch-samples",
        str(args.batch_samples),
        *(("--idle-ms", f"{idle_ms:g}") if idle_ms > 0 else ("--breakdown",)),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {done.stderr.strip()[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


# ---- main --------------------------------------------------------------------------------------


def _machine() -> str:
    import zenoh

    try:
        import psutil

        mem = f"{psutil.virtual_memory().total / 2**30:.0f} GiB"
    except Exception:
        mem = "?"
    cpu = cpu_model()
    zv = getattr(zenoh, "__version__", None)
    if zv is None:
        from importlib.metadata import version

        zv = version("eclipse-zenoh")
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?"
    return (
        f"{os.cpu_count()} CPUs ({cpu}), {mem}; Python {platform.python_version()}, eclipse-zenoh {zv},"
        f" numpy {np.__version__}; load average {load}"
    )


def thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds (user + system) of a process's threads so far, by kind: ``worker`` (the main thread,
    where the estimator's worker runs) and zenoh's runtimes by name without their number (``rx-0`` and
    ``rx-1`` are ``rx``). Empty where /proc is not there."""
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    out: dict[str, float] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                stat = f.read()
        except OSError:  # the thread ended meanwhile
            continue
        comm = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        kind = "worker" if tid == str(pid) else re.sub(r"-\d+$", "", comm)
        out[kind] = out.get(kind, 0.0) + (int(fields[11]) + int(fields[12])) / tick  # utime, stime
    return out


def steal_s(cpu: int) -> float:
    """Steal time so far (s) of ``cpu`` (-1: all CPUs), psutil's reading of /proc/stat: the time the
    hypervisor gave that vCPU's turn to another guest. A latency tail with steal in its window is the
    host's; NaN where the system does not count it."""
    import psutil

    times = psutil.cpu_times(percpu=True)[cpu] if cpu >= 0 else psutil.cpu_times()
    return float(getattr(times, "steal", math.nan))


def window_steal_ms(steal_at: list[tuple[float, float]], start_s: float, end_s: float) -> float:
    """Steal (ms) between ``start_s`` and ``end_s`` of a run, from its (t_s, cumulative steal ms) samples."""
    if not steal_at:
        return math.nan
    t = np.array([0.0, *(x for x, _ in steal_at)])
    v = np.array([0.0, *(y for _, y in steal_at)])
    return float(np.interp(end_s, t, v) - np.interp(start_s, t, v))


def paired_ratios(runs: list[StepResult]) -> dict[str, list[float]]:
    """Per other estimator of ``runs`` (one N), its CPU per batch over this tree's in each pair (``pair``)."""
    mine = {r.pair: r.cpu_ms_per_batch for r in runs if r.is_this_tree}
    out: dict[str, list[float]] = {}
    for r in runs:
        if not r.is_this_tree and r.pair in mine:
            name = r.estimator if r.stacked else "--no-stacked"
            out.setdefault(name, []).append(r.cpu_ms_per_batch / mine[r.pair])
    return out


def _print_pairs(runs: list[StepResult]) -> None:
    mine = [r for r in runs if r.is_this_tree]
    cap = np.array([r.capacity_beds_per_core for r in mine])
    speed = np.array([r.core_speed_ms for r in runs])
    print(
        f"         {len(mine)} pairs: this tree {np.min(cap):.0f}-{np.max(cap):.0f} beds/core"
        f" (median {np.median(cap):.0f}); core speed {np.nanmin(speed):.0f}-{np.nanmax(speed):.0f} ms"
        " (core_speed_ms: lower is faster)",
        flush=True,
    )
    for name, ratios in paired_ratios(runs).items():
        q = np.array(ratios)
        print(
            f"         [{name}] CPU per batch over this tree's, pair by pair: "
            + " ".join(f"{x:.2f}" for x in q)
            + f"; median {np.median(q):.2f}",
            flush=True,
        )


def _print_step(r: StepResult, target_ms: float) -> None:
    verdict = "FALLS BEHIND"
    if r.keeps_up:
        verdict = f"keeps up, p99 < {target_ms:g} ms" if r.meets_latency_target else "keeps up, p99 above target"
    print(
        f"N={r.beds:5d} {'stacked  ' if r.stacked else 'unstacked'} [{r.estimator}]  "
        f"offered {r.offered_samples_per_s:8.0f}/s  "
        f"sent {r.sent_samples_per_s:8.0f}/s  "
        f"out {r.samples_per_s:8.0f}/s  "
        f"latency p50 {r.latency_p50_ms:7.2f} ms p99 {r.latency_p99_ms:8.2f} ms  "
        f"sample age p50 {r.sample_age_p50_ms:7.2f} ms p99 {r.sample_age_p99_ms:8.2f} ms  "
        f"CPU {r.cpu_pct_mean:5.1f}% (max {r.cpu_pct_max:5.1f})  RSS {r.rss_mib_start:6.1f}→{r.rss_mib_end:6.1f} MiB  "
        f"dropped {r.dropped_batches}  coalesced {r.coalesced_batches}  bench CPU {r.bench_cpu_pct:.0f}%  "
        f"CPU/batch {r.cpu_ms_per_batch:.2f} ms (≈{r.capacity_beds_per_core:.0f} beds/core)  "
        f"worker busy {r.worker_busy_pct:.0f}%  core speed {r.core_speed_ms:.0f} ms  steal {r.steal_ms:.0f} ms  "
        f"{verdict}",
        flush=True,
    )
    if r.cpu_ms_per_batch_by_thread:
        total = sum(r.cpu_ms_per_batch_by_thread.values()) or 1.0
        parts = ", ".join(
            f"{k} {1e3 * v:.0f} µs ({100 * v / total:.0f} %)" for k, v in r.cpu_ms_per_batch_by_thread.items()
        )
        print(f"         CPU per batch by thread: {parts}", flush=True)
    if len(r.latency_windows) > 1:
        p99s = np.array([w[2] for w in r.latency_windows])
        below = int((p99s < target_ms).sum())
        worst_end = r.latency_windows[int(np.argmax(p99s))][0]
        steal = window_steal_ms(r.steal_over_time, worst_end - LATENCY_WINDOW_S, worst_end)
        print(
            f"         p99 per {LATENCY_WINDOW_S:g} s window: median {np.median(p99s):.1f} ms,"
            f" worst {p99s.max():.1f} ms (steal {steal:.0f} ms in it), {below} of {p99s.size} windows below"
            f" {target_ms:g} ms",
            flush=True,
        )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.batch_samples = resolve_batch(args.batch_samples, args.rate_hz)
    import zenoh

    from musclemon.bedsetup import parse_setup

    try:
        from importlib.resources import files

        setup_text = (files("musclemon") / "data" / "bed.toml").read_text()
    except Exception:
        setup_text = (default_setup_path()).read_text()
    setup = parse_setup(setup_text)
    steps = [int(x) for x in args.beds.split(",")] if args.beds else list(DEFAULT_STEPS)
    ramp = [] if (args.no_ramp or args.beds) else [n for n in RAMP_AFTER if n <= args.max_beds]
    total_s = args.duration_s + args.warmup_s + 60
    forces = simulated_forces(setup, int(total_s * args.rate_hz) + 10 * args.batch_samples + 10_000, args.rate_hz)
    if hasattr(os, "sched_setaffinity") and (os.cpu_count() or 1) > 1 and args.cpu >= 0:
        others = set(range(os.cpu_count() or 1)) - {args.cpu}
        os.sched_setaffinity(0, others)
    base = baseline(setup, forces, args)
    base |= round_path(args)
    from musclemon.estimator.config import EstimatorConfig

    idle_ms = EstimatorConfig.gather_s * 1e3 if args.gather_ms is None else args.gather_ms
    cold = round_path(args, idle_ms=idle_ms)
    base |= {f"cold_{k}": v for k, v in cold.items() if k.startswith("round_path_")}
    print(f"machine: {_machine()}")
    print(
        f"baseline (chain alone, in-process, {args.batch_samples}-sample batches): median "
        f"{base['chain_batch_median_us']:.0f} µs, p99 {base['chain_batch_p99_us']:.0f} µs per batch "
        f"→ at most {base['beds_per_core_chain_only']:.0f} beds at {args.rate_hz:g} Hz per core",
        flush=True,
    )
    print(
        f"baseline (the worker path in-process, hot, rounds of {base['round_path_beds_per_round']:.0f} beds):"
        f" {base['round_path_stacked_ms_per_batch']:.2f} ms CPU per batch stacked,"
        f" {base['round_path_alone_ms_per_batch']:.2f} ms each bed alone",
        flush=True,
    )
    if base.get("breakdown_us_per_batch"):
        stages = base["breakdown_us_per_batch"]
        total = sum(stages.values()) or 1.0
        print(
            "  by stage (µs per batch, stacked): "
            + ", ".join(f"{k} {v:.0f} ({100 * v / total:.0f} %)" for k, v in stages.items()),
            flush=True,
        )
    print(
        f"baseline (the worker path in-process, {base['cold_round_path_idle_ms']:g} ms idle before each round,"
        f" as the service's worker between its rounds): {base['cold_round_path_stacked_ms_per_batch']:.2f} ms stacked,"
        f" {base['cold_round_path_alone_ms_per_batch']:.2f} ms each bed alone",
        flush=True,
    )
    port = _free_port()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("connect/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    results: list[StepResult] = []
    variants: list[tuple[str, bool, str | None]] = [("this tree", True, None)]
    if args.compare_unstacked:
        variants.append(("this tree", False, None))
    if args.compare_python:
        variants.append((args.compare_python, True, args.compare_python))
    pairs = args.pairs if len(variants) > 1 else 1
    with zenoh.open(conf) as session:
        for n in steps + ramp:
            runs: list[StepResult] = []
            for k in range(pairs):
                for label, stacked, python in variants if k % 2 == 0 else variants[::-1]:
                    r = run_step(n, args, session, port, setup_text, forces, stacked=stacked, python=python)
                    r.estimator, r.stacked, r.pair = label, stacked, k
                    runs.append(r)
                    _print_step(r, args.latency_target_ms)
            results += runs
            if pairs > 1:
                _print_pairs(runs)
            if n in ramp and not all(r.keeps_up for r in runs if r.is_this_tree):
                break
    mine = [r for r in results if r.is_this_tree]
    # an N counts when every run of it did (--pairs runs it more than once)
    up = [n for n in {r.beds for r in mine} if all(r.keeps_up for r in mine if r.beds == n)]
    lat_ok = [n for n in {r.beds for r in mine} if all(r.meets_latency_target for r in mine if r.beds == n)]
    print(
        f"largest N that keeps up: {max(up) if up else 0}; largest N with p99 < {args.latency_target_ms:g} ms: "
        f"{max(lat_ok) if lat_ok else 0}"
    )
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "command": "musclemon bench estimator " + " ".join(argv if argv is not None else sys.argv[1:]),
                    "machine": _machine(),
                    "args": vars(args),
                    "baseline": base,
                    "steps": [asdict(r) for r in results],
                },
                indent=1,
            )
        )
    return 0


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


if __name__ == "__main__":
    raise SystemExit(main())
