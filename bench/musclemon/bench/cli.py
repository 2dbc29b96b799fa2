"""``musclemon bench NAME``: benchmarks, each a module with ``main(argv) -> int``.

Every benchmark runs a warm-up, then N samples, reports median and p99 from ``perf_counter_ns``,
runs its baseline in the same process, and can append its result to docs/benchmarks.md (``--write``).
"""

from __future__ import annotations

import importlib
import sys

BENCHES: dict[str, tuple[str, str]] = {
    "ejaem": ("musclemon.bench.ejaem", "EjaemStream cost per 10-sample batch, against a per-sample loop"),
    "model": ("musclemon.bench.model", "force → θ → muscle states, batched, against per-sample SLSQP"),
    "estimator": ("musclemon.bench.estimator", "N simulated beds over real zenoh: throughput, latency, RSS"),
    "acquisition": ("musclemon.bench.acquisition", "serial parser lines/s and serial-to-bus latency"),
    "logger": ("musclemon.bench.logger", "logger messages/s with zero loss; MCAP bytes per bed-hour"),
    "replay": ("musclemon.bench.replay", "replay timing error against schedule"),
    "report": ("musclemon.bench.report", "musclemon report: seconds and MB by session size (linear?)"),
    "viewer": ("musclemon.bench.viewer", "viewer ingest rate, CPU per bed, RSS over a shift"),
    "ward": ("musclemon.bench.ward", "N beds through the secured router for S seconds: nothing lost?"),
    "uno": ("musclemon.bench.uno", "the real firmware on an emulated Uno through acquisition: nothing lost?"),
}


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    if not args or args[0] in ("-h", "--help"):
        print("usage: musclemon bench NAME [options]\n\nbenchmarks:")
        for name, (_, text) in BENCHES.items():
            print(f"  {name:12s} {text}")
        return 0
    if args[0] not in BENCHES:
        print(f"musclemon bench: unknown benchmark {args[0]!r} (one of {', '.join(BENCHES)})", file=sys.stderr)
        return 2
    module = importlib.import_module(BENCHES[args[0]][0])
    return int(module.main(args[1:]) or 0)
