"""The estimator service over real zenoh sessions on loopback, with the real model chain.

Beds are simulated here the way the acquisition publishes them: RawBatch messages on an
AdvancedPublisher (cache, sample-miss detection, publisher detection), the setup answered on a
queryable, a liveliness token. The estimator runs in-process (``run(config, stop)`` on a thread) or,
for the command line, as a subprocess.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import signal
import threading
import time
from collections import defaultdict
from typing import Any

import numpy as np
import pytest
import zenoh
import zenoh.ext as zx

from musclemon import keys
from musclemon.bedsetup import parse_setup
from musclemon.contract import STREAM_TOPICS, decode_for_key
from musclemon.estimator import main as est_main
from musclemon.keys import Stream
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.simulate.patient import ExercisePlan, PatientSimulator

from helpers.batches import raw_batch
from helpers.paths import EXAMPLE_SETUP
from helpers.waiting import wait_for

RATE_HZ = 100.0
BATCH = 10
WARD = "wt"


# ---- simulated beds ------------------------------------------------------------------------------


def patient_force(setup_text: str, n: int, seed: int) -> np.ndarray:
    """Band force (N) of a simulated patient doing repetitions from the start (short lead-in)."""
    sim = PatientSimulator(parse_setup(setup_text), ExercisePlan(lead_in_s=0.3), rate_hz=RATE_HZ, seed=seed)
    return np.asarray(sim.block(n).force_n, dtype=float)


def setup_message(bed: str, text: str, revision: int = 1) -> pb.Setup:
    return pb.Setup(
        header=codec.make_header(pb.Setup, ward=WARD, bed=bed, source="acquisition/test"),
        toml=text,
        sha256=hashlib.sha256(text.encode()).hexdigest(),
        revision=revision,
        origin="test",
    )


class SimBed:
    """One bed's acquisition as the estimator sees it on the bus."""

    def __init__(self, session: Any, bed: str, setup_text: str | None, *, alive: bool = True) -> None:
        self.session = session
        self.bed = bed
        self.setup_text = setup_text
        self._stop = threading.Event()
        self.pub = zx.declare_advanced_publisher(
            session,
            keys.raw_key(WARD, bed),
            encoding=STREAM_TOPICS[Stream.RAW].encoding,
            congestion_control=zenoh.CongestionControl.BLOCK,
            cache=zx.CacheConfig(max_samples=200),
            sample_miss_detection=zx.MissDetectionConfig(heartbeat=0.5),
            publisher_detection=True,
        )
        self._queries = None
        self._thread = None
        if setup_text is not None:
            self._queries = session.declare_queryable(keys.setup_key(WARD, bed), zenoh.handlers.FifoChannel(16))
            self._thread = threading.Thread(target=self._serve, daemon=True)
            self._thread.start()
        self.token = session.liveliness().declare_token(keys.bed_alive_key(WARD, bed, "acquisition")) if alive else None
        self.seq = 0
        self.batch_seq = 0  # counts this bed's raw messages from 0, as the acquisition does

    def _serve(self) -> None:
        while not self._stop.is_set():
            q = self._queries.try_recv()
            if q is None:
                time.sleep(0.005)
                continue
            q.reply(keys.setup_key(WARD, self.bed), codec.encode(setup_message(self.bed, self.setup_text)))

    def publish(self, force: np.ndarray, *, mode: int = pb.GENERATION_MODE_TEST, skip: int = 0) -> None:
        for k in range(0, len(force), BATCH):
            part = force[k : k + BATCH]
            msg = raw_batch(
                self.batch_seq,
                part,
                seq0=self.seq,
                skip=skip,
                ward=WARD,
                bed=self.bed,
                source="acquisition/test",
                mode=mode,
                device_id=f"sim-{self.bed}",
                rate_hz=RATE_HZ,
                t_device0_ns=10**9,
                host_offset_ns=1_700_000_000 * 10**9,
                adc_counts=[0] * len(part),
            )
            self.pub.put(codec.encode(msg))
            self.seq += len(part) + skip
            self.batch_seq += 1
            skip = 0

    def close(self) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join(2)
        for d in (self.token, self._queries, self.pub):
            if d is not None:
                d.undeclare()


class Collector:
    """Everything the estimator publishes on the ward, decoded, per key."""

    def __init__(self, session: Any) -> None:
        self.lock = threading.Lock()
        self.raw: dict[str, list[bytes]] = defaultdict(list)
        # as the logger does: history from the estimator's caches and recovery of anything missed
        self.subs = [
            zx.declare_advanced_subscriber(
                session,
                keys.stream_expr(WARD, s),
                self._on,
                history=zx.HistoryConfig(detect_late_publishers=True),
                recovery=zx.RecoveryConfig(heartbeat=True),
                subscriber_detection=True,
            )
            for s in (Stream.KINEMATICS, Stream.MUSCLES, Stream.SUMMARY)
        ]
        self.subs.append(session.declare_subscriber(keys.bed_status_expr(WARD, "estimator"), self._on))
        self.subs.append(session.declare_subscriber(keys.service_status_expr(WARD, "estimator"), self._on))

    def _on(self, sample: Any) -> None:
        with self.lock:
            self.raw[str(sample.key_expr)].append(sample.payload.to_bytes())

    def messages(self, key: str) -> list:
        with self.lock:
            payloads = list(self.raw.get(key, []))
        return [decode_for_key(key, p) for p in payloads]

    def samples(self, bed: str, stream: Stream = Stream.KINEMATICS) -> list[int]:
        return [s for m in self.messages(keys.bed_stream_key(WARD, bed, stream)) for s in m.seq]

    def last_status(self, bed: str) -> pb.Status | None:
        msgs = self.messages(keys.bed_status_key(WARD, bed, "estimator"))
        return msgs[-1] if msgs else None

    def service_status(self) -> pb.Status | None:
        with self.lock:
            ks = [k for k in self.raw if k.endswith("/status") and "/svc/" in k]
        return self.messages(ks[-1])[-1] if ks else None

    def clear(self) -> None:
        with self.lock:
            self.raw.clear()

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


class Running:
    """The estimator's ``run`` on a thread, stopped and joined in teardown."""

    def __init__(self, argv: list[str]) -> None:
        parser = est_main.build_parser()
        self.config = est_main.config_from_args(parser, parser.parse_args(argv))
        self.stop = threading.Event()
        self.rc: int | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        self.rc = est_main.run(self.config, self.stop)

    def wait_ready(self, session: Any, timeout_s: float = 15.0) -> None:
        key = keys.service_alive_key(WARD, "estimator", self.config.instance)

        def alive() -> bool:
            return any(r.ok is not None for r in session.liveliness().get(key, timeout=0.5))

        wait_for(alive, timeout_s, what="the estimator's liveliness token")

    def close(self) -> int | None:
        self.stop.set()
        self.thread.join(15)
        assert not self.thread.is_alive(), "estimator did not stop"
        return self.rc


def wait_matched(session: Any, key: str, timeout_s: float = 10.0, *, matching: bool = True) -> None:
    """Wait until a subscriber for ``key`` is known to ``session`` (or, ``matching=False``, none is)."""
    pub = session.declare_publisher(key)
    try:
        wait_for(lambda: pub.matching_status.matching == matching, timeout_s, what=f"matching={matching} on {key}")
    finally:
        pub.undeclare()


@pytest.fixture
def setup_text() -> str:
    return EXAMPLE_SETUP.read_text()


@pytest.fixture
def bus(rendezvous, peer_factory, bus_args):
    """(test session, collector, function starting estimators); everything closed in teardown."""
    s = peer_factory()
    col = Collector(s)
    running: list[Running] = []

    def start(*extra: str, instance: str = "t1") -> Running:
        r = Running(["--ward", WARD, "--instance", instance, "--status-period-s", "0.2", *extra, *bus_args])
        running.append(r)
        r.wait_ready(s)
        return r

    yield s, col, start
    for r in running:
        r.close()
    col.close()


# ---- tests -------------------------------------------------------------------------------------


def test_serves_several_beds_and_isolates_the_bad_ones(bus, setup_text):
    s, col, start = bus
    est = start("--setup-timeout-s", "0.5", "--setup-retry-s", "0.5")
    good = SimBed(s, "1", setup_text)
    replayed = SimBed(s, "2", setup_text)
    invalid = SimBed(s, "3", setup_text.replace("L0_mm = 870", "L0_mm = 5"))
    nosetup = SimBed(s, "4", None)
    beds = [good, replayed, invalid, nosetup]
    wait_matched(s, keys.raw_key(WARD, "1"))
    n = 300
    good.publish(patient_force(setup_text, n, 1))
    replayed.publish(patient_force(setup_text, n, 2), mode=pb.GENERATION_MODE_REPLAY)
    invalid.publish(patient_force(setup_text, n, 3))
    nosetup.publish(patient_force(setup_text, n, 4))
    s.put(keys.raw_key(WARD, "5"), b"\x08garbage")  # not a RawBatch: counted, nothing else happens
    try:
        # Outputs go out with drop congestion control and a cache: a subscriber that missed some in the
        # burst (a starved transmit queue, or samples held while its history query runs) recovers them
        # in a while, so each stream is waited for, not only the last one published.
        for bed, stream in itertools.product(("1", "2"), (Stream.MUSCLES, Stream.KINEMATICS)):
            if not _waited(lambda b=bed, st=stream: len(col.samples(b, st)) >= n, 20):
                pytest.fail(
                    f"bed {bed}: {len(col.samples(bed, stream))} of {n} samples' {stream.value}; "
                    f"{_status_history(col, bed)}; the service: {col.service_status()}"
                )
        assert col.samples("1") == list(range(n)), "every sample once, in order"
        assert col.samples("1", Stream.MUSCLES) == list(range(n))
        kin = col.messages(keys.kinematics_key(WARD, "1"))
        assert {m.header.mode for m in kin} == {pb.GENERATION_MODE_TEST}
        assert {m.header.source for m in kin} == {"estimator/t1"}
        assert [m.header.batch_seq for m in kin] == list(range(len(kin)))
        assert {m.header.mode for m in col.messages(keys.kinematics_key(WARD, "2"))} == {pb.GENERATION_MODE_REPLAY}
        mus = col.messages(keys.muscles_key(WARD, "1"))[-1]
        assert list(mus.muscle_names) == ["TRClg", "TRClt", "TRCm", "BRA", "BRD", "BICl", "BICs"]
        theta = np.concatenate([np.array(m.theta_rad) for m in kin])
        assert np.nanmax(theta) - np.nanmin(theta) > 0.2, "the elbow moves"
        # the bad beds: a clear status, no guessed outputs
        wait_for(lambda: (col.last_status("3") or pb.Status()).level == pb.LEVEL_ERROR, 10, what="bed 3 error")
        assert "L0_mm" in col.last_status("3").text
        wait_for(lambda: (col.last_status("4") or pb.Status()).level == pb.LEVEL_WARNING, 10, what="bed 4 warning")
        wait_for(lambda: "no acquisition answered" in col.last_status("4").text, 10, what="bed 4 reason")
        assert col.samples("3") == [] and col.samples("4") == []
        # a status change lost in the burst is healed by the periodic re-announcement of every bed's status
        if not _waited(lambda: col.last_status("1").level == pb.LEVEL_INFO, 10):
            pytest.fail(_status_history(col, "1"))
        assert col.last_status("1").text.startswith("bed 1: serving: setup revision 1")

        # health
        def health_ok():
            st = col.service_status()
            return st is not None and st.counters.get("decode_errors", 0) >= 1 and st.gauges["beds_served"] >= 2

        wait_for(health_ok, 10, what="service status with the decode error")
        st = col.service_status()
        for k in ("dropped_batches", "solver_failures", "decode_errors"):
            assert k in st.counters
        for k in ("samples_per_s", "input_backlog", "beds_served"):
            assert k in st.gauges
        assert 0 <= st.gauges["worker_busy_pct"] < 100
        assert {"1", "2"} <= set(st.beds) and "3" not in st.beds
    finally:
        for b in beds:
            b.close()
    assert est.close() == 0


def _waited(cond, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def _status_history(col: Collector, bed: str) -> str:
    """A bed's estimator statuses as received (source, level, text, counters), for a failing assertion."""
    msgs = col.messages(keys.bed_status_key(WARD, bed, "estimator"))
    changes = [k for k, _ in itertools.groupby((m.header.source, m.level, m.text) for m in msgs)]
    last = dict(msgs[-1].counters) if msgs else {}
    return f"bed {bed}'s statuses (source, level, text), each change: {changes}; the last one's counters: {last}"


def _body(msg) -> bytes:
    m = type(msg)()
    m.CopyFrom(msg)
    m.header.publish_time_ns = 0
    m.header.source = ""
    return codec.encode(m)


def _bodies(col: Collector, bed: str) -> dict[str, list[bytes]]:
    return {
        s.value: [_body(m) for m in col.messages(keys.bed_stream_key(WARD, bed, s))]
        for s in (Stream.KINEMATICS, Stream.MUSCLES, Stream.SUMMARY)
    }


def test_replaying_the_same_raw_stream_gives_byte_identical_outputs(bus, setup_text):
    s, col, start = bus
    n = 400
    force = patient_force(setup_text, n, 7)
    force[123] = np.nan  # a bad sample
    force[200:215] = 0.0  # slack band
    runs = []
    for k in range(2):
        est = start("--history-batches", "0", instance=f"run{k}")
        bed = SimBed(s, "9", setup_text)
        wait_matched(s, keys.raw_key(WARD, "9"))
        bed.publish(force[:250], mode=pb.GENERATION_MODE_REPLAY)
        bed.publish(force[250:], mode=pb.GENERATION_MODE_REPLAY, skip=3)  # a gap of 3 samples
        wait_for(lambda: len(col.samples("9", Stream.MUSCLES)) >= n, 20, what="all muscle samples")
        # each key's subscriber recovers what it missed on its own: the kinematics may come later
        wait_for(lambda: len(col.samples("9", Stream.KINEMATICS)) >= n, 20, what="all kinematics samples")
        # a summary is published just after the muscle batch that completes it: wait for it too
        want = len(runs[0]["summary"]) if runs else 1
        wait_for(lambda want=want: len(col.messages(keys.summary_key(WARD, "9"))) >= want, 10, what="the summaries")
        runs.append(_bodies(col, "9"))
        kin = col.messages(keys.kinematics_key(WARD, "9"))
        bed.close()
        assert est.close() == 0
        wait_matched(s, keys.raw_key(WARD, "9"), matching=False)  # the first estimator is gone
        col.clear()
    assert runs[0] == runs[1]
    assert runs[0]["summary"], "the trial completes at least one repetition"
    assert len(runs[0]["kinematics"]) == n // BATCH
    flags = np.concatenate([np.array(m.flags) for m in kin])
    seqs = np.concatenate([np.array(m.seq) for m in kin])
    assert flags[seqs == 253][0] & pb.ESTIMATE_FLAG_GAP_BEFORE, "the gap is flagged where it is"
    assert flags[seqs == 123][0] & pb.ESTIMATE_FLAG_INVALID_INPUT
    assert {m.header.mode for m in kin} == {pb.GENERATION_MODE_REPLAY}


def test_restart_serves_the_next_batch_warm_from_the_acquisition_cache(bus, setup_text):
    s, col, start = bus
    force = patient_force(setup_text, 310, 3)
    bed = SimBed(s, "1", setup_text)
    try:
        est = start(instance="first")
        wait_matched(s, keys.raw_key(WARD, "1"))
        bed.publish(force[:300])
        wait_for(lambda: len(col.samples("1")) >= 300, 20, what="first estimator's outputs")
        assert est.close() == 0
        col.clear()
        start("--history-batches", "5", instance="second")
        # on start it takes the last 5 batches from the acquisition's cache ...
        wait_for(lambda: len(col.samples("1")) >= 50, 20, what="history estimates")
        assert col.samples("1") == list(range(250, 300))
        bed.publish(force[300:310])
        # ... so the very next batch is served at once, with settled derivatives (no warm-up)
        wait_for(lambda: len(col.samples("1")) >= 60, 10, what="the next batch")
        last = col.messages(keys.kinematics_key(WARD, "1"))[-1]
        assert list(last.seq) == list(range(300, 310))
        assert not any(f & pb.ESTIMATE_FLAG_WARMUP for f in last.flags)
        assert all(math.isfinite(w) for w in last.omega_rad_s)
    finally:
        bed.close()


def test_shard_serves_only_its_beds_and_follows_setup_updates(bus, setup_text):
    s, col, start = bus
    start("--beds", "2-3")
    b1, b2 = SimBed(s, "1", setup_text), SimBed(s, "2", setup_text)
    try:
        wait_matched(s, keys.raw_key(WARD, "2"))
        b1.publish(patient_force(setup_text, 50, 1))
        b2.publish(patient_force(setup_text, 50, 2))
        wait_for(lambda: len(col.samples("2")) >= 50, 10, what="bed 2")
        assert col.samples("1") == []
        # a setup update (the acquisition's put after `musclemon setup push`) is followed
        heavier = setup_text.replace("body_mass_kg = 70.0", "body_mass_kg = 95.0")
        s.put(keys.setup_key(WARD, "2"), codec.encode(setup_message("2", heavier, revision=2)))
        wait_for(lambda: "revision 2" in col.last_status("2").text, 10, what="setup revision 2 in the status")
        b2.publish(patient_force(setup_text, 20, 2))
        wait_for(lambda: len(col.samples("2")) >= 70, 10, what="bed 2 after the update")
        kin = col.messages(keys.kinematics_key(WARD, "2"))
        assert kin[-2].flags[0] & pb.ESTIMATE_FLAG_GAP_BEFORE, "estimates restart with the new setup"
    finally:
        b1.close()
        b2.close()


def test_a_setup_taken_freezes_the_new_chain_out_of_full_collections(bus, setup_text):
    """Start-up objects are frozen before "ready"; a bed's chain comes later, so the estimator freezes again
    once it took the setup: a full collection must not scan every bed's model (about 100 ms with 100
    beds, docs/benchmarks.md)."""
    import gc

    s, col, start = bus
    start()
    frozen = gc.get_freeze_count()
    bed = SimBed(s, "5", setup_text)
    try:
        wait_for(
            lambda: col.last_status("5") is not None and "serving" in col.last_status("5").text, 10, what="bed 5 served"
        )
        wait_for(lambda: gc.get_freeze_count() > frozen, 5, what="a gc.freeze() after the setup")
    finally:
        bed.close()


def test_bed_leaving_is_reported(bus, setup_text):
    s, col, start = bus
    start()
    bed = SimBed(s, "7", setup_text)
    wait_for(lambda: col.last_status("7") is not None and "serving" in col.last_status("7").text, 10, what="served")
    bed.token.undeclare()
    bed.token = None
    wait_for(lambda: "offline" in col.last_status("7").text, 10, what="offline status")
    bed.close()


def test_command_line_starts_says_ready_and_stops_cleanly(service, bus_args):
    for sig in (signal.SIGTERM, signal.SIGINT):
        p = service("estimator", "--ward", WARD, "--beds", "1-3,icu-a", *bus_args)
        line = p.wait_line("ready")
        assert "beds 1,2,3,icu-a" in line
        assert p.stop(sig) == 0, p.output
        assert "stopped" in p.output


@pytest.mark.parametrize(
    ("argv", "why"),
    [
        (["--beds", "9-1"], "runs backwards"),
        (["--ward", "a/b"], "'/'"),
        (["--status-period-s", "0"], "argument --status-period-s: must be positive, got 0"),
        (["--queue-max-batches", "0"], "argument --queue-max-batches: must be at least 1, got 0"),
    ],
)
def test_bad_flags_are_refused_naming_the_value(argv, why, capsys):
    with pytest.raises(SystemExit) as e:
        est_main.main(argv)
    assert e.value.code == 2
    assert why in capsys.readouterr().err


def test_a_full_input_ring_drops_counted_and_flagged_batches(bus, setup_text):
    s, col, start = bus
    start("--queue-max-batches", "2", "--history-batches", "0", instance="small")
    bed = SimBed(s, "1", setup_text)
    try:
        wait_matched(s, keys.raw_key(WARD, "1"))
        bed.publish(patient_force(setup_text, 10, 1))  # the setup is in place before the burst
        wait_for(lambda: len(col.samples("1")) == 10, 10, what="first batch")
        bed.publish(patient_force(setup_text, 2000, 1)[10:])  # 199 batches as fast as zenoh takes them

        def accounted():
            st = col.service_status()
            if st is None or st.header.source != "estimator/small":
                return None
            dropped = st.counters.get("dropped_batches", 0)
            return dropped > 0 and len(col.samples("1")) + BATCH * dropped == 2000 and st

        st = wait_for(accounted, 20, what="every batch either estimated or counted as dropped")
        assert st.counters["dropped_batches"] > 0
        statuses = col.messages(keys.service_status_key(WARD, "estimator", "small"))
        assert any(m.level == pb.LEVEL_WARNING and "dropped" in m.text for m in statuses)
        # the burst filled the ring (2 batches): some round took both at once
        assert max(m.gauges["input_backlog"] for m in statuses) >= 2
        kin = col.messages(keys.kinematics_key(WARD, "1"))
        for prev, cur in itertools.pairwise(kin):
            if cur.seq[0] != prev.seq[-1] + 1:
                assert cur.flags[0] & pb.ESTIMATE_FLAG_GAP_BEFORE, f"no gap flag after a drop at seq {cur.seq[0]}"
    finally:
        bed.close()


def test_readme_documents_every_flag():
    from pathlib import Path

    readme = (Path(est_main.__file__).resolve().parents[2] / "README.md").read_text()
    for action in est_main.build_parser()._actions:
        for opt in action.option_strings:
            if opt.startswith("--") and opt != "--help":
                assert f"`{opt}`" in readme, f"{opt} is not in services/estimator/README.md"


def _worker(gather_s: float, rate_hz: float):
    from musclemon.estimator.service import Estimator, EstimatorConfig

    cfg = EstimatorConfig(ward=WARD, zenoh_config=None, instance="g", gather_s=gather_s)
    est = Estimator(None, cfg, threading.Event())
    est._rate_hz, est._rate_t0 = rate_hz, time.monotonic()  # as measured over the last half second
    return est


def _gather_wait_s(est, arrived_s_ago: float, kind: str = "raw") -> float:
    from musclemon.estimator.service import RawIn, SetupUpdate

    first = RawIn("k", b"", time.monotonic() - arrived_s_ago) if kind == "raw" else SetupUpdate("k", b"")
    t0 = time.monotonic()
    est._gather(first)
    return time.monotonic() - t0


def test_a_busy_worker_gathers_a_round_from_the_first_batchs_earliest_arrival():
    # (a window of 0.2 s, so that a loaded machine's scheduling delays of tens of ms cannot decide)
    busy = _worker(0.2, rate_hz=1000.0)  # 200 batches expected in the window: worth waiting for
    assert 0.19 <= _gather_wait_s(busy, 0.0) < 0.5
    assert 0.07 <= _gather_wait_s(busy, 0.12) < 0.15, "a batch that can have waited 120 ms waits only the rest"
    assert _gather_wait_s(busy, 0.3) < 0.05, "a batch that can have waited longer than the window goes at once"
    assert _gather_wait_s(busy, 0.0, kind="setup") < 0.05, "only raw batches wait for company"


def test_a_quiet_ward_is_not_delayed_and_gather_0_never_waits():
    assert _gather_wait_s(_worker(0.2, rate_hz=5.0), 0.0) < 0.05, "1 batch expected in 200 ms: no wait"
    assert _gather_wait_s(_worker(0.0, rate_hz=1e6), 0.0) < 0.05


class _Ring:
    """What the worker uses of zenoh's RingChannel subscriber: ``try_recv``, None when empty."""

    def __init__(self) -> None:
        self.samples: list = []

    def try_recv(self):
        return self.samples.pop(0) if self.samples else None


def _sample(key: str, payload: bytes):
    from types import SimpleNamespace

    return SimpleNamespace(key_expr=key, payload=SimpleNamespace(to_bytes=lambda: payload))


def test_batches_taken_after_a_round_count_their_wait_from_the_previous_drain():
    # A ring cannot tell when a batch arrived: what is found now arrived after the previous look.
    # A round found after a 60 ms round therefore waits only the rest of a 200 ms window, not all of it
    # (a busy worker's rounds stay as large as an idle one's), and one found after a longer round than
    # the window goes at once.
    est = _worker(0.2, rate_hz=1000.0)
    ring = _Ring()
    est._raw_subs = [ring]
    before = time.monotonic()
    assert est._take_raw(10) == []
    drained = time.monotonic()
    time.sleep(0.06)  # the round in between
    ring.samples = [_sample("a", b"x"), _sample("b", b"y")]
    got = est._take_raw(10)
    assert [(g.key, g.payload) for g in got] == [("a", b"x"), ("b", b"y")]
    assert before <= got[0].arrived_after_s <= drained, "stamped with the previous drain, not with now"
    t0 = time.monotonic()
    est._gather(got[0])
    assert 0.05 <= time.monotonic() - t0 < 0.15, "waits the 200 ms window less the ~60 ms already passed"
    ring.samples = [_sample("c", b"z")]
    time.sleep(0.25)
    t0 = time.monotonic()
    est._gather(est._take_raw(10)[0])
    assert time.monotonic() - t0 < 0.05
    ring.samples = [_sample("d", b"w")] * 3
    assert len(est._take_raw(2)) == 2, "at most the limit"


def test_the_gather_window_sleeps_and_a_stop_ends_it_at_once():
    wait = _worker(0.2, rate_hz=1000.0)
    c0 = time.thread_time()
    assert 0.19 <= _gather_wait_s(wait, 0.0) < 0.5
    assert time.thread_time() - c0 < 0.01, "the window is slept, not spun (ADR 0090)"
    stopped = _worker(0.2, rate_hz=1000.0)
    stopped.stop.set()
    assert _gather_wait_s(stopped, 0.0) < 0.05


def test_the_status_reports_the_workers_share_of_the_period_in_rounds():
    from musclemon.bus.service import Counters
    from musclemon.estimator.health import Health

    h = Health(ward=WARD, instance="t", counters=Counters())
    h._last_t = time.monotonic() - 2.0  # a period of 2 s
    msg = h.status(beds_total=0, beds_served=[], backlog=0, pending=0, busy_s=0.5)
    assert msg.gauges["worker_busy_pct"] == pytest.approx(25.0, rel=0.05)


def test_missed_raw_batches_are_counted_from_the_batch_numbers():
    est = _worker(0.0, rate_hz=0.0)
    for b in (0, 1, 4, 4, 5):  # 2 and 3 never came; 4 twice is not a loss
        est._count_missed("1", b)
    est._count_missed("2", 7)  # a bed's first batch: nothing to compare with
    assert est.counters.get("dropped_batches") == 2
    for b in (0, 1, 2):  # the acquisition restarted: its count starts again, nothing lost
        est._count_missed("1", b)
    assert est.counters.get("dropped_batches") == 2
