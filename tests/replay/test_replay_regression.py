"""Regression: record a simulated session with a live estimator, replay its raw stream into a fresh
estimator, record again: the estimator outputs of the two files match exactly (`musclemon compare`)."""

from __future__ import annotations

import importlib.util
import subprocess
import threading
import time
from pathlib import Path

import pytest

from musclemon import keys
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import read_messages
from musclemon.recording.naming import recordings_of
from musclemon.research import compare as cmp
from tests.conftest import musclemon_cmd, wait_for
from tests.test_logger import WARD, StatusWatch, adv_publisher, setup_msg, start_logger, wait_subscribed

BED = "3"
BATCH = 8

pytestmark = pytest.mark.slow


def _estimator_available() -> str:
    if importlib.util.find_spec("musclemon.estimator.main") is None:
        return "the estimator service (musclemon.estimator.main) is not built yet"
    if importlib.util.find_spec("musclemon.model.chain") is None:
        return "the model chain (musclemon.model.chain) is not built yet"
    if importlib.util.find_spec("musclemon.simulate.patient") is None:
        return "the patient simulator (musclemon.simulate.patient) is not built yet"
    return ""


def _session_batches() -> list[bytes]:
    """Two quick repetitions of the simulated patient on examples/bed.toml, as RawBatch payloads."""
    from musclemon.bedsetup import parse_setup
    from musclemon.simulate.patient import ExercisePlan, simulate_trial

    setup = parse_setup(setup_msg().toml, source="examples/bed.toml")
    plan = ExercisePlan(
        sets=1,
        reps_per_set=2,
        theta_min_deg=20.0,
        theta_max_deg=100.0,
        peak_omega_deg_s=120.0,
        eccentric_peak_omega_deg_s=100.0,
        hold_top_s=0.1,
        pause_between_reps_s=0.3,
        rest_between_sets_s=1.0,
        lead_in_s=0.5,
    )
    trial = simulate_trial(setup, plan, rate_hz=80.0, seed=7)
    n = len(trial) // BATCH * BATCH
    t0 = 1_797_000_000_000_000_000
    out = []
    for b in range(n // BATCH):
        sl = slice(b * BATCH, (b + 1) * BATCH)
        seq = list(range(b * BATCH, (b + 1) * BATCH))
        t_dev = [round(t * 1e9) for t in trial.t_s[sl]]
        msg = pb.RawBatch(
            header=codec.make_header(
                pb.RawBatch, ward=WARD, bed=BED, source="acquisition/sim", batch_seq=b, mode=pb.GENERATION_MODE_DEMO
            ),
            device_id="sim",
            nominal_rate_hz=80.0,
            device_session=1,
            seq=seq,
            t_device_ns=t_dev,
            t_host_ns=[t0 + t for t in t_dev],
            adc_counts=[int(c) for c in trial.adc_counts[sl]],
            force_n=[float(f) for f in trial.force_n[sl]],
            flags=[0] * BATCH,
        )
        out.append(codec.encode(msg))
    return out


class _LastSeq:
    """Highest raw seq covered by the kinematics and muscle batches seen on the bus."""

    def __init__(self, session) -> None:
        self.kin = -1
        self.mus = -1
        self.counts = {"kinematics": 0, "muscles": 0}
        self._lock = threading.Lock()
        self._subs = [
            session.declare_subscriber(keys.kinematics_key(WARD, BED), lambda s: self._on(s, "kinematics")),
            session.declare_subscriber(keys.muscles_key(WARD, BED), lambda s: self._on(s, "muscles")),
        ]

    def _on(self, sample, kind: str) -> None:
        cls = pb.KinematicsBatch if kind == "kinematics" else pb.MuscleBatch
        try:
            m = codec.decode(sample.payload.to_bytes(), cls)
        except Exception:
            return
        with self._lock:
            self.counts[kind] += 1
            if m.seq:
                if kind == "kinematics":
                    self.kin = max(self.kin, m.seq[-1])
                else:
                    self.mus = max(self.mus, m.seq[-1])

    def covers(self, seq: int) -> bool:
        with self._lock:
            return self.kin >= seq and self.mus >= seq

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def _estimator(service, bus_args):
    p = service(
        "estimator",
        "--ward",
        WARD,
        "--history-batches",
        "0",
        "--status-period-s",
        "0.5",
        "--max-pending-batches",
        "1000",
        *bus_args,
    )
    return p


def _wait_estimator_subscribed(peer) -> None:
    """The estimator declares its subscribers before its liveliness token: once the token is seen here,
    the subscriptions are known here too (the logger's subscription alone would match the raw key)."""

    def alive() -> bool:
        return any(
            r.ok is not None for r in peer.liveliness().get(keys.service_alive_expr(WARD, "estimator"), timeout=0.5)
        )

    wait_for(alive, 30, what="the estimator's liveliness token")
    wait_subscribed(peer, keys.raw_key(WARD, BED), 30)


def test_replayed_raw_stream_gives_the_same_estimates(service, bus_args, peer_factory, tmp_path) -> None:
    why = _estimator_available()
    if why:
        pytest.skip(why)
    batches = _session_batches()
    last_seq = len(batches) * BATCH - 1
    setup_data = codec.encode(setup_msg(BED))
    a_dir, b_dir = tmp_path / "a", tmp_path / "b"

    # ---- session A: a live acquisition (this test), a live estimator, the logger
    peer = peer_factory()
    q = peer.declare_queryable(
        keys.setup_key(WARD, BED), lambda query: query.reply(keys.setup_key(WARD, BED), setup_data)
    )
    est = _estimator(service, bus_args)
    log_a = start_logger(service, a_dir, bus_args, "--instance", "a")
    pub = adv_publisher(peer, keys.raw_key(WARD, BED))
    watch = _LastSeq(peer)
    _wait_estimator_subscribed(peer)
    wait_for(lambda: pub is not None, 1)
    peer.put(keys.setup_key(WARD, BED), setup_data)
    t_start = time.monotonic()
    for i, data in enumerate(batches):  # 20 times faster than the device's 10 batches/s, paced like it
        wait_for(lambda i=i: time.monotonic() >= t_start + i * 0.005, 5, interval_s=0.001)
        pub.put(data)
    wait_for(lambda: watch.covers(last_seq), 60, what="estimates of the whole session A")
    counts_a = dict(watch.counts)
    assert counts_a["kinematics"] == len(batches), f"one estimate per raw batch, got {counts_a}"
    status = StatusWatch(peer)
    status.wait_counter("messages_written", len(batches) + counts_a["kinematics"] + counts_a["muscles"], instance="a")
    assert log_a.stop() == 0, log_a.output
    assert est.stop() == 0, est.output
    pub.undeclare()
    q.undeclare()
    watch.close()
    (file_a,) = recordings_of(a_dir, WARD)
    kin_a = [m for m in read_messages(file_a) if m.topic == keys.kinematics_key(WARD, BED)]
    assert len(kin_a) == counts_a["kinematics"] > 0, "the logger must hold every estimate the bus carried"

    # ---- session B: a fresh estimator, the replay of A's raw stream and setup, another logger
    watch = _LastSeq(peer)
    est = _estimator(service, bus_args)
    log_b = start_logger(service, b_dir, bus_args, "--instance", "b")
    _wait_estimator_subscribed(peer)
    rep = subprocess.run(
        musclemon_cmd(
            "replay",
            str(file_a),
            "--wait-subscribers-s",
            "20",
            "--wait-alive",
            "estimator",
            "--linger-s",
            "2",
            "--no-progress",
            *bus_args,
        ),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert rep.returncode == 0, rep.stdout + rep.stderr
    assert "messages on 2 keys" in rep.stdout, rep.stdout  # raw and setup only
    wait_for(lambda: watch.covers(last_seq), 60, what="estimates of the replayed session")
    counts_b = dict(watch.counts)
    status.wait_counter("messages_written", len(batches) + counts_b["kinematics"] + counts_b["muscles"], instance="b")
    assert log_b.stop() == 0
    assert est.stop() == 0
    watch.close()
    status.undeclare()
    (file_b,) = recordings_of(b_dir, WARD)

    # raw in B is A's raw marked REPLAY; the estimates carry that mark on
    raw_b = [m.decode() for m in read_messages(file_b) if m.topic == keys.raw_key(WARD, BED)]
    assert raw_b and all(m.header.mode == pb.GENERATION_MODE_REPLAY for m in raw_b)
    kin_b = [m.decode() for m in read_messages(file_b) if m.topic == keys.kinematics_key(WARD, BED)]
    assert all(m.header.mode == pb.GENERATION_MODE_REPLAY for m in kin_b), "replayed data stays marked downstream"

    out = subprocess.run(
        musclemon_cmd("compare", str(file_a), str(file_b), "--streams", "kinematics,muscles,summary"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, f"estimates differ after replay:\n{out.stdout}{out.stderr}"
    assert "the recordings hold the same data" in out.stdout
    c = cmp.compare([file_a], [file_b], topics={keys.kinematics_key(WARD, BED), keys.muscles_key(WARD, BED)})
    assert c.equal and all(t.count_a > 0 for t in c.topics)
    assert all(t.provenance_differences.get("mode", 0) == t.count_a for t in c.topics), "B is marked REPLAY"
    # the physiotherapist's report reads the real estimator's output
    from musclemon.clinic import report

    html_path = tmp_path / "report.html"
    assert report.main([str(file_a), "--out", str(html_path)]) == 0
    page = html_path.read_text()
    # the bed's overview, then Fig. 11 and Fig. 12 (6 charts each) of its set
    assert "Bed 3" in page and page.count("<svg ") >= 13 and "SIMULATED PATIENT" in page
    assert "Repetitions" in page, "the two simulated repetitions must be in the report"
    # and the raw streams differ only in provenance (mode), never in data
    raw = cmp.compare([file_a], [file_b], topics={keys.raw_key(WARD, BED)})
    assert raw.equal and raw.topics[0].provenance_differences == {"mode": len(batches)}


def test_skip_reason_names_the_missing_module() -> None:
    why = _estimator_available()
    assert why == "" or "not built yet" in why
    assert Path(__file__).name.startswith("test_replay")
