"""Planned stops are not alarms (issue 19 part 3): real acquisitions on virtual Arduinos, a real viewer.

Bed 1's acquisition is stopped with SIGTERM: it says so on its status (``bus.service.mark_stopping``)
before its liveliness token goes, and the station shows it STOPPED with no alarm. Bed 2's is killed with
SIGKILL, as a crash or a pulled cable would end it: its token goes without a word and the station raises
``bed_offline`` (HIGH). The viewer's alarms are read off the bus, its tiles from the saved recording.
"""

from __future__ import annotations

import shutil
import signal
import threading

import pytest
from test_viewer_recording import Viewer, column, read_rrd

from musclemon import keys
from musclemon.bedsetup import load_setup
from musclemon.bus.service import is_stopping
from musclemon.contract import decode_for_key
from musclemon.data import default_setup_path
from musclemon.messages import musclemon_pb2 as pb
from musclemon.simulate.arduino import VirtualArduino
from musclemon.viewer import paths

from helpers.waiting import wait_for

WARD = "ws"


@pytest.mark.slow
def test_sigterm_is_shown_stopped_and_sigkill_offline(service, bus_args, rendezvous, tmp_path):
    _, session = rendezvous
    alarms: list[pb.Alarm] = []
    statuses: dict[str, list[pb.Status]] = {"1": [], "2": []}
    lock = threading.Lock()

    def on_alarm(sample) -> None:
        with lock:
            alarms.append(decode_for_key(str(sample.key_expr), sample.payload.to_bytes()))

    def on_status(sample) -> None:
        msg = decode_for_key(str(sample.key_expr), sample.payload.to_bytes())
        with lock:
            statuses[keys.parse_key(str(sample.key_expr)).bed].append(msg)

    rrd = tmp_path / "station.rrd"
    sub_a = session.declare_subscriber(keys.stream_expr(WARD, keys.Stream.ALARM), on_alarm)
    sub_s = session.declare_subscriber(keys.bed_status_expr(WARD, "acquisition"), on_status)
    viewer = Viewer(["--ward", WARD, "--save", str(rrd), "--no-data-s", "30", *bus_args])
    setup = tmp_path / "bed.toml"
    shutil.copyfile(default_setup_path(), setup)
    procs = {}
    try:
        with (
            VirtualArduino(load_setup(setup), link=tmp_path / "tty1", autostart=False),
            VirtualArduino(load_setup(setup), link=tmp_path / "tty2", seed=2, autostart=False),
        ):
            for bed in ("1", "2"):
                procs[bed] = service(
                    "acquisition",
                    "--ward",
                    WARD,
                    "--bed",
                    bed,
                    "--port",
                    str(tmp_path / f"tty{bed}"),
                    "--setup",
                    str(setup),
                    *bus_args,
                )
            for p in procs.values():
                p.wait_line("ready", 30)
            wait_for(
                lambda: all(len(statuses[b]) >= 2 for b in ("1", "2")),
                20,
                what="both beds reporting on the bus (the station sees them)",
            )
            assert procs["1"].stop(signal.SIGTERM) == 0, procs["1"].output
            procs["2"].stop(signal.SIGKILL)

            def bed2_offline() -> bool:
                with lock:
                    return any(a.header.bed == "2" and a.condition == "bed_offline" and a.active for a in alarms)

            wait_for(bed2_offline, 15, what="bed_offline for the SIGKILL'd bed 2")
            threading.Event().wait(2.0)  # two evaluations more: a false alarm for bed 1 would have come by now
    finally:
        rc = viewer.close()
        sub_a.undeclare()
        sub_s.undeclare()
    assert rc == 0
    with lock:
        bed1 = [(a.condition, a.active) for a in alarms if a.header.bed == "1"]
        last1 = statuses["1"][-1]
    assert bed1 == [], f"a planned stop raises no alarm, got {bed1}"
    assert is_stopping(last1), "the SIGTERM'd acquisition's last status announces its planned stop"
    assert not any(is_stopping(s) for s in statuses["2"]), "the SIGKILL'd one never said it stops"
    tiles = read_rrd(rrd)
    text1 = [t[0] for t in column(tiles[paths.status_path(WARD, "1")], "TextDocument:text") if t][-1]
    text2 = [t[0] for t in column(tiles[paths.status_path(WARD, "2")], "TextDocument:text") if t][-1]
    assert text1.startswith("**STOPPED"), f"bed 1's tile says it was stopped on purpose:\n{text1}"
    assert text2.startswith("**HIGH: bed offline"), f"bed 2's tile says it is offline:\n{text2}"
