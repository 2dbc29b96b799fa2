"""The EJAEM of an earlier revision against the working tree's, side by side in one process.

Run by hand when the EJAEM changes (its table for ADR 0087 is in git: ``git show 38602b9:docs/benchmarks.md``)::

    .venv/bin/python scripts/ejaem_before_after.py --rev cd303b5 [--beds 100] [--blocks 20] [--worker-path]

The revision's ``shared/musclemon/ejaem/{stream,stacked,derivative,band,angle}.py`` are copied out of git into a
temporary package (imports rewritten to it); both versions then run the same simulated batches
(``musclemon.bench.estimator.simulated_forces``, 10-sample batches at 100 Hz): one bed through
``EjaemStream.process`` (on the device grid and with ±1 ms jitter) and a round of ``--beds`` beds through
``musclemon.ejaem.stacked.process_many``. Blocks of batches alternate between the two versions, so a
load change on the machine hits both; each case reports the median over blocks of the mean
``perf_counter_ns`` per call, and the median of the per-block ratios.

``--worker-path`` adds the estimator's worker path (the round of ``musclemon.bench.estimator_hot_path``:
decode, stage, chains, round bodies, finish, encode) for ``--beds`` beds per round, process CPU per raw
batch: two sets of beds, one whose chains get the revision's ``EjaemStream`` (and, during its rounds, its
``process_many`` in place of ``musclemon.ejaem.stacked.process_many``), the same alternation.
"""

from __future__ import annotations

import argparse
import importlib
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
MODULES = ("stream", "stacked", "derivative", "band", "angle")
BATCH = 10
DT_NS = 10_000_000


def _old_package(rev: str, where: Path) -> str:
    """Copy the revision's EJAEM modules into ``where/ejaem_before``; return the package name."""
    pkg = where / "ejaem_before"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for m in MODULES:
        # the revisions it compares predate the layout: their files are at shared/ejaem/
        src = subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{rev}:shared/ejaem/{m}.py"], check=True, capture_output=True, text=True
        ).stdout
        for other in MODULES:
            src = src.replace(f"from musclemon.ejaem.{other} import", f"from ejaem_before.{other} import")
        (pkg / f"{m}.py").write_text(src)
    sys.path.insert(0, str(where))
    return "ejaem_before"


def _cases(setup, beds: int, old_stream, old_many, new_stream, new_many):
    from musclemon.bench.estimator import simulated_forces

    forces = simulated_forces(setup, 30_000, 100.0)

    def batch(k: int, r: int):
        f = forces[k % len(forces)]
        a = ((k * 397) % 4000 + r * BATCH) % (len(f) - BATCH)
        seq = np.arange(r * BATCH, r * BATCH + BATCH, dtype=np.uint64)
        return seq, seq.astype(np.int64) * DT_NS, f[a : a + BATCH], None

    def one_bed(cls, jitter: bool):
        stream = cls(setup, nominal_rate_hz=100.0)
        rng = np.random.default_rng(0)
        r = 0

        def run(n: int) -> float:
            nonlocal r
            spent = 0
            for _ in range(n):
                seq, t, f, g = batch(3, r)
                r += 1
                if jitter:
                    t = t + rng.integers(-1_000_000, 1_000_000, BATCH)
                t0 = time.perf_counter_ns()
                stream.process(seq, t, f, g)
                spent += time.perf_counter_ns() - t0
            return spent / n / 1e3

        run(60)  # warm-up over, caches filled
        return run

    def ward(cls, many):
        streams = [cls(setup, nominal_rate_hz=100.0) for _ in range(beds)]
        r = 0

        def run(n: int) -> float:
            nonlocal r
            spent = 0
            for _ in range(n):
                round_ = [batch(k, r) for k in range(beds)]
                r += 1
                t0 = time.perf_counter_ns()
                many(streams, round_)
                spent += time.perf_counter_ns() - t0
            return spent / n / 1e3

        run(30)
        return run

    return {
        "1 bed, EjaemStream.process, uniform": (one_bed(old_stream, False), one_bed(new_stream, False), 100),
        "1 bed, EjaemStream.process, jittered": (one_bed(old_stream, True), one_bed(new_stream, True), 100),
        f"{beds} beds, process_many (one round)": (ward(old_stream, old_many), ward(new_stream, new_many), 20),
    }


def _worker_path(beds: int, blocks: int, old_stream, old_many) -> tuple[list[float], list[float]]:
    """CPU ms per raw batch of the estimator's worker path, per block: (revision's EJAEM, working tree's)."""
    import hashlib
    from importlib.resources import files

    import musclemon.ejaem.stacked as stacked
    from musclemon.bedsetup import parse_setup
    from musclemon.bench import estimator_hot_path as hot_path
    from musclemon.bus.service import Counters
    from musclemon.estimator.beds import BedState
    from musclemon.estimator.service import real_chain_factory
    from musclemon.messages import codec
    from musclemon.messages import musclemon_pb2 as pb

    per_block = 10
    rounds = 30 + blocks * per_block
    text = (files("musclemon") / "data" / "bed.toml").read_text()
    setup = parse_setup(text)
    forces = hot_path.simulated_forces(setup, (rounds + 10) * BATCH + 2000, 100.0)
    msg = pb.Setup(
        header=codec.make_header(pb.Setup, ward=hot_path.WARD, bed="b", source="acquisition/bench"),
        toml=text,
        sha256=hashlib.sha256(text.encode()).hexdigest(),
        revision=1,
    )

    def raw(i: int, k: int) -> bytes:
        f = forces[i % hot_path.N_SEEDS]
        off = (i * 997 + k * BATCH) % (len(f) - BATCH)
        seq = list(range(k * BATCH, (k + 1) * BATCH))
        return codec.encode(
            pb.RawBatch(
                header=codec.make_header(
                    pb.RawBatch, ward=hot_path.WARD, bed=f"b{i}", source="acquisition/bench", batch_seq=k
                ),
                nominal_rate_hz=100.0,
                seq=seq,
                t_device_ns=[q * DT_NS for q in seq],
                t_host_ns=[hot_path.HOST_T0_NS + q * DT_NS for q in seq],
                adc_counts=[0] * BATCH,
                force_n=f[off : off + BATCH].tolist(),
                flags=[0] * BATCH,
            )
        )

    payloads = [[raw(i, k) for i in range(beds)] for k in range(rounds)]
    sets = {}
    for name in ("before", "after"):
        sets[name] = [BedState(hot_path.WARD, f"b{i}", real_chain_factory, Counters()) for i in range(beds)]
        for st in sets[name]:
            st.on_setup(msg, via="bench")
    new_many = stacked.process_many
    done = {"before": 0, "after": 0}

    def run(name: str, n: int) -> float:
        stacked.process_many = old_many if name == "before" else new_many  # chain.process_many imports it per call
        try:
            t0 = time.process_time()
            for _ in range(n):
                hot_path._round(sets[name], payloads[done[name]])
                done[name] += 1
            return (time.process_time() - t0) / (n * beds) * 1e3
        finally:
            stacked.process_many = new_many

    for name in sets:  # the first rounds build the chains at the batches' rate
        run(name, 10)
    for st in sets["before"]:
        st.chain.ejaem = old_stream(setup, nominal_rate_hz=100.0)
    for name in sets:
        run(name, 10)
    before, after = [], []
    for _ in range(blocks):
        before.append(run("before", per_block))
        after.append(run("after", per_block))
    return before, after


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rev", default="cd303b5", help="the earlier revision (default cd303b5, before the one kernel)")
    p.add_argument("--beds", type=int, default=100, help="beds in the round (default 100)")
    p.add_argument("--blocks", type=int, default=20, help="alternating blocks per case (default 20)")
    p.add_argument("--worker-path", action="store_true", help="also the estimator's worker path (slow)")
    args = p.parse_args(argv)
    from musclemon.bedsetup import load_setup

    setup = load_setup(ROOT / "examples" / "bed.toml")
    with tempfile.TemporaryDirectory() as tmp:
        name = _old_package(args.rev, Path(tmp))
        old_stream = importlib.import_module(f"{name}.stream").EjaemStream
        old_many = importlib.import_module(f"{name}.stacked").process_many
        from musclemon.ejaem.stacked import process_many as new_many
        from musclemon.ejaem.stream import EjaemStream

        cases = _cases(setup, args.beds, old_stream, old_many, EjaemStream, new_many)
        from musclemon.bench.machine import cpu_model

        cpu = cpu_model()
        print(f"# scripts/ejaem_before_after.py --rev {args.rev} --beds {args.beds} --blocks {args.blocks}")
        print(f"# python {platform.python_version()}, numpy {np.__version__}, {cpu}")
        print(f"| case (10-sample batches) | {args.rev} (µs) | working tree (µs) | ratio (10-90 % of blocks) |")
        print("|---|---:|---:|---:|")
        for case, (before, after, n) in cases.items():
            b, a = [], []
            for _ in range(args.blocks):
                b.append(before(n))
                a.append(after(n))
            ratio = np.array(a) / np.array(b)
            lo, hi = np.percentile(ratio, [10, 90])
            print(f"| {case} | {np.median(b):.1f} | {np.median(a):.1f} | {np.median(ratio):.2f} ({lo:.2f}-{hi:.2f}) |")
            sys.stdout.flush()
        if args.worker_path:
            b, a = _worker_path(args.beds, args.blocks, old_stream, old_many)
            ratio = np.array(a) / np.array(b)
            lo, hi = np.percentile(ratio, [10, 90])
            print(
                f"| worker path, {args.beds} beds per round, CPU ms per raw batch | {np.median(b):.3f} |"
                f" {np.median(a):.3f} | {np.median(ratio):.2f} ({lo:.2f}-{hi:.2f}) |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
