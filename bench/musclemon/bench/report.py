"""``musclemon bench report``: time and size of ``musclemon report`` (and ``musclemon progress``) by session size.

Recordings of ``beds × seconds`` of the simulated ward are made by the estimator's own round path in a
process of its own (``python -m musclemon.estimator.simulated_session``: the default plan, each bed 13 s
further into it, as the demo's beds), then ``musclemon report`` runs on each as a user runs it, a fresh
process per run (interpreter start and imports included): a warm-up, then ``--runs`` timed runs. Reported
per size: the median wall time and the process's CPU time (user + system, from ``wait4``), the page's
size, and the ratio to the smallest size's time (the scaling). ``--recording FILE`` adds a recording made
elsewhere (e.g. the real 5-minute demo's). Each size is recorded under each of ``--policies`` (the
logger's recording policy, docs/adr/0091-recording-policy.md: ``recompute``, the default, leaves the
estimates out and the report recomputes them), timed side by side. The minimum (issue 20): a 5-minute 3-bed
session in under 5 s and under 2 MB, growing linearly, under the default policy.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from musclemon._version import __version__
from musclemon.argtypes import positive_int
from musclemon.bench.machine import cpu_model

DEFAULT_SIZES = ((3, 300.0), (3, 600.0), (6, 300.0), (3, 1200.0))
"""(beds, seconds) of the recordings timed by default."""


def make_recording(path: Path, beds: int, seconds: float, policy: str = "full") -> None:
    cmd = [sys.executable, "-m", "musclemon.estimator.simulated_session"]
    cmd += ["--beds", str(beds), "--seconds", f"{seconds:g}", "--out", str(path), "--record-estimates", policy]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    if done.returncode != 0:
        raise SystemExit(f"bench report: making the recording failed: {done.stderr[-2000:]}")


def run_report(recording: Path, out: Path) -> tuple[float, float]:
    """(wall s, CPU s) of one ``musclemon report`` process."""
    cmd = [sys.executable, "-m", "musclemon.clinic.report", str(recording), "--out", str(out)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode() if proc.stderr else ""
    if proc.returncode != 0:
        raise SystemExit(f"bench report: musclemon report failed ({proc.returncode}): {err[-2000:]}")
    return wall, usage.ru_utime + usage.ru_stime


def measure(recording: Path, runs: int, work: Path) -> dict[str, float]:
    out = work / (recording.stem + ".html")
    run_report(recording, out)  # warm-up: the page cache, compiled bytecode
    walls, cpus = [], []
    for _ in range(runs):
        w, c = run_report(recording, out)
        walls.append(w)
        cpus.append(c)
    return {
        "wall_s": statistics.median(walls),
        "cpu_s": statistics.median(cpus),
        "html_mb": out.stat().st_size / 1e6,
        "mcap_mb": recording.stat().st_size / 1e6,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="musclemon bench report", description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=positive_int, default=3, help="timed runs per size after a warm-up (default 3)")
    p.add_argument(
        "--size",
        action="append",
        default=None,
        metavar="BEDSxSECONDS",
        help="a recording size such as 3x300 (repeatable; default 3x300, 3x600, 6x300, 3x1200)",
    )
    p.add_argument("--recording", action="append", default=[], type=Path, help="also time this recording")
    p.add_argument(
        "--policies",
        default="full,recompute",
        help="recording policies of the simulated recordings, timed side by side (default full,recompute)",
    )
    args = p.parse_args(argv)
    policies = [x for x in args.policies.split(",") if x]
    if not policies or set(policies) - {"full", "recompute"}:
        p.error(f"--policies {args.policies!r}: choose among full, recompute")
    sizes: list[tuple[int, float]] = []
    for s in args.size or [f"{b}x{t:g}" for b, t in DEFAULT_SIZES]:
        try:
            b, t = s.lower().split("x")
            sizes.append((int(b), float(t)))
        except ValueError:
            p.error(f"--size {s!r}: expected BEDSxSECONDS such as 3x300")
    for r in args.recording:
        if not r.is_file():
            p.error(f"--recording {r}: no such file")
    print(
        f"musclemon {__version__}, python {platform.python_version()}, {cpu_model()}, {os.cpu_count()} CPUs, "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    sizes_text = " ".join(f"--size {b}x{t:g}" for b, t in sizes)
    print(f"command: musclemon bench report --runs {args.runs} {sizes_text} --policies {','.join(policies)}")
    print("| recording | MCAP (MB) | report wall (s, median) | report CPU (s, median) | HTML (MB) | CPU ÷ first |")
    print("|---|---|---|---|---|---|")
    base = None
    with tempfile.TemporaryDirectory() as d:
        work = Path(d)
        todo = [
            (f"{b} beds × {t / 60:g} min (simulated), {pol}", (b, t, pol), None) for b, t in sizes for pol in policies
        ]
        todo += [(f"{r.name}", None, r) for r in args.recording]
        for label, size, rec in todo:
            if rec is None:
                assert size is not None
                rec = work / f"sim_{size[0]}x{size[1]:g}_{size[2]}.mcap"
                make_recording(rec, *size)
            m = measure(rec, args.runs, work)
            base = base or m["cpu_s"]
            print(
                f"| {label} | {m['mcap_mb']:.1f} | {m['wall_s']:.2f} | {m['cpu_s']:.2f} | {m['html_mb']:.2f} | "
                f"{m['cpu_s'] / base:.2f} |",
                flush=True,
            )
    print(f"load average at the end {os.getloadavg()[0]:.2f} (the machine is shared: wall times vary with it)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
