"""``musclemon bench viewer``: what the nurse-station viewer ingests, what it costs per bed, and its memory.

Usage::

    musclemon bench viewer [--ingest-beds 40] [--live-beds 40] [--live-s 20] [--shift-beds 20]
                           [--shift-hours 1] [--server-memory-limit 1GiB] [--json]

Three parts, each with the viewer's real code (decode → alarms → Rerun ``send_columns`` into an
in-process ``GrpcServerSink`` on 127.0.0.1, the ``--serve-web`` sink):

1. ingest (one core): pre-encoded batches of ``--ingest-beds`` beds (``--batch`` samples at 100 Hz) fed
   through the viewer's message handler as fast as it goes. Candidate: batches coalesced and sent every
   0.5 s of data time (the viewer's default ``--flush-period-s``). Baseline in the same run: every
   message sent on arrival (a naive viewer). Reported: messages/s from the median time per round of
   one message per bed and stream (mean), the median and p99 round, and the process CPU (rerun's
   encoder and server threads included) as a share of one core at 100 Hz.
2. live (real zenoh, real time): ``musclemon viewer --serve-web`` as a subprocess; this process
   publishes ``--live-beds`` beds at 100 Hz for ``--live-s`` s. Reported: the viewer's CPU (its process
   and the web-viewer file server) as a share of one core, CPU per bed, whether it kept up (samples it
   counted against samples sent, its queue), its RSS.
3. shift (time-compressed): ``--shift-hours`` of ``--shift-beds`` beds at 100 Hz pushed through the
   viewer in-process in 1 s batches; RSS sampled every 10 simulated minutes. The gRPC server's memory
   limit bounds what it keeps for late browsers; the overview series are decimated to 5 Hz.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

RATE_HZ = 100.0
FLUSH_PERIOD_S = 0.5  # the viewer's default --flush-period-s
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
    p.add_argument("--skip", action="append", default=[], choices=("ingest", "live", "shift"),
                   help="leave a part out (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    return p


def _rss_mib(pid: int | None = None) -> float:
    import psutil

    return psutil.Process(pid or os.getpid()).memory_info().rss / 2**20


_TEMPLATES: dict[tuple[str, int, int], tuple[object, object]] = {}


def _messages(beds: list[str], round_index: int, batch: int, t0_ns: int) -> list[tuple[str, str, bytes]]:
    """Encoded kinematics and muscle batches of every bed for one round (``batch`` samples each).

    The synthetic motion repeats every 3 s, so one message per bed and phase is built once and then
    only its sequence numbers and times are rewritten (building them anew would dominate the run).
    """
    from musclemon import keys
    from musclemon.messages import codec
    from musclemon.viewer import synthetic as syn

    dt_ns = round(1e9 / RATE_HZ)
    period = max(1, round(syn.REP_PERIOD_S * RATE_HZ / batch))
    phase = round_index % period
    seq0 = round_index * batch
    t_ns = t0_ns + seq0 * dt_ns
    seq = list(range(seq0, seq0 + batch))
    t_host = (t_ns + dt_ns * np.arange(batch, dtype=np.int64)).tolist()
    t_dev = [t - 1_000_000_000 for t in t_host]
    out = []
    for b in beds:
        tpl = _TEMPLATES.get((b, batch, phase))
        if tpl is None:
            tpl = _TEMPLATES[(b, batch, phase)] = (
                syn.kinematics(WARD, b, seq0=phase * batch, n=batch, t0_ns=0, mode=1),
                syn.muscles(WARD, b, seq0=phase * batch, n=batch, t0_ns=0, mode=1),
            )
        for msg, key in ((tpl[0], keys.kinematics_key(WARD, b)), (tpl[1], keys.muscles_key(WARD, b))):
            msg.header.batch_seq = round_index
            msg.header.publish_time_ns = t_host[-1]
            del msg.seq[:], msg.t_host_ns[:], msg.t_device_ns[:]
            msg.seq.extend(seq)
            msg.t_host_ns.extend(t_host)
            msg.t_device_ns.extend(t_dev)
            out.append(("data", key, codec.encode(msg)))
    return out


def _service(memory_limit: str, flush_period_s: float):
    import rerun as rr

    from musclemon.viewer.config import ViewerConfig
    from musclemon.viewer.ingest import RecorderSettings
    from musclemon.viewer.service import ViewerService
    from musclemon.viewer.sinks import pick_port

    cfg = ViewerConfig(ward=WARD, zenoh_config=None, instance="bench", publish_alarms=False,
                       recorder=RecorderSettings(flush_period_s=flush_period_s))
    svc = ViewerService(None, cfg, threading.Event())
    port = pick_port("127.0.0.1", 0)
    svc.rec.set_sinks(rr.GrpcServerSink(bind_ip="127.0.0.1", port=port, server_memory_limit=memory_limit))
    return svc


def _feed(svc, msgs, t_recv: int) -> None:
    for what, key, payload in msgs:
        svc._handle(what, key, payload, False, t_recv)


def ingest(args: argparse.Namespace) -> dict:
    """Messages/s through the viewer's handler on one core, coalesced (candidate) vs per message (baseline)."""
    beds = [str(i) for i in range(1, args.ingest_beds + 1)]
    t0 = time.time_ns()
    n_rounds = args.ingest_rounds
    warm = 20
    rounds = [_messages(beds, i, args.batch, t0) for i in range(n_rounds + warm)]
    per_round = len(rounds[0])
    data_s_per_round = args.batch / RATE_HZ
    out = {}
    for name, coalesce in (("candidate", True), ("baseline", False)):
        svc = _service(args.server_memory_limit, FLUSH_PERIOD_S)
        flush_every = max(1, round(FLUSH_PERIOD_S / data_s_per_round)) if coalesce else 0
        times = []
        cpu_times = []
        for i, msgs in enumerate(rounds):
            t_start = time.perf_counter_ns()
            c_start = time.process_time_ns()
            if coalesce:
                _feed(svc, msgs, time.monotonic_ns())
                if (i + 1) % flush_every == 0:
                    svc.recorder.flush()
            else:
                for m in msgs:
                    _feed(svc, [m], time.monotonic_ns())
                    svc.recorder.flush()
            if i >= warm:
                times.append(time.perf_counter_ns() - t_start)
                cpu_times.append(time.process_time_ns() - c_start)
        c_flush = time.process_time_ns()
        svc.rec.flush()  # the batcher's and server's remaining work, counted in the CPU total
        cpu_total = (sum(cpu_times) + time.process_time_ns() - c_flush) / 1e9
        svc.rec.disconnect()
        t = np.array(times) / 1e9
        med, p99 = float(np.median(t)), float(np.percentile(t, 99))
        cpu_per_round = cpu_total / len(cpu_times)
        mean = float(t.mean())  # flush rounds are the costly ones: throughput from the mean, not the median
        out[name] = {
            "messages_per_s": per_round / mean,
            "samples_per_s": per_round / 2 * args.batch / mean,
            "round_median_ms": med * 1e3,
            "round_p99_ms": p99 * 1e3,
            "cpu_share_at_real_time": cpu_per_round / data_s_per_round,
            "cpu_messages_per_s": per_round / cpu_per_round,
        }
    out["beds"] = len(beds)
    out["messages_per_round"] = per_round
    out["ratio"] = out["candidate"]["messages_per_s"] / out["baseline"]["messages_per_s"]
    return out


def live(args: argparse.Namespace) -> dict:
    """The viewer as a service over real zenoh, with ``--live-beds`` beds at 100 Hz in real time."""
    import psutil
    import zenoh

    from musclemon import keys
    from musclemon.contract import decode_for_key, topic_for_key
    from musclemon.viewer.sinks import pick_port

    port = pick_port("127.0.0.1", 0)
    conf = zenoh.Config()
    for k, v in (("mode", '"peer"'), ("listen/endpoints", f'["tcp/127.0.0.1:{port}"]'),
                 ("connect/endpoints", "[]"), ("scouting/multicast/enabled", "false")):
        conf.insert_json5(k, v)
    beds = [str(i) for i in range(1, args.live_beds + 1)]
    exe = Path(sys.executable).with_name("musclemon")
    cmd = [str(exe) if exe.exists() else sys.executable, *([] if exe.exists() else ["-m", "musclemon.cli"]),
           "viewer", "--ward", WARD, "--serve-web", "--web-port", "0", "--grpc-port", "0",
           "--server-memory-limit", args.server_memory_limit, "--status-period-s", "1",
           "--connect", f"tcp/127.0.0.1:{port}", "--listen", "tcp/127.0.0.1:0", "--no-publish-alarms"]
    status: dict = {}
    with zenoh.open(conf) as session:
        def on_status(sample):
            try:
                status["msg"] = decode_for_key(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:
                pass

        sub = session.declare_subscriber(keys.service_status_expr(WARD, "viewer"), on_status)
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True)
        try:
            for line in proc.stdout:  # type: ignore[union-attr]
                if "ready" in line:
                    break
            deadline = time.monotonic() + 20
            while "msg" not in status and time.monotonic() < deadline:
                time.sleep(0.05)
            enc = {}
            n_batches = int(args.live_s * RATE_HZ / args.batch)
            period = args.batch / RATE_HZ
            t0 = time.time_ns()
            warm_batches = int(3 / period)
            sent_samples = 0
            vp = psutil.Process(proc.pid)
            procs = [vp, *vp.children(recursive=True)]
            cpu0 = None
            start = time.monotonic()
            for i in range(n_batches + warm_batches):
                if i == warm_batches:
                    cpu0 = sum(sum(p.cpu_times()[:2]) for p in procs)
                    w0 = time.monotonic()
                    samples0 = int(status["msg"].counters.get("samples", 0)) if "msg" in status else 0
                for _, key, payload in _messages(beds, i, args.batch, t0):
                    topic = enc.setdefault(key, topic_for_key(key).encoding)
                    session.put(key, payload, encoding=topic)
                sent_samples += len(beds) * args.batch
                delay = start + (i + 1) * period - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            wall = time.monotonic() - w0
            cpu = sum(sum(p.cpu_times()[:2]) for p in procs) - (cpu0 or 0.0)
            rss = sum(p.memory_info().rss for p in procs) / 2**20
            time.sleep(2.0)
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
        "beds": len(beds),
        "seconds": wall,
        "cpu_share_of_one_core": share,
        "cpu_per_bed_pct": 100 * share / len(beds),
        "messages_per_s_offered": 2 * len(beds) * RATE_HZ / args.batch,
        "samples_sent": sent_samples,
        "samples_counted": counted,
        "samples_counted_during_window": counted - samples0,
        "queue_at_end": queue,
        "queue_drops": drops,
        "rss_mib": rss,
        "exit_code": rc,
        "kept_up": counted >= sent_samples and drops == 0 and share < 1.0,
    }


def shift(args: argparse.Namespace) -> dict:
    """RSS over a time-compressed shift: ``--shift-beds`` at 100 Hz for ``--shift-hours``, 1 s batches."""
    beds = [str(i) for i in range(1, args.shift_beds + 1)]
    svc = _service(args.server_memory_limit, FLUSH_PERIOD_S)
    batch = int(RATE_HZ)  # 1 s per message: same data, fewer messages, so an hour fits in minutes
    seconds = int(args.shift_hours * 3600)
    t0 = time.time_ns() - seconds * 1_000_000_000
    rss = [(0.0, _rss_mib())]
    t_start = time.perf_counter()
    feed_s = 0.0
    for i in range(seconds):
        msgs = _messages(beds, i, batch, t0)
        f0 = time.perf_counter()
        _feed(svc, msgs, time.monotonic_ns())
        if i % 1 == 0:
            svc.recorder.flush()
        feed_s += time.perf_counter() - f0
        if (i + 1) % 600 == 0:
            rss.append(((i + 1) / 60.0, _rss_mib()))
    svc.rec.flush()
    elapsed = time.perf_counter() - t_start
    final = _rss_mib()
    svc.rec.disconnect()
    return {
        "beds": len(beds),
        "simulated_hours": seconds / 3600,
        "samples": len(beds) * seconds * batch,
        "elapsed_s": elapsed,
        "viewer_s": feed_s,
        "compression": seconds / elapsed,
        "rss_mib_by_minute": rss,
        "rss_mib_final": final,
        "rss_mib_max": max(r for _, r in rss),
        "server_memory_limit": args.server_memory_limit,
    }


def _versions() -> dict:
    import rerun
    import zenoh  # noqa: F401

    from musclemon._version import __version__

    try:
        from importlib.metadata import version

        zv = version("eclipse-zenoh")
    except Exception:
        zv = "?"
    return {"musclemon": __version__, "rerun-sdk": rerun.__version__, "eclipse-zenoh": zv,
            "python": platform.python_version(), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "cpu": _cpu_name()}


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging_off()
    result: dict = {"versions": _versions(), "command": "musclemon bench viewer " + " ".join(argv or sys.argv[1:])}
    if "ingest" not in args.skip:
        if hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        result["ingest"] = ingest(args)
        if hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
    if "live" not in args.skip:
        result["live"] = live(args)
    if "shift" not in args.skip:
        result["shift"] = shift(args)
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        _print(result)
    ok = result.get("live", {}).get("kept_up", True)
    return 0 if ok else 1


def logging_off() -> None:
    import logging

    logging.getLogger("musclemon").setLevel(logging.ERROR)


def _print(r: dict) -> None:
    v = r["versions"]
    print(f"machine: {v['machine']} ({v['cpu']}); rerun-sdk {v['rerun-sdk']}, eclipse-zenoh {v['eclipse-zenoh']},"
          f" python {v['python']}")
    if "ingest" in r:
        i = r["ingest"]
        for name in ("candidate", "baseline"):
            c = i[name]
            print(f"ingest {name:9s} ({i['beds']} beds, one core): {c['messages_per_s']:8.0f} messages/s,"
                  f" {c['samples_per_s']:9.0f} samples/s; round median {c['round_median_ms']:.2f} ms,"
                  f" p99 {c['round_p99_ms']:.2f} ms; process CPU {c['cpu_messages_per_s']:.0f} messages/s ="
                  f" {100 * c['cpu_share_at_real_time']:.0f} % of a core at 100 Hz")
        print(f"ingest ratio candidate/baseline: {i['ratio']:.1f}x")
    if "live" in r:
        lv = r["live"]
        print(f"live: {lv['beds']} beds at 100 Hz for {lv['seconds']:.0f} s: viewer CPU"
              f" {100 * lv['cpu_share_of_one_core']:.0f} % of one core ({lv['cpu_per_bed_pct']:.2f} % per bed),"
              f" samples {lv['samples_counted']}/{lv['samples_sent']}, queue {lv['queue_at_end']:.0f},"
              f" drops {lv['queue_drops']}, RSS {lv['rss_mib']:.0f} MiB, kept up: {lv['kept_up']}")
    if "shift" in r:
        s = r["shift"]
        series = ", ".join(f"{m:.0f} min {x:.0f}" for m, x in s["rss_mib_by_minute"])
        print(f"shift: {s['beds']} beds x {s['simulated_hours']:.1f} h at 100 Hz in {s['elapsed_s']:.0f} s"
              f" ({s['compression']:.0f}x): RSS final {s['rss_mib_final']:.0f} MiB, max {s['rss_mib_max']:.0f} MiB"
              f" (server memory limit {s['server_memory_limit']}); RSS MiB by minute: {series}")


if __name__ == "__main__":
    raise SystemExit(main())
