"""The one RawBatch factory, and the recordings the MCAP tests write with it."""

from __future__ import annotations

import math
from collections.abc import Sequence

from musclemon import keys
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import RecordingWriter

RAW = keys.raw_key("w1", "3")


def raw_batch(
    batch_seq: int = 0,
    force_n: Sequence[float] | None = None,
    *,
    n: int = 10,
    seq0: int | None = None,
    skip: int = 0,
    ward: str = "w1",
    bed: str = "3",
    source: str = "acq/t",
    mode: int = pb.GENERATION_MODE_LIVE,
    session: int = 0,
    device_id: str = "dev",
    rate_hz: float = 80.0,
    t_device0_ns: int = 0,
    host_offset_ns: int = 10**18,
    adc_counts: Sequence[int] | None = None,
    flags: Sequence[int] | None = None,
    publish_time_ns: int | None = None,
) -> pb.RawBatch:
    """Batch ``batch_seq`` of a bed, as the acquisition publishes it.

    One sample per ``force_n`` (default ``n`` samples of 0.5 N steps), numbered from ``seq0`` (default
    ``batch_seq * n``) plus ``skip``, which opens a gap; device time is the sample number at ``rate_hz``
    from ``t_device0_ns``, host time is device time plus ``host_offset_ns``.
    """
    force = [0.5 * j for j in range(n)] if force_n is None else [float(f) for f in force_n]
    first = (batch_seq * len(force) if seq0 is None else seq0) + skip
    seq = list(range(first, first + len(force)))
    period_ns = 1e9 / rate_hz
    t_dev = [int(s * period_ns) + t_device0_ns for s in seq]
    return pb.RawBatch(
        header=codec.make_header(
            pb.RawBatch,
            ward=ward,
            bed=bed,
            source=source,
            mode=mode,
            batch_seq=batch_seq,
            publish_time_ns=publish_time_ns,
        ),
        device_id=device_id,
        nominal_rate_hz=rate_hz,
        device_session=session,
        seq=seq,
        t_device_ns=t_dev,
        t_host_ns=[t + host_offset_ns for t in t_dev],
        adc_counts=[83000 + j for j in range(len(force))] if adc_counts is None else list(adc_counts),
        force_n=force,
        flags=[0] * len(force) if flags is None else list(flags),
    )


def recorded_raw_batch(i: int) -> pb.RawBatch:
    """Batch ``i`` of the recording tests' bed w1/3, its publish time fixed so that files repeat."""
    return raw_batch(i, publish_time_ns=10**18 + i)


def sine_raw_batch(
    i: int, bed: str = "3", *, n: int = 8, source: str = "acquisition/test", ward: str = "w1"
) -> pb.RawBatch:
    """Batch ``i`` of a simulated bed: ``n`` samples at 80 Hz, force following a slow sine."""
    seq0 = i * n
    force = [max(0.0, 20.0 * math.sin(2 * math.pi * s / 240.0)) for s in range(seq0, seq0 + n)]
    return raw_batch(
        i,
        force,
        ward=ward,
        bed=bed,
        source=source,
        session=1,
        device_id=f"dev-{bed}",
        host_offset_ns=1_797_000_000_000_000_000,
        adc_counts=[83000 + int(2280 * f) for f in force],
    )


def write_raw(w: RecordingWriter, count: int, *, t0: int = 10**18, flush_every: int = 0) -> list[bytes]:
    """``count`` batches of :func:`recorded_raw_batch` on :data:`RAW`; returns the bytes written, in order."""
    out = []
    for i in range(count):
        data = codec.encode(recorded_raw_batch(i))
        w.write(RAW, pb.RawBatch, data, log_time_ns=t0 + i * 1000, publish_time_ns=t0 + i * 1000 - 7, sequence=i)
        out.append(data)
        if flush_every and i % flush_every == flush_every - 1:
            w.flush()
    return out
