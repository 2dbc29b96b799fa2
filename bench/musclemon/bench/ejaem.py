"""``musclemon bench ejaem``: cost of one EjaemStream batch (the estimator runs 100+ beds at 100 Hz).

Cases, each a fresh warmed-up stream fed consecutive 10-sample batches of the simulated patient:

- ``uniform``: device times on the nominal grid (the Savitzky-Golay weights);
- ``jittered``: ±1 ms timing jitter (the least squares on the actual timestamps);
- ``slack-edge``: every batch crosses slack ↔ taut (a restart and a warm-up in every batch);
- ``ward``: ``--beds`` beds (default 100) of the simulated ward (``simulated_forces``: exercise, rests,
  slack ↔ taut) in one round of :func:`musclemon.ejaem.stacked.process_many`, the estimator's call;
  reported per round and per bed. All cases run the one kernel, :func:`musclemon.ejaem.kernel.step`.

Baseline in the same run: a per-sample Python loop (polynomial, acos, a 21-point endpoint fit with
``numpy.polyfit``), the obvious scalar implementation. Reports median and p99 per batch from
``perf_counter_ns`` after a warm-up.
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

from musclemon.argtypes import int_in, positive_int
from musclemon.bench.machine import cpu_model

DEFAULT_SETUP = Path("examples/bed.toml")


def _stats_us(samples_ns: list[int]) -> tuple[float, float]:
    a = np.asarray(samples_ns, dtype=float) / 1e3
    return float(np.median(a)), float(np.percentile(a, 99))


def _case_inputs(setup, case: str, n: int, rng: np.random.Generator):
    from musclemon.ejaem.band import BandModel
    from musclemon.ejaem.geometry import band_length_m

    t = np.arange(n) / 100.0
    if case == "slack-edge":
        theta = np.radians(38.16 + 0.5 * np.sin(2 * math.pi * 10.0 * t))  # crosses θ0 every 50 ms
    else:
        theta = np.radians(75.0 + 35.0 * np.sin(2 * math.pi * 0.25 * t))
    force = BandModel.from_setup(setup).force_n(band_length_m(theta, setup.geometry)) + rng.normal(0, 0.03, n)
    t_ns = np.arange(n, dtype=np.int64) * 10_000_000
    if case == "jittered":
        t_ns = t_ns + rng.integers(-1_000_000, 1_000_000, n)
    return np.arange(n, dtype=np.uint64), t_ns, force


def _baseline(setup, seq, t_ns, force, batch: int) -> list[int]:
    """Per-sample scalar EJAEM: the loop the vectorized stream replaces."""
    g = setup.geometry
    from musclemon.ejaem.band import BandModel

    coef = BandModel.from_setup(setup).fit.coefficients
    k = g.h_m**2 + g.s1_m**2 + g.l1_m**2
    r = math.hypot(2 * g.h_m * g.l1_m, 2 * g.s1_m * g.l1_m)
    ts = math.atan2(g.h_m, g.s1_m)
    hist_t: list[float] = []
    hist_th: list[float] = []
    times = []
    for i in range(0, len(force), batch):
        t0 = time.perf_counter_ns()
        for j in range(i, min(i + batch, len(force))):
            f = float(force[j])
            dl = sum(c * f**p for p, c in enumerate(coef)) if f > 0.1 else 0.0
            ell = g.l0_m + dl
            th = ts + math.acos(max(-1.0, min(1.0, (k - ell * ell) / r)))
            hist_t.append(t_ns[j] * 1e-9)
            hist_th.append(th)
            hist_t, hist_th = hist_t[-21:], hist_th[-21:]
            if len(hist_t) >= 3:
                tt = np.asarray(hist_t) - hist_t[-1]
                np.polyfit(tt, np.asarray(hist_th), 2)
        times.append(time.perf_counter_ns() - t0)
    return times


def _ward(setup, beds: int, rounds: int, batch: int) -> list[int]:
    """ns per round of ``beds`` simulated beds through ``process_many`` (after 30 rounds of warm-up)."""
    from musclemon.bench.estimator import simulated_forces
    from musclemon.ejaem.stacked import process_many
    from musclemon.ejaem.stream import EjaemStream

    forces = simulated_forces(setup, 4000 + (rounds + 30) * batch, 100.0)
    streams = [EjaemStream(setup, nominal_rate_hz=100.0) for _ in range(beds)]
    times = []
    for r in range(rounds + 30):
        seq = np.arange(r * batch, (r + 1) * batch, dtype=np.uint64)
        t_ns = seq.astype(np.int64) * 10_000_000
        offsets = [(k * 397) % 4000 + r * batch for k in range(beds)]
        round_ = [(seq, t_ns, forces[k % len(forces)][a : a + batch], None) for k, a in enumerate(offsets)]
        t0 = time.perf_counter_ns()
        process_many(streams, round_)
        if r >= 30:
            times.append(time.perf_counter_ns() - t0)
    return times


def run(batches: int, batch: int, setup_path: Path = DEFAULT_SETUP, beds: int = 100) -> list[tuple[str, float, float]]:
    from musclemon.bedsetup import load_setup
    from musclemon.ejaem.stream import EjaemStream

    setup = load_setup(setup_path)
    rng = np.random.default_rng(0)
    rows = []
    warm = 50
    n = (batches + warm) * batch
    for case in ("uniform", "jittered", "slack-edge"):
        seq, t_ns, force = _case_inputs(setup, case, n, rng)
        stream = EjaemStream(setup, nominal_rate_hz=100.0)
        times = []
        for b in range(batches + warm):
            sl = slice(b * batch, (b + 1) * batch)
            t0 = time.perf_counter_ns()
            stream.process(seq[sl], t_ns[sl], force[sl])
            if b >= warm:
                times.append(time.perf_counter_ns() - t0)
        rows.append((f"EjaemStream.process, {case}", *_stats_us(times)))
    round_us = _ward(setup, beds, min(batches, 500), batch)
    rows.append((f"process_many, {beds} beds, one round", *_stats_us(round_us)))
    rows.append((f"process_many, {beds} beds, per bed", *(v / beds for v in _stats_us(round_us))))
    seq, t_ns, force = _case_inputs(setup, "uniform", min(n, 200 * batch), rng)
    base = _baseline(setup, seq, t_ns, force, batch)[warm // 5 :]
    rows.append(("baseline: per-sample loop + np.polyfit, uniform", *_stats_us(base)))
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="musclemon bench ejaem", description=__doc__.splitlines()[0])
    p.add_argument("--batches", type=int_in(10, 1_000_000), default=3000, help="timed batches per case (default 3000)")
    p.add_argument("--batch", type=positive_int, default=10, help="samples per batch (default 10)")
    p.add_argument("--setup", type=Path, default=DEFAULT_SETUP, help=f"bed setup (default {DEFAULT_SETUP})")
    p.add_argument("--beds", type=positive_int, default=100, help="beds in the ward case's round (default 100)")
    args = p.parse_args(argv)
    from musclemon.errors import MusclemonError

    try:
        rows = run(args.batches, args.batch, args.setup, args.beds)
    except MusclemonError as exc:
        print(f"musclemon bench ejaem: {exc}", file=sys.stderr)
        return 2
    import numpy

    print(f"# musclemon bench ejaem --batches {args.batches} --batch {args.batch} --beds {args.beds}")
    cpu = cpu_model()
    print(f"# python {platform.python_version()}, numpy {numpy.__version__}, {cpu}, {platform.node()}")
    print(f"| case ({args.batch} samples per batch) | median (µs) | p99 (µs) |")
    print("|---|---:|---:|")
    for name, med, p99 in rows:
        print(f"| {name} | {med:.1f} | {p99:.1f} |")
    sys.stdout.flush()
    return 0
