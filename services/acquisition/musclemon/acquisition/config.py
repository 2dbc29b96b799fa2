"""What the acquisition runs with: :class:`AcquisitionConfig` (built from the flags by :mod:`.main`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from musclemon.acquisition.serial_link import DEFAULT_PORT_GLOBS
from musclemon.bus.service import default_instance
from musclemon.messages import musclemon_pb2 as pb
from musclemon.serial_protocol import DEFAULT_BAUD

DEFAULT_BATCH_MAX_SAMPLES = 10
DEFAULT_BATCH_MAX_LATENCY_MS = 100.0
"""With 10 samples: a 100 Hz bed sends 10 batches a second, the rate the estimator is sized for. Its cost
is mostly per batch, so 50 ms batches cut the beds a core serves by about a third
(docs/adr/0042-acquisition-on-the-bus.md)."""
DEFAULT_CACHE_S = 60.0
MODES = {"live": pb.GENERATION_MODE_LIVE, "demo": pb.GENERATION_MODE_DEMO, "test": pb.GENERATION_MODE_TEST}


def samples_per_batch(
    rate_hz: float,
    max_samples: int = DEFAULT_BATCH_MAX_SAMPLES,
    max_latency_s: float = DEFAULT_BATCH_MAX_LATENCY_MS / 1e3,
) -> int:
    """The samples of each batch the acquisition publishes from a device streaming at ``rate_hz``.

    A batch is sent when it holds ``max_samples``, or at the first sample that arrives ``max_latency_s``
    or more after its first one (:meth:`musclemon.acquisition.service.Acquisition.step`), so
    min(max_samples, ⌊rate · latency⌋ + 1): 10 at 100 Hz with the defaults, 9 at 80 Hz. The benchmarks
    batch their simulated beds with it, so that they measure the batches the acquisition sends."""
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    return max(1, min(max_samples, math.floor(rate_hz * max_latency_s + 1e-9) + 1))


@dataclass
class AcquisitionConfig:
    """Everything :func:`run` needs (built by :func:`main` from the flags; tests build it directly)."""

    ward: str
    bed: str
    port: str
    setup_path: Path
    zenoh_config: Any
    baud: int = DEFAULT_BAUD
    rate_hz: float | None = None
    batch_max_samples: int = DEFAULT_BATCH_MAX_SAMPLES
    batch_max_latency_s: float = DEFAULT_BATCH_MAX_LATENCY_MS / 1e3
    cache_s: float = DEFAULT_CACHE_S
    heartbeat_s: float = 0.5
    status_period_s: float = 1.0
    retare_window_s: float = 1.0
    retare_max_spread_n: float = 2.0
    stall_s: float = 2.0
    garbage_timeout_s: float = 3.0
    backoff_max_s: float = 2.0
    port_globs: tuple[str, ...] = DEFAULT_PORT_GLOBS
    device_id: str | None = None
    probe_timeout_s: float = 2.5
    autobaud: bool = True
    state_dir: Path | None = None  # None: musclemon.acquisition.setup_store.default_state_dir()
    instance: str = field(default_factory=default_instance)
    mode: str = "live"
    expected_rate_hz: float = 80.0
