"""Measurements the viewer benchmark runs inside the viewer's own process (``musclemon bench viewer``).

``python -m musclemon.bench.viewer_work ingest|shift|publish [options]`` prints one JSON object. The bench
(bench/musclemon/bench/viewer.py) starts these as subprocesses, as it starts ``musclemon viewer`` itself:
shared code never imports a service.
"""

from __future__ import annotations

import argparse
import json
import os
import threading
import time

import numpy as np

RATE_HZ = 100.0
FLUSH_PERIOD_S = 0.5  # the viewer's default --flush-period-s
WARD = "bench"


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
    from musclemon.bench import synthetic_ward as syn
    from musclemon.messages import codec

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

    cfg = ViewerConfig(
        ward=WARD,
        zenoh_config=None,
        instance="bench",
        publish_alarms=False,
        recorder=RecorderSettings(flush_period_s=flush_period_s),
    )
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
        svc.recorder.flush()
        if (i + 1) % 60 == 0:
            # Time-compressed, the viewer produces faster than rerun's sender drains; in real time it keeps
            # up (the live part). Drain every simulated minute so RSS measures what is kept, not a backlog.
            svc.rec.flush()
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


def publish(args: argparse.Namespace) -> dict:
    """Publish ``--beds`` beds at 100 Hz for ``--seconds`` over zenoh (the live part's load)."""
    import zenoh

    from musclemon import keys
    from musclemon.contract import topic_for_key

    conf = zenoh.Config()
    for k, v in (
        ("mode", '"peer"'),
        ("listen/endpoints", '["tcp/127.0.0.1:0"]'),
        ("connect/endpoints", f'["tcp/127.0.0.1:{args.port}"]'),
        ("scouting/multicast/enabled", "false"),
    ):
        conf.insert_json5(k, v)
    beds = [str(i) for i in range(1, args.beds + 1)]
    n_batches = int(args.seconds * RATE_HZ / args.batch)
    period = args.batch / RATE_HZ
    late = 0
    with zenoh.open(conf) as session:
        # Start when the viewer's status reaches this session: then what it publishes reaches the viewer.
        seen = threading.Event()
        sub = session.declare_subscriber(keys.service_status_expr(WARD, "viewer"), lambda _s: seen.set())
        if not seen.wait(30):
            raise RuntimeError("no status from the viewer within 30 s")
        sub.undeclare()
        enc: dict[str, str] = {}
        t0 = time.time_ns()
        start = time.monotonic()
        for i in range(n_batches):
            for _, key, payload in _messages(beds, i, args.batch, t0):
                session.put(key, payload, encoding=enc.setdefault(key, topic_for_key(key).encoding))
            delay = start + (i + 1) * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                late += 1
        wall = time.monotonic() - start
    return {
        "beds": len(beds),
        "samples_sent": len(beds) * n_batches * args.batch,
        "messages_sent": 2 * len(beds) * n_batches,
        "seconds": wall,
        "late_batches": late,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m musclemon.bench.viewer_work")
    p.add_argument("part", choices=("ingest", "shift", "publish"))
    p.add_argument("--ingest-beds", type=int, default=40)
    p.add_argument("--ingest-rounds", type=int, default=300)
    p.add_argument("--batch", type=int, default=10)
    p.add_argument("--shift-beds", type=int, default=20)
    p.add_argument("--shift-hours", type=float, default=1.0)
    p.add_argument("--server-memory-limit", default="1GiB")
    p.add_argument("--beds", type=int, default=40)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--port", type=int, default=7447)
    p.add_argument("--cpu", type=int, default=None, help="pin to this CPU")
    args = p.parse_args(argv)
    import logging

    logging.getLogger("musclemon").setLevel(logging.ERROR)
    if args.cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.cpu})
    result = {"ingest": ingest, "shift": shift, "publish": publish}[args.part](args)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
