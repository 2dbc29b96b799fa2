"""The estimator's worker path run back to back in one process: the floor of its CPU per raw batch.

``python -m musclemon.bench.estimator_hot_path --beds 10 --batches 2000`` builds a ward of ``--ward-beds``
beds with the example setup and simulated patients, feeds them 10-sample raw batches, and times (process
CPU) decode, :func:`estimate_round` (staging, the model's ``process_many``, building the messages) and
encoding, once in rounds of ``--beds`` beds (the stacked pass) and once bed by bed (rounds of one). The
rounds take the ward's beds in turn, so that, as in the service, a round's beds are seldom the last
round's. ``--breakdown`` times a third pass, stacked, stage by stage (:data:`STAGES`); ``--idle-ms`` sleeps
before each round, as the service's worker waits between its rounds. It prints one
JSON object; ``musclemon bench estimator`` shows it beside the service's own CPU per batch
(docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import hashlib
import importlib
import json
import time
from collections.abc import Iterator

from musclemon.argtypes import non_negative_float, positive_float, positive_int
from musclemon.bedsetup import parse_setup
from musclemon.bench.batching import add_batch_argument, resolve_batch
from musclemon.bench.estimator import N_SEEDS, WARD, simulated_forces
from musclemon.bus.service import Counters
from musclemon.estimator.beds import BedState, estimate_round
from musclemon.estimator.service import real_chain_factory
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb

HOST_T0_NS = 1_797_000_000_000_000_000

STAGES: dict[str, tuple[str, str]] = {
    "decode": ("musclemon.messages.codec", "decode"),
    "sequence and staging": ("musclemon.estimator.beds", "stage_round"),
    "EJAEM (eq. 1-4)": ("musclemon.ejaem.stacked", "process_round"),
    "muscle model (eq. 5-9)": ("musclemon.model.chain", "muscle_state_rows"),
    "segmentation": ("musclemon.model.chain", "_MuscleState.segment"),
    "work integral": ("musclemon.model.chain", "integrate_work_rows"),
    "messages": ("musclemon.estimator.beds", "BedState.finish"),
    "encoding": ("musclemon.estimator.beds", "Output.payload"),
}
"""The worker path's stages for ``--breakdown``: the functions (module, attribute) whose time each is; they
do not call one another, so the rest of the round is what none of them spends."""


@contextlib.contextmanager
def _timed_stages(spent: dict[str, float]) -> Iterator[None]:
    """Wrap each function of :data:`STAGES` with a timer adding to ``spent`` (s); restored on exit."""
    restore = []
    for stage, (module, attr) in STAGES.items():
        owner = importlib.import_module(module)
        *path, name = attr.split(".")
        for part in path:
            owner = getattr(owner, part)
        original = owner.__dict__[name]

        def timed(*a: object, _f: object = original, _stage: str = stage, **k: object) -> object:
            t0 = time.perf_counter()
            try:
                return _f(*a, **k)
            finally:
                spent[_stage] += time.perf_counter() - t0

        setattr(owner, name, functools.wraps(original)(timed))
        restore.append((owner, name, original))
    try:
        yield
    finally:
        for owner, name, original in restore:
            setattr(owner, name, original)


def measure(
    setup_text: str,
    *,
    beds: int,
    batches: int,
    rate_hz: float,
    batch_samples: int,
    ward_beds: int = 100,
    breakdown: bool = False,
    idle_s: float = 0.0,
) -> dict:
    """CPU ms per raw batch of the worker path, stacked rounds of ``beds`` and bed by bed, over a ward of
    ``ward_beds`` (at least ``beds``) taken in turn; with ``breakdown`` also µs per batch by stage.

    ``idle_s`` > 0: the process sleeps that long before each ``beds`` batches (a stacked round, or the
    same batches bed by bed), as the service's worker waits between its rounds; the path then runs with
    the caches the sleep left, as it does in the service (docs/benchmarks.md, "Estimator")."""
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
    passes = 3 if breakdown else 2
    stream = [(i, raw(i, k)) for k in range(2, 2 + passes * turns) for i in range(ward_beds)]
    size = rounds * beds

    def run(part: list[tuple[int, bytes]], per_round: int) -> tuple[float, float]:
        """CPU ms per batch, and the wall time of the rounds alone (s, the sleeps left out)."""
        cpu = wall = 0.0
        for g in range(0, len(part), beds):
            if idle_s > 0:
                time.sleep(idle_s)
            c0, w0 = time.process_time(), time.perf_counter()
            for r in range(g, min(g + beds, len(part)), per_round):
                chunk = part[r : r + per_round]
                _round([states[i] for i, _ in chunk], [p for _, p in chunk])
            cpu += time.process_time() - c0
            wall += time.perf_counter() - w0
        return cpu / len(part) * 1e3, wall

    for k, (per_round, name) in enumerate(((beds, "stacked"), (1, "alone"))):
        out[f"round_path_{name}_ms_per_batch"] = run(stream[k * turns * ward_beds :][:size], per_round)[0]
    out["round_path_beds_per_round"] = float(beds)
    out["round_path_idle_ms"] = idle_s * 1e3
    if breakdown:
        part = stream[2 * turns * ward_beds :][:size]
        spent = dict.fromkeys(STAGES, 0.0)
        with _timed_stages(spent):
            _, total = run(part, beds)
        spent["rest of the round"] = total - sum(spent.values())
        out["breakdown_us_per_batch"] = {k: v / len(part) * 1e6 for k, v in spent.items()}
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
    add_batch_argument(p)
    p.add_argument("--breakdown", action="store_true", help="also time a stacked pass stage by stage")
    p.add_argument(
        "--idle-ms",
        type=non_negative_float,
        default=0.0,
        help="sleep this long before each round, as the service's worker between its rounds (default 0: hot)",
    )
    args = p.parse_args(argv)
    args.batch_samples = resolve_batch(args.batch_samples, args.rate_hz)
    from importlib.resources import files

    setup_text = (files("musclemon") / "data" / "bed.toml").read_text()
    res = measure(
        setup_text,
        beds=args.beds,
        batches=args.batches,
        rate_hz=args.rate_hz,
        batch_samples=args.batch_samples,
        ward_beds=args.ward_beds,
        breakdown=args.breakdown,
        idle_s=args.idle_ms / 1e3,
    )
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
