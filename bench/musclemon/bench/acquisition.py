"""``musclemon bench acquisition``: serial parser throughput and serial-to-bus latency.

1. Parser: lines/s of :class:`musclemon.serial_protocol.LineParser` on one core, fed 4 KiB chunks
   (what one serial read returns under load) and one line per call (a lightly loaded 80 Hz link),
   against a straightforward baseline parser (decode, split, int, CRC per line) in the same run.
2. Latency: a virtual Arduino on a real pty at 1 kHz, ``musclemon acquisition`` as a subprocess, and
   a subscriber on a real zenoh session; each sample's latency is the time from the write of its line
   to the pty until its batch arrives on the bus (both clocks are this process's monotonic clock).
   Run once with one sample per batch (the pipeline itself) and once with the service's defaults
   (10 samples or 100 ms per batch, so a sample also waits for its batch to fill), and once with a
   bare reader that only puts the sequence numbers (the floor: pty, scheduling and zenoh).

``--write`` replaces the Acquisition section of docs/benchmarks.md with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from binascii import crc_hqx
from pathlib import Path

import numpy as np

from musclemon import serial_protocol as sp
from musclemon.bench.machine import cpu_model
from musclemon.data import default_setup_path

SECTION = "## Acquisition (`musclemon bench acquisition`)"


class _BaselineParser:
    """A plain per-line parser (what one writes first), fed the same chunks, with the same output."""

    def __init__(self) -> None:
        self.tail = b""
        self.samples = 0

    def feed(self, data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lines = (self.tail + data).split(b"\n")
        self.tail = lines.pop()
        seq, t, cnt = [], [], []
        for raw in lines:
            try:
                text = raw.decode("ascii").rstrip("\r")
                body, crc = text.rsplit("*", 1)
                if crc_hqx(body.encode(), 0) != int(crc, 16):
                    continue
                kind, s, t_us, counts = body.split(",")
                if kind != "S":
                    continue
                seq.append(int(s))
                t.append(int(t_us))
                cnt.append(int(counts))
            except ValueError:
                continue
        self.samples += len(seq)
        return np.array(seq, dtype=np.int64), np.array(t, dtype=np.int64), np.array(cnt, dtype=np.int64)


def _stream(n: int) -> bytes:
    k = np.arange(n)
    rng = np.random.default_rng(0)
    return sp.format_samples(k, 12500 * k, 83000 + rng.integers(0, 30000, n))


def bench_parser(n_lines: int, repeats: int) -> dict:
    data = _stream(n_lines)
    chunk = 4096
    chunks = [data[i : i + chunk] for i in range(0, len(data), chunk)]
    lines = data.splitlines(keepends=True)
    out: dict = {"lines": n_lines, "repeats": repeats}

    def run_chunks() -> tuple[float, list[int]]:
        p = sp.LineParser()
        per = []
        t0 = time.perf_counter_ns()
        for c in chunks:
            a = time.perf_counter_ns()
            p.feed(c)
            per.append(time.perf_counter_ns() - a)
        dt = time.perf_counter_ns() - t0
        assert p.counters.samples == n_lines
        return n_lines / (dt / 1e9), per

    def run_lines() -> float:
        p = sp.LineParser()
        m = min(len(lines), 50_000)
        t0 = time.perf_counter_ns()
        for line in lines[:m]:
            p.feed(line)
        return m / ((time.perf_counter_ns() - t0) / 1e9)

    def run_baseline() -> float:
        p = _BaselineParser()
        t0 = time.perf_counter_ns()
        for c in chunks:
            p.feed(c)
        dt = time.perf_counter_ns() - t0
        assert p.samples == n_lines
        return n_lines / (dt / 1e9)

    run_chunks(), run_lines(), run_baseline()  # warm-up
    rates, per_chunk, line_rates, base = [], [], [], []
    for _ in range(repeats):
        r, per = run_chunks()
        rates.append(r)
        per_chunk.extend(per)
        line_rates.append(run_lines())
        base.append(run_baseline())
    lines_per_chunk = n_lines / len(chunks)
    out["chunk_lines_per_s_median"] = float(np.median(rates))
    out["chunk_lines_per_s_min"] = float(np.min(rates))
    out["chunk_us_p50"] = float(np.percentile(per_chunk, 50) / 1e3)
    out["chunk_us_p99"] = float(np.percentile(per_chunk, 99) / 1e3)
    out["lines_per_chunk"] = float(lines_per_chunk)
    out["line_by_line_per_s_median"] = float(np.median(line_rates))
    out["baseline_lines_per_s_median"] = float(np.median(base))
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


_ECHO_SCRIPT = r"""
import json, sys
import serial, zenoh
port, endpoint, key = sys.argv[1:4]
conf = zenoh.Config()
for k, v in (("mode", "peer"), ("connect/endpoints", [endpoint]), ("listen/endpoints", ["tcp/127.0.0.1:0"]),
             ("scouting/multicast/enabled", False)):
    conf.insert_json5(k, json.dumps(v))
ser = serial.Serial(port, 115200, timeout=0.01)
ser.write(b"C,START\n")
with zenoh.open(conf) as session:
    pub = session.declare_publisher(key)
    tail = b""
    while True:
        data = ser.read(max(1, ser.in_waiting))
        if not data:
            continue
        lines = (tail + data).split(b"\n")
        tail = lines.pop()
        seqs = [ln.split(b",")[1] for ln in lines if ln.startswith(b"S,")]
        if seqs:
            pub.put(b",".join(seqs))
"""
"""The floor: read the pty and put the sequence numbers, nothing else (no checks, no protobuf)."""


def bench_latency(
    rate_hz: float, seconds: float, batch_args: list[str], warmup_s: float = 1.0, *, baseline: bool = False
) -> dict:
    import zenoh

    from musclemon import keys
    from musclemon.bedsetup import load_setup
    from musclemon.messages import codec
    from musclemon.messages import musclemon_pb2 as pb
    from musclemon.simulate.arduino import VirtualArduino

    tmp = Path(tempfile.mkdtemp(prefix="mm-bench-acq-"))
    setup_path = tmp / "bed.toml"
    shutil.copyfile(default_setup_path(), setup_path)
    port = _free_port()
    conf = zenoh.Config()
    for k, v in (
        ("mode", "peer"),
        ("listen/endpoints", [f"tcp/127.0.0.1:{port}"]),
        ("connect/endpoints", []),
        ("scouting/multicast/enabled", False),
    ):
        conf.insert_json5(k, json.dumps(v))
    arrivals: list[tuple[int, list[int]]] = []
    proc = None
    # This process runs the device thread and the subscriber callback: let them hand over the GIL
    # within 0.5 ms instead of the default 5 ms, so the measurement does not add its own delay.
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    dev = VirtualArduino(
        load_setup(setup_path),
        rate_hz=rate_hz,
        time_scale=1.0,
        device_id="bench-1",
        link=tmp / "tty",
        autostart=False,
        record_write_times=True,
    )
    try:
        with zenoh.open(conf) as session:
            ready = threading.Event()

            def on_sample(s: zenoh.Sample) -> None:  # only records: no zenoh call, no blocking
                t = time.monotonic_ns()
                try:
                    if baseline:
                        seqs = [int(x) for x in s.payload.to_bytes().split(b",")]
                    else:
                        seqs = list(codec.decode(s.payload.to_bytes(), pb.RawBatch).seq)
                    arrivals.append((t, seqs))
                    ready.set()
                except Exception:
                    pass

            with session.declare_subscriber(keys.raw_key("bench", "1"), on_sample):
                dev.start()
                cmd = [
                    sys.executable,
                    "-m",
                    "musclemon.cli",
                    "acquisition",
                    "--ward",
                    "bench",
                    "--bed",
                    "1",
                    "--port",
                    str(tmp / "tty"),
                    "--setup",
                    str(setup_path),
                    "--connect",
                    f"tcp/127.0.0.1:{port}",
                    "--listen",
                    "tcp/127.0.0.1:0",
                    "--log-level",
                    "WARNING",
                    *batch_args,
                ]
                if baseline:
                    key = keys.raw_key("bench", "1")
                    cmd = [sys.executable, "-c", _ECHO_SCRIPT, str(tmp / "tty"), f"tcp/127.0.0.1:{port}", key]
                proc = subprocess.Popen(
                    cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
                )
                if not ready.wait(30):
                    raise RuntimeError("no samples from the acquisition within 30 s")
                time.sleep(warmup_s)
                arrivals.clear()
                t_start = time.monotonic_ns()
                time.sleep(seconds)
                got = list(arrivals)
    finally:
        sys.setswitchinterval(switch)
        if proc is not None:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(15)
        dev.close()
        shutil.rmtree(tmp, ignore_errors=True)
    lat = []
    with dev.lock:
        write_ns = dict(dev.write_ns)
    for t, seqs in got:
        for s in seqs:
            w = write_ns.get(s)
            if w is not None and w >= t_start:
                lat.append(t - w)
    a = np.array(lat, dtype=np.float64) / 1e6
    return {
        "rate_hz": rate_hz,
        "seconds": seconds,
        "batch_args": "baseline: read + put, no checks" if baseline else (" ".join(batch_args) or "(defaults)"),
        "samples": int(a.size),
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
    }


def _combine(reps: list[dict]) -> dict:
    """Median over runs of p50 and p99 (a single stall of the shared machine moves one run, not the figure)."""
    out = dict(reps[0])
    out["runs"] = len(reps)
    out["samples"] = int(sum(r["samples"] for r in reps))
    out["p50_ms"] = float(np.median([r["p50_ms"] for r in reps]))
    out["p99_ms"] = float(np.median([r["p99_ms"] for r in reps]))
    out["p99_runs_ms"] = [round(r["p99_ms"], 2) for r in reps]
    out["max_ms"] = float(max(r["max_ms"] for r in reps))
    return out


def _machine() -> str:
    import zenoh

    cpu = cpu_model()
    zv = getattr(zenoh, "__version__", None)
    if zv is None:
        from importlib.metadata import version

        zv = version("eclipse-zenoh")
    load = os.getloadavg()[0]
    return (
        f"{cpu}, {os.cpu_count()} cores (1-min load average {load:.1f} at the end of the run: other work shared"
        f" the machine); Python {platform.python_version()}, numpy {np.__version__}, eclipse-zenoh {zv}"
    )


def render(parser: dict, lat: list[dict], command: str) -> str:
    lines = [
        SECTION,
        "",
        "```",
        command,
        "```",
        "",
        f"Machine: {_machine()}.",
        "",
        f"Parser, one core, {parser['lines']} sample lines, {parser['repeats']} runs after a warm-up:",
        "",
        "| parser | lines/s (median) | note |",
        "|---|---|---|",
        f"| `LineParser.feed`, 4 KiB chunks ({parser['lines_per_chunk']:.0f} lines) |"
        f" {parser['chunk_lines_per_s_median']:,.0f} | slowest run {parser['chunk_lines_per_s_min']:,.0f};"
        f" per chunk p50 {parser['chunk_us_p50']:.0f} µs, p99 {parser['chunk_us_p99']:.0f} µs |",
        f"| `LineParser.feed`, one line per call | {parser['line_by_line_per_s_median']:,.0f} |"
        " an 80 Hz link delivers about one line per read |",
        f"| baseline (decode, split, int, CRC per line) | {parser['baseline_lines_per_s_median']:,.0f} |"
        " same run, same 4 KiB chunks, same arrays out |",
        "",
        "Serial-to-bus latency (line written to the pty → batch received by a zenoh subscriber in another"
        " process; virtual Arduino in real time, `musclemon acquisition` as a subprocess; each configuration"
        " run several times, median of the runs' percentiles):",
        "",
        "| rate | batching | samples | p50 | p99 (median of runs) | p99 of each run | max |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in lat:
        lines.append(
            f"| {r['rate_hz']:g} Hz | `{r['batch_args']}` | {r['samples']} | {r['p50_ms']:.2f} ms |"
            f" {r['p99_ms']:.2f} ms | {', '.join(f'{x:.2f}' for x in r.get('p99_runs_ms', [r['p99_ms']]))} ms |"
            f" {r['max_ms']:.2f} ms |"
        )
    lines += [
        "",
        "The baseline parser is as fast as `LineParser` on clean data; `LineParser` also classifies and counts"
        " every dropped byte, places hello/ack/error frames between samples, checks field ranges, and survives"
        " any input (fuzzed in tests/shared/messages/test_serial_protocol.py).",
        "",
        "Targets: parser ≥ 200,000 lines/s; p99 < 5 ms at 1 kHz. With the default batching a sample also"
        " waits for its batch (up to 10 samples = 9 ms at 1 kHz), which the second row shows; the first row"
        " is the pipeline itself (`--batch-max-samples 1`). The last row is the floor of this machine in the same"
        " run: a bare process that reads the pty and puts the sequence numbers (no parsing checks, no clock"
        " mapping, no protobuf), through the same pty, zenoh and subscriber.",
        "",
    ]
    return "\n".join(lines)


def write_section(path: Path, text: str) -> None:
    """Replace only the Acquisition section of docs/benchmarks.md (re-read right before writing)."""
    doc = path.read_text(encoding="utf-8")
    start = doc.index(SECTION)
    nxt = doc.find("\n## ", start + len(SECTION))
    end = len(doc) if nxt < 0 else nxt + 1
    path.write_text(doc[:start] + text + ("\n" if nxt >= 0 else "") + doc[end:], encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="musclemon bench acquisition", description=__doc__.splitlines()[0])
    p.add_argument("--lines", type=int, default=200_000, help="sample lines for the parser benchmark")
    p.add_argument("--repeats", type=int, default=7, help="parser runs after the warm-up")
    p.add_argument("--rate-hz", type=float, default=1000.0, help="sample rate of the latency benchmark, Hz")
    p.add_argument("--latency-s", type=float, default=10.0, help="measured seconds per latency run")
    p.add_argument("--latency-runs", type=int, default=3, help="latency runs per configuration (median reported)")
    p.add_argument("--skip-latency", action="store_true", help="parser only")
    p.add_argument("--write", action="store_true", help="write the figures into docs/benchmarks.md")
    args = p.parse_args(argv)
    command = "musclemon bench acquisition " + " ".join(argv if argv is not None else sys.argv[2:])
    parser = bench_parser(args.lines, args.repeats)
    print(json.dumps({"parser": parser}, indent=2))
    lat: list[dict] = []
    if not args.skip_latency:
        runs = [(["--batch-max-samples", "1"], False), ([], False), ([], True)]
        for batch, base in runs:
            reps = []
            for _ in range(args.latency_runs):
                r = bench_latency(args.rate_hz, args.latency_s, batch, baseline=base)
                print(json.dumps({"latency": r}, indent=2))
                reps.append(r)
            lat.append(_combine(reps))
    text = render(parser, lat, command.strip())
    print(text)
    if args.write:
        write_section(Path(__file__).resolve().parents[3] / "docs" / "benchmarks.md", text)
    return 0
