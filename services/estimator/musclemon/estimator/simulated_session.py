"""A simulated training session recorded to MCAP without a bus: patients → raw batches → the estimator's
own round path (:func:`musclemon.estimator.beds.estimate_round`) → a recording as the logger writes it.

For tests and benchmarks that need real estimator outputs of many sessions (``musclemon report``,
``musclemon progress``) in seconds rather than in real time. Every message is built by the code the
live services run: the raw batches as the acquisition sends them (8 samples at 80 Hz), the estimates by
:class:`~musclemon.estimator.beds.BedState`; at the end each bed goes offline, so its open set is closed
as when a demo stops. Log times are the samples' host times (no network delay).

``python -m musclemon.estimator.simulated_session --beds 3 --seconds 300 --out FILE.mcap`` writes the
demo's ward (its roles, :data:`musclemon.operations.demo.ROLES`, are not needed: each bed starts its own plan
``bed · 13 s`` in).
"""

from __future__ import annotations

import argparse
import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from musclemon import keys
from musclemon._version import __version__
from musclemon.argtypes import positive_float, positive_int
from musclemon.bedsetup import parse_setup
from musclemon.bus.service import Counters
from musclemon.estimator.beds import BedState, Output, estimate_round
from musclemon.estimator.config import real_chain_factory
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import METADATA_NAME, SETUP_METADATA_PREFIX, RecordingWriter
from musclemon.recording.policy import EstimatePolicy, policy_metadata, records_key
from musclemon.simulate.patient import ExercisePlan, simulate_trial

BATCH_SAMPLES = 8
SOURCE = "estimator/sim"


@dataclass(frozen=True)
class BedSession:
    """One bed's part of a simulated session.

    Attributes
    ----------
    bed : the bed id.
    setup_toml : the bed's setup (TOML text) at the start.
    plan : what the simulated patient does (one pass of it).
    seed : seeds the patient's tremor and noise.
    start_offset_s : where in the plan the recording begins (s); the plan is repeated if needed.
    duration_s : how long the bed is recorded (s); one pass of the plan when None.
    setup_changes : (time in s from the start, new setup TOML) pushed while the session runs.
    """

    bed: str
    setup_toml: str
    plan: ExercisePlan
    seed: int = 1
    start_offset_s: float = 0.0
    duration_s: float | None = None
    setup_changes: tuple[tuple[float, str], ...] = ()


def _setup_msg(ward: str, bed: str, toml: str, revision: int, mode: int, t_ns: int) -> pb.Setup:
    return pb.Setup(
        header=codec.make_header(pb.Setup, ward=ward, bed=bed, source="acquisition/sim", mode=mode),
        toml=toml,
        sha256=hashlib.sha256(toml.encode()).hexdigest(),
        revision=revision,
        origin="simulated session",
    )


def _bed_messages(
    ward: str, b: BedSession, *, t0_ns: int, rate_hz: float, mode: int
) -> list[tuple[int, str, type, bytes]]:
    """(log time, key, message class, bytes) of one bed: setups, raw batches and the estimator's outputs."""
    setup = parse_setup(b.setup_toml, source=f"bed {b.bed}")
    dur = b.duration_s
    if dur is None:
        dur = simulate_trial(setup, b.plan, rate_hz=rate_hz, seed=b.seed).t_s[-1] + 1.0 / rate_hz
    trial = simulate_trial(setup, b.plan, rate_hz=rate_hz, seed=b.seed, duration_s=dur + b.start_offset_s)
    skip = round(b.start_offset_s * rate_hz)
    force = trial.force_n[skip:]
    counts = trial.adc_counts[skip:]
    n = len(force) // BATCH_SAMPLES * BATCH_SAMPLES
    dt_ns = round(1e9 / rate_hz)
    state = BedState(ward, b.bed, real_chain_factory, Counters())
    out: list[tuple[int, str, type, bytes]] = []

    def emit(outputs: list[Output], t_ns: int) -> None:
        for o in outputs:
            key = keys.bed_stream_key(ward, b.bed, o.stream)
            out.append((t_ns, key, type(o.message), o.payload(source=SOURCE, publish_time_ns=t_ns)))

    def push_setup(toml: str, revision: int, t_ns: int) -> None:
        msg = _setup_msg(ward, b.bed, toml, revision, mode, t_ns)
        msg.header.publish_time_ns = t_ns
        out.append((t_ns, keys.setup_key(ward, b.bed), pb.Setup, codec.encode(msg)))
        emit(state.on_setup(msg, via="simulated session"), t_ns)

    state.on_alive(True)
    push_setup(b.setup_toml, 1, t0_ns)
    changes = sorted(b.setup_changes)
    revision = 1
    for k in range(n // BATCH_SAMPLES):
        seq = np.arange(k * BATCH_SAMPLES, (k + 1) * BATCH_SAMPLES)
        t_dev = seq * dt_ns
        t_host = t0_ns + t_dev
        while changes and changes[0][0] * 1e9 <= t_dev[0]:
            revision += 1
            push_setup(changes.pop(0)[1], revision, int(t_host[0]))
        raw = pb.RawBatch(
            header=codec.make_header(
                pb.RawBatch, ward=ward, bed=b.bed, source="acquisition/sim", batch_seq=k, mode=mode
            ),
            device_id=f"sim-{b.bed}",
            nominal_rate_hz=rate_hz,
            device_session=1,
            seq=seq.tolist(),
            t_device_ns=t_dev.tolist(),
            t_host_ns=t_host.tolist(),
            adc_counts=[int(c) for c in counts[seq]],
            force_n=force[seq].tolist(),
            flags=[0] * BATCH_SAMPLES,
        )
        t_log = int(t_host[-1])
        raw.header.publish_time_ns = t_log
        out.append((t_log, keys.raw_key(ward, b.bed), pb.RawBatch, codec.encode(raw)))
        state.received([raw])
        got = estimate_round([(state, [raw])])[0]
        if isinstance(got, Exception):
            raise got
        emit(got, t_log + 1)
    emit(state.on_alive(False), t0_ns + n * dt_ns + 1)
    return out


def record_session(
    path: str | Path,
    beds: list[BedSession],
    *,
    ward: str = "sim",
    t0_ns: int,
    rate_hz: float = 80.0,
    mode: int = pb.GENERATION_MODE_DEMO,
    policy: EstimatePolicy = EstimatePolicy.FULL,
) -> Path:
    """Write one recording of ``beds`` trained at the same time from ``t0_ns`` (UTC ns); returns its path.

    ``policy`` is the logger's recording policy (docs/adr/0091-recording-policy.md): ``recompute`` leaves
    the per-sample estimates out, as the ward's default logger does."""
    msgs: list[tuple[int, str, type, bytes]] = []
    for b in beds:
        msgs += _bed_messages(ward, b, t0_ns=t0_ns, rate_hz=rate_hz, mode=mode)
    msgs.sort(key=lambda m: m[0])
    p = Path(path)
    with RecordingWriter(p, chunk_duration_s=3600.0) as w:
        w.add_metadata(
            METADATA_NAME,
            {
                "ward": ward,
                "software_version": __version__,
                "model_version": "simulated session",
                "schema_version": str(codec.SCHEMA_VERSION),
                "logger": "simulated session",
                "start_utc_ns": str(t0_ns),
                **policy_metadata(policy),
            },
        )
        for b in beds:
            toml = b.setup_toml
            w.add_metadata(
                SETUP_METADATA_PREFIX + b.bed,
                {"toml": toml, "sha256": hashlib.sha256(toml.encode()).hexdigest(), "revision": "1", "origin": "sim"},
            )
        for t, key, cls, data in msgs:
            if not records_key(policy, key):
                continue
            w.write(key, cls, data, log_time_ns=t, publish_time_ns=t)
    return p


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m musclemon.estimator.simulated_session", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--beds", type=positive_int, default=3)
    p.add_argument("--seconds", type=positive_float, default=300.0, help="length of the session (s)")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--setup", type=Path, default=None, help="setup of every bed (default: the example bed)")
    p.add_argument("--t0-ns", type=int, default=1_797_000_000_000_000_000)
    p.add_argument(
        "--record-estimates",
        choices=[x.value for x in EstimatePolicy],
        default=EstimatePolicy.FULL.value,
        help="the logger's recording policy (default full: every stream; recompute: the ward's default)",
    )
    args = p.parse_args(argv)
    if args.setup is not None:
        toml = args.setup.read_text(encoding="utf-8")
    else:
        from importlib.resources import files

        toml = (files("musclemon") / "data" / "bed.toml").read_text()
    beds = [
        BedSession(str(i + 1), toml, ExercisePlan(), seed=i + 1, start_offset_s=13.0 * i, duration_s=args.seconds)
        for i in range(args.beds)
    ]
    record_session(args.out, beds, ward="demo", t0_ns=args.t0_ns, policy=EstimatePolicy(args.record_estimates))
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
