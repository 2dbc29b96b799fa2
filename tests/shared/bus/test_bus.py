"""Bus flags, configuration layering, and a real zenoh put/subscribe of every message type (issue 2)."""

from __future__ import annotations

import argparse
import json
import queue
from pathlib import Path

import pytest
import zenoh

from musclemon import contract, keys
from musclemon.bus.config import (
    DEFAULT_LISTEN,
    DEFAULT_RENDEZVOUS,
    TX_DATA_QUEUE_BATCHES,
    TX_DATA_QUEUE_KEY,
    add_bus_args,
    build_config_dict,
    make_zenoh_config,
)
from musclemon.errors import ConfigError
from musclemon.messages import codec

from helpers.messages import ALL, sample_message
from helpers.waiting import wait_for


def _parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_bus_args(p)
    return p.parse_args(list(argv))


def test_embedded_defaults_are_a_loopback_peer_without_multicast() -> None:
    conf = build_config_dict(_parse())
    assert conf["mode"] == "peer"
    assert conf["connect/endpoints"] == [DEFAULT_RENDEZVOUS]
    assert conf["listen/endpoints"] == [DEFAULT_LISTEN]
    assert conf["scouting/multicast/enabled"] is False
    assert conf["connect/timeout_ms"] == -1


def test_the_transmit_data_queue_holds_a_burst_unless_the_file_says_otherwise(tmp_path: Path) -> None:
    cfg = make_zenoh_config(_parse())
    assert json.loads(cfg.get_json(TX_DATA_QUEUE_KEY)) == TX_DATA_QUEUE_BATCHES == 16
    assert json.loads(zenoh.Config().get_json(TX_DATA_QUEUE_KEY)) == 2, "zenoh's own default, which bursts overflow"
    f = tmp_path / "z.json5"
    f.write_text("{ transport: { link: { tx: { queue: { size: { data: 4 } } } } } }", encoding="utf-8")
    assert json.loads(make_zenoh_config(_parse("--config", str(f))).get_json(TX_DATA_QUEUE_KEY)) == 4
    s = zenoh.open(make_zenoh_config(_parse("--listen", "tcp/127.0.0.1:0", "--connect", "tcp/127.0.0.1:1")))
    s.close()  # zenoh takes the value


def test_flags_override_defaults() -> None:
    conf = build_config_dict(
        _parse(
            "--mode", "client", "-e", "tcp/10.0.0.1:7447", "-e", "tcp/10.0.0.2:7447", "--cfg", "adminspace/enabled:true"
        )
    )
    assert conf["mode"] == "client"
    assert conf["connect/endpoints"] == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert "listen/endpoints" not in conf
    assert conf["adminspace/enabled"] is True


def test_router_mode_listens_on_the_rendezvous_and_connects_nowhere() -> None:
    conf = build_config_dict(_parse("--mode", "router"))
    assert conf["listen/endpoints"] == [DEFAULT_RENDEZVOUS]
    assert "connect/endpoints" not in conf


def test_config_file_settings_win_over_defaults_but_not_over_flags(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:9999"] } }', encoding="utf-8")
    conf = build_config_dict(_parse("--config", str(f)))
    assert "mode" not in conf and "connect/endpoints" not in conf, "the file's values must stand"
    conf = build_config_dict(_parse("--config", str(f), "--connect", "tcp/127.0.0.1:1"))
    assert conf["connect/endpoints"] == ["tcp/127.0.0.1:1"]
    cfg = make_zenoh_config(_parse("--config", str(f)))
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9999"]


@pytest.mark.parametrize(
    ("argv", "why"),
    [
        (("--connect", "127.0.0.1:7447"), "expected PROTOCOL/ADDRESS"),
        (("--listen", "carrier-pigeon/loft"), "unknown protocol 'carrier-pigeon'"),
        (("--cfg", "novalue"), "expected KEY:VALUE"),
        (("--config", "/nonexistent/z.json5"), "no such file"),
        (("--multicast-scouting", "--no-multicast-scouting"), "contradict"),
    ],
)
def test_bad_bus_values_are_config_errors(argv: tuple[str, ...], why: str) -> None:
    with pytest.raises(ConfigError, match=why):
        make_zenoh_config(_parse(*argv))


def test_broken_config_file_is_a_config_error(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text("{ mode: ", encoding="utf-8")
    with pytest.raises(ConfigError, match="not a valid zenoh configuration"):
        make_zenoh_config(_parse("--config", str(f)))


def test_bad_cfg_key_is_named() -> None:
    with pytest.raises(ConfigError, match="no/such/key"):
        make_zenoh_config(_parse("--cfg", "no/such/key:1"))


def test_every_message_type_crosses_a_real_zenoh_link(peer_factory) -> None:
    """Two sessions on loopback: each contract type is put with its encoding and decoded on the other side."""
    pub_s, sub_s = peer_factory(), peer_factory()
    got: queue.Queue = queue.Queue()

    def on_sample(sample: zenoh.Sample) -> None:  # enqueue only
        got.put((str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding)))

    key_for = {
        "RawBatch": keys.raw_key("w1", "3"),
        "KinematicsBatch": keys.kinematics_key("w1", "3"),
        "MuscleBatch": keys.muscles_key("w1", "3"),
        "Summary": keys.summary_key("w1", "3"),
        "Setup": keys.setup_key("w1", "3"),
        "Alarm": keys.alarm_key("w1", "3"),
        "Cue": keys.cue_key("w1", "3"),
        "Status": keys.service_status_key("w1", "estimator", "i1"),
        "Event": keys.service_event_key("w1", "logger", "i1"),
        "CommandRequest": keys.command_key("w1", "3", keys.Verb.RETARE),
    }
    with sub_s.declare_subscriber(keys.ward_expr("w1"), on_sample):
        probe = keys.raw_key("w1", "probe")
        wait_for(lambda: (pub_s.put(probe, b"x"), _drain_for(got, probe))[1], 10, 0.1, "subscriber to be matched")
        sent = {}
        for cls in ALL:
            name = cls.DESCRIPTOR.name
            if name == "CommandReply":
                continue  # replies travel as query replies, not puts
            k = key_for[name]
            topic = contract.topic_for_key(k)
            assert topic.message is cls
            data = codec.encode(sample_message(cls))
            pub_s.put(k, data, encoding=zenoh.Encoding(topic.encoding))
            sent[k] = (cls, data)
        received = {}
        while len(received) < len(sent):
            k, data, enc = got.get(timeout=10)
            if k in sent:
                received[k] = (data, enc)
    for k, (cls, data) in sent.items():
        rdata, enc = received[k]
        assert rdata == data, f"{k}: bytes changed on the way"
        assert enc == f"application/protobuf;{cls.DESCRIPTOR.full_name}"
        assert contract.decode_for_key(k, rdata) == codec.decode(data, cls)


def _drain_for(q: queue.Queue, key: str) -> bool:
    found = False
    while not q.empty():
        if q.get_nowait()[0] == key:
            found = True
    return found


def test_a_shutdown_that_hangs_leaves_every_threads_stack_on_stderr(tmp_path) -> None:
    import signal
    import subprocess
    import sys
    import time

    code = (
        "import threading, time\n"
        "from musclemon.bus.service import install_stop_handlers\n"
        "stop = threading.Event()\n"
        "install_stop_handlers(stop, watchdog_s=0.5)\n"
        "print('up', flush=True)\n"
        "stop.wait()\n"
        "def stuck_in_shutdown():\n"
        "    time.sleep(30)\n"
        "stuck_in_shutdown()\n"
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "up"
        p.send_signal(signal.SIGTERM)
        time.sleep(2.0)
    finally:
        p.kill()
        _, err = p.communicate(timeout=10)
    assert "Timeout" in err and "stuck_in_shutdown" in err, err
