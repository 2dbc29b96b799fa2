"""The viewer end to end, in-process, over real zenoh sessions: what it writes into a saved .rrd.

Messages are published by real peers (the estimator and acquisition are stood in for with
musclemon.bench.synthetic_ward); the viewer runs ``run(config, stop)`` with ``--save``; the recording is
read back with ``rerun.chunk.RrdReader`` after the viewer has disconnected.
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict

import numpy as np
import pytest

from musclemon import keys
from musclemon.bench import synthetic_ward as syn
from musclemon.contract import decode_for_key, topic_for_key
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.messages.batches import muscle_series
from musclemon.viewer import main as viewer_main
from musclemon.viewer import paths

from helpers.waiting import wait_for

WARD = "w7"


def _put(session, key: str, msg) -> None:
    session.put(key, codec.encode(msg), encoding=topic_for_key(key).encoding)


def read_rrd(path) -> dict[str, list[tuple[bool, object]]]:
    """entity path -> [(is_static, pyarrow RecordBatch), ...] of the file's recording."""
    import rerun.chunk as rc

    out: dict[str, list] = defaultdict(list)
    for chunk in rc.RrdReader(str(path)).stream():
        out[chunk.entity_path].append((chunk.is_static, chunk.to_record_batch()))
    return out


def blueprint_views(path) -> list[list[tuple[str, str]]]:
    """Each blueprint store of the file, in the order they were sent: [(view origin, view name), ...].

    The reader lists stores by their (random) recording id, so they are ordered here by their first
    row id (a TUID: time first, big-endian, so bytes compare in time order).
    """
    import rerun.chunk as rc

    reader = rc.RrdReader(str(path))
    out = []
    for store in reader.blueprints():
        views: dict[str, dict[str, str]] = defaultdict(dict)
        first_row = None
        for chunk in reader.stream(store=store):
            rb = chunk.to_record_batch()
            if "rerun.controls.RowId" in rb.schema.names:
                rows = [r for r in rb.column("rerun.controls.RowId").to_pylist() if r is not None]
                if rows:
                    first_row = min([*rows, first_row] if first_row is not None else rows)
            for col, key in (("ViewBlueprint:space_origin", "origin"), ("ViewBlueprint:display_name", "name")):
                if col in rb.schema.names:
                    views[chunk.entity_path][key] = rb.column(col).to_pylist()[-1][0]
        out.append((first_row or b"", [(v.get("origin", ""), v.get("name", "")) for v in views.values()]))
    return [views for _, views in sorted(out, key=lambda item: item[0])]


def column(batches, name: str, *, static: bool = False) -> list:
    values: list = []
    for is_static, rb in batches:
        if is_static == static and name in rb.schema.names:
            values.extend(rb.column(name).to_pylist())
    return values


class Viewer:
    """``run`` on a thread, stopped (and joined) by the test's teardown."""

    def __init__(self, argv: list[str]) -> None:
        parser = viewer_main.build_parser()
        self.config = viewer_main.config_from_args(parser, parser.parse_args(argv))
        self.stop = threading.Event()
        self.ready = threading.Event()
        self.rc: int | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        assert self.ready.wait(15), "viewer did not become ready within 15 s"

    def _run(self) -> None:
        self.rc = viewer_main.run(self.config, self.stop, ready=self.ready)
        self.ready.set()

    def close(self) -> int | None:
        self.stop.set()
        self.thread.join(15)
        assert not self.thread.is_alive(), "viewer did not stop within 15 s of stop being set"
        return self.rc


@pytest.fixture
def viewer_factory(bus_args):
    started: list[Viewer] = []

    def start(*extra: str) -> Viewer:
        v = Viewer(["--ward", WARD, "--status-period-s", "0.2", *bus_args, *extra])
        started.append(v)
        return v

    yield start
    for v in started:
        v.stop.set()
        v.thread.join(15)


class StatusWatch:
    """The viewer's own status messages (service status key), as a nurse-station monitor reads them."""

    def __init__(self, session) -> None:
        self.latest: pb.Status | None = None
        self.n_status = 0
        self.alarms: list[pb.Alarm] = []
        self._subs = [
            session.declare_subscriber(keys.service_status_expr(WARD, "viewer"), self._on_status),
            session.declare_subscriber(keys.stream_expr(WARD, keys.Stream.ALARM), self._on_alarm),
        ]

    def _on_status(self, sample) -> None:
        self.latest = decode_for_key(str(sample.key_expr), sample.payload.to_bytes())
        self.n_status += 1

    def _on_alarm(self, sample) -> None:
        self.alarms.append(decode_for_key(str(sample.key_expr), sample.payload.to_bytes()))

    def wait_connected(self) -> None:
        """The viewer's status reached this session, so what it publishes reaches the viewer too."""
        wait_for(lambda: self.latest is not None, 10, what="the viewer's first status message")

    def counter(self, name: str) -> int:
        return 0 if self.latest is None else int(self.latest.counters.get(name, 0))


def test_saved_recording_holds_every_stream_with_its_values(viewer_factory, peer_factory, tmp_path):
    rrd = tmp_path / "ward.rrd"
    v = viewer_factory("--save", str(rrd), "--detail-rate-hz", "0", "--no-data-s", "30", "--estimator-grace-s", "30")
    pub = peer_factory()
    watch = StatusWatch(pub)
    watch.wait_connected()
    token = pub.liveliness().declare_token(keys.bed_alive_key(WARD, "4", "acquisition"))
    _put(pub, keys.service_status_key(WARD, "estimator", "e1"), syn.estimator_status(WARD, "e1", ["4"]))
    _put(pub, keys.setup_key(WARD, "4"), syn.setup_message(WARD, "4"))
    t0 = time.time_ns()
    sent = []
    for i in range(10):
        k = syn.kinematics(WARD, "4", seq0=i * 10, n=10, t0_ns=t0 + i * 100_000_000, batch_seq=i)
        sent.append(k)
        _put(pub, keys.kinematics_key(WARD, "4"), k)
        _put(
            pub,
            keys.muscles_key(WARD, "4"),
            syn.muscles(WARD, "4", seq0=i * 10, n=10, t0_ns=t0 + i * 100_000_000, batch_seq=i),
        )
    _put(
        pub,
        keys.summary_key(WARD, "4"),
        syn.repetition(WARD, "4", rep_index=3, velocity_loss_pct=17.5, t_end_device_ns=t0),
    )
    pub.put(keys.kinematics_key(WARD, "4"), b"\x08\x01not a batch")  # counted, reported, skipped
    bad = syn.setup_message(WARD, "4")
    bad.toml = "[geometry]\nS1_mm = -5\n"
    _put(pub, keys.setup_key(WARD, "4"), bad)  # refused, counted; the arm keeps the good setup
    wait_for(
        lambda: (
            watch.counter("samples") >= 100 and watch.counter("decode_errors") >= 1 and watch.counter("bad_setups") >= 1
        ),
        10,
        what="viewer status reporting 100 samples, 1 decode error and 1 refused setup",
    )
    token.undeclare()
    wait_for(
        lambda: any(a.condition == "bed_offline" and a.active for a in watch.alarms),
        10,
        what="bed_offline alarm on the bus after the liveliness token went",
    )
    assert v.close() == 0, "viewer run() must return 0 on a clean stop"

    rec = read_rrd(rrd)
    w, b = WARD, "4"
    theta = column(rec[paths.kinematics_path(w, b, "theta_deg")], "Scalars:scalars")
    expected = np.degrees(np.concatenate([np.asarray(k.theta_rad) for k in sent]))
    assert len(theta) == 100, f"--detail-rate-hz 0 keeps every kinematics sample, got {len(theta)}"
    np.testing.assert_allclose(
        np.ravel(theta), expected, rtol=1e-12, err_msg="elbow angle must be the published θ converted to degrees"
    )

    force = column(rec[paths.muscle_path(w, b, "force")], "Scalars:scalars")
    assert len(force) == 100 and all(len(row) == 7 for row in force), (
        "muscles/force should hold 100 rows of seven series (one per muscle)"
    )
    names = column(rec[paths.muscle_path(w, b, "force")], "SeriesLines:names", static=True)
    assert names == [list(paths.MUSCLES)], f"the seven series must be named after the muscles, got {names}"
    first = syn.muscles(w, b, seq0=0, n=10, t0_ns=t0)
    bra = paths.MUSCLES.index("BRA")
    published = muscle_series(first, "BRA", "force_n")[0]
    assert force[0][bra] == pytest.approx(published), "BRA's force must be the published one"

    ov = column(rec[paths.overview_path(w, b, "theta_deg")], "Scalars:scalars")
    assert 3 <= len(ov) <= 7, f"the overview is decimated to 5 Hz: 1 s of data gives about 5 points, got {len(ov)}"
    groups = column(rec[paths.overview_path(w, b, "group_velocity")], "Scalars:scalars")
    assert groups and len(groups[0]) == 4, "the overview's fibre velocity has the paper's four groups"

    loss = column(rec[paths.velocity_loss_path(w, b)], "Scalars:scalars")
    assert np.ravel(loss).tolist() == [17.5], f"the rep's velocity loss must be plotted, got {loss}"
    status = column(rec[paths.status_path(w, b)], "TextDocument:text")
    assert any("17.5 %" in s[0] for s in status), f"the tile must show the latest rep's velocity loss: {status}"

    levels = column(rec[paths.alarms_path(w, b)], "TextLog:level")
    texts = column(rec[paths.alarms_path(w, b)], "TextLog:text")
    assert ["HIGH"] in levels and any("bed offline" in t[0] for t in texts), (
        f"bed offline is a high-priority alarm, logged as HIGH on the bed's alarm log: {texts}"
    )
    assert paths.arm_path(w, b, "muscles") in rec and paths.arm_path(w, b, "band") in rec, (
        "the 3-D arm (muscle paths and band) must be drawn"
    )
    strips = column(rec[paths.arm_path(w, b, "muscles")], "LineStrips3D:strips")
    assert strips and len(strips[0]) == 7, "seven muscle paths are drawn"
    ward_log = column(rec[paths.ward_log_path(w)], "TextLog:text")
    assert any("decode error" in t[0] for t in ward_log), "a bad payload is reported on the ward log"
    assert any("setup refused" in t[0] and "S1" in t[0] for t in ward_log), (
        f"a setup that fails validation is reported with the field it names: {ward_log}"
    )


def test_alarms_raise_clear_and_reach_the_bus(viewer_factory, peer_factory, tmp_path):
    rrd = tmp_path / "alarms.rrd"
    v = viewer_factory(
        "--save",
        str(rrd),
        "--beds",
        "1,2",
        "--no-data-s",
        "0.6",
        "--limit-hold-s",
        "0.5",
        "--offline-grace-s",
        "0.5",
        "--estimator-grace-s",
        "0.3",
    )
    pub = peer_factory()
    watch = StatusWatch(pub)
    watch.wait_connected()
    tok1 = pub.liveliness().declare_token(keys.bed_alive_key(WARD, "1", "acquisition"))
    # bed 1: served, a band force beyond calibration, a muscle at its capacity, serial faults growing
    _put(pub, keys.service_status_key(WARD, "estimator", "e1"), syn.estimator_status(WARD, "e1", ["1"]))
    _put(pub, keys.bed_status_key(WARD, "1", "acquisition"), syn.bed_status(WARD, "1", {"checksum_errors": 0}))
    t0 = time.time_ns()
    flags = np.zeros(10, dtype=np.uint32)
    flags[3] = pb.ESTIMATE_FLAG_FORCE_OUT_OF_RANGE
    _put(pub, keys.kinematics_key(WARD, "1"), syn.kinematics(WARD, "1", seq0=0, n=10, t0_ns=t0, flags=flags))
    _put(pub, keys.muscles_key(WARD, "1"), syn.muscles(WARD, "1", seq0=0, n=10, t0_ns=t0, load_scale=80.0))
    _put(pub, keys.bed_status_key(WARD, "1", "acquisition"), syn.bed_status(WARD, "1", {"checksum_errors": 3}))

    def active(bed: str) -> set[str]:
        state: dict[str, bool] = {}
        for a in watch.alarms:
            if a.header.bed == bed:
                state[a.condition] = a.active
        return {c for c, on in state.items() if on}

    def raised(bed: str) -> set[str]:
        return {a.condition for a in watch.alarms if a.header.bed == bed and a.active}

    wait_for(
        lambda: {"force_out_of_range", "muscle_near_max", "serial_faults"} <= raised("1"),
        10,
        what="limit and serial alarms of bed 1",
    )
    # bed 2 is listed but never comes online
    wait_for(lambda: "bed_offline" in active("2"), 10, what="bed_offline for a listed bed never seen")
    # limits clear after the hold time; then no data for bed 1
    wait_for(lambda: not ({"force_out_of_range", "muscle_near_max"} & active("1")), 10, what="limit alarms cleared")
    wait_for(lambda: "no_data" in active("1"), 10, what="no_data for bed 1")
    # an estimator that stops listing the bed, with the bed silent: estimator_not_serving replaces no_data
    _put(pub, keys.service_status_key(WARD, "estimator", "e1"), syn.estimator_status(WARD, "e1", []))
    wait_for(
        lambda: "estimator_not_serving" in active("1") and "no_data" not in active("1"),
        10,
        what="estimator_not_serving for bed 1",
    )
    by = {a.condition: a for a in watch.alarms if a.active}
    assert by["muscle_near_max"].priority == pb.ALARM_PRIORITY_HIGH, "muscle near max force is high priority"
    assert by["force_out_of_range"].kind == pb.ALARM_KIND_LIMIT, "force beyond calibration is a limit alarm"
    assert by["bed_offline"].kind == pb.ALARM_KIND_TECHNICAL, "bed offline is a technical alarm"
    assert "% of its maximum force" in by["muscle_near_max"].text, by["muscle_near_max"].text
    assert all(a.header.source.startswith("viewer/") for a in watch.alarms), "alarms name the viewer as source"
    tok1.undeclare()
    assert v.close() == 0
    rec = read_rrd(rrd)
    levels = [lv[0] for lv in column(rec[paths.alarms_path(WARD, "1")], "TextLog:level")]
    assert {"HIGH", "MEDIUM", "LOW", "CLEARED"} <= set(levels), (
        f"alarms log with their priority by its own name, CLEARED when cleared, got {levels}"
    )


def test_replayed_beds_are_shown_as_replayed_and_beds_come_and_go(viewer_factory, peer_factory, tmp_path):
    rrd = tmp_path / "replay.rrd"
    v = viewer_factory(
        "--save", str(rrd), "--forget-after-s", "0.8", "--no-data-s", "0.4", "--blueprint-debounce-s", "0.1"
    )
    pub = peer_factory()
    watch = StatusWatch(pub)
    watch.wait_connected()
    recorded_t0 = time.time_ns() - 3 * 3600 * 1_000_000_000  # recorded three hours ago
    for i in range(3):
        _put(
            pub,
            keys.kinematics_key(WARD, "9"),
            syn.kinematics(
                WARD, "9", seq0=i * 10, n=10, t0_ns=recorded_t0 + i * 100_000_000, mode=pb.GENERATION_MODE_REPLAY
            ),
        )
    wait_for(lambda: watch.latest is not None and "9" in watch.latest.beds, 10, what="bed 9 shown")
    wait_for(
        lambda: watch.latest is not None and "9" not in watch.latest.beds and watch.counter("beds_left") >= 1,
        10,
        what="bed 9 forgotten when silent and offline",
    )
    # the blueprint without bed 9 follows its departure after the 0.1 s debounce: three more status
    # messages (0.2 s apart) are sent after it, whatever the machine's load
    n_left = watch.n_status
    wait_for(
        lambda: watch.n_status >= n_left + 3 and watch.counter("blueprints_sent") >= 2,
        10,
        what="the blueprint following the beds: one with bed 9, one without",
    )
    assert v.close() == 0
    rec = read_rrd(rrd)
    status = column(rec[paths.status_path(WARD, "9")], "TextDocument:text")
    assert any("REPLAYED" in s[0] for s in status), f"a replayed bed's tile says so: {status}"
    batches = rec[paths.kinematics_path(WARD, "9", "theta_deg")]
    rb = next(rb for st, rb in batches if not st)
    assert "recorded_time" in rb.schema.names, "replayed data keeps its recorded time on a second timeline"
    shown_ns = rb.column("time").cast("int64").to_pylist()[0]
    recorded_ns = rb.column("recorded_time").cast("int64").to_pylist()[0]
    assert abs(shown_ns - time.time_ns()) < 60e9, "replayed data is shifted onto the present on the main timeline"
    assert recorded_ns == recorded_t0, "the recorded time is the original host time, to the nanosecond"
    assert not any(a.condition == "bed_offline" for a in watch.alarms), (
        "a replayed bed has no acquisition: no bed_offline alarm for it"
    )
    layouts = blueprint_views(rrd)
    with_9 = [views for views in layouts if any(o.startswith(f"/{WARD}/9/") for o, _ in views)]
    assert with_9, "a blueprint with bed 9 was sent when it joined"
    assert any(name == "Bed 9 · REPLAYED" for o, name in with_9[-1]), "its tile is titled REPLAYED"
    assert not any(o.startswith(f"/{WARD}/9/") for o, _ in layouts[-1]), (
        "the last blueprint, sent after bed 9 left, no longer shows it"
    )


def _cue(*, active: bool, batch_seq: int) -> pb.Cue:
    """The velocity-loss cue of repetition 4 of set 2 of bed 6 (as the estimator builds it), raised or cleared."""
    from musclemon.bedsetup import Prescription
    from musclemon.model.cues import CueTracker

    tracker = CueTracker(Prescription(velocity_loss_stop_pct=20.0))
    reps = [
        pb.RepetitionSummary(set_index=1, rep_index=k, velocity_loss_pct=x, t_end_device_ns=(k + 1) * 10**9)
        for k, x in enumerate((0.0, 9.0, 15.0, 23.4))
    ]
    events = tracker.update(reps) + tracker.update([pb.SetSummary(set_index=1, t_closed_device_ns=60 * 10**9)])
    cue = events[0 if active else 1]
    cue.header.CopyFrom(codec.make_header(pb.Cue, ward=WARD, bed="6", source="estimator/test", batch_seq=batch_seq))
    return cue


def test_a_standing_cue_is_on_the_tile_in_words_and_colour_until_it_is_cleared(viewer_factory, peer_factory, tmp_path):
    from musclemon.viewer.tiles import STATE_COLORS

    rrd = tmp_path / "cue.rrd"
    v = viewer_factory("--save", str(rrd), "--no-data-s", "30", "--estimator-grace-s", "30")
    pub = peer_factory()
    watch = StatusWatch(pub)
    watch.wait_connected()
    sent = 0

    def fresh_data_then(msg=None) -> None:
        nonlocal sent
        k = syn.kinematics(WARD, "6", seq0=sent * 10, n=10, t0_ns=time.time_ns(), batch_seq=sent)
        _put(pub, keys.kinematics_key(WARD, "6"), k)
        sent += 1
        n = watch.counter("messages") + (2 if msg is not None else 1)
        if msg is not None:
            _put(pub, keys.cue_key(WARD, "6"), msg)
        wait_for(lambda: watch.counter("messages") >= n, 10, what="the viewer took the messages")
        n_status = watch.n_status
        wait_for(lambda: watch.n_status >= n_status + 4, 10, what="the viewer's tiles evaluated after them")

    fresh_data_then()
    fresh_data_then(_cue(active=True, batch_seq=0))
    fresh_data_then(_cue(active=False, batch_seq=1))
    assert v.close() == 0
    rec = read_rrd(rrd)
    texts = [s[0] for s in column(rec[paths.status_path(WARD, "6")], "TextDocument:text")]
    cue_words = "END THE SET: velocity loss 23.4 % reached the stop at 20 % (set 2, repetition 4)"
    with_cue = [t for t in texts if cue_words in t]
    assert with_cue, f"the tile says the cue in words while it stands: {texts}"
    assert with_cue[0].startswith(f"**{cue_words}**"), "the standing cue is the tile's headline"
    assert "set-end cues (1):" in with_cue[0]
    assert texts[-1].startswith("**OK: live, no active alarm**") and cue_words not in texts[-1], (
        f"a cleared cue leaves the tile: {texts[-1]}"
    )
    colors = [c[0] if isinstance(c, list) else c for c in column(rec[paths.state_path(WARD, "6")], "BarChart:color")]
    rgb = [((c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255) for c in colors]
    ok, cue, waiting = STATE_COLORS["ok"], STATE_COLORS["cue"], STATE_COLORS["waiting"]
    assert rgb[-3:] == [ok, cue, ok] and set(rgb[:-3]) <= {waiting}, (
        f"the state strip: (no data yet,) ok, then the cue's teal while it stands, then ok again: {rgb}"
    )


def test_a_station_opened_late_shows_the_cue_that_stands(viewer_factory, peer_factory, tmp_path):
    """The cue was raised before the viewer started: the estimator's publisher cache hands it over, so the
    tile heads with it as soon as the bed's data arrives (issue 20: the station shows the cue while it stands)."""
    from musclemon.estimator.publishing import declare_publisher

    pub = peer_factory()
    cue_pub = declare_publisher(pub, keys.cue_key(WARD, "6"), cache_messages=16)  # as the estimator declares it
    cue_pub.put(codec.encode(_cue(active=True, batch_seq=0)))
    rrd = tmp_path / "late.rrd"
    v = viewer_factory("--save", str(rrd), "--no-data-s", "30", "--estimator-grace-s", "30")
    watch = StatusWatch(pub)
    watch.wait_connected()
    for sent in range(3):
        k = syn.kinematics(WARD, "6", seq0=sent * 10, n=10, t0_ns=time.time_ns(), batch_seq=sent)
        _put(pub, keys.kinematics_key(WARD, "6"), k)
        n_status = watch.n_status
        wait_for(lambda n=n_status: watch.n_status >= n + 3, 10, what="the viewer's tiles evaluated after the data")
    assert v.close() == 0
    cue_pub.undeclare()
    texts = [s[0] for s in column(read_rrd(rrd)[paths.status_path(WARD, "6")], "TextDocument:text")]
    cue_words = "END THE SET: velocity loss 23.4 % reached the stop at 20 % (set 2, repetition 4)"
    assert texts and texts[-1].startswith(f"**{cue_words}**"), f"the late station shows the standing cue: {texts}"


def test_a_shown_bed_whose_setup_query_missed_is_asked_again_until_it_answers(viewer_factory, peer_factory):
    """The query when a bed joins can miss (no queryable yet, or not yet routed): the viewer asks again."""
    import hashlib

    from helpers.paths import EXAMPLE_SETUP

    v = viewer_factory("--setup-retry-s", "0.3")
    pub = peer_factory()
    watch = StatusWatch(pub)
    watch.wait_connected()
    _put(pub, keys.kinematics_key(WARD, "8"), syn.kinematics(WARD, "8", seq0=0, n=10, t0_ns=time.time_ns()))
    wait_for(lambda: watch.counter("setup_queries") >= 1, 10, what="the query when bed 8 joined")
    text = EXAMPLE_SETUP.read_text()
    setup = pb.Setup(
        header=codec.make_header(pb.Setup, ward=WARD, bed="8", source="acquisition/test"),
        toml=text,
        sha256=hashlib.sha256(text.encode()).hexdigest(),
        revision=1,
        origin="test",
    )
    asked: list[float] = []

    def answer(query) -> None:
        asked.append(time.monotonic())
        query.reply(keys.setup_key(WARD, "8"), codec.encode(setup))

    q = pub.declare_queryable(keys.setup_key(WARD, "8"), answer)
    wait_for(lambda: asked, 10, what="the viewer asking again for bed 8's setup")
    t_answered = time.monotonic()
    wait_for(lambda: time.monotonic() > t_answered + 1.5, 5)
    assert len(asked) == 1, f"once the setup came, bed 8 is not asked again ({len(asked)} queries)"
    assert watch.counter("bad_setups") == 0 and watch.counter("setup_queries") >= 2
    q.undeclare()
    assert v.close() == 0
