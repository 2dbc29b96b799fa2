"""``musclemon viewer`` as a service: console script, readiness line, loopback-only binding, signals, flags."""

from __future__ import annotations

import signal
import socket
import urllib.request

import psutil
import pytest

from musclemon.viewer import main as viewer_main
from musclemon.viewer.sinks import SinkError, pick_port

from helpers.waiting import wait_for


def _listening(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every TCP socket listening in the process and its children."""
    procs = [psutil.Process(pid), *psutil.Process(pid).children(recursive=True)]
    pids = {p.pid for p in procs}
    return [
        (c.laddr.ip, c.laddr.port)
        for c in psutil.net_connections(kind="tcp")
        if c.pid in pids and c.status == psutil.CONN_LISTEN
    ]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_serves_on_loopback_only_and_stops_cleanly(service, bus_args, tmp_path, sig):
    rrd = tmp_path / "v.rrd"
    v = service(
        "viewer", "--ward", "ws", "--serve-web", "--web-port", "0", "--grpc-port", "0", "--save", str(rrd), *bus_args
    )
    line = v.wait_line("ready", 30)
    assert "web viewer http://127.0.0.1:" in line, f"the ready line names the web viewer URL: {line}"
    url = line.split("web viewer ", 1)[1].split(";", 1)[0].strip()
    with urllib.request.urlopen(url, timeout=5) as r:
        page = r.read().decode("utf-8", "replace")
    assert r.status == 200 and "<html" in page.lower(), "the web viewer's page is served"
    sockets = wait_for(
        lambda: [s for s in _listening(v.proc.pid) if s[1] > 0] or None, 5, what="listening sockets of the viewer"
    )
    exposed = [s for s in sockets if s[0] != "127.0.0.1"]
    assert not exposed, f"with the default --bind nothing may listen beyond 127.0.0.1: {sockets}"
    web_port = int(url.split(":")[2].split("/")[0])
    assert ("127.0.0.1", web_port) in sockets, f"the web viewer listens on 127.0.0.1:{web_port}: {sockets}"
    rc = v.stop(sig)
    assert rc == 0, f"{signal.Signals(sig).name} must stop the viewer with exit code 0:\n{v.output}"
    assert "musclemon viewer stopped" in v.output
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", web_port), timeout=1).close()
    import rerun.chunk as rc_

    stores = rc_.RrdReader(str(rrd)).recordings()
    assert stores and stores[0].application_id == "musclemon-viewer", "the saved file is a complete recording"


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--bind", "nurse-station"], "--bind 'nurse-station' is not an IP address"),
        (["--save", "ward.mcap"], "must end in .rrd"),
        (["--web-port", "70000"], "argument --web-port: must be a TCP port (0-65535), got 70000"),
        (["--ward", "a/b"], "ward id 'a/b'"),
        (["--beds", "3-1"], "runs backwards"),
        (["--near-max-fraction", "1.5"], "near_max_fraction"),
        (["--no-data-s", "0"], "no_data_s"),
        (["--connect", "rerun+http://a:1/proxy", "--connect", "rerun+http://b:2/proxy"], "one Rerun viewer URL"),
    ],
)
def test_bad_flags_end_with_a_message_naming_the_value(argv, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        viewer_main.main(argv)
    assert exc.value.code == 2, "a bad flag is a usage error (exit 2), never a traceback"
    assert needle in capsys.readouterr().err


def test_connect_is_split_between_rerun_and_zenoh():
    parser = viewer_main.build_parser()
    args = parser.parse_args(["--connect", "rerun+http://127.0.0.1:9876/proxy", "--connect", "tcp/127.0.0.1:7447"])
    cfg = viewer_main.config_from_args(parser, args)
    assert cfg.sinks.connect == "rerun+http://127.0.0.1:9876/proxy", "a Rerun URL goes to the Rerun sink"
    assert not cfg.sinks.serve_web, "a sink flag replaces the default web viewer"
    assert args.connect == ["tcp/127.0.0.1:7447"], "a zenoh endpoint stays a zenoh endpoint"
    default = viewer_main.config_from_args(parser, parser.parse_args([]))
    assert default.sinks.serve_web and default.sinks.bind == "127.0.0.1", "default: web viewer on loopback"


def test_a_taken_port_is_refused_with_its_number():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(SinkError, match=f"port {port}"):
            pick_port("127.0.0.1", port)


def test_spawn_without_a_display_fails_at_start_with_the_reason(service, bus_args):
    env = {k: v for k, v in __import__("os").environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["DISPLAY"] = ""
    v = service("viewer", "--ward", "ws", "--spawn", *bus_args, env=env)
    assert v.proc.wait(30) == 1, f"a sink that cannot start is exit code 1:\n{v.output}"
    v._reader.join(5)
    assert "--spawn needs a display" in v.output, v.output


def test_parsing_the_flags_loads_no_rerun():
    import subprocess
    import sys

    code = (
        "import sys, musclemon.viewer.main as m\n"
        "p = m.build_parser(); m.config_from_args(p, p.parse_args(['--save', 'x.rrd']))\n"
        "print('rerun' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "False", "nothing heavy happens before parsing: the flags are read without loading rerun"
