"""``musclemon acquisition`` as a subprocess: ready line, clean exit on SIGTERM and SIGINT, bad flags."""

from __future__ import annotations

import shutil
import signal
import subprocess

import pytest
import zenoh

from musclemon import keys
from musclemon.bedsetup import load_setup
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.simulate.arduino import VirtualArduino

from helpers.paths import EXAMPLE_SETUP
from helpers.proc import musclemon_cmd
from helpers.waiting import wait_for


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_runs_publishes_and_exits_zero_on_signal(sig, service, bus_args, rendezvous, tmp_path):
    _, session = rendezvous
    setup = tmp_path / "bed.toml"
    shutil.copyfile(EXAMPLE_SETUP, setup)
    got: list[pb.RawBatch] = []
    sub = session.declare_subscriber(keys.raw_key("w1", "7"), zenoh.handlers.FifoChannel(10000))
    with VirtualArduino(load_setup(setup), link=tmp_path / "tty", time_scale=5.0, autostart=False):
        p = service(
            "acquisition",
            "--ward",
            "w1",
            "--bed",
            "7",
            "--port",
            str(tmp_path / "tty"),
            "--setup",
            str(setup),
            *bus_args,
        )
        p.wait_line("ready")

        def enough() -> bool:
            while (s := sub.try_recv()) is not None:
                got.append(codec.decode(s.payload.to_bytes(), pb.RawBatch))
            return sum(len(b.seq) for b in got) >= 50

        wait_for(enough, 15, what="50 samples from the subprocess")
        assert p.stop(sig) == 0, p.output
    sub.undeclare()
    assert "Traceback" not in p.output


def test_help_lists_flags_with_units():
    out = subprocess.run(musclemon_cmd("acquisition", "--help"), capture_output=True, text=True, timeout=60).stdout
    for flag in ("--batch-max-latency-ms", "--cache-s", "--retare-window-s", "--port", "--connect", "--baud"):
        assert flag in out


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--ward", "w*1"], "ward id 'w*1'"),
        (["--rate-hz", "5000"], "argument --rate-hz: must be within 1-"),
        (["--batch-max-samples", "0"], "argument --batch-max-samples: must be at least 1, got 0"),
        (["--cache-s", "-1"], "argument --cache-s: must be positive, got -1"),
    ],
)
def test_bad_flags_exit_2_naming_the_value(extra, needle, tmp_path):
    args = ["acquisition", "--ward", "w1", "--bed", "1", "--port", "/dev/null", "--setup", str(EXAMPLE_SETUP), *extra]
    p = subprocess.run(musclemon_cmd(*args), capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and needle in p.stderr, p.stderr


def test_invalid_setup_file_exits_2_with_every_problem(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[patient]\nside = "up"\n')
    p = subprocess.run(
        musclemon_cmd("acquisition", "--ward", "w1", "--bed", "1", "--port", "/dev/null", "--setup", str(bad)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2
    assert "section [geometry] is missing" in p.stderr and "patient.side" in p.stderr
