"""``musclemon bench replay``: replay timing error (actual publish time − scheduled time) at rate 1.

A recording of ``--beds`` beds' raw streams (batches of 8 samples at 80 Hz, i.e. 10 batches/s per bed,
with the beds' phases spread) lasting ``--seconds`` is replayed at rate 1 into a real zenoh session on
loopback with a subscriber in another session. The replayer records, per message, the monotonic time
just after ``put`` returned minus the time the message was due. Reported: median, p99 and maximum.

Baseline in the same run: the same schedule with sleeping only (no spin for the last millisecond),
which is what a plain ``time.sleep`` scheduler achieves.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import tempfile
import threading
import time
from pathlib import Path

from musclemon import keys
from musclemon._version import __version__
from musclemon.bench.logger import WARD, _free_port, _zenoh_conf, raw_payload
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import RecordingWriter
from musclemon.replay import main as rp


def make_recording(path: Path, beds: int, seconds: float) -> int:
    n = 0
    t0 = 1_797_000_000_000_000_000
    period_ns = 100_000_000  # 10 batches/s per bed
    with RecordingWriter(path) as w:
        events = []
        for b in range(beds):
            offset = int(b * period_ns / beds)
            for i in range(int(seconds * 10)):
                events.append((t0 + offset + i * period_ns, b, i))
        events.sort()
        for t, b, i in events:
            w.write(
                keys.raw_key(WARD, str(b + 1)),
                pb.RawBatch,
                raw_payload(i, bed=str(b + 1)),
                log_time_ns=t,
                publish_time_ns=t,
            )
            n += 1
    return n


def run_once(path: Path, spin_s: float) -> rp.ReplayStats:
    import zenoh

    port = _free_port()
    old = rp.SPIN_S
    rp.SPIN_S = spin_s
    try:
        with (
            zenoh.open(_zenoh_conf([f"tcp/127.0.0.1:{port}"], [])) as pub_s,
            zenoh.open(_zenoh_conf([], [f"tcp/127.0.0.1:{port}"])) as sub_s,
        ):
            # a channel, not a Python callback: nothing of the subscriber competes for this process's GIL
            sub = sub_s.declare_subscriber(keys.stream_expr(WARD, keys.Stream.RAW), zenoh.handlers.FifoChannel(1 << 20))
            probe = pub_s.declare_publisher(keys.raw_key(WARD, "1"))
            deadline = time.monotonic() + 10
            while not probe.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            probe.undeclare()
            cfg = rp.ReplayConfig(files=[path], progress=False, keyboard=False, linger_s=0.2, preroll_s=0.0)
            stats = rp.replay(cfg, threading.Event(), pub_s)
            received = 0
            while sub.try_recv() is not None:
                received += 1
            sub.undeclare()
            stats.topics["received_by_subscriber"] = received
    finally:
        rp.SPIN_S = old
    return stats


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="musclemon bench replay", description=__doc__.splitlines()[0])
    p.add_argument("--beds", type=int, default=20, help="beds in the recording (default 20: 200 messages/s)")
    p.add_argument("--seconds", type=float, default=10.0, help="length of the recording (default 10 s)")
    p.add_argument("--json", default=None, metavar="FILE")
    args = p.parse_args(argv)
    print(
        f"musclemon {__version__}, eclipse-zenoh {importlib.metadata.version('eclipse-zenoh')}, "
        f"python {platform.python_version()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}"
    )
    out = {}
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.mcap"
        n = make_recording(path, args.beds, args.seconds)
        print(
            f"recording: {n} raw batches of {args.beds} beds over {args.seconds:g} s "
            f"({n / args.seconds:.0f} messages/s)"
        )
        print("| scheduler | messages | received | p50 ms | p99 ms | max ms |")
        print("|---|---|---|---|---|---|")
        for name, spin in (("sleep only (baseline)", 0.0), ("sleep + 1 ms spin (musclemon replay)", rp.SPIN_S)):
            st = run_once(path, spin)
            late = sorted(st.lateness_ns)
            row = {
                "messages": st.messages,
                "received": st.topics.get("received_by_subscriber", 0),
                "p50_ms": st.percentile_ms(50),
                "p99_ms": st.percentile_ms(99),
                "max_ms": late[-1] / 1e6,
            }
            out[name] = row
            print(
                f"| {name} | {row['messages']} | {row['received']} | {row['p50_ms']:.3f} | {row['p99_ms']:.3f} | "
                f"{row['max_ms']:.3f} |"
            )
    print(f"load average at the end {os.getloadavg()[0]:.2f} (other processes on the machine disturb timing)")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
