"""The logger against the real bedside chain: virtual Arduino on a pty → `musclemon acquisition` →
logger. A logger restarted within the acquisition's cache window fills the gap; the acquisition's own
batch_seq counting gives no false gap events; its setup is in every file."""

from __future__ import annotations

import importlib.util
import shutil

import pytest

from musclemon import keys
from musclemon.recording import read_messages, scan
from musclemon.recording.naming import recordings_of
from musclemon.recording.reader import unique

from helpers.logger_bus import WARD, StatusWatch, events, start_logger
from helpers.paths import EXAMPLE_SETUP

pytestmark = pytest.mark.slow


def test_restart_within_the_acquisitions_cache(service, bus_args, peer_factory, tmp_path) -> None:
    for mod in ("musclemon.acquisition.main", "musclemon.simulate.arduino"):
        if importlib.util.find_spec(mod) is None:
            pytest.skip(f"{mod} is not built yet")
    setup = tmp_path / "bed.toml"
    shutil.copyfile(EXAMPLE_SETUP, setup)
    link = tmp_path / "bed.tty"
    out = tmp_path / "rec"
    ard = service("simulate", "arduino", "--setup", str(setup), "--link", str(link), "--seed", "1", "--rate-hz", "80")
    ard.wait_line("virtual arduino ready", 20)
    acq = service("acquisition", "--ward", WARD, "--bed", "1", "--port", str(link), "--setup", str(setup), *bus_args)
    acq.wait_line("acquisition ready", 30)
    peer = peer_factory()
    watch = StatusWatch(peer)
    raw = keys.raw_key(WARD, "1")
    a = start_logger(service, out, bus_args, "--instance", "a")
    watch.wait_counter("messages_written", 20, instance="a", timeout_s=30)
    assert a.stop() == 0
    b = start_logger(service, out, bus_args, "--instance", "b")  # the cache covers the pause (default 60 s)
    watch.wait_counter("messages_written", 40, instance="b", timeout_s=30)
    assert b.stop() == 0
    assert acq.stop() == 0
    ard.stop()
    files = recordings_of(out, WARD)
    assert len(files) == 2 and all(scan(f).complete for f in files)
    seqs = [m.decode().header.batch_seq for m in unique(read_messages(files)) if m.topic == raw]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "the two files hold one unbroken raw stream"
    assert events(files, "gap") == [] and events(files, "miss") == [], "nothing lost across the restart"
    for f in files:
        meta = dict(scan(f).metadata)
        assert "setup/1" in meta and "[geometry]" in meta["setup/1"]["toml"], f"{f.name} must carry bed 1's setup"
    watch.undeclare()
