"""The estimator's worker path run back to back in one process: the floor of its CPU per raw batch.

``python -m musclemon.bench.estimator_hot_path --beds 10 --batches 2000`` builds a ward of ``--ward-beds``
beds with the example setup and simulated patients, feeds them 10-sample raw batches, and times (process
CPU) decode, :func:`estimate_round` (staging, the model's ``process_many``, building the messages) and
encoding, once in rounds of ``--beds`` beds (the stacked pass) and once bed by bed (rounds of one). The
rounds take the ward's beds in turn, so that, as in the service, a round's beds are seldom the last
round's. It prints one JSON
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


def measure(
    setup_text: str, *, beds: int, batches: int, rate_hz: float, batch_samples: int, ward_beds: int = 100
) -> dict[str, float]:
    """CPU ms per raw batch of the worker path, stacked rounds of ``beds`` and bed by bed, over a ward of
    ``ward_beds`` (at least ``beds``) taken in turn."""
    bs = batch_samples
    dt_ns = round(1e9 / rate_hz)
    ward_beds = max(ward_beds, beds)
    rounds = max(20, batches // beds)
    turns = -(-rounds * beds // ward_beds)  # batches per bed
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
    states = [BedState(WARD, f"b{i}", real_chain_factory, Counters()) for i in range(ward_beds)]
    for st in states:
        st.on_setup(setup, via="bench")
    warm = [[raw(i, k) for i in range(ward_beds)] for k in range(2)]
    for row in warm:  # the first rounds build the chains at the batches' rate
        _round(states, row)
    # bed i's batches in order, the ward's beds in turn: the stream of (bed, payload) a worker meets
    stream = [(i, raw(i, k)) for k in range(2, 2 + 2 * turns) for i in range(ward_beds)]
    for (per_round, name), part in zip(
        ((beds, "stacked"), (1, "alone")), (stream[: len(stream) // 2], stream[len(stream) // 2 :]), strict=True
    ):
        part = part[: rounds * beds]
        t0 = time.process_time()
        for g in range(0, len(part), per_round):
            chunk = part[g : g + per_round]
            _round([states[i] for i, _ in chunk], [p for _, p in chunk])
        out[f"round_path_{name}_ms_per_batch"] = (time.process_time() - t0) / len(part) * 1e3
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
    p.add_argument("--ward-beds", type=positive_int, default=100, help="beds the rounds take in turn (default 100)")
    p.add_argument("--batches", type=positive_int, default=2000, help="raw batches timed per pass (default 2000)")
    p.add_argument("--rate-hz", type=positive_float, default=100.0)
    p.add_argument("--batch-samples", type=positive_int, default=10)
    args = p.parse_args(argv)
    from importlib.resources import files

    setup_text = (files("musclemon") / "data" / "bed.toml").read_text()
    res = measure(
        setup_text,
        beds=args.beds,
        batches=args.batches,
        rate_hz=args.rate_hz,
        batch_samples=args.batch_samples,
        ward_beds=args.ward_beds,
    )
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
