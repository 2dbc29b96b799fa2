"""``musclemon bench logger``: messages/s and MB/s the logger records with zero loss; MCAP bytes per bed-hour.

1. **Baseline** (same run): :class:`musclemon.recording.RecordingWriter` alone, in process, no bus: the
   ceiling of the file side.
2. **Logger over zenoh**: the real ``musclemon logger`` as a subprocess on loopback; this process
   publishes RawBatch messages (8 samples, ~250 bytes, as the acquisition does: AdvancedPublisher with a
   cache, reliable, blocking) at each target rate for ``--seconds``; then the logger is stopped with
   SIGTERM and its file is read back. *Zero loss* means every batch_seq is in the file, in order, and
   the file holds no gap event. The figures are the rate the logger received at (first to last log
   time), MB/s of payload, and the bus-to-file latency (log time − publish time) median and p99.
   Each rate runs once per recording policy (``--policies``, the logger's ``--record-estimates``).
3. **Bytes per bed-hour**: one bed's streams at the acquisition's 80 Hz in batches of 8 (raw,
   kinematics, muscles with 7 series, a status per second, a repetition summary every 5 s, the setup),
   written for ``--bed-seconds`` and scaled to one hour, once per encoding of :data:`CANDIDATES` in the
   same run (the two logger policies and three measured alternatives). Values carry full-mantissa noise,
   as model outputs do, so zstd is not flattered. Chunks close every 0.5 s of recorded time, as a logger
   recording this one bed alone closes them (a ward's logger fills its chunks with many beds).
4. **Reading a ``recompute`` file**: the CPU of recomputing a simulated patient's estimates, and those real
   estimates stored as published, as float32, as XOR-delta columns under zstd, or left out.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from musclemon import keys
from musclemon._version import __version__
from musclemon.bench.machine import cpu_model
from musclemon.contract import topic_for_key
from musclemon.data import default_setup_path
from musclemon.messages import batches as batches_mod
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.messages.batches import MUSCLE_QUANTITIES
from musclemon.recording import RecordingWriter, read_messages
from musclemon.recording.naming import recordings_of

WARD = "bench"
MUSCLES = ("TRClg", "TRClt", "TRCm", "BICs", "BICl", "BRA", "BRD")

EVENT_SCHEMA = pb.Event.DESCRIPTOR.full_name


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def raw_payload(i: int, bed: str = "1", n: int = 8, rng: np.random.Generator | None = None) -> bytes:
    rng = rng or np.random.default_rng(i)
    seq = list(range(i * n, i * n + n))
    force = (10 + rng.standard_normal(n)).tolist()
    msg = pb.RawBatch(
        header=codec.make_header(pb.RawBatch, ward=WARD, bed=bed, source="acquisition/bench", batch_seq=i),
        device_id="bench",
        nominal_rate_hz=80.0,
        device_session=1,
        seq=seq,
        t_device_ns=[s * 12_500_000 for s in seq],
        t_host_ns=[1_797_000_000_000_000_000 + s * 12_500_000 for s in seq],
        adc_counts=[83000 + int(2280 * f) for f in force],
        force_n=force,
        flags=[0] * n,
    )
    return codec.encode(msg)


def bench_writer_baseline(n: int, tmp: Path) -> dict:
    payloads = [raw_payload(i) for i in range(1000)]
    key = keys.raw_key(WARD, "1")
    p = tmp / "baseline.mcap"
    t0 = time.perf_counter_ns()
    with RecordingWriter(p) as w:
        for i in range(n):
            w.write(key, pb.RawBatch, payloads[i % 1000], log_time_ns=10**18 + i, publish_time_ns=10**18 + i)
    dt = (time.perf_counter_ns() - t0) / 1e9
    return {"messages": n, "seconds": dt, "msg_per_s": n / dt, "mb_per_s": n * len(payloads[0]) / dt / 1e6}


def _zenoh_conf(listen: list[str], connect: list[str]):
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


def _logger_cmd(out: Path, port: int, policy: str = "full") -> list[str]:
    exe = Path(sys.executable).with_name("musclemon")
    base = [str(exe)] if exe.exists() else [sys.executable, "-m", "musclemon.cli"]
    return [
        *base,
        "logger",
        "--out",
        str(out),
        "--ward",
        WARD,
        "--no-resume",
        "--record-estimates",
        policy,
        "--connect",
        f"tcp/127.0.0.1:{port}",
        "--listen",
        "tcp/127.0.0.1:0",
    ]


def bench_logger_rate(rate_hz: float | None, seconds: float, tmp: Path, policy: str = "full") -> dict:
    """Publish at ``rate_hz`` (None: as fast as possible) for ``seconds``; read the logger's file back."""
    import zenoh
    import zenoh.ext as zext

    out = Path(tempfile.mkdtemp(dir=tmp))
    port = _free_port()
    key = keys.raw_key(WARD, "1")
    payloads = [raw_payload(i) for i in range(2000)]
    with zenoh.open(_zenoh_conf([f"tcp/127.0.0.1:{port}"], [])) as session:
        proc = subprocess.Popen(
            _logger_cmd(out, port, policy),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        try:
            assert proc.stdout is not None
            for line in proc.stdout:
                if "ready" in line:
                    break
            import threading

            # keep reading the logger's output so that it can never block on a full pipe
            threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()
            pub = zext.declare_advanced_publisher(
                session,
                key,
                encoding=zenoh.Encoding(topic_for_key(key).encoding),
                cache=zext.CacheConfig(max_samples=100),
                sample_miss_detection=zext.MissDetectionConfig(heartbeat=0.5),
                publisher_detection=True,
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
            probe = session.declare_publisher(key)
            deadline = time.monotonic() + 20
            while not probe.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            probe.undeclare()
            n = 0
            t0 = time.perf_counter()
            n_target = int(rate_hz * seconds) if rate_hz else None
            while True:
                now = time.perf_counter() - t0
                if n_target is not None:
                    if n >= n_target:
                        break
                    due = int(now * rate_hz) + 1
                    while n < min(due, n_target):
                        msg = pb.RawBatch.FromString(payloads[n % 2000])
                        msg.header.batch_seq = n
                        msg.header.publish_time_ns = time.time_ns()
                        pub.put(msg.SerializeToString(deterministic=True))
                        n += 1
                    if n < n_target:
                        time.sleep(0.0005)
                else:
                    if now >= seconds:
                        break
                    for _ in range(100):
                        msg = pb.RawBatch.FromString(payloads[n % 2000])
                        msg.header.batch_seq = n
                        msg.header.publish_time_ns = time.time_ns()
                        pub.put(msg.SerializeToString(deterministic=True))
                        n += 1
            pub_s = time.perf_counter() - t0
            # wait for the logger to write everything: its status counts messages_written
            written = [-1]

            def on_status(sample) -> None:
                try:
                    st = codec.decode(sample.payload.to_bytes(), pb.Status)
                    written[0] = max(written[0], int(st.counters.get("messages_written", 0)))
                except Exception:
                    pass

            sub = session.declare_subscriber(keys.service_status_expr(WARD, "logger"), on_status)
            last_change, last = time.monotonic(), -1
            while written[0] < n and time.monotonic() - last_change < 10:
                if written[0] != last:
                    last, last_change = written[0], time.monotonic()
                time.sleep(0.05)
            sub.undeclare()
            pub.undeclare()
        finally:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(300)  # it writes what it still has queued, then finishes the file
    files = recordings_of(out, WARD)
    seqs, lat, log_times, payload_bytes, gaps = [], [], [], 0, 0
    for m in read_messages(files):
        if m.topic == key:
            h = pb.RawBatch.FromString(m.data).header
            seqs.append(h.batch_seq)
            lat.append(m.log_time_ns - h.publish_time_ns)
            log_times.append(m.log_time_ns)
            payload_bytes += len(m.data)
        elif m.schema_name == EVENT_SCHEMA and pb.Event.FromString(m.data).kind in ("gap", "miss", "dropped"):
            gaps += 1
    lost = n - len(seqs)
    in_order = seqs == list(range(len(seqs)))
    span = (max(log_times) - min(log_times)) / 1e9 if len(log_times) > 1 else float("nan")
    lat_ms = np.array(lat) / 1e6 if lat else np.array([np.nan])
    return {
        "policy": policy,
        "target_msg_per_s": rate_hz,
        "published": n,
        "publish_msg_per_s": n / pub_s,
        "recorded": len(seqs),
        "lost": lost,
        "in_order": in_order,
        "gap_events": gaps,
        "logger_msg_per_s": len(seqs) / span if span == span and span > 0 else float("nan"),
        "logger_mb_per_s": payload_bytes / span / 1e6 if span == span and span > 0 else float("nan"),
        "latency_ms_p50": float(np.percentile(lat_ms, 50)),
        "latency_ms_p99": float(np.percentile(lat_ms, 99)),
        "file_bytes": sum(f.stat().st_size for f in files),
    }


CANDIDATES: dict[str, str] = {
    "full": "every stream, estimates in float64 at 80 Hz (policy full: what loggers wrote before)",
    "float32": "estimates rounded to float32 (in their double fields: zstd gets the zero low bits)",
    "decimated": "estimates at 10 Hz (1 sample of each 8-sample batch), float64",
    "decimated+float32": "estimates at 10 Hz, rounded to float32",
    "recompute": "estimates left out, recomputed on reading (policy recompute, the default)",
}
"""The encodings measured side by side; ``full`` and ``recompute`` are policies of the logger
(musclemon.recording.policy), the others are measured only (docs/adr/0091-recording-policy.md)."""


def _as_float32(msg, fields) -> None:
    for q in fields:
        values = np.asarray(getattr(msg, q), dtype=float).astype(np.float32).astype(float)
        msg.ClearField(q)
        getattr(msg, q).extend(values.tolist())


def _decimated(msg, per_sample, per_muscle, n: int, keep: int):
    """The batch with only sample ``keep`` of its n (per-muscle fields muscle-major, as the .proto says)."""
    out = type(msg)()
    out.CopyFrom(msg)
    for q in per_sample:
        vals = list(getattr(msg, q))
        out.ClearField(q)
        getattr(out, q).append(vals[keep])
    for q in per_muscle:
        vals = list(getattr(msg, q))
        out.ClearField(q)
        getattr(out, q).extend(vals[m * n + keep] for m in range(len(vals) // n))
    return out


def bench_bytes_per_bed_hour(seconds: float, tmp: Path) -> dict:
    """MCAP bytes per bed-hour of one bed at 80 Hz for each encoding of :data:`CANDIDATES`, in one run."""
    from musclemon.recording.policy import EstimatePolicy, records_key

    rng = np.random.default_rng(1)
    rate, n = 80.0, 8
    batches = int(seconds * rate / n)
    t0 = 1_797_000_000_000_000_000
    writers = {c: RecordingWriter(tmp / f"bed-{c}.mcap") for c in CANDIDATES}
    per_stream: dict[str, dict[str, int]] = {c: {} for c in CANDIDATES}
    kin_fields = list(batches_mod.KINEMATICS_QUANTITIES)
    mus_fields = [*MUSCLE_QUANTITIES, "moment_residual_nm"]
    kin_per_sample = ["seq", "t_device_ns", "t_host_ns", *batches_mod.KINEMATICS_QUANTITIES, "flags"]
    mus_per_sample = ["seq", "t_device_ns", "t_host_ns", "solver_status", "moment_residual_nm", "flags"]

    def put(c: str, key: str, msg, t: int) -> None:
        if c in ("full", "recompute") and not records_key(EstimatePolicy(c), key):
            return  # the logger's own decision (musclemon.recording.policy)
        data = codec.encode(msg)
        stream = key.rsplit("/", 1)[-1]
        per_stream[c][stream] = per_stream[c].get(stream, 0) + len(data)
        # chunks close by the recorded time (now_ns): 0.5 s of one bed, as a logger recording this bed alone
        writers[c].write(key, type(msg), data, log_time_ns=t, publish_time_ns=t, now_ns=t)

    setup = pb.Setup(
        header=codec.make_header(pb.Setup, ward=WARD, bed="1", source="acquisition/bench"), toml="x" * 1100, revision=1
    )
    for c in CANDIDATES:
        put(c, keys.setup_key(WARD, "1"), setup, t0)
    for b in range(batches):
        seq = list(range(b * n, b * n + n))
        tdev = [int(s / rate * 1e9) for s in seq]
        thost = [t0 + t for t in tdev]
        t_log = thost[-1] + 2_000_000
        raw = pb.RawBatch.FromString(raw_payload(b, rng=rng))
        noise = lambda: (rng.standard_normal(n) * 0.1 + 1.0).tolist()  # noqa: E731
        kin = pb.KinematicsBatch(
            header=codec.make_header(pb.KinematicsBatch, ward=WARD, bed="1", source="estimator/b", batch_seq=b),
            device_session=1,
            seq=seq,
            t_device_ns=tdev,
            t_host_ns=thost,
            theta_rad=noise(),
            omega_rad_s=noise(),
            alpha_rad_s2=noise(),
            band_length_m=noise(),
            band_rate_m_s=noise(),
            rope_force_n=noise(),
            rope_power_w=noise(),
            flags=[0] * n,
        )
        mus = pb.MuscleBatch(
            header=codec.make_header(pb.MuscleBatch, ward=WARD, bed="1", source="estimator/b", batch_seq=b),
            device_session=1,
            seq=seq,
            t_device_ns=tdev,
            t_host_ns=thost,
            solver_status=[1] * n,
            moment_residual_nm=noise(),
            flags=[0] * n,
        )
        mus.muscle_names.extend(MUSCLES)
        for q in MUSCLE_QUANTITIES:  # muscle-major, len(MUSCLES) × n values each
            for _ in MUSCLES:
                getattr(mus, q).extend(noise())
        kin32, mus32 = pb.KinematicsBatch(), pb.MuscleBatch()
        kin32.CopyFrom(kin)
        mus32.CopyFrom(mus)
        _as_float32(kin32, kin_fields)
        _as_float32(mus32, mus_fields)
        kin_d = _decimated(kin, kin_per_sample, [], n, n - 1)
        mus_d = _decimated(mus, mus_per_sample, MUSCLE_QUANTITIES, n, n - 1)
        kin_d32 = _decimated(kin32, kin_per_sample, [], n, n - 1)
        mus_d32 = _decimated(mus32, mus_per_sample, MUSCLE_QUANTITIES, n, n - 1)
        estimates = {
            "full": (kin, mus),
            "recompute": (kin, mus),
            "float32": (kin32, mus32),
            "decimated": (kin_d, mus_d),
            "decimated+float32": (kin_d32, mus_d32),
        }
        for c, (k, m) in estimates.items():
            put(c, keys.raw_key(WARD, "1"), raw, t_log)
            put(c, keys.kinematics_key(WARD, "1"), k, t_log + 3_000_000)
            put(c, keys.muscles_key(WARD, "1"), m, t_log + 3_000_000)
        if b % 10 == 0:
            st = pb.Status(
                header=codec.make_header(pb.Status, ward=WARD, bed="1", source="estimator/b"),
                service="estimator",
                instance="b",
                text="serving",
            )
            st.counters.update({"samples_in": b * n, "batches_in": b})
            for c in CANDIDATES:
                put(c, keys.bed_status_key(WARD, "1", "estimator"), st, t_log + 4_000_000)
        if b % 50 == 49:  # a repetition every 5 s, with the rope's and each muscle's Table 2 columns
            rep = pb.Summary(header=codec.make_header(pb.Summary, ward=WARD, bed="1", source="estimator/b"))
            rep.repetition.rep_index = b // 50
            for name in ("rope", *MUSCLES):
                rep.repetition.loads.add(name=name, work_j=rng.standard_normal(), mean_force_n=rng.standard_normal())
            for c in CANDIDATES:
                put(c, keys.summary_key(WARD, "1"), rep, t_log + 4_000_000)
    out: dict[str, dict] = {}
    for c, w in writers.items():
        w.close()
        size = w.path.stat().st_size
        payload = sum(per_stream[c].values())
        out[c] = {
            "what": CANDIDATES[c],
            "policy": c in ("full", "recompute"),
            "seconds_written": seconds,
            "file_bytes": size,
            "mb_per_bed_hour": size * 3600 / seconds / 1e6,
            "payload_mb_per_bed_hour": payload * 3600 / seconds / 1e6,
            "compression_ratio": payload / size,
            "payload_share": {k: v / payload for k, v in per_stream[c].items()},
        }
    return out


def bench_recompute_cost(seconds: float, tmp: Path) -> dict:
    """Wall and CPU seconds a reader spends recomputing the estimates of one bed's ``seconds`` of a
    ``recompute`` recording (a simulated patient on the example setup), scaled to one bed-hour."""
    import hashlib
    import resource
    from importlib.resources import files

    from musclemon.bedsetup import parse_setup
    from musclemon.bench.estimator import simulated_forces
    from musclemon.recording import METADATA_NAME
    from musclemon.recording.estimates import recompute
    from musclemon.recording.policy import EstimatePolicy, policy_metadata

    try:
        text = (files("musclemon") / "data" / "bed.toml").read_text()
    except Exception:
        text = (default_setup_path()).read_text()
    rate, n = 80.0, 8
    force = simulated_forces(parse_setup(text), int(seconds * rate) + n, rate)[0]
    p = tmp / "recompute-cost.mcap"
    t0 = 1_797_000_000_000_000_000
    with RecordingWriter(p) as w:
        w.add_metadata(METADATA_NAME, {"ward": WARD, **policy_metadata(EstimatePolicy.RECOMPUTE)})
        sha = hashlib.sha256(text.encode()).hexdigest()
        setup = pb.Setup(header=codec.make_header(pb.Setup, ward=WARD, bed="1"), toml=text, sha256=sha, revision=1)
        w.write_message(keys.setup_key(WARD, "1"), setup, log_time_ns=t0)
        for b in range(int(seconds * rate / n)):
            seq = list(range(b * n, b * n + n))
            tdev = [round(s * 1e9 / rate) for s in seq]
            msg = pb.RawBatch(
                header=codec.make_header(pb.RawBatch, ward=WARD, bed="1", source="acquisition/bench", batch_seq=b),
                nominal_rate_hz=rate,
                device_session=1,
                seq=seq,
                t_device_ns=tdev,
                t_host_ns=[t0 + t for t in tdev],
                adc_counts=[0] * n,
                force_n=force[b * n : b * n + n].tolist(),
                flags=[0] * n,
            )
            t = t0 + tdev[-1] + 2_000_000
            w.write_message(keys.raw_key(WARD, "1"), msg, log_time_ns=t)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    a = time.perf_counter()
    rc = recompute([p], tmp / "recomputed.mcap")
    wall = time.perf_counter() - a
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {
        "raw_file": str(p),
        "estimates_file": str(tmp / "recomputed.mcap"),
        "seconds_recorded": seconds,
        "messages": rc.messages,
        "wall_s": wall,
        "cpu_s": cpu,
        "wall_s_per_bed_hour": wall * 3600 / seconds,
        "cpu_s_per_bed_hour": cpu * 3600 / seconds,
        "model_version": rc.model_version,
    }


def _xor_delta_columns(msgs: list[pb.KinematicsBatch | pb.MuscleBatch]) -> bytes:
    """The float64 quantities of ``msgs`` (one window, in time order) as columns: each series' values one
    after the other, each value XOR-ed with the one before (Gorilla-style) and the bytes shuffled by
    significance, so that zstd sees the shared high bytes of a smooth signal together."""
    parts: list[bytes] = []
    if not msgs:
        return b""
    for q in (*batches_mod.KINEMATICS_QUANTITIES,) if isinstance(msgs[0], pb.KinematicsBatch) else MUSCLE_QUANTITIES:
        rows = [np.asarray(getattr(m, q), dtype=float) for m in msgs]
        n_series = max(1, len(rows[0]) // max(1, len(msgs[0].seq)))
        cols = np.concatenate([r.reshape(n_series, -1) for r in rows], axis=1)  # (series, samples)
        bits = cols.view(np.uint64)
        delta = bits.copy()
        delta[:, 1:] ^= bits[:, :-1]
        parts.append(np.ascontiguousarray(delta.view(np.uint8).reshape(-1, 8).T).tobytes())
    return b"".join(parts)


def bench_real_estimates(raw_file: Path, estimates_file: Path, seconds: float, tmp: Path) -> dict:
    """MCAP bytes per bed-hour of the *real* estimates (the estimator's output for a simulated patient, from
    :func:`bench_recompute_cost`) stored four ways, chunked by 0.5 s of recorded time as a logger of one bed:
    as published (full), rounded to float32, left out (recompute), and XOR-delta columns under zstd (the
    size a columnar encoding could reach: the columns' compressed bytes, no MCAP framing)."""
    import zstandard

    from musclemon.recording import read_messages

    stored = list(read_messages(raw_file))
    est = list(read_messages(estimates_file))
    merged = sorted([*stored, *est], key=lambda m: m.log_time_ns)
    kin_fields = list(batches_mod.KINEMATICS_QUANTITIES)
    mus_fields = [*MUSCLE_QUANTITIES, "moment_residual_nm"]
    out: dict[str, float] = {}
    for name in ("full", "float32", "recompute"):
        path = tmp / f"real-{name}.mcap"
        with RecordingWriter(path) as w:
            for m in merged if name != "recompute" else stored:
                data = m.data
                msg = m.decode()
                if name == "float32" and isinstance(msg, (pb.KinematicsBatch, pb.MuscleBatch)):
                    _as_float32(msg, kin_fields if isinstance(msg, pb.KinematicsBatch) else mus_fields)
                    data = codec.encode(msg)
                w.write(
                    m.topic,
                    type(msg),
                    data,
                    log_time_ns=m.log_time_ns,
                    publish_time_ns=m.publish_time_ns,
                    now_ns=m.log_time_ns,
                )
        out[name] = path.stat().st_size * 3600 / seconds / 1e6
    windows: dict[tuple[str, int], list] = {}
    for m in est:
        windows.setdefault((m.topic, m.log_time_ns // 500_000_000), []).append(m.decode())
    cz = zstandard.ZstdCompressor()
    col_bytes = 0
    for msgs in windows.values():
        per_sample = b"".join(
            np.asarray(getattr(m, f), dtype=np.int64).tobytes() for m in msgs for f in ("seq", "t_device_ns", "flags")
        )
        col_bytes += len(cz.compress(_xor_delta_columns(msgs) + per_sample))
    out["xor_delta_columns"] = out["recompute"] + col_bytes * 3600 / seconds / 1e6
    return out


def _print_bed_hour(bed: dict) -> None:
    print("| encoding | logger policy | MB per bed-hour (MCAP) | payload MB | zstd ratio | payload shares |")
    print("|---|---|---|---|---|---|")
    for c, r in bed.items():
        shares = ", ".join(f"{k} {v * 100:.1f}%" for k, v in sorted(r["payload_share"].items(), key=lambda kv: -kv[1]))
        print(
            f"| {c} | {'yes' if r['policy'] else 'no (measured only)'} | {r['mb_per_bed_hour']:.1f} | "
            f"{r['payload_mb_per_bed_hour']:.1f} | {r['compression_ratio']:.2f} | {shares} |"
        )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="musclemon bench logger", description=__doc__.splitlines()[0])
    p.add_argument("--rates", default="5000,20000,30000", help="target messages/s, comma separated")
    p.add_argument("--max", action="store_true", help="also publish as fast as possible")
    p.add_argument("--seconds", type=float, default=5.0, help="seconds per rate (default 5)")
    p.add_argument("--repeat", type=int, default=3, help="runs per rate; the median run is reported")
    p.add_argument("--bed-seconds", type=float, default=120.0, help="seconds of one bed for bytes per bed-hour")
    p.add_argument(
        "--recompute-seconds", type=float, default=120.0, help="seconds of one bed for the cost of recomputing"
    )
    p.add_argument(
        "--policies",
        default="full,recompute",
        help="logger recording policies (--record-estimates) to run the rates with, comma separated",
    )
    p.add_argument("--json", default=None, metavar="FILE", help="write all results as JSON")
    args = p.parse_args(argv)

    print(
        f"musclemon {__version__}, eclipse-zenoh {importlib.metadata.version('eclipse-zenoh')}, "
        f"python {platform.python_version()}, {platform.machine()}, {cpu_model()}, {os.cpu_count()} cores,"
        f" load average {os.getloadavg()[0]:.2f}"
    )
    results: dict = {"command": "musclemon bench logger " + " ".join(argv or sys.argv[1:])}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        base = bench_writer_baseline(200_000, tmp)
        results["baseline_writer"] = base
        print(f"baseline RecordingWriter in process: {base['msg_per_s']:.0f} msg/s, {base['mb_per_s']:.1f} MB/s")
        rates: list[float | None] = [float(r) for r in args.rates.split(",") if r.strip()]
        if args.max:
            rates.append(None)
        results["logger"] = []
        policies = [p.strip() for p in args.policies.split(",") if p.strip()]
        print(
            "| policy | target msg/s | published msg/s | logger msg/s (median) | MB/s | lost | gaps |"
            " latency p50/p99 ms |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for policy in policies:
            for r in rates:
                runs = [bench_logger_rate(r, args.seconds, tmp, policy) for _ in range(args.repeat)]
                runs.sort(key=lambda x: x["logger_msg_per_s"])
                med = runs[len(runs) // 2]
                results["logger"].append({"policy": policy, "target": r, "runs": runs})
                lost = max(x["lost"] for x in runs)
                gaps = max(x["gap_events"] for x in runs)
                order = all(x["in_order"] for x in runs)
                print(
                    f"| {policy} | {'max' if r is None else f'{r:.0f}'} | {med['publish_msg_per_s']:.0f} | "
                    f"{med['logger_msg_per_s']:.0f} | {med['logger_mb_per_s']:.2f} | {lost} (worst of {len(runs)}) | "
                    f"{gaps} | {med['latency_ms_p50']:.2f} / {med['latency_ms_p99']:.2f} |"
                    + ("" if order else " OUT OF ORDER"),
                    flush=True,
                )
        bed = bench_bytes_per_bed_hour(args.bed_seconds, tmp)
        results["bed_hour"] = bed
        print(f"one bed at 80 Hz for {args.bed_seconds:g} s, scaled to an hour, each encoding in the same run:")
        _print_bed_hour(bed)
        cost = bench_recompute_cost(args.recompute_seconds, tmp)
        results["recompute_cost"] = cost
        print(
            f"reading a recompute file: {cost['messages']} estimate messages of {args.recompute_seconds:g} s recomputed"
            f" in {cost['wall_s']:.1f} s ({cost['cpu_s']:.1f} s CPU): {cost['wall_s_per_bed_hour']:.0f} s"
            f" ({cost['cpu_s_per_bed_hour']:.0f} s CPU) per bed-hour, model version {cost['model_version']}"
        )
        real = bench_real_estimates(Path(cost["raw_file"]), Path(cost["estimates_file"]), args.recompute_seconds, tmp)
        results["real_estimates"] = real
        print(
            "the real estimates of that patient, MB per bed-hour (0.5 s chunks of one bed): "
            + ", ".join(f"{k} {v:.1f}" for k, v in real.items())
        )
    print(f"load average at the end {os.getloadavg()[0]:.2f} (other processes on the machine disturb timing)")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
