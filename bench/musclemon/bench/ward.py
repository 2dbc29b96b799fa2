"""``musclemon bench ward``: many simulated beds through the ward's secured router; is anything lost?

The run (defaults: 100 beds at 100 Hz for 600 s, the load of docs/reliability.md):

1. ``musclemon pki ward`` makes the ward's CA, one identity per bed and the router's configuration
   (TLS only, mutual TLS, passwords, access control with one rule per bed), in a temporary folder.
2. ``musclemon router`` and ``musclemon logger`` run as subprocesses with those configurations.
3. ``--workers`` subprocesses each open one client session per bed *with that bed's own identity*
   and publish its raw stream as the acquisition does (``zenoh.ext`` AdvancedPublisher with a cache,
   heartbeat miss detection, reliable, blocking; batches of ``--batch`` samples at ``--rate-hz``).
4. This process subscribes to every bed's raw key as the viewer identity and measures the
   bus latency (receive time − publish time, one host clock).
5. After ``--seconds`` the workers stop and report what they published; the logger is stopped with
   SIGTERM and its MCAP files are read back: *nothing lost* means every bed's sequence numbers are
   contiguous and as many as published. CPU and RSS of the router and the logger are sampled every
   5 s (psutil).

Results are printed as JSON (docs/reliability.md quotes them); the exit code is 0 only when nothing was lost.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from musclemon import keys
from musclemon._version import __version__
from musclemon.bench.batching import add_batch_argument, resolve_batch
from musclemon.ids import parse_bed_selection

WARD = "bench"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _cmd(*args: str) -> list[str]:
    exe = Path(sys.executable).with_name("musclemon")
    return [str(exe), *args] if exe.exists() else [sys.executable, "-m", "musclemon.cli", *args]


def _client_conf(pki_dir: Path, name: str):
    import zenoh

    return zenoh.Config.from_file(str(pki_dir / f"{name}.json5"))


# ---- worker: the beds --------------------------------------------------------------------------


def _worker(args: argparse.Namespace) -> int:
    """Publish the raw streams of ``args.beds``, one session per bed; print a JSON report."""
    import zenoh
    import zenoh.ext as zext

    from musclemon.contract import topic_for_key
    from musclemon.messages import codec
    from musclemon.messages import musclemon_pb2 as pb
    from musclemon.operations import pki

    beds = parse_bed_selection(args.worker_beds)
    pki_dir = Path(args.pki)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    period_s = args.batch / args.rate_hz
    sessions, pubs = [], []
    try:
        for b in beds:
            s = zenoh.open(_client_conf(pki_dir, pki.bed_name(WARD, b)))
            sessions.append(s)
            key = keys.raw_key(WARD, b)
            pubs.append(
                zext.declare_advanced_publisher(
                    s,
                    key,
                    encoding=zenoh.Encoding(topic_for_key(key).encoding),
                    cache=zext.CacheConfig(max_samples=int(60 / period_s)),
                    sample_miss_detection=zext.MissDetectionConfig(heartbeat=0.5),
                    publisher_detection=True,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE,
                )
            )
        print("worker ready", flush=True)
        rng = np.random.default_rng(int(beds[0]) if beds[0].isdigit() else 0)
        n = args.batch
        sent = dict.fromkeys(beds, 0)
        late_s: list[float] = []
        start = time.monotonic() + 0.5
        deadline = start + args.seconds
        k = 0
        while not stop.is_set():
            due = start + k * period_s
            if due >= deadline:
                break
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            late_s.append(max(0.0, time.monotonic() - due))
            now_ns = time.time_ns()
            force = (20 + 5 * rng.standard_normal(n)).tolist()
            for b, pub in zip(beds, pubs, strict=True):
                seq = list(range(k * n, k * n + n))
                msg = pb.RawBatch(
                    header=codec.make_header(pb.RawBatch, ward=WARD, bed=b, source="acquisition/bench", batch_seq=k),
                    device_id=f"bench-{b}",
                    nominal_rate_hz=args.rate_hz,
                    device_session=1,
                    seq=seq,
                    t_device_ns=[int(s * 1e9 / args.rate_hz) for s in seq],
                    t_host_ns=[now_ns - int((n - 1 - i) * 1e9 / args.rate_hz) for i in range(n)],
                    adc_counts=[83000 + int(2280 * f) for f in force],
                    force_n=force,
                    flags=[0] * n,
                )
                pub.put(codec.encode(msg))
                sent[b] += n
            k += 1
        lat = np.asarray(late_s) if late_s else np.zeros(1)
        print(
            "worker report "
            + json.dumps(
                {"sent": sent, "late_median_s": float(np.median(lat)), "late_p99_s": float(np.percentile(lat, 99))}
            ),
            flush=True,
        )
        time.sleep(args.linger_s)  # keep the caches up while the logger catches up
    finally:
        for p in pubs:
            p.undeclare()
        for s in sessions:
            s.close()
    return 0


# ---- the run -----------------------------------------------------------------------------------


class _Proc:
    def __init__(self, name: str, argv: list[str]) -> None:
        self.name = name
        self.lines: list[str] = []
        self.p = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line.rstrip("\n"))
            del self.lines[:-500]

    def wait_line(self, needle: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in self.lines:
                if needle in line:
                    return line
            if self.p.poll() is not None:
                break
            time.sleep(0.05)
        raise RuntimeError(f"{self.name}: no {needle!r}:\n" + "\n".join(self.lines[-30:]))

    def stop(self, timeout_s: float = 60.0) -> int | None:
        if self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGTERM)
        try:
            return self.p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(self.p.pid, signal.SIGKILL)
            return None


def _sample_resources(procs: dict[str, _Proc], stop: threading.Event, out: dict[str, list]) -> None:
    import psutil

    ps = {n: psutil.Process(p.p.pid) for n, p in procs.items()}
    for p in ps.values():
        p.cpu_percent(None)
    while not stop.wait(5.0):
        for n, p in ps.items():
            try:
                out.setdefault(n, []).append((p.cpu_percent(None), p.memory_info().rss / 2**20))
            except psutil.Error:
                pass


def run(args: argparse.Namespace) -> dict:
    import zenoh

    from musclemon.messages import codec
    from musclemon.messages import musclemon_pb2 as pb
    from musclemon.operations import pki
    from musclemon.recording.reader import read_messages

    beds = [str(b) for b in range(1, args.beds + 1)]
    tmp = Path(tempfile.mkdtemp(prefix="musclemon-bench-ward-"))
    port = _free_port()
    pki_dir = tmp / "pki"
    pki.make_ward(
        pki_dir,
        WARD,
        beds,
        router_endpoints=[f"tls/localhost:{port}"],
        listen=[f"tls/127.0.0.1:{port}"],
    )
    mcap_dir = tmp / "mcap"
    procs: dict[str, _Proc] = {}
    workers: list[_Proc] = []
    resources: dict[str, list] = {}
    res_stop = threading.Event()
    got: queue.SimpleQueue = queue.SimpleQueue()
    try:
        procs["router"] = _Proc("router", _cmd("router", "--ward", WARD, "--config", str(pki_dir / "router.json5")))
        procs["router"].wait_line("router ready", 30)
        procs["logger"] = _Proc(
            "logger",
            _cmd(
                "logger",
                "--ward",
                WARD,
                "--out",
                str(mcap_dir),
                "--no-resume",
                "--config",
                str(pki_dir / f"{pki.service_name(WARD, 'logger')}.json5"),
            ),
        )
        procs["logger"].wait_line("logger ready", 60)
        threading.Thread(target=_sample_resources, args=(dict(procs), res_stop, resources), daemon=True).start()
        with zenoh.open(_client_conf(pki_dir, pki.service_name(WARD, "viewer"))) as session:
            session.declare_subscriber(
                keys.stream_expr(WARD, keys.Stream.RAW), lambda s: got.put((time.time_ns(), s.payload.to_bytes()))
            )
            chunks = np.array_split(np.asarray(beds), args.workers)
            for i, chunk in enumerate(chunks):
                sel = ",".join(chunk.tolist())
                argv = [
                    sys.executable,
                    "-m",
                    "musclemon.bench.ward",
                    "--worker",
                    "--worker-beds",
                    sel,
                    "--pki",
                    str(pki_dir),
                    "--rate-hz",
                    str(args.rate_hz),
                    "--batch",
                    str(args.batch),
                    "--seconds",
                    str(args.seconds),
                    "--linger-s",
                    str(args.linger_s),
                ]
                workers.append(_Proc(f"worker-{i}", argv))
            for w in workers:
                w.wait_line("worker ready", 120)
            t_start = time.time()
            latencies: list[float] = []
            received = 0
            while any(w.p.poll() is None and not any("worker report" in x for x in w.lines) for w in workers):
                try:
                    t_ns, data = got.get(timeout=0.5)
                except queue.Empty:
                    continue
                msg = codec.decode(data, pb.RawBatch)
                latencies.append((t_ns - msg.header.publish_time_ns) / 1e9)
                received += len(msg.seq)
            elapsed = time.time() - t_start
            while True:
                try:
                    t_ns, data = got.get_nowait()
                except queue.Empty:
                    break
                received += len(codec.decode(data, pb.RawBatch).seq)
        sent: dict[str, int] = {}
        late = []
        for w in workers:
            line = w.wait_line("worker report", args.linger_s + 60)
            rep = json.loads(line.split("worker report ", 1)[1])
            sent |= rep["sent"]
            late.append(rep["late_p99_s"])
        for w in workers:
            w.p.wait(args.linger_s + 60)
        res_stop.set()
        codes = {n: p.stop() for n, p in (("logger", procs["logger"]), ("router", procs["router"]))}
        seqs: dict[str, set[int]] = {b: set() for b in beds}
        for m in read_messages(sorted(mcap_dir.glob("*.mcap"))):
            if m.topic.endswith("/raw"):
                msg = codec.decode(m.data, pb.RawBatch)
                seqs[msg.header.bed].update(int(s) for s in msg.seq)
        lost = {b: sent[b] - len(seqs[b]) for b in beds if sent[b] != len(seqs[b])}
        gaps = {b: (max(s) + 1 - len(s)) for b, s in seqs.items() if s and min(s) == 0 and max(s) + 1 != len(s)}
        lat = np.asarray(latencies) if latencies else np.zeros(1)

        def summary(name: str) -> dict:
            rows = np.asarray(resources.get(name) or [(0.0, 0.0)])
            return {
                "cpu_pct_mean": float(rows[:, 0].mean()),
                "cpu_pct_max": float(rows[:, 0].max()),
                "rss_mib_max": float(rows[:, 1].max()),
            }

        return {
            "beds": args.beds,
            "rate_hz": args.rate_hz,
            "batch": args.batch,
            "seconds": args.seconds,
            "elapsed_s": elapsed,
            "samples_sent": int(sum(sent.values())),
            "samples_in_mcap": int(sum(len(s) for s in seqs.values())),
            "beds_with_loss": lost,
            "beds_with_gaps": gaps,
            "samples_seen_live": received,
            "live_latency_median_ms": float(np.median(lat) * 1e3),
            "live_latency_p99_ms": float(np.percentile(lat, 99) * 1e3),
            "publisher_lateness_p99_ms": float(max(late) * 1e3),
            "router": summary("router"),
            "logger": summary("logger"),
            "mcap_bytes": int(sum(p.stat().st_size for p in mcap_dir.glob("*.mcap"))),
            "exit_codes": codes,
            "machine": f"{platform.machine()} {os.cpu_count()} cpu, {platform.platform()}",
            "versions": _versions(),
            "command": "musclemon bench ward " + " ".join(args.argv),
        }
    finally:
        res_stop.set()
        for w in workers:
            w.stop(10)
        for p in procs.values():
            p.stop(10)


def _versions() -> str:
    from importlib.metadata import version

    return f"musclemon {__version__}, eclipse-zenoh {version('eclipse-zenoh')}, Python {platform.python_version()}"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="musclemon bench ward", description=__doc__.split("\n\n")[0])
    p.add_argument("--beds", type=int, default=100, help="simulated beds (default 100)")
    p.add_argument("--rate-hz", type=float, default=100.0, help="samples per second per bed (default 100)")
    add_batch_argument(p, "--batch")
    p.add_argument("--seconds", type=float, default=600.0, help="publishing time, s (default 600)")
    p.add_argument("--workers", type=int, default=4, help="publisher processes (default 4)")
    p.add_argument("--linger-s", type=float, default=10.0, help="publishers stay up this long after, s")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--pki", default=None, help=argparse.SUPPRESS)
    p.add_argument("--worker-beds", default=None, help=argparse.SUPPRESS)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    raw_argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(raw_argv)
    if args.rate_hz > 0:
        args.batch = resolve_batch(args.batch, args.rate_hz)
    if args.worker:
        return _worker(args)
    if args.beds < 1 or args.rate_hz <= 0 or args.batch < 1 or args.seconds <= 0 or args.workers < 1:
        parser.error("--beds, --rate-hz, --batch, --seconds and --workers must be positive")
    args.argv = raw_argv
    result = run(args)
    print(json.dumps(result, indent=2))
    ok = not result["beds_with_loss"] and not result["beds_with_gaps"]
    print("nothing lost" if ok else "LOSS", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
