"""Nothing lost: a logger restarted within the publisher's cache window, or cut off from the network for
a while, fills the gap from the cache (AdvancedSubscriber history + recovery); what cannot be filled
is a gap event with its batch_seq range in the file."""

from __future__ import annotations

import zenoh

from musclemon import keys
from musclemon.messages import codec
from musclemon.recording.naming import recordings_of

from helpers.batches import sine_raw_batch
from helpers.logger_bus import WARD, StatusWatch, adv_publisher, batch_seqs, events, start_logger, wait_subscribed
from helpers.peers import free_port, zenoh_config
from helpers.waiting import wait_for

RAW = keys.raw_key(WARD, "3")


def _restart_scenario(service, bus_args, peer_factory, tmp_path, cache: int) -> tuple[list, list[int]]:
    peer = peer_factory()
    pub = adv_publisher(peer, RAW, cache=cache)
    watch = StatusWatch(peer)
    a = start_logger(service, tmp_path, bus_args, "--instance", "a")
    wait_subscribed(peer, RAW)
    for i in range(20):
        pub.put(codec.encode(sine_raw_batch(i)))
    watch.wait_counter("messages_written", 20, instance="a")
    assert a.stop() == 0
    for i in range(20, 60):  # no logger runs
        pub.put(codec.encode(sine_raw_batch(i)))
    b = start_logger(service, tmp_path, bus_args, "--instance", "b")
    want = min(cache, 60)
    watch.wait_counter("messages_written", want, instance="b")
    pub.put(codec.encode(sine_raw_batch(60)))
    watch.wait_counter("messages_written", want + 1, instance="b")
    assert b.stop() == 0
    files = recordings_of(tmp_path, WARD)
    assert len(files) == 2
    watch.undeclare()
    return files, batch_seqs(files[1], RAW)


def test_restart_within_the_cache_window_fills_the_gap(service, bus_args, peer_factory, tmp_path) -> None:
    files, second = _restart_scenario(service, bus_args, peer_factory, tmp_path, cache=1000)
    assert set(range(20, 61)) <= set(second), "history must deliver what was published while the logger was down"
    assert set(batch_seqs(files, RAW)) == set(range(61)), "together the two files hold every message"
    assert events(files[1], "gap") == [], "nothing was lost, so no gap may be recorded"


def test_restart_beyond_the_cache_window_records_the_gap(service, bus_args, peer_factory, tmp_path) -> None:
    files, second = _restart_scenario(service, bus_args, peer_factory, tmp_path, cache=10)
    assert second == list(range(50, 61)), "history holds only the last 10 messages"
    (gap,) = events(files[1], "gap")
    assert (gap.key, gap.first_seq, gap.last_seq) == (RAW, 20, 49), "the gap names the key and the lost range"
    assert "30 messages" in gap.text


def _router(port: int):
    return zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"], mode="router"))


def _cut_scenario(service, tmp_path, cache: int) -> list:
    port = free_port()
    router = _router(port)
    ep = f"tcp/127.0.0.1:{port}"
    pub_session = zenoh.open(zenoh_config(connect=[ep], mode="client"))
    try:
        pub = adv_publisher(pub_session, RAW, cache=cache)
        watch = StatusWatch(pub_session)
        log = start_logger(service, tmp_path, ["--mode", "client", "--connect", ep])
        wait_subscribed(pub_session, RAW)
        for i in range(10):
            pub.put(codec.encode(sine_raw_batch(i)))
        watch.wait_counter("messages_written", 10)
        router.close()  # the network is cut: both sides lose the router
        for i in range(10, 40):
            pub.put(codec.encode(sine_raw_batch(i)))
        router = _router(port)  # back; clients reconnect, heartbeats reveal the missed samples
        want = 10 + min(cache, 30)
        watch2 = StatusWatch(pub_session)
        wait_for(lambda: watch2.counter("messages_written") >= want, 15, what=f"logger wrote {want} after the cut")
        watch2.undeclare()
        assert log.stop() == 0
        watch.undeclare()
    finally:
        pub_session.close()
        router.close()
    return recordings_of(tmp_path, WARD)


def test_network_cut_within_the_cache_is_filled(service, tmp_path) -> None:
    files = _cut_scenario(service, tmp_path, cache=1000)
    assert batch_seqs(files, RAW) == list(range(40)), "recovery must fill the cut from the cache, in order"
    assert events(files, "gap") == [] and events(files, "miss") == []


def test_network_cut_beyond_the_cache_is_a_gap_event(service, tmp_path) -> None:
    files = _cut_scenario(service, tmp_path, cache=10)
    assert batch_seqs(files, RAW) == [*range(10), *range(30, 40)]
    (gap,) = events(files, "gap")
    assert (gap.key, gap.first_seq, gap.last_seq) == (RAW, 10, 29)
    misses = events(files, "miss")
    assert misses and misses[0].key == RAW and "20 samples" in misses[0].text, [m.text for m in misses]


def _cache_only_publisher(session, key: str):
    """A publisher whose messages reach only its cache (never the wire): what the logger's subscriber
    missed and zenoh's own recovery does not fetch (the late-publisher race of docs/reliability.md)."""
    import zenoh.ext as zext

    return zext.declare_advanced_publisher(
        session,
        key,
        cache=zext.CacheConfig(max_samples=100),
        sample_miss_detection=zext.MissDetectionConfig(),
        allowed_destination=zenoh.Locality.SESSION_LOCAL,
    )


def test_a_hole_zenoh_did_not_fill_is_fetched_from_the_publishers_cache(service, bus_args, peer_factory, tmp_path):
    peer = peer_factory()
    watch = StatusWatch(peer)
    log = start_logger(service, tmp_path, bus_args, "--instance", "a")
    wait_subscribed(peer, RAW)
    live = peer.declare_publisher(RAW)
    for i in range(5):
        live.put(codec.encode(sine_raw_batch(i)))
    watch.wait_counter("messages_written", 5, instance="a")
    cached = _cache_only_publisher(peer, RAW)  # after the logger's history query: never seen by it
    for i in range(5, 12):
        cached.put(codec.encode(sine_raw_batch(i)))
    live.put(codec.encode(sine_raw_batch(12)))  # batch_seq 12 after 4: the hole 5..11 is asked of the caches
    watch.wait_counter("messages_recovered", 7, instance="a")
    live.put(codec.encode(sine_raw_batch(13)))
    watch.wait_counter("messages_written", 14, instance="a")
    assert log.stop() == 0
    watch.undeclare()
    files = recordings_of(tmp_path, WARD)
    assert sorted(batch_seqs(files, RAW)) == list(range(14)), "the hole is filled from the cache"
    assert events(files, "gap") == [], "nothing was lost"
    (rec,) = events(files, "recovered")
    assert (rec.key, rec.first_seq, rec.last_seq) == (RAW, 5, 11) and rec.text.startswith("7 of 7")


def test_a_hole_no_cache_holds_is_recorded_lost_after_the_query(service, bus_args, peer_factory, tmp_path):
    peer = peer_factory()
    watch = StatusWatch(peer)
    log = start_logger(service, tmp_path, bus_args, "--instance", "a", "--backfill-timeout-s", "1")
    wait_subscribed(peer, RAW)
    live = peer.declare_publisher(RAW)
    cached = _cache_only_publisher(peer, RAW)
    for i in (0, 1, 2):
        live.put(codec.encode(sine_raw_batch(i)))
    cached.put(codec.encode(sine_raw_batch(4)))  # of the hole 3..5 only 4 is in a cache
    live.put(codec.encode(sine_raw_batch(6)))
    watch.wait_counter("gaps", 2, instance="a")
    assert log.stop() == 0
    watch.undeclare()
    files = recordings_of(tmp_path, WARD)
    assert sorted(batch_seqs(files, RAW)) == [0, 1, 2, 4, 6]
    assert [(g.first_seq, g.last_seq) for g in events(files, "gap")] == [(3, 3), (5, 5)]
    (rec,) = events(files, "recovered")
    assert rec.text.startswith("1 of 3")
