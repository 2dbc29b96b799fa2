"""The ward's recording policy (docs/adr/0091-recording-policy.md): what the file says, and that every reader
gets the same data from a ``recompute`` file (the default) as from a ``full`` one.

The end-to-end test records one simulated session with a live estimator over real zenoh on loopback into two
real loggers at once, one per policy, then reads both files back with ``report``, ``compare``, ``replay``
and ``mcap info``.
"""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from musclemon import keys
from musclemon.clinic import report
from musclemon.errors import RecordingError
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.model.version import model_version
from musclemon.recording import METADATA_NAME, RecordingWriter, read_messages, read_metadata
from musclemon.recording.estimates import Recomputation, read_with_estimates
from musclemon.recording.naming import recordings_of
from musclemon.recording.policy import (
    DEFAULT_POLICY,
    OMITTED_KEY,
    POLICY_KEY,
    EstimatePolicy,
    parse_policy,
    policy_of,
    records_key,
)
from musclemon.recording.reader import scan
from musclemon.research import compare as cmp

from helpers.live_session import (
    BATCH,
    BED,
    LastSeq,
    estimator_available,
    serve_setup,
    session_batches,
    start_estimator,
    wait_estimator_subscribed,
)
from helpers.logger_bus import WARD, StatusWatch, adv_publisher, setup_msg, start_logger
from helpers.proc import musclemon_cmd
from helpers.waiting import wait_for

KIN, MUS, RAW = keys.kinematics_key(WARD, BED), keys.muscles_key(WARD, BED), keys.raw_key(WARD, BED)


def test_policy_names_and_what_each_records() -> None:
    assert DEFAULT_POLICY is EstimatePolicy.RECOMPUTE, "the ward's default leaves the estimates out"
    assert parse_policy(" Full ") is EstimatePolicy.FULL
    with pytest.raises(RecordingError, match=r"--record-estimates: unknown recording policy 'half' \(choose full"):
        parse_policy("half")
    for key in (RAW, keys.setup_key(WARD, BED), keys.summary_key(WARD, BED), keys.alarm_key(WARD, BED)):
        assert records_key(EstimatePolicy.RECOMPUTE, key), f"{key} is kept in full by every policy"
    assert not records_key(EstimatePolicy.RECOMPUTE, KIN) and not records_key(EstimatePolicy.RECOMPUTE, MUS)
    assert records_key(EstimatePolicy.FULL, KIN) and records_key(EstimatePolicy.FULL, MUS)
    assert policy_of([]) is EstimatePolicy.FULL, "a file of an older logger names no policy: it holds everything"
    with pytest.raises(RecordingError, match=r"x.mcap: metadata musclemon.record_estimates: unknown .* 'some'"):
        policy_of([(METADATA_NAME, {POLICY_KEY: "some"})], path="x.mcap")


def test_a_recompute_file_without_the_estimator_is_an_error_naming_it(tmp_path, monkeypatch) -> None:
    import musclemon.recording.estimates as est

    path = tmp_path / "r.mcap"
    with RecordingWriter(path) as w:
        w.add_metadata(METADATA_NAME, {"ward": WARD, POLICY_KEY: "recompute", OMITTED_KEY: "kinematics,muscles"})
        w.write_message(keys.setup_key(WARD, BED), setup_msg(BED), log_time_ns=10**18)
        w.write_message(RAW, pb.RawBatch(header=codec.make_header(pb.RawBatch, ward=WARD, bed=BED)), log_time_ns=10**18)
    assert est.files_to_recompute([path]) == [path]
    assert est.files_to_recompute([path], RAW.__eq__) == [], "a reader of raw only recomputes nothing"
    assert est.files_to_recompute([path], KIN.__eq__) == [path]
    monkeypatch.setattr(est, "REESTIMATOR", "musclemon.no_such_estimator")
    assert [m.topic for m in est.read_with_estimates(path, topic_filter=RAW.__eq__)] == [RAW]
    with pytest.raises(RecordingError, match=r"r.mcap: the recording policy left the estimates out and the estimator"):
        list(est.read_with_estimates(path))


def _tables(page: str) -> str:
    """The report's printed numbers: the page without its charts, its notes (file names, the recomputation
    notice) and the files' time spans (two loggers' files begin and end with their own status messages,
    whatever their policy)."""
    page = re.sub(r"<svg .*?</svg>", "", page, flags=re.S)
    page = re.sub(r'<p class="note">.*?</p>', "", page, flags=re.S)
    return re.sub(r'<table class="meta"><caption>Who, where, when</caption>.*?</table>', "", page, flags=re.S)


def _with_model_version(src: Path, dst: Path, version: str) -> None:
    """A copy of ``src`` whose metadata names another model version (as another installation records it)."""
    with RecordingWriter(dst) as w:
        for name, data in read_metadata(src):
            w.add_metadata(name, {**data, "model_version": version} if name == METADATA_NAME else data)
        for m in read_messages(src):
            cls = pb.RawBatch if m.topic == RAW else type(m.decode())
            w.write(m.topic, cls, m.data, log_time_ns=m.log_time_ns, publish_time_ns=m.publish_time_ns)


@pytest.mark.slow
def test_every_reader_gets_the_same_data_from_each_policy(service, bus_args, peer_factory, tmp_path) -> None:
    why = estimator_available()
    if why:
        pytest.skip(why)
    batches = session_batches()
    last_seq = len(batches) * BATCH - 1
    setup_data = codec.encode(setup_msg(BED))
    full_dir, default_dir = tmp_path / "full", tmp_path / "default"

    peer = peer_factory()
    q = serve_setup(peer, WARD, BED, setup_data)
    # both loggers and the estimator before the first sample: the estimator starts fresh with the files
    log_full = start_logger(service, full_dir, bus_args, "--instance", "f", "--record-estimates", "full")
    log_default = service("logger", "--out", str(default_dir), "--ward", WARD, "--instance", "d", *bus_args)
    log_default.wait_line("ready", 20)
    watch = LastSeq(peer)  # before the estimator: it knows this subscriber from its first output on
    est = start_estimator(service, bus_args)
    pub = adv_publisher(peer, RAW)
    status = StatusWatch(peer)
    wait_estimator_subscribed(peer)
    peer.put(keys.setup_key(WARD, BED), setup_data)
    t_start = time.monotonic()
    for i, data in enumerate(batches):  # paced as the regression test paces them
        wait_for(lambda i=i: time.monotonic() >= t_start + i * 0.005, 5, interval_s=0.001)
        pub.put(data)
    wait_for(lambda: watch.covers(last_seq), 60, what="estimates of the whole session")
    n_est = 2 * len(batches)  # the estimator publishes one kinematics and one muscle batch per raw batch
    status.wait_counter("messages_written", len(batches) + n_est, instance="f")
    status.wait_counter("messages_not_recorded", n_est, instance="d")
    status.wait_counter("messages_written", len(batches), instance="d")
    assert log_full.stop() == 0, log_full.output
    assert log_default.stop() == 0, log_default.output
    assert est.stop() == 0, est.output
    pub.undeclare()
    q.undeclare()
    watch.close()
    status.undeclare()
    (file_f,) = recordings_of(full_dir, WARD)
    (file_d,) = recordings_of(default_dir, WARD)
    summaries_f = [m for m in read_messages(file_f) if m.topic == keys.summary_key(WARD, BED)]
    counts_f = scan(file_f).topics
    assert counts_f[KIN][1] == counts_f[MUS][1] == len(batches), "the full file holds one estimate per raw batch"

    # ---- the policy is in each file's metadata; the default file holds no estimates, every raw sample
    meta_f = dict(read_metadata(file_f))[METADATA_NAME]
    meta_d = dict(read_metadata(file_d))[METADATA_NAME]
    assert (meta_f[POLICY_KEY], meta_f[OMITTED_KEY]) == ("full", "")
    assert (meta_d[POLICY_KEY], meta_d[OMITTED_KEY]) == ("recompute", "kinematics,muscles")
    info_d = scan(file_d)
    assert KIN not in info_d.topics and MUS not in info_d.topics, "the default policy leaves the estimates out"
    assert summaries_f, "the live estimator completed repetitions"
    assert info_d.topics[keys.summary_key(WARD, BED)][1] == len(summaries_f), "summaries are kept in full"
    for f in (file_f, file_d):
        seqs = [s for m in read_messages(f, topic_filter=RAW.__eq__) for s in m.decode().seq]
        assert seqs == list(range(last_seq + 1)), f"{f.name}: every raw sample, by sequence number"
    assert file_d.stat().st_size < file_f.stat().st_size / 3, "the default policy must cost much less"

    # ---- the shared reader: the recomputed estimates are the live ones, and it names the model version
    notes: list[str] = []
    done: list[Recomputation] = []
    recomputed = [m for m in read_with_estimates(file_d, notify=notes.append, recomputed=done) if m.topic in (KIN, MUS)]
    assert len(recomputed) == n_est and done[0].model_version == model_version() and not done[0].mismatched
    assert notes == [done[0].notice()] and f"with model version {model_version()}" in notes[0]
    c = cmp.compare([file_f], [file_d], topics={KIN, MUS, keys.summary_key(WARD, BED), RAW})
    assert c.equal, cmp.format_comparison(c)
    assert {t.topic: t.count_a for t in c.topics}[MUS] == len(batches) == {t.topic: t.count_b for t in c.topics}[MUS]
    out = subprocess.run(
        musclemon_cmd("compare", str(file_f), str(file_d), "--streams", "kinematics,muscles,summary"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0 and "the recordings hold the same data" in out.stdout, out.stdout + out.stderr
    assert "recomputed (recording policy recompute)" in out.stderr, "compare says the estimates were recomputed"

    # ---- the session report: the same numbers under both policies
    pages = {}
    for name, f in (("full", file_f), ("default", file_d)):
        html_path = tmp_path / f"{name}.html"
        assert report.main([str(f), "--out", str(html_path)]) == 0
        pages[name] = html_path.read_text()
    assert "<caption>Repetitions</caption>" in pages["full"], "the report shows the session's repetitions"
    reps_tables = re.findall(r'<table class="reps">.*?</table>', pages["full"], re.S)
    assert sum(t.count("<tr><td>") for t in reps_tables) == len(summaries_f) == 2, "one row per recorded repetition"
    assert _tables(pages["default"]) == _tables(pages["full"]), "the report's numbers must not depend on the policy"
    images = {name: re.findall(r"<svg .*?</svg>", page, re.S) for name, page in pages.items()}
    assert len(images["full"]) >= 2 and images["default"] == images["full"], (
        "the plots of Figs. 11-12 drawn from the recomputed estimates must be those drawn from the live ones"
    )

    # ---- Rerun imports the real logger's file of each policy
    import rerun.chunk as rrc

    rerun = Path(sys.executable).with_name("rerun")
    for f in (file_f, file_d):
        rrd = tmp_path / f"{f.parent.name}.rrd"
        done_rr = subprocess.run(
            [str(rerun), str(f), "--save", str(rrd), "--bind", "127.0.0.1", "--port", "0"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done_rr.returncode == 0 and rrd.exists(), done_rr.stderr
        rows = 0
        for ch in rrc.RrdReader(rrd).stream().collect().stream():
            if str(ch.entity_path) == f"/{RAW}" and not ch.is_static:
                rows += ch.to_record_batch().num_rows
        assert rows == len(batches), f"Rerun must import every RawBatch of the {f.parent.name} policy's file"

    # ---- mcap info: each stream's share of the bytes, and the policy
    info = subprocess.run(musclemon_cmd("mcap", "info", str(file_d)), capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    raw_line = next(line for line in info.stdout.splitlines() if line.rstrip().endswith(" raw"))
    share = float(raw_line.split("%")[0])
    raw_bytes = sum(len(m.data) for m in read_messages(file_d, topic_filter=RAW.__eq__))
    total = sum(info_d.topic_bytes.values())
    assert share == pytest.approx(100 * raw_bytes / total, abs=0.05), raw_line
    assert "policy   recompute" in info.stdout

    # ---- replay --all re-estimates and names the model version; its estimates reach the bus
    got: dict[str, int] = {"kin": 0}
    lock = threading.Lock()

    def on_kin(_sample) -> None:
        with lock:
            got["kin"] += 1

    sub = peer.declare_subscriber(KIN, on_kin)
    rep = subprocess.run(
        musclemon_cmd(
            "replay", str(file_d), "--all", "--as-fast-as-possible", "--linger-s", "1", "--no-progress", *bus_args
        ),
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert rep.returncode == 0, rep.stdout + rep.stderr
    assert f"recomputed (recording policy recompute) with model version {model_version()}" in rep.stdout, rep.stdout
    wait_for(lambda: got["kin"] >= len(batches), 20, what="the replayed, recomputed kinematics")
    sub.undeclare()
    plain = subprocess.run(
        musclemon_cmd("replay", str(file_d), "--as-fast-as-possible", "--linger-s", "0.2", "--no-progress", *bus_args),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert plain.returncode == 0 and "hold no estimates (recording policy recompute)" in plain.stdout, plain.stdout

    # ---- a file of another model version says so when its estimates are recomputed
    other = tmp_path / "other.mcap"
    _with_model_version(file_d, other, "0.0.9+data.000000000000")
    notes.clear()
    assert sum(1 for m in read_with_estimates(other, notify=notes.append) if m.topic == KIN) == len(batches)
    assert "WARNING: other.mcap was recorded with model version 0.0.9+data.000000000000, not" in notes[0], notes
    page = tmp_path / "other.html"
    rep = subprocess.run(
        musclemon_cmd("report", str(other), "--out", str(page)), capture_output=True, text=True, timeout=120
    )
    assert rep.returncode == 0 and "recorded with model version 0.0.9+data.000000000000" in rep.stderr, rep.stderr


@pytest.mark.slow
def test_a_rotated_file_alone_gets_the_live_estimates(service, bus_args, peer_factory, tmp_path) -> None:
    """A file opened by rotation mid-session is re-estimated after the files before it (its previous_file
    chain), so its estimates are those the live estimator published, not a fresh start's."""
    why = estimator_available()
    if why:
        pytest.skip(why)
    batches = session_batches()
    last_seq = len(batches) * BATCH - 1
    setup_data = codec.encode(setup_msg(BED))
    full_dir, rot_dir = tmp_path / "full", tmp_path / "rotated"
    peer = peer_factory()
    q = serve_setup(peer, WARD, BED, setup_data)
    log_full = start_logger(service, full_dir, bus_args, "--instance", "f", "--record-estimates", "full")
    log_rot = start_logger(
        service, rot_dir, bus_args, "--instance", "r", "--record-estimates", "recompute", "--rotate-s", "0.4"
    )
    watch = LastSeq(peer)  # before the estimator: it knows this subscriber from its first output on
    est = start_estimator(service, bus_args)
    pub = adv_publisher(peer, RAW)
    status = StatusWatch(peer)
    wait_estimator_subscribed(peer)
    peer.put(keys.setup_key(WARD, BED), setup_data)
    t_start = time.monotonic()
    for i, data in enumerate(batches):  # over about 2 s, so that the rotating logger opens several files
        wait_for(lambda i=i: time.monotonic() >= t_start + i * 0.025, 5, interval_s=0.002)
        pub.put(data)
    wait_for(lambda: watch.covers(last_seq), 60, what="estimates of the whole session")
    n_est = 2 * len(batches)  # the estimator publishes one kinematics and one muscle batch per raw batch
    status.wait_counter("messages_written", len(batches) + n_est, instance="f")
    status.wait_counter("messages_not_recorded", n_est, instance="r")
    for p in (log_full, log_rot, est):
        assert p.stop() == 0, p.output
    pub.undeclare()
    q.undeclare()
    watch.close()
    status.undeclare()
    (file_f,) = recordings_of(full_dir, WARD)
    rotated = recordings_of(rot_dir, WARD)
    live = {m.decode().seq[0]: m.data for m in read_messages(file_f, topic_filter=MUS.__eq__)}
    with_raw = [f for f in rotated if RAW in scan(f).topics and scan(f).topics[RAW][1] > 0]
    assert len(with_raw) >= 3, f"the session must span several files, got {[f.name for f in rotated]}"
    for f in with_raw[1:]:
        done: list[Recomputation] = []
        got = [m for m in read_with_estimates(f, notify=None, recomputed=done) if m.topic == MUS]
        assert got and done[0].warmup, f"{f.name}: re-estimated after the files before it"
        n_raw = scan(f).topics[RAW][1]
        assert len(got) == n_raw, f"{f.name}: one muscle batch per raw batch of this file, none of the others"
        for m in got:
            msg = m.decode()
            mine = pb.MuscleBatch.FromString(live[msg.seq[0]])
            for h in (msg.header, mine.header):
                h.source, h.publish_time_ns = "", 0
            assert msg == mine, f"{f.name}: the muscle batch of seq {msg.seq[0]} differs from the live one"


def test_each_bed_is_re_estimated_from_its_own_setup_record(tmp_path) -> None:
    """Setups known only from the file's ``setup/<bed>`` metadata (a rotated file holds no setup message), two
    beds interleaved, a third with no setup at all: no estimate is guessed for it."""
    why = estimator_available()
    if why:
        pytest.skip(why)
    from musclemon.recording import SETUP_METADATA_PREFIX

    batches = [pb.RawBatch.FromString(b) for b in session_batches()[:30]]
    path = tmp_path / "two-beds.mcap"
    setup = setup_msg(BED)
    with RecordingWriter(path) as w:
        w.add_metadata(METADATA_NAME, {"ward": WARD, POLICY_KEY: "recompute", OMITTED_KEY: "kinematics,muscles"})
        for bed in (BED, "4"):
            record = {"toml": setup.toml, "sha256": setup.sha256, "revision": "1", "origin": "test"}
            w.add_metadata(SETUP_METADATA_PREFIX + bed, record)
        for i, msg in enumerate(batches):
            for k, bed in enumerate((BED, "4", "5")):
                msg.header.bed = bed
                t = 10**18 + i * 100_000_000 + k
                w.write_message(keys.raw_key(WARD, bed), msg, log_time_ns=t, publish_time_ns=t)
    notes: list[str] = []
    got: dict[str, list[pb.KinematicsBatch]] = {}
    for m in read_with_estimates(path, notify=notes.append):
        if keys.parse_key(m.topic).stream == keys.Stream.KINEMATICS:
            got.setdefault(keys.parse_key(m.topic).bed, []).append(m.decode())
    assert sorted(got) == [BED, "4"], "bed 5 has no setup: it gets no estimate"
    assert len(got[BED]) == len(got["4"]) == len(batches), "one estimate per raw batch of each bed"
    for a, b in zip(got[BED], got["4"], strict=True):
        assert b.header.bed == "4" and list(a.theta_rad) == list(b.theta_rad), "the same raw, the same setup"
    assert "for bed(s) w1/3, w1/4, w1/5" in notes[0], notes


def test_bench_bytes_per_bed_hour_puts_the_default_under_30_mb(tmp_path) -> None:
    """The bench's bed-hour, shortened: the default policy within the issue's 30 MB, `full` as before."""
    from musclemon.bench.logger import bench_bytes_per_bed_hour

    got = bench_bytes_per_bed_hour(30.0, tmp_path)
    assert set(got) == {"full", "float32", "decimated", "decimated+float32", "recompute"}
    assert got["recompute"]["mb_per_bed_hour"] < 30.0 < got["decimated"]["mb_per_bed_hour"], got["recompute"]
    assert got["full"]["mb_per_bed_hour"] > 150.0, "every estimate in float64 at 80 Hz is the old ~214 MB"
    assert set(got["recompute"]["payload_share"]) == {"raw", "setup", "summary", "estimator"}, "no estimate"
    assert got["recompute"]["payload_share"]["raw"] > 0.9


def test_the_report_of_a_recompute_file_has_the_numbers_of_the_full_file(tmp_path) -> None:
    """A simulated session recorded by the estimator's own round path, and its copy under the default policy:
    the report's arrays from the recomputed columns (docs/adr/0097) are those of the recorded messages and
    the printed numbers are the same."""
    why = estimator_available()
    if why:
        pytest.skip(why)
    import numpy as np

    from musclemon.clinic.session_data import MUSCLE_FIELDS
    from musclemon.data import default_setup_path
    from musclemon.estimator.simulated_session import BedSession, record_session
    from musclemon.recording.policy import policy_metadata
    from musclemon.simulate.patient import ExercisePlan

    plan = ExercisePlan(reps_per_set=3, rest_between_sets_s=11.0, sets=1)
    bed = BedSession("2", default_setup_path().read_text(), plan, seed=3, duration_s=40.0)
    full_path = record_session(tmp_path / "full.mcap", [bed], ward=WARD, t0_ns=10**18)
    rec_path = tmp_path / "recompute.mcap"
    with RecordingWriter(rec_path) as w:  # what the default logger keeps of the same session
        for name, data in read_metadata(full_path):
            extra = policy_metadata(EstimatePolicy.RECOMPUTE) if name == METADATA_NAME else {}
            w.add_metadata(name, {**data, **extra})
        for m in read_messages(full_path):
            if records_key(EstimatePolicy.RECOMPUTE, m.topic):
                cls = pb.RawBatch if keys.parse_key(m.topic).stream == keys.Stream.RAW else type(m.decode())
                w.write(m.topic, cls, m.data, log_time_ns=m.log_time_ns, publish_time_ns=m.publish_time_ns)
    full, rec = report.load_session([full_path]), report.load_session([rec_path])
    assert not full.recomputed and len(rec.recomputed) == 1
    a, b = full.beds["2"], rec.beds["2"]
    assert len(a.sets) == 1 and len(a.reps) == 3 and list(a.sets) == list(b.sets) and list(a.reps) == list(b.reps)
    np.testing.assert_array_equal(a.kin_t_ns, b.kin_t_ns)
    np.testing.assert_array_equal(a.kin_host_ns, b.kin_host_ns)
    assert np.abs(a.kin_log_ns - b.kin_log_ns).max() <= 1, "the simulation logs its estimates 1 ns after the raw"
    assert sorted(a.kin) == sorted(b.kin) and a.modes == b.modes
    for col in a.kin:
        np.testing.assert_array_equal(a.kin[col], b.kin[col], err_msg=col)
    np.testing.assert_array_equal(a.mus_t_ns, b.mus_t_ns)
    assert a.muscle_names == b.muscle_names and sorted(a.muscles) == sorted(b.muscles) == sorted(MUSCLE_FIELDS)
    for col in a.muscles:
        np.testing.assert_array_equal(a.muscles[col], b.muscles[col], err_msg=col)
    assert _tables(report.render_html(full)) == _tables(report.render_html(rec))
