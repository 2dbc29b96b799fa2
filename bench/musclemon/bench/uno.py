"""``musclemon bench uno``: the real firmware on an emulated Uno, through ``musclemon acquisition``,
for a long time: is every sample published once, in sequence, with the HX711's very counts?

    musclemon bench uno --duration-s 600            # the soak of docs/reliability.md
    musclemon bench uno --duration-s 20 --rate-hz 303 --hx711-rate-hz 303   # the line's limit

The emulated Uno (:class:`musclemon.simulate.uno.EmulatedUno`, real time) streams to the
acquisition (a subprocess through the console script) and an in-process zenoh subscriber takes
every ``RawBatch`` it publishes. Once the acquisition is streaming, the Uno is reset (as a real one
resets when its port is opened), so the device session that follows starts at sequence 0 and every
one of its samples must reach the bus. At the end the HX711 stops converting (DOUT stays high), the
last batches drain, and the published samples of that session are compared with the conversions
the modelled HX711 handed to the firmware: same number, same order, same counts. The emulator's
cycle counts over the same window give the loop's worst case and the serial line's occupancy.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from musclemon.argtypes import positive_float
from musclemon.data import default_setup_path

WARD = "soak"
BED = "1"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run_soak(
    duration_s: float,
    *,
    rate_hz: float | None = None,
    hx711_rate_hz: float = 80.0,
    seed: int = 0,
    setup_path: Path | None = None,
    progress: bool = False,
) -> dict:
    """Stream for ``duration_s`` of emulated time (the wall time it took is reported) and compare.

    ``rate_hz`` is sent to the firmware with the acquisition's ``--rate-hz`` (default: keep 80 Hz).
    """
    import zenoh

    from musclemon import keys
    from musclemon.bedsetup import load_setup
    from musclemon.messages import codec
    from musclemon.messages import musclemon_pb2 as pb
    from musclemon.simulate.uno import F_CPU_HZ, EmulatedUno, timing_figures

    tmp = Path(tempfile.mkdtemp(prefix="mm-soak-uno-"))
    setup = tmp / "bed.toml"
    shutil.copyfile(setup_path or default_setup_path(), setup)
    port = _free_port()
    conf = zenoh.Config()
    for k, v in (
        ("mode", "peer"),
        ("listen/endpoints", [f"tcp/127.0.0.1:{port}"]),
        ("connect/endpoints", []),
        ("scouting/multicast/enabled", False),
    ):
        conf.insert_json5(k, json.dumps(v))
    payloads: list[bytes] = []
    callback_errors = [0]

    def on_sample(s: zenoh.Sample) -> None:  # only records: no zenoh call, no blocking
        try:
            payloads.append(s.payload.to_bytes())
        except Exception:
            callback_errors[0] += 1

    uno = EmulatedUno(load_setup(setup), link=tmp / "tty", seed=seed, hx711_rate_hz=hx711_rate_hz)
    proc = None
    result: dict = {}
    try:
        with zenoh.open(conf) as session, session.declare_subscriber(keys.raw_key(WARD, BED), on_sample):
            uno.start()
            cmd = [
                sys.executable,
                "-m",
                "musclemon.cli",
                "acquisition",
                "--ward",
                WARD,
                "--bed",
                BED,
                "--port",
                str(uno.port),
                "--setup",
                str(setup),
                "--data-mode",
                "test",
                "--connect",
                f"tcp/127.0.0.1:{port}",
                "--listen",
                "tcp/127.0.0.1:0",
                "--log-level",
                "WARNING",
            ]
            if rate_hz is not None:
                cmd += ["--rate-hz", f"{rate_hz:g}"]
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
            _wait(lambda: payloads, 60, "the acquisition's first batch")
            uno.reset()  # the session under test starts here, at seq 0
            _wait(lambda: len(uno.boot_reads) > 1, 10, "the reset")
            boot = len(uno.boot_reads) - 1
            c0 = uno.request_stats()["cycles"]  # the timing window starts now
            t0 = time.monotonic()
            # Emulated time decides: on a loaded machine the chip may run slower than the wall clock.
            while (left := duration_s - (uno.request_stats(new_window=False)["cycles"] - c0) / F_CPU_HZ) > 0:
                time.sleep(min(left, 10.0))
                if progress:
                    print(
                        f"soak: {time.monotonic() - t0:.0f} s wall, {duration_s - left:.0f} s emulated,"
                        f" {uno.reads} conversions read",
                        file=sys.stderr,
                    )
                if uno.returncode is not None or proc.poll() is not None:
                    raise RuntimeError(f"a process ended early: emulator {uno.returncode}, acquisition {proc.poll()}")
            stats = uno.request_stats()
            wall_s = time.monotonic() - t0
            uno.stuck(3600.0)  # no more conversions: the stream ends here
            time.sleep(1.0)  # the acquisition publishes what it holds (batch latency 100 ms)
            with uno._lock:
                modelled = uno.read_counts[uno.boot_reads[boot] :]
            os.killpg(proc.pid, signal.SIGTERM)
            rc = proc.wait(30)
            time.sleep(0.2)
        msgs = [codec.decode(p, pb.RawBatch) for p in payloads]
        last = max(m.device_session for m in msgs)
        seq = [s for m in msgs if m.device_session == last for s in m.seq]
        counts = [c for m in msgs if m.device_session == last for c in m.adc_counts]
        dup = len(seq) - len(set(seq))
        mismatch = next((i for i, (a, b) in enumerate(zip(counts, modelled, strict=False)) if a != b), None)
        in_order = seq == list(range(len(seq)))
        result = {
            "emulated_s": round(stats["window_cycles"] / F_CPU_HZ, 3),
            "wall_s": round(wall_s, 3),
            "rate_hz": rate_hz or 80.0,
            "hx711_rate_hz": hx711_rate_hz,
            "conversions_read": len(modelled),
            "published": len(seq),
            "duplicates": dup,
            "in_sequence_from_0": in_order,
            "lost": len(modelled) - len(set(seq)),
            "counts_identical": counts == modelled,
            "first_mismatch": None
            if mismatch is None
            else {
                "index": mismatch,
                "published": counts[mismatch : mismatch + 3],
                "modelled": modelled[mismatch : mismatch + 3],
            },
            "acquisition_exit": rc,
            "callback_errors": callback_errors[0],
            "emulator": {k: stats[k] for k in ("conversions", "reads", "overwritten", "collisions", "uart_tx_dropped")},
            **{k: round(v, 4) for k, v in timing_figures(stats).items()},
        }
    finally:
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
        uno.close()
        shutil.rmtree(tmp, ignore_errors=True)
    return result


def _wait(cond, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.02)


def soak_ok(r: dict) -> bool:
    """Every conversion read after the reset published once, in order, with its counts."""
    return (
        r["published"] == r["conversions_read"] > 0
        and r["duplicates"] == 0
        and r["in_sequence_from_0"]
        and r["lost"] == 0
        and r["counts_identical"]
        and r["acquisition_exit"] == 0
    )


def main(argv: list[str] | None = None) -> int:
    from musclemon.simulate.uno import missing_toolchain

    p = argparse.ArgumentParser(prog="musclemon bench uno", description=__doc__.splitlines()[0])
    p.add_argument(
        "--duration-s", type=positive_float, default=600.0, help="streamed seconds of chip time (default 600)"
    )
    p.add_argument("--rate-hz", type=float, default=None, help="ask the firmware for this rate, Hz (default 80)")
    p.add_argument("--hx711-rate-hz", type=float, default=80.0, help="the modelled ADC's conversion rate, Hz")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated patient (default 0)")
    p.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    args = p.parse_args(argv)
    missing = missing_toolchain()
    if missing:
        print(f"musclemon bench uno: missing Debian packages {' '.join(missing)}", file=sys.stderr)
        return 2

    def _interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt  # SIGTERM too: the finally blocks stop the emulator and the acquisition

    signal.signal(signal.SIGTERM, _interrupt)
    r = run_soak(args.duration_s, rate_hz=args.rate_hz, hx711_rate_hz=args.hx711_rate_hz, seed=args.seed, progress=True)
    r["command"] = "musclemon bench uno " + " ".join(argv if argv is not None else sys.argv[2:])
    text = json.dumps(r, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n", encoding="utf-8")
    return 0 if soak_ok(r) else 1


if __name__ == "__main__":
    raise SystemExit(main())

__all__ = ["main", "run_soak", "soak_ok"]
