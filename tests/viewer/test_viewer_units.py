"""The viewer's pure parts: blueprint, decimation, alarm logic, arm geometry, group means, tile text."""

from __future__ import annotations

import math

import numpy as np
import pytest

from musclemon.bench import synthetic_ward as syn
from musclemon.errors import InvalidIdError
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.viewer import blueprint as bp
from musclemon.viewer import paths
from musclemon.viewer.alarms import AlarmMonitor, AlarmSettings, Priority, is_serial_fault_counter
from musclemon.viewer.arm import ArmDrawer, activation_colors
from musclemon.viewer.downsample import Decimator
from musclemon.viewer.ingest import group_mean, status_markdown

from helpers.paths import REPO

S = 1_000_000_000  # ns per s
F0 = {"BRA": 853.9, "BICl": 392.91}


# ---- blueprint -----------------------------------------------------------------------------------


def _views(node) -> list[dict]:
    if "view" in node:
        return [node]
    return [v for c in node["contents"] for v in _views(c)]


def test_blueprint_has_a_tile_per_bed_and_a_detail_tab_per_bed():
    d = bp.describe(bp.build_blueprint("w1", ["10", "2", "icu-a", "2"], modes={"2": "replay"}))
    assert d["kind"] == "Tabs"
    overview, *details = d["contents"]
    assert overview["kind"] == "Vertical" and overview["name"] == "Ward w1"
    clock, grid = overview["contents"]
    assert [v["origin"] for v in _views(clock)] == ["/w1/station_clock/text", "/w1/station_clock/code"], (
        "the ward tab starts with the station clock (words and colour code): a lagging page shows an old time"
    )
    assert grid["kind"] == "Grid"
    tiles = grid["contents"]
    assert [t["name"] for t in tiles] == ["Bed 2 · REPLAYED", "Bed 10", "Bed icu-a"], (
        "one tile per bed, duplicates ignored, numeric ids in numeric order, replayed beds labelled"
    )
    views = _views(tiles[1])
    assert [v["origin"] for v in views] == [
        "/w1/10/state",
        "/w1/10/status",
        "/w1/10/overview/theta_deg",
        "/w1/10/overview/rope_force_n",
    ], "a tile: state colour, text (state, numbers, every alarm), elbow angle, band force"
    assert views[0]["view"] == "BarChartView", "the state colour is a bar the plot painter fills (no font, no GPU view)"
    assert [t["name"] for t in details] == ["Bed 2 · REPLAYED", "Bed 10", "Bed icu-a"]
    detail = {v["origin"]: v["view"] for v in _views(details[1])}
    for leaf in (
        "active_force",
        "passive_force",
        "fiber_velocity",
        "active_power",
        "passive_power",
        "fiber_length_change",
        "force",
        "activation",
    ):
        assert f"/w1/10/muscles/{leaf}" in detail, f"Figs. 11-12: the detail tab plots muscles/{leaf}"
    for leaf in ("theta_deg", "omega_deg_s", "rope_force_n", "band_rate_m_s"):
        assert f"/w1/10/kinematics/{leaf}" in detail, f"Fig. 11: the detail tab plots kinematics/{leaf}"
    assert detail["/w1/10/arm"] == "Spatial3DView", "the detail tab shows the 3-D arm"


def test_blueprint_is_a_function_of_the_bed_set_only():
    a = bp.describe(bp.build_blueprint("w1", ["3", "1", "2"]))
    b = bp.describe(bp.build_blueprint("w1", ["1", "2", "3"]))
    assert a == b, "the same beds give the same layout, whatever their order of arrival"
    empty = bp.describe(bp.build_blueprint("w1", []))
    assert empty["contents"][0]["origin"] == "/w1/viewer_log", "with no beds the ward log is shown"
    grid = bp.describe(bp.build_blueprint("w1", [str(i) for i in range(1, 41)]))["contents"][0]["contents"][1]
    assert len(grid["contents"]) == 40 and len(_views(grid)) == 80, "40 beds: 40 numbers-only tiles of 2 views"
    grid = bp.describe(bp.build_blueprint("w1", [str(i) for i in range(1, 41)], tile_plots=2))["contents"][0]
    assert len(_views(grid["contents"][1])) == 160, "40 beds with their plots asked for: 40 tiles of 4 views"
    with pytest.raises(InvalidIdError, match="'b/1'"):
        bp.build_blueprint("w1", ["b/1"])


# ---- decimation ----------------------------------------------------------------------------------


def test_decimation_is_independent_of_batching_and_keeps_one_sample_per_period():
    t = np.arange(0, 10 * S, 10_000_000, dtype=np.int64)  # 100 Hz for 10 s
    whole = Decimator.from_rate(5.0)
    ref = t[whole.select(t)]
    assert len(ref) == 50 and np.all(np.diff(ref) == S // 5), "5 Hz from 100 Hz: every 20th sample"
    for n_parts in (3, 17, 999):
        d = Decimator.from_rate(5.0)
        got = np.concatenate([p[d.select(p)] for p in np.array_split(t, n_parts)])
        assert np.array_equal(got, ref), f"split into {n_parts} batches, the kept samples must not change"
    d = Decimator.from_rate(5.0)
    d.select(np.array([10 * S]))
    assert d.select(np.array([9 * S, 10 * S + 1])).size == 0, "samples back in time or in a kept period are dropped"
    assert Decimator.from_rate(0).select(t[:7]).tolist() == list(range(7)), "rate 0 keeps every sample"
    with pytest.raises(ValueError, match="-5 ns"):
        Decimator(-5)


# ---- alarms --------------------------------------------------------------------------------------


def _monitor(**kw) -> AlarmMonitor:
    wall = iter(range(1000, 10**9))
    return AlarmMonitor(AlarmSettings(**kw), F0, wall_ns=lambda: next(wall))


def test_bed_offline_when_liveliness_goes_and_cleared_when_back():
    m = _monitor()
    m.on_alive("1", True, 0)
    assert m.evaluate(1 * S) == []
    m.on_alive("1", False, 2 * S)
    assert m.evaluate(2 * S + S // 2) == [], "a lost token waits offline_confirm_s for a planned-stop notice"
    (ch,) = m.evaluate(3 * S)
    assert (ch.condition, ch.active, ch.priority, ch.level) == ("bed_offline", True, Priority.HIGH, "HIGH")
    m.on_alive("1", True, 4 * S)
    m.on_data("1", 4 * S)
    (ch,) = m.evaluate(4 * S)
    assert (ch.condition, ch.active, ch.level) == ("bed_offline", False, "CLEARED"), "cleared when the token is back"


def test_a_planned_stop_is_no_alarm_and_a_lost_link_is():
    from musclemon.bus.service import mark_stopping

    m = _monitor(no_data_s=5)
    for bed in ("1", "2"):
        m.on_alive(bed, True, 0)
        m.on_data(bed, 0)
        m.on_bed_status(bed, syn.bed_status("w1", bed, {}), 0)
    last = syn.bed_status("w1", "1", {})
    mark_stopping(last)
    m.on_bed_status("1", last, 1 * S)  # bed 1's acquisition says it stops, then its token goes
    m.on_alive("1", False, 1 * S)
    m.on_alive("2", False, 1 * S)  # bed 2's token goes without a word: a pulled cable, a crash
    changes = [(c.bed, c.condition, c.active) for c in m.evaluate(3 * S)]
    assert changes == [("2", "bed_offline", True)], "only the bed that did not say it stops is offline"
    assert m.stopped("1") and not m.stopped("2")
    assert [(c.bed, c.condition) for c in m.evaluate(30 * S)] == [], "a stopped bed stays silent on purpose"
    m.on_alive("1", True, 31 * S)
    assert not m.stopped("1"), "a bed back online is no longer stopped"


def test_no_data_and_estimator_not_serving_name_one_root_cause():
    m = _monitor(no_data_s=5, estimator_grace_s=2)
    m.on_alive("1", True, 0)
    m.on_estimator_status("e1", ["1"], 0)
    m.on_data("1", 0)
    assert m.evaluate(4 * S) == []
    assert [c.condition for c in m.evaluate(6 * S)] == ["no_data"], "served but silent: no data"
    m.on_estimator_status("e1", [], 6 * S)
    assert m.evaluate(7 * S) == [], "the estimator grace has not passed yet"
    changes = {(c.condition, c.active) for c in m.evaluate(9 * S)}
    assert changes == {("no_data", False), ("estimator_not_serving", True)}, (
        "an unserved silent bed raises estimator_not_serving instead of no_data"
    )


def test_listed_bed_never_seen_is_offline_after_the_grace():
    m = _monitor(offline_grace_s=10)
    m.add_bed("7", 0, expected=True)
    assert m.evaluate(9 * S) == []
    (ch,) = m.evaluate(11 * S)
    assert ch.condition == "bed_offline" and "no acquisition seen" in ch.text


def test_limit_alarms_from_flags_and_forces():
    m = _monitor(limit_hold_s=3, near_max_fraction=0.9)
    flags = np.array([0, pb.ESTIMATE_FLAG_FORCE_OUT_OF_RANGE | pb.ESTIMATE_FLAG_SLACK, 0], dtype=np.uint32)
    m.on_kinematics("1", flags, 0)
    force = np.array([[100.0, 780.0, 200.0], [10.0, 20.0, np.nan]])  # BRA at 91 % of 853.9 N
    m.on_muscles("1", ["BRA", "BICl"], force, np.array([1, 1, 1]), 0)
    changes = {c.condition: c for c in m.evaluate(1 * S)}
    assert set(changes) == {"force_out_of_range", "muscle_near_max"}
    assert "BRA at 91 %" in changes["muscle_near_max"].text
    assert changes["force_out_of_range"].spec.kind == pb.ALARM_KIND_LIMIT
    assert {c.condition for c in m.evaluate(4 * S)} == {"force_out_of_range", "muscle_near_max"}, (
        "limit alarms clear after the hold time"
    )
    m.on_muscles("1", ["BRA"], np.array([[10.0]]), np.array([pb.SOLVER_STATUS_LEAST_VIOLATION]), 5 * S)
    (ch,) = m.evaluate(5 * S)
    assert ch.condition == "muscle_near_max" and "capacity" in ch.text, "a load beyond capacity is near max too"


def test_serial_faults_from_counters_that_grow():
    m = _monitor(serial_fault_window_s=60)
    status = pb.Status()
    status.counters.update({"checksum_errors": 2, "lines": 1000, "parse.malformed_lines": 1})
    m.on_bed_status("1", status, 0)
    assert m.evaluate(1 * S) == [], "the first status is the baseline"
    status.counters["checksum_errors"] = 5
    m.on_bed_status("1", status, 2 * S)
    (ch,) = m.evaluate(2 * S)
    assert ch.condition == "serial_faults" and ch.priority == Priority.LOW and "3 new" in ch.text
    assert [c.active for c in m.evaluate(63 * S)] == [False], "cleared when no fault came within the window"
    assert is_serial_fault_counter("serial_reopen") and not is_serial_fault_counter("lines")


def test_serial_fault_alarm_carries_the_bed_hosts_reason():
    m = _monitor(serial_fault_window_s=60)
    status = pb.Status(level=pb.LEVEL_ERROR)
    status.counters.update({"open_failures": 1})
    m.on_bed_status("2", status, 0)
    status.counters["open_failures"] = 8
    status.text = "serial disconnected: cannot open /dev/ttyACM9: [Errno 2] No such file or directory"
    m.on_bed_status("2", status, 2 * S)
    (ch,) = m.evaluate(2 * S)
    assert ch.condition == "serial_faults" and "cannot open /dev/ttyACM9: [Errno 2] No such file" in ch.text, ch.text


def test_replayed_beds_raise_no_liveliness_alarms_and_say_replayed():
    m = _monitor(no_data_s=1, limit_hold_s=3)
    m.on_mode("1", pb.GENERATION_MODE_REPLAY, 0)
    m.on_alive("1", False, 0)
    m.on_kinematics("1", np.array([pb.ESTIMATE_FLAG_FORCE_OUT_OF_RANGE]), 0)
    changes = {c.condition: c for c in m.evaluate(0)}
    assert set(changes) == {"force_out_of_range"}, "a replayed bed has no live acquisition to be offline"
    assert "replayed" in changes["force_out_of_range"].text
    assert changes["force_out_of_range"].mode == pb.GENERATION_MODE_REPLAY


def test_alarm_message_is_a_valid_contract_message():
    m = _monitor()
    m.on_alive("1", False, 0)
    (ch,) = m.evaluate(2 * S)
    msg = ch.to_message(ward="w1", source="viewer/x", batch_seq=4)
    back = codec.decode(codec.encode(msg), pb.Alarm)
    assert (back.condition, back.kind, back.priority, back.active) == (
        "bed_offline",
        pb.ALARM_KIND_TECHNICAL,
        pb.ALARM_PRIORITY_HIGH,
        True,
    )
    assert back.header.bed == "1" and back.header.batch_seq == 4 and back.since_ns == ch.since_ns
    removed = m.remove_bed("1")
    assert [(c.condition, c.active) for c in removed] == [("bed_offline", False)], "removing a bed clears its alarms"


@pytest.mark.parametrize("field", ["no_data_s", "limit_hold_s"])
def test_alarm_settings_refuse_non_positive_times(field):
    with pytest.raises(ValueError, match=field):
        AlarmSettings(**{field: -1.0})


# ---- arm, groups, colours, tile text -------------------------------------------------------------


def test_arm_frames_follow_the_elbow_angle():
    from musclemon.bedsetup import load_setup
    from musclemon.data import default_setup_path

    arm = ArmDrawer(load_setup(default_setup_path()))
    f0, f90 = arm.frame(0.0), arm.frame(math.pi / 2)
    assert f0.muscle_names == list(paths.MUSCLES), "seven muscle paths"
    assert f0.bones and all(b.shape[1] == 3 for b in f0.bones), "bones are 3-D polylines"
    hand0, hand90, anchor = f0.band[0], f90.band[0], f0.band[1]
    assert np.allclose(f0.band[1], f90.band[1]), "the band's anchor D does not move with the arm"
    assert not np.allclose(hand0, hand90), "the hand end of the band moves with θ"
    g = arm.setup.geometry
    length0 = np.linalg.norm(anchor - arm.frame(0.0).band[0])
    assert length0 == pytest.approx(g.s1_m - g.l1_m, rel=0.05), (
        "at full extension the band runs along the forearm: L(0) = S1 − L1 (eq. 2 with θ = 0, H small)"
    )
    np.testing.assert_allclose(
        anchor[:2],
        [g.s1_m, g.h_m],
        atol=0.02,
        err_msg="display frame: the anchor D sits at (S1, H) from the elbow (Fig. 3)",
    )
    np.testing.assert_allclose(
        hand90[:2], [0.0, g.l1_m], atol=0.02, err_msg="display frame: the forearm at 90° points along +y"
    )
    assert 0.01 < abs(hand90[2]) < 0.08, "a real 3-D arm: the wrist sits off the sagittal plane along the elbow axis"
    assert arm.source.startswith("musculoskeletal model"), arm.source
    spread = np.diff(f0.label_at[:, 1])
    assert f0.label_at.shape == (7, 3) and np.all(spread <= -0.04), "muscle labels a column apart: no overlap"
    assert len(f0.leaders) == 7, "a leader line from each label to its muscle"


def test_activation_scale_runs_from_rest_to_full_colour():
    from musclemon.viewer.arm import activation_scale

    pos, colors, labels = activation_scale()
    assert colors[0].tolist() == activation_colors(np.array([0.0]))[0].tolist()
    assert colors[-1].tolist() == activation_colors(np.array([1.0]))[0].tolist()
    assert [lb for lb in labels if lb] == ["a=0", "a=0.5", "a=1"], "three named ticks, no crowding"
    assert np.all(np.diff(pos[:, 0]) > 0), "the scale is a row"


def test_group_means_and_activation_colours():
    v = np.arange(7 * 2, dtype=float).reshape(7, 2)
    v[paths.MUSCLES.index("BICl"), 1] = np.nan
    g1 = np.array([m in paths.GROUPS[1] for m in paths.MUSCLES])
    bics = paths.MUSCLES.index("BICs")
    bicl = paths.MUSCLES.index("BICl")
    np.testing.assert_allclose(
        group_mean(v, g1),
        [(v[bics, 0] + v[bicl, 0]) / 2, v[bics, 1]],
        err_msg="a group's velocity is its muscles' mean (Fig. 13), NaN muscles left out",
    )
    c = activation_colors(np.array([0.0, 1.0, 2.0, np.nan]))
    assert c[0].tolist() == [90, 90, 160] and c[1].tolist() == [235, 20, 20] and c[2].tolist() == c[1].tolist()
    assert c[3].tolist() == [128, 128, 128], "an unknown activation is grey"


def test_tile_text_shows_state_numbers_and_every_alarm_in_words():
    from musclemon.viewer.tiles import STATE_COLORS, Latest, tile_state

    rep = pb.RepetitionSummary(rep_index=4, set_index=2, velocity_loss_pct=23.4)
    now = 1_800_000_000 * S
    latest = Latest(now - S // 2, 63.4, 18.25)
    alarms = [("HIGH", "bed offline", "gone"), ("LOW", "serial faults", "2 new")]
    md = status_markdown(
        "5", mode="replay", alarms=alarms, rep=rep, set_summary=None, online=False, latest=latest, now_ns=now
    )
    assert md.startswith("**HIGH: bed offline (+1 more)**"), md
    assert "REPLAYED" in md and "- **HIGH** bed offline: gone" in md and "- **LOW** serial faults: 2 new" in md, (
        "every active alarm is listed with its priority's own name"
    )
    assert "angle **63°** · force **18.2 N** · rep **4** · velocity loss **23.4 %**" in md, md
    assert not any(ord(c) > 0x2FFF for c in md), "no emoji or other glyph a station font may lack"
    md = status_markdown("5", mode="live", alarms=[], rep=None, set_summary=None, online=True, now_ns=now)
    assert "NO DATA" in md and "live" not in md.lower(), "a bed that never sent data says so, never 'live'"
    facts = dict(mode="live", online=True, stopped=False, now_ns=now)
    assert tile_state(alarms=[], latest=latest, **facts).key == "ok"
    assert tile_state(alarms=[], latest=Latest(now - 4 * S, 0, 0), **facts).key == "stale", (
        "a newest sample older than a few seconds looks stale"
    )
    assert tile_state(alarms=alarms[1:], latest=latest, **facts).key == "LOW"
    assert tile_state(alarms=[], latest=latest, **{**facts, "online": False, "stopped": True}).key == "stopped"
    assert len({STATE_COLORS[k] for k in ("HIGH", "MEDIUM", "LOW", "ok", "stale", "stopped")}) == 6, (
        "each state has its own colour"
    )


def test_a_standing_cue_heads_a_healthy_tile_but_never_hides_an_alarm_a_replay_or_stale_data():
    from musclemon.viewer.paths import ANGLE_COLOR, FORCE_COLOR, MUSCLE_COLORS
    from musclemon.viewer.tiles import STATE_COLORS, Latest, tile_state

    now = 1_800_000_000 * S
    latest = Latest(now - S // 2, 63.4, 18.25)
    short = pb.Cue(
        kind=pb.CUE_KIND_SHORT_RANGE, active=True, text="SHORT RANGE: 55° of motion, target 70° (set 1, repetition 2)"
    )
    stop = pb.Cue(
        kind=pb.CUE_KIND_VELOCITY_LOSS, active=True, text="END THE SET: velocity loss 24.0 % (set 1, repetition 5)"
    )
    facts = dict(mode="live", online=True, stopped=False, now_ns=now, latest=latest)
    state = tile_state(alarms=[], cues=[short, stop], **facts)
    assert (state.key, state.headline) == ("cue", f"{stop.text} (+1 more)"), "ending the set heads the tile"
    assert tile_state(alarms=[("LOW", "serial faults", "2 new")], cues=[stop], **facts).key == "LOW"
    assert tile_state(alarms=[], cues=[stop], **{**facts, "mode": "replay"}).key == "replay"
    assert tile_state(alarms=[], cues=[stop], **{**facts, "latest": Latest(now - 4 * S, 0, 0)}).key == "stale"
    md = status_markdown(
        "5",
        mode="live",
        alarms=[],
        rep=None,
        set_summary=None,
        online=True,
        latest=latest,
        now_ns=now,
        cues=[short, stop],
    )
    assert md.startswith(f"**{stop.text} (+1 more)**") and f"- **{short.text}**" in md, md
    others = {c for k, c in STATE_COLORS.items() if k != "cue"} | {ANGLE_COLOR, FORCE_COLOR, *MUSCLE_COLORS}
    assert STATE_COLORS["cue"] not in others, "the cue's colour is its own"


def test_clock_colour_code_round_trips():
    from musclemon.viewer.tiles import CLOCK_PERIOD_S, clock_color, clock_second

    for k in range(CLOCK_PERIOD_S):
        r, g, b = clock_color(k * S + S // 3)
        assert clock_second((r + 3, g - 3, b)) == k, f"second {k} must survive a few levels of rendering error"


def test_a_limit_crossing_is_raised_once_even_when_evaluated_late():
    m = _monitor(limit_hold_s=1, no_data_s=60)
    m.on_kinematics("1", np.array([pb.ESTIMATE_FLAG_FORCE_OUT_OF_RANGE]), 0)
    assert [(c.condition, c.active) for c in m.evaluate(10 * S)] == [("force_out_of_range", True)], (
        "a loaded station evaluating late must still show the crossing"
    )
    assert [(c.condition, c.active) for c in m.evaluate(11 * S)] == [("force_out_of_range", False)]


def test_scalar_columns_match_rerun_own(tmp_path):
    import rerun as rr
    import rerun.chunk as rc

    from musclemon.viewer.ingest import scalar_columns

    values = np.arange(12, dtype=float).reshape(4, 3)
    t = rr.TimeColumn("time", timestamp=np.arange(4, dtype=np.int64).astype("datetime64[ns]"))
    rec = rr.RecordingStream("test-scalar-columns")
    rec.save(tmp_path / "c.rrd")
    rec.send_columns("/ours", indexes=[t], columns=scalar_columns(values))
    rec.send_columns("/theirs", indexes=[t], columns=rr.Scalars.columns(scalars=values))
    rec.disconnect()
    got = {
        c.entity_path: c.to_record_batch()
        for c in rc.RrdReader(str(tmp_path / "c.rrd")).stream()
        if c.entity_path in ("/ours", "/theirs")
    }
    ours, theirs = got["/ours"], got["/theirs"]
    assert ours.column("Scalars:scalars").to_pylist() == theirs.column("Scalars:scalars").to_pylist(), (
        "the fast column builder must write exactly what rr.Scalars.columns writes"
    )
    assert ours.schema.field("Scalars:scalars").type == theirs.schema.field("Scalars:scalars").type


def test_readme_documents_exactly_the_flags_the_parser_has():
    import re

    from musclemon.viewer import main as viewer_main

    readme = (REPO / "services" / "viewer" / "README.md").read_text()
    documented = set(re.findall(r"^\| `(--[a-z0-9-]+)", readme, flags=re.M))
    parser = viewer_main.build_parser()
    own = {o for a in parser._actions for o in a.option_strings if o.startswith("--")}
    bus = {
        "--mode",
        "--listen",
        "--config",
        "--no-multicast-scouting",
        "--multicast-scouting",
        "--cfg",
        "--print-config",
        "--help",
        "--log-level",
    }
    assert documented <= own, f"README documents flags the viewer does not have: {documented - own}"
    assert own - bus <= documented, f"flags missing from services/viewer/README.md: {own - bus - documented}"


def test_odd_batches_never_stop_the_viewer(tmp_path, monkeypatch):
    import threading

    import rerun as rr

    from musclemon import keys
    from musclemon.bench import synthetic_ward as syn
    from musclemon.viewer.config import ViewerConfig
    from musclemon.viewer.service import ViewerService

    svc = ViewerService(None, ViewerConfig(ward="w1", zenoh_config=None, instance="t"), threading.Event())
    svc.rec.set_sinks(rr.FileSink(str(tmp_path / "odd.rrd")))
    k = syn.kinematics("w1", "1", seq0=0, n=5, t0_ns=10**18)
    k.theta_rad[2] = float("nan")  # an estimate the EJAEM could not make
    empty = syn.kinematics("w1", "1", seq0=5, n=0, t0_ns=10**18)
    for msg in (k, empty):
        svc._handle_safely(("data", keys.kinematics_key("w1", "1"), codec.encode(msg), False, 0))
    svc.recorder.flush()
    assert svc.counters.get("handle_errors") == 0 and svc.counters.get("samples") == 5

    def broken(*_a, **_k):
        raise RuntimeError("boom")

    monkeypatch.setattr(svc.recorder, "add_kinematics", broken)
    svc._handle_safely(("data", keys.kinematics_key("w1", "1"), codec.encode(k), False, 0))
    assert svc.counters.get("handle_errors") == 1, "a failure handling one message is counted, not raised"
    svc.rec.disconnect()


def test_urls_given_to_browsers():
    from musclemon.viewer.sinks import url_host

    assert url_host("127.0.0.1") == "127.0.0.1"
    assert url_host("10.1.2.3") == "10.1.2.3", "a specific bind address is what browsers use"
    assert url_host("0.0.0.0") == "127.0.0.1", "a wildcard bind (a container) is reached on the host's loopback"
    assert url_host("0.0.0.0", "station-3.ward") == "station-3.ward"
    assert url_host("::1") == "[::1]", "IPv6 in brackets"


def test_tiles_of_a_larger_ward_are_numbers_only_unless_the_station_chose():
    from musclemon.viewer import blueprint as bpr

    def plots_per_tile(n_beds: int, **kw) -> set[int]:
        bp_ = bpr.build_blueprint("w1", [str(i) for i in range(1, n_beds + 1)], **kw)
        grid = bp_.root_container.contents[0].contents[1]  # the ward tab: clock, then the grid of tiles
        return {sum(type(v).__name__ == "TimeSeriesView" for v in tile.contents) for tile in grid.contents}

    assert plots_per_tile(bpr.AUTO_PLOTS_MAX_BEDS) == {2}
    assert plots_per_tile(bpr.AUTO_PLOTS_MAX_BEDS + 1) == {0}
    assert plots_per_tile(12, tile_plots=1) == {1}
    from musclemon.viewer import main as vm

    parser = vm.build_parser()
    assert vm.config_from_args(parser, parser.parse_args(["--ward", "w1"])).tile_plots is None
    assert vm.config_from_args(parser, parser.parse_args(["--ward", "w1", "--tile-plots", "0"])).tile_plots == 0
