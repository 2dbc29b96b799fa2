"""Set-end cues end to end (issue 20, part 3): a fatiguing simulated patient over real zenoh on loopback into
the real estimator (a subprocess); the cues on the bus, in the logger's real MCAP file, and in the report."""

from __future__ import annotations

import threading
import time

import pytest

from musclemon import keys
from musclemon.clinic import report
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import read_cues, read_messages
from musclemon.recording.naming import recordings_of

from helpers.cue_fixtures import REPS, STOP_PCT, raw_batches, setup_message
from helpers.live_session import serve_setup
from helpers.logger_bus import WARD, StatusWatch, adv_publisher, start_logger, wait_subscribed
from helpers.waiting import wait_for

BED = "5"

pytestmark = pytest.mark.slow


class _Arrivals:
    """Summaries and cues of the bed as they arrive here, in one list (arrival order)."""

    def __init__(self, session) -> None:
        self.items: list[tuple[str, object]] = []
        self._lock = threading.Lock()
        self._subs = [
            session.declare_subscriber(keys.summary_key(WARD, BED), lambda s: self._on(s, pb.Summary)),
            session.declare_subscriber(keys.cue_key(WARD, BED), lambda s: self._on(s, pb.Cue)),
        ]

    def _on(self, sample, cls) -> None:
        try:
            msg = codec.decode(sample.payload.to_bytes(), cls)
        except Exception:
            return
        with self._lock:
            self.items.append((cls.__name__, msg))

    def of(self, name: str) -> list:
        with self._lock:
            return [m for n, m in self.items if n == name]

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def test_a_fatiguing_patient_raises_the_cues_live_and_the_report_lists_them(
    service, bus_args, peer_factory, tmp_path
) -> None:
    batches = [codec.encode(b) for b in raw_batches(WARD, BED, seconds=33.0)]
    setup_data = codec.encode(setup_message(WARD, BED))
    peer = peer_factory()
    q = serve_setup(peer, WARD, BED, setup_data)
    est = service("estimator", "--ward", WARD, "--history-batches", "0", "--max-pending-batches", "1000", *bus_args)
    log = start_logger(service, tmp_path, bus_args)
    seen = _Arrivals(peer)
    wait_for(
        lambda: any(
            r.ok is not None for r in peer.liveliness().get(keys.service_alive_expr(WARD, "estimator"), timeout=0.5)
        ),
        30,
        what="the estimator's liveliness token",
    )
    pub = adv_publisher(peer, keys.raw_key(WARD, BED))
    wait_subscribed(peer, keys.raw_key(WARD, BED), 30)
    peer.put(keys.setup_key(WARD, BED), setup_data)
    t_start = time.monotonic()
    for i, data in enumerate(batches):  # ten times the device's pace
        wait_for(lambda i=i: time.monotonic() >= t_start + i * 0.01, 5, interval_s=0.001)
        pub.put(data)
    wait_for(lambda: len(seen.of("Cue")) >= 6, 60, what="three cues raised and cleared on the bus")

    # live: the velocity-loss cue arrives with its crossing repetition, before the next repetition's summary
    order = [(n, m) for n, m in seen.items]
    reps = [m.repetition for n, m in order if n == "Summary" and m.WhichOneof("kind") == "repetition"]
    crossing = next(r for r in reps if r.velocity_loss_pct >= STOP_PCT)
    raised = next(m for n, m in order if n == "Cue" and m.kind == pb.CUE_KIND_VELOCITY_LOSS and m.active)
    assert raised.repetition_number == crossing.rep_index + 1 and raised.raised_t_device_ns == crossing.t_end_device_ns
    pos = next(k for k, (_, m) in enumerate(order) if m is raised)
    nxt = next(
        k
        for k, (n, m) in enumerate(order)
        if n == "Summary" and m.WhichOneof("kind") == "repetition" and m.repetition.rep_index == crossing.rep_index + 1
    )
    assert pos < nxt, "within one repetition: the cue is on the bus before the next repetition's summary"
    kinds = {(m.kind, m.active) for m in seen.of("Cue")}
    assert kinds == {(k, a) for k in (1, 2, 3) for a in (True, False)}, kinds

    # the logger records them (every published cue, unchanged) in a real MCAP file
    status = StatusWatch(peer)
    status.wait_counter("messages_written", 3 * len(batches) + len(reps) + 1 + 6, timeout_s=30)
    assert log.stop() == 0, log.output
    assert est.stop() == 0, est.output
    pub.undeclare()
    q.undeclare()
    seen.close()
    status.undeclare()
    (path,) = recordings_of(tmp_path, WARD)
    stored = [m.decode() for m in read_messages(path, recover=False) if m.topic == keys.cue_key(WARD, BED)]
    assert [codec.encode(c) for c in stored] == [codec.encode(c) for c in seen.of("Cue")]
    cues = read_cues(path)
    assert [(c.bed, c.raised.kind, c.raised.repetition_number, c.standing) for c in cues] == [
        (BED, pb.CUE_KIND_SHORT_RANGE, 1, False),
        (BED, pb.CUE_KIND_VELOCITY_LOSS, crossing.rep_index + 1, False),
        (BED, pb.CUE_KIND_SET_COMPLETE, REPS, False),
    ]
    assert all(c.cleared_utc_ns >= c.raised_utc_ns > 0 for c in cues), "raised, then cleared, on the wall clock"

    # the report lists them
    out = tmp_path / "report.html"
    assert report.main([str(path), "--out", str(out)]) == 0
    page = out.read_text()
    start = page.index('<h2 id="set-end-cues">Set-end cues</h2>')
    section = page[start : page.index("</table>", start)]
    rows = section.split("<tr>")[2:]
    assert len(rows) == 3, section
    vl = next(r for r in rows if "velocity loss</td>" in r)
    assert f"<td>{BED}</td><td>1</td><td>{crossing.rep_index + 1}</td>" in vl
    assert f"velocity loss {crossing.velocity_loss_pct:.1f} %" in vl and f"stop at {STOP_PCT:g} %" in vl
    assert "the set ended" in vl
    done = next(r for r in rows if "set complete" in r)
    assert f"{REPS} repetitions" in done and f"{REPS} prescribed" in done
