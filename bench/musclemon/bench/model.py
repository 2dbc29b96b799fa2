"""``musclemon bench model``: the whole chain force → θ → muscle states, on one core, against a naive baseline.

Usage::

    musclemon bench model [--batch 80] [--seconds 600] [--baseline-samples 400] [--json]

Input: a simulated trial (``musclemon.simulate.patient``, the paper's plan on the packaged example bed)
at ``--rate-hz``. Candidate: :class:`musclemon.model.chain.BedChain` fed ``--batch`` samples at a time
(80 = one second of the HX711, what the estimator gets per message), everything included: the EJAEM
(eq. 1-4), the geometry tables, static optimization in closed form, the Hill model, the work integrals
and the segmentation. Baseline, in the same run: the naive per-sample chain, one sample at a time through
the EJAEM and the muscle states with scipy's SLSQP for eq. (5). The process is pinned to one CPU.

Reported: samples/s of each (from the median batch time), the ratio, the median and p99 batch latency
(``perf_counter_ns``, after a warm-up), machine and versions. ``--json`` prints one JSON object with at
least ``samples_per_s`` and ``baseline_samples_per_s``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

from musclemon.argtypes import positive_float, positive_int
from musclemon.bench.machine import cpu_model

MIN_SAMPLES_PER_S = 100_000
"""Minimum for the estimator's 80-sample batches (issue 16): about 1200 beds at 80 Hz per core."""
MIN_SAMPLES_PER_S_LARGE = 150_000
"""Minimum from 800-sample batches on (offline estimation amortises the per-call cost)."""


def min_samples_per_s(batch: int) -> int:
    """The samples/s a batch size must reach."""
    return MIN_SAMPLES_PER_S_LARGE if batch >= 800 else MIN_SAMPLES_PER_S


MIN_RATIO = 20.0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="musclemon bench model", description=__doc__.split("\n")[0])
    p.add_argument("--batch", type=positive_int, default=80, help="samples per chain call (default 80 = 1 s at 80 Hz)")
    p.add_argument(
        "--seconds", type=positive_float, default=600.0, help="length of the simulated trial, s (default 600)"
    )
    p.add_argument("--rate-hz", type=positive_float, default=80.0, help="sample rate of the simulated trial, Hz")
    p.add_argument(
        "--baseline-samples", type=positive_int, default=400, help="samples the slow baseline runs (default 400)"
    )
    p.add_argument("--warmup-batches", type=int, default=20, help="batches run before timing")
    p.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: the first one allowed)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    return p


def _pin(cpu: int | None) -> int | None:
    if not hasattr(os, "sched_setaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    target = allowed[0] if cpu is None else cpu
    os.sched_setaffinity(0, {target})
    return target


def _trial(rate_hz: float, seconds: float):
    from musclemon.bedsetup import load_setup
    from musclemon.data import default_setup_path
    from musclemon.simulate.patient import ExercisePlan, simulate_trial

    setup = load_setup(default_setup_path())
    tr = simulate_trial(setup, ExercisePlan(), rate_hz=rate_hz, seed=0, duration_s=seconds)
    t_ns = np.round(tr.t_s * 1e9).astype(np.int64)
    return setup, t_ns, np.asarray(tr.force_n, float)


def _candidate(setup, t_ns, force, *, batch: int, rate_hz: float, warmup: int) -> tuple[np.ndarray, dict]:
    from musclemon.model.chain import BedChain

    chain = BedChain(setup, nominal_rate_hz=rate_hz)
    n = t_ns.size
    seq = np.arange(n, dtype=np.uint64)
    times = []
    statuses = []
    summaries = 0
    for k, a in enumerate(range(0, n - batch + 1, batch)):
        b = a + batch
        t0 = time.perf_counter_ns()
        r = chain.process(seq[a:b], t_ns[a:b], force[a:b])
        dt = time.perf_counter_ns() - t0
        if k >= warmup:
            times.append(dt)
            statuses.append(r.muscles.solver_status)
        summaries += len(r.summaries)
    st = np.concatenate(statuses)
    return np.array(times, dtype=np.int64), {"statuses": st, "summaries": summaries}


def _baseline(setup, t_ns, force, *, samples: int, rate_hz: float) -> np.ndarray:
    """The naive way: the same chain fed one sample at a time, with scipy's SLSQP for eq. (5)."""
    from musclemon.model.chain import BedChain, ChainOptions
    from musclemon.model.states import ModelOptions

    chain = BedChain(setup, options=ChainOptions(model=ModelOptions(solver="slsqp")), nominal_rate_hz=rate_hz)
    seq = np.arange(t_ns.size, dtype=np.uint64)
    times = []
    start = max(0, t_ns.size // 3)  # a stretch of exercise, not the lead-in
    for i in range(start, min(t_ns.size, start + samples)):
        t0 = time.perf_counter_ns()
        chain.process(seq[i : i + 1], t_ns[i : i + 1], force[i : i + 1])
        times.append(time.perf_counter_ns() - t0)
    return np.array(times, dtype=np.int64)


def _solvers(setup, t_ns, force, *, rate_hz: float, n: int = 2000) -> dict:
    """µs per sample of each eq.-(5) solver on the trial's own problems (same problems for all three)."""
    from musclemon.ejaem.offline import estimate_kinematics
    from musclemon.model import static_opt as so
    from musclemon.model.chain import kinematics_inputs, prepare_model
    from musclemon.model.states import static_optimization_problems

    prep = prepare_model(setup)
    kin = estimate_kinematics(setup, t_ns[:n] * 1e-9 + 0.0, force[:n], nominal_rate_hz=rate_hz)
    theta, omega, alpha, f = kinematics_inputs(kin)
    ok = np.isfinite(theta)
    prob = static_optimization_problems([prep], [(theta[ok], omega[ok], alpha[ok], f[ok])])
    out = {"problems": prob.n_samples}
    for name, fn, rows in (
        ("waterfill", so.solve_waterfill, None),
        ("piqp", so.solve_piqp, None),
        ("slsqp", so.solve_slsqp, 200),
    ):
        sub = prob if rows is None else so.row_subset(prob, slice(0, rows))
        t0 = time.perf_counter_ns()
        fn(sub)
        out[f"{name}_us_per_sample"] = (time.perf_counter_ns() - t0) * 1e-3 / sub.n_samples
    return out


def _versions() -> dict:
    out = {"python": platform.python_version(), "numpy": np.__version__}
    for mod in ("scipy", "piqp"):
        try:
            out[mod] = __import__(mod).__version__
        except Exception:  # pragma: no cover - reporting only
            out[mod] = "?"
    from musclemon._version import __version__

    out["musclemon"] = __version__
    return out


def run(args: argparse.Namespace) -> dict:
    cpu = _pin(args.cpu)
    setup, t_ns, force = _trial(args.rate_hz, args.seconds)
    times, info = _candidate(setup, t_ns, force, batch=args.batch, rate_hz=args.rate_hz, warmup=args.warmup_batches)
    base = _baseline(setup, t_ns, force, samples=args.baseline_samples, rate_hz=args.rate_hz)
    solvers = _solvers(setup, t_ns[t_ns.size // 3 :], force[t_ns.size // 3 :], rate_hz=args.rate_hz)
    med = float(np.median(times))
    base_med = float(np.median(base))
    sps = args.batch / (med * 1e-9)
    base_sps = 1.0 / (base_med * 1e-9)
    st = info["statuses"]
    return {
        "benchmark": "model",
        "samples_per_s": sps,
        "baseline_samples_per_s": base_sps,
        "ratio": sps / base_sps,
        "mean_samples_per_s": args.batch * len(times) / (times.sum() * 1e-9),
        "batch": args.batch,
        "batches_timed": len(times),
        "batch_latency_median_ms": med * 1e-6,
        "batch_latency_p99_ms": float(np.percentile(times, 99)) * 1e-6,
        "baseline_latency_median_ms": base_med * 1e-6,
        "baseline_latency_p99_ms": float(np.percentile(base, 99)) * 1e-6,
        "baseline_samples": int(base.size),
        "solved_fraction": float(np.mean(st == 1)),
        "static_opt": solvers,
        "summaries": int(info["summaries"]),
        "rate_hz": args.rate_hz,
        "trial_s": args.seconds,
        "cpu_pinned": cpu,
        "cpu": cpu_model(),
        "cores_available": os.cpu_count(),
        "versions": _versions(),
        "targets": {"samples_per_s": min_samples_per_s(args.batch), "ratio": MIN_RATIO},
        "meets_targets": sps >= min_samples_per_s(args.batch) and sps / base_sps >= MIN_RATIO,
        "command": "musclemon bench model " + " ".join(sys.argv[3:] if sys.argv[1:3] == ["bench", "model"] else []),
    }


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    batches = int(args.seconds * args.rate_hz) // args.batch
    if batches <= args.warmup_batches:
        build_parser().error(
            f"--seconds {args.seconds:g} at {args.rate_hz:g} Hz gives {batches} batches of {args.batch};"
            f" more than --warmup-batches {args.warmup_batches} are needed"
        )
    res = run(args)
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"model chain (force → θ → muscle states), one core (CPU {res['cpu_pinned']}: {res['cpu']})")
    print(
        f"  candidate: BedChain, batches of {res['batch']}: {res['samples_per_s']:,.0f} samples/s"
        f" (batch median {res['batch_latency_median_ms']:.3f} ms, p99 {res['batch_latency_p99_ms']:.3f} ms,"
        f" {res['batches_timed']} batches)"
    )
    print(
        f"  baseline: per sample with SLSQP: {res['baseline_samples_per_s']:,.0f} samples/s"
        f" (median {res['baseline_latency_median_ms']:.3f} ms, p99 {res['baseline_latency_p99_ms']:.3f} ms,"
        f" {res['baseline_samples']} samples)"
    )
    print(
        f"  ratio {res['ratio']:.0f}x; targets ≥ {res['targets']['samples_per_s']:,} samples/s and ≥ {MIN_RATIO:.0f}x:"
        f" {'met' if res['meets_targets'] else 'NOT met'}"
    )
    so_ = res["static_opt"]
    print(
        f"  eq. 5 alone, µs per sample on {so_['problems']} of the trial's problems: closed form"
        f" {so_['waterfill_us_per_sample']:.2f}, piqp {so_['piqp_us_per_sample']:.1f},"
        f" SLSQP {so_['slsqp_us_per_sample']:.0f}"
    )
    print(f"  versions: {res['versions']}")
    return 0
