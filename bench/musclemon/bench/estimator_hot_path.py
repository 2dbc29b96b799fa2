"""The estimator's worker path run back to back in one process: the floor of its CPU per raw batch.

``python -m musclemon.bench.estimator_hot_path --beds 10 --batches 2000`` builds ``--beds`` beds with the
example setup and simulated patients, feeds them 10-sample raw batches, and times (process CPU) decode,
:func:`estimate_round` (staging, the model's ``process_many``, building the messages) and encoding, once
with the beds sharing each round (the stacked pass) and once bed by bed (rounds of one). It prints one JSON
object; ``musclemon bench estimator`` shows it beside the service's own CPU per batch
(docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time

from musclemon.argtypes import positive_float, positive_int
from musclemon.bedsetup import parse_setup
from musclemon.bench.estimator import N_SEEDS, WARD, simulated_forces
from musclemon.bus.service import Counters
from musclemon.estimator.beds import BedState, estimate_round
from musclemon.estimator.service import real_chain_factory
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb

HOST_T0_NS = 1_797_000_000_000_000_000


def measure(setup_text: str, *, beds: int, batches: int, rate_hz: float, batch_samples: int) -> dict[str, float]:
    """CPU ms per raw batch of the worker path, stacked rounds of ``beds`` and bed by bed."""
    bs = batch_samples
    dt_ns = round(1e9 / rate_hz)
    rounds = max(20, batches // beds)
    forces = simulated_forces(parse_setup(setup_text), (rounds + 10) * bs + 2000, rate_hz)
    setup = pb.Setup(
        header=codec.make_header(pb.Setup, ward=WARD, bed="b", source="acquisition/bench"),
        toml=setup_text,
        sha256=hashlib.sha256(setup_text.encode()).hexdigest(),
        revision=1,
    )

    def raw(i: int, k: int) -> bytes:
        f = forces[i % N_SEEDS]
        off = (i * 997 + k * bs) % (len(f) - bs)
        seq = list(range(k * bs, k * bs + bs))
        msg = pb.RawBatch(
            header=codec.make_header(pb.RawBatch, ward=WARD, bed=f"b{i}", source="acquisition/bench", batch_seq=k),
            nominal_rate_hz=rate_hz,
            seq=seq,
            t_device_ns=[q * dt_ns for q in seq],
            t_host_ns=[HOST_T0_NS + q * dt_ns for q in seq],
            adc_counts=[0] * bs,
            force_n=f[off : off + bs].tolist(),
            flags=[0] * bs,
        )
        return codec.encode(msg)

    out: dict[str, float] = {}
    for per_round, name in ((beds, "stacked"), (1, "alone")):
        states = [BedState(WARD, f"b{i}", real_chain_factory, Counters()) for i in range(beds)]
        for st in states:
            st.on_setup(setup, via="bench")
        payloads = [[raw(i, k) for i in range(beds)] for k in range(rounds + 10)]
        spent = 0.0
        for k, row in enumerate(payloads):
            t0 = time.process_time()
            for g in range(0, beds, per_round):
                _round(states[g : g + per_round], row[g : g + per_round])
            if k >= 10:  # the first rounds build the chains at the batches' rate
                spent += time.process_time() - t0
        out[f"round_path_{name}_ms_per_batch"] = spent / (rounds * beds) * 1e3
    out["round_path_beds_per_round"] = float(beds)
    return out


def _round(states: list[BedState], payloads: list[bytes]) -> None:
    msgs = [codec.decode(p, pb.RawBatch) for p in payloads]
    for st, m in zip(states, msgs, strict=True):
        st.received([m])
    for got in estimate_round([(st, [m]) for st, m in zip(states, msgs, strict=True)]):
        if isinstance(got, Exception):
            raise got
        for o in got:
            o.payload(source="estimator/bench", publish_time_ns=time.time_ns())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m musclemon.bench.estimator_hot_path", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--beds", type=positive_int, default=10, help="beds per stacked round (default 10)")
    p.add_argument("--batches", type=positive_int, default=2000, help="raw batches timed per pass (default 2000)")
    p.add_argument("--rate-hz", type=positive_float, default=100.0)
    p.add_argument("--batch-samples", type=positive_int, default=10)
    args = p.parse_args(argv)
    from importlib.resources import files

    setup_text = (files("musclemon") / "data" / "bed.toml").read_text()
    res = measure(
        setup_text, beds=args.beds, batches=args.batches, rate_hz=args.rate_hz, batch_samples=args.batch_samples
    )
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
