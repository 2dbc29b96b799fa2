"""``musclemon bench viewer``: what the nurse-station viewer ingests, what it costs per bed, and its memory.

Usage::

    musclemon bench viewer [--ingest-beds 40] [--live-beds 40] [--live-s 20] [--shift-beds 20]
                           [--shift-hours 1] [--server-memory-limit 1GiB] [--skip PART] [--json]

Three parts, each with the viewer's real code (decode → alarms → Rerun ``send_columns`` into an
in-process ``GrpcServerSink`` on 127.0.0.1, the ``--serve-web`` sink). Like the other service benchmarks,
this module only starts processes: the in-process measurements run in ``musclemon.bench.viewer_work``.

1. ingest (pinned to one core): pre-encoded batches of ``--ingest-beds`` beds (``--batch`` samples at
   100 Hz) fed through the viewer's message handler as fast as it goes. Candidate: batches coalesced and
   sent every 0.5 s of data (the viewer's default ``--flush-period-s``). Baseline in the same run: every
   message sent on arrival (a naive viewer). Reported: messages/s (mean over the timed rounds of one
   message per bed and stream), the median and p99 round (``perf_counter_ns``, after 20 warm-up rounds), and
   the process CPU (rerun's encoder and server threads included) as a share of one core at 100 Hz.
2. live (real zenoh, real time): ``musclemon viewer --serve-web`` pinned to one CPU; a publisher process
   sends ``--live-beds`` beds at 100 Hz for ``--live-s`` s. Reported: the viewer's CPU (its process and the
   web viewer's file server) as a share of one core, CPU per bed, whether it kept up (the samples it counted
   against those sent, its queue, drops), its RSS.
3. shift (time-compressed): ``--shift-hours`` of ``--shift-beds`` beds at 100 Hz pushed through the viewer
   in-process in 1 s batches; RSS sampled every 10 simulated minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path

from musclemon.bench.machine import cpu_model

WARD = "bench"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="musclemon bench viewer", description=__doc__.split("\n")[0])
    p.add_argument("--ingest-beds", type=int, default=40, help="beds of the ingest part (default 40)")
    p.add_argument("--ingest-rounds", type=int, default=300, help="timed rounds of the ingest part (default 300)")
    p.add_argument("--batch", type=int, default=10, help="samples per message at 100 Hz (default 10 = 0.1 s)")
    p.add_argument("--live-beds", type=int, default=40, help="beds of the live part (default 40)")
    p.add_argument("--live-s", type=float, default=20.0, help="seconds of the live part (default 20)")
    p.add_argument("--shift-beds", type=int, default=20, help="beds of the shift part (default 20)")
    p.add_argument("--shift-hours", type=float, default=1.0, help="simulated hours of the shift part (default 1)")
    p.add_argument("--server-memory-limit", default="1GiB", help="gRPC server memory limit (default 1GiB)")
    p.add_argument("--cpu", type=int, default=0, help="CPU the viewer is pinned to (default 0)")
    p.add_argument(
        "--skip", action="append", default=[], choices=("ingest", "live", "shift"), help="leave a part out (repeatable)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    return p


def _work(part: str, *args: str, cpu: int | None = None, timeout_s: float = 3600) -> dict:
    cmd = [sys.executable, "-m", "musclemon.bench.viewer_work", part, *args]
    if cpu is not None:
        cmd += ["--cpu", str(cpu)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({out.returncode}):\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def live(args: argparse.Namespace) -> dict:
    """The viewer as a service over real zenoh, ``--live-beds`` beds at 100 Hz in real time."""
    import psutil
    import zenoh

    from musclemon import keys
    from musclemon.contract import decode_for_key

    port = _free_port()
    conf = zenoh.Config()
    for k, v in (
        ("mode", '"peer"'),
        ("listen/endpoints", f'["tcp/127.0.0.1:{port}"]'),
        ("connect/endpoints", "[]"),
        ("scouting/multicast/enabled", "false"),
    ):
        conf.insert_json5(k, v)
    exe = Path(sys.executable).with_name("musclemon")
    base = [str(exe)] if exe.exists() else [sys.executable, "-m", "musclemon.cli"]
    cmd = [
        *base,
        "viewer",
        "--ward",
        WARD,
        "--serve-web",
        "--web-port",
        "0",
        "--grpc-port",
        "0",
        "--server-memory-limit",
        args.server_memory_limit,
        "--status-period-s",
        "1",
        "--connect",
        f"tcp/127.0.0.1:{port}",
        "--listen",
        "tcp/127.0.0.1:0",
        "--no-publish-alarms",
    ]
    status: dict = {}
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    with zenoh.open(conf) as session:

        def on_status(sample) -> None:
            try:
                status["msg"] = decode_for_key(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:
                pass

        sub = session.declare_subscriber(keys.service_status_expr(WARD, "viewer"), on_status)
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
        )
        try:
            vp = psutil.Process(proc.pid)
            if cpus:
                vp.cpu_affinity([args.cpu])
            for line in proc.stdout:  # type: ignore[union-attr]
                if "ready" in line:
                    break
            deadline = time.monotonic() + 20
            while "msg" not in status and time.monotonic() < deadline:
                time.sleep(0.05)
            procs = [vp, *vp.children(recursive=True)]
            for p in procs[1:]:
                if cpus:
                    p.cpu_affinity([args.cpu])
            pub_cpu = next((c for c in cpus if c != args.cpu), None)
            publisher = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "musclemon.bench.viewer_work",
                    "publish",
                    "--beds",
                    str(args.live_beds),
                    "--seconds",
                    str(args.live_s + 3),
                    "--batch",
                    str(args.batch),
                    "--port",
                    str(port),
                    *(["--cpu", str(pub_cpu)] if pub_cpu is not None else []),
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            time.sleep(4.0)  # the publisher connects, then 3 s of warm-up load
            cpu0 = sum(sum(p.cpu_times()[:2]) for p in procs)
            w0 = time.monotonic()
            out, err = publisher.communicate(timeout=args.live_s + 60)
            wall = time.monotonic() - w0
            cpu = sum(sum(p.cpu_times()[:2]) for p in procs) - cpu0
            rss = sum(p.memory_info().rss for p in procs) / 2**20
            if publisher.returncode != 0:
                raise RuntimeError(f"publisher failed: {err[-2000:]}")
            pub = json.loads(out.strip().splitlines()[-1])
            time.sleep(2.5)  # let the viewer drain and report
            msg = status.get("msg")
            counted = int(msg.counters.get("samples", 0)) if msg else 0
            queue = float(msg.gauges.get("queue", -1)) if msg else -1.0
            drops = int(msg.counters.get("queue_drops", 0)) if msg else -1
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
            rc = proc.wait(20)
            sub.undeclare()
    share = cpu / wall
    return {
        "beds": args.live_beds,
        "seconds": wall,
        "cpu_share_of_one_core": share,
        "cpu_per_bed_pct": 100 * share / args.live_beds,
        "messages_per_s_offered": pub["messages_sent"] / pub["seconds"],
        "samples_sent": pub["samples_sent"],
        "samples_counted": counted,
        "publisher_late_batches": pub["late_batches"],
        "queue_at_end": queue,
        "queue_drops": drops,
        "rss_mib": rss,
        "exit_code": rc,
        "kept_up": counted >= pub["samples_sent"] and drops == 0 and share < 1.0,
    }


def _versions() -> dict:
    import rerun

    from musclemon._version import __version__

    try:
        from importlib.metadata import version

        zv = version("eclipse-zenoh")
    except Exception:
        zv = "?"
    cpu = cpu_model()
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    return {
        "musclemon": __version__,
        "rerun-sdk": rerun.__version__,
        "eclipse-zenoh": zv,
        "python": platform.python_version(),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "cpu": cpu,
        "load_average_1min_at_start": load,
    }


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    result: dict = {
        "versions": _versions(),
        "command": "musclemon bench viewer " + " ".join(sys.argv[1:] if argv is None else argv),
    }
    common = ["--batch", str(args.batch), "--server-memory-limit", args.server_memory_limit]
    if "ingest" not in args.skip:
        result["ingest"] = _work(
            "ingest",
            "--ingest-beds",
            str(args.ingest_beds),
            "--ingest-rounds",
            str(args.ingest_rounds),
            *common,
            cpu=args.cpu,
        )
    if "live" not in args.skip:
        result["live"] = live(args)
    if "shift" not in args.skip:
        result["shift"] = _work(
            "shift", "--shift-beds", str(args.shift_beds), "--shift-hours", str(args.shift_hours), *common, cpu=args.cpu
        )
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        _print(result)
    return 0 if result.get("live", {}).get("kept_up", True) else 1


def _print(r: dict) -> None:
    v = r["versions"]
    print(
        f"machine: {v['machine']} ({v['cpu']}), load {v['load_average_1min_at_start']:.1f} at start;"
        f" rerun-sdk {v['rerun-sdk']}, eclipse-zenoh {v['eclipse-zenoh']}, python {v['python']}"
    )
    if "ingest" in r:
        i = r["ingest"]
        for name in ("candidate", "baseline"):
            c = i[name]
            print(
                f"ingest {name:9s} ({i['beds']} beds, one core): {c['messages_per_s']:8.0f} messages/s,"
                f" {c['samples_per_s']:9.0f} samples/s; round median {c['round_median_ms']:.2f} ms,"
                f" p99 {c['round_p99_ms']:.2f} ms; process CPU {c['cpu_messages_per_s']:.0f} messages/s ="
                f" {100 * c['cpu_share_at_real_time']:.0f} % of a core at 100 Hz"
            )
        print(f"ingest ratio candidate/baseline: {i['ratio']:.1f}x")
    if "live" in r:
        lv = r["live"]
        print(
            f"live: {lv['beds']} beds at 100 Hz ({lv['messages_per_s_offered']:.0f} messages/s) for"
            f" {lv['seconds']:.0f} s: viewer CPU {100 * lv['cpu_share_of_one_core']:.0f} % of one core"
            f" ({lv['cpu_per_bed_pct']:.2f} % per bed), samples {lv['samples_counted']}/{lv['samples_sent']},"
            f" queue {lv['queue_at_end']:.0f}, drops {lv['queue_drops']}, RSS {lv['rss_mib']:.0f} MiB,"
            f" kept up: {lv['kept_up']}"
        )
    if "shift" in r:
        s = r["shift"]
        series = ", ".join(f"{m:.0f} min {x:.0f}" for m, x in s["rss_mib_by_minute"])
        print(
            f"shift: {s['beds']} beds x {s['simulated_hours']:.1f} h at 100 Hz in {s['elapsed_s']:.0f} s"
            f" ({s['compression']:.0f}x): RSS final {s['rss_mib_final']:.0f} MiB, max {s['rss_mib_max']:.0f} MiB"
            f" (server memory limit {s['server_memory_limit']}); RSS MiB by minute: {series}"
        )


if __name__ == "__main__":
    raise SystemExit(main())
