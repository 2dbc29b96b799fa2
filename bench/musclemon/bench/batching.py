"""How the benchmarks' simulated beds batch their samples: as the acquisition does, unless told otherwise."""

from __future__ import annotations

import argparse

from musclemon.acquisition.config import samples_per_batch
from musclemon.argtypes import positive_int


def add_batch_argument(p: argparse.ArgumentParser, flag: str = "--batch-samples") -> None:
    """The samples-per-raw-batch option; left out, :func:`resolve_batch` gives the acquisition's."""
    p.add_argument(
        flag,
        type=positive_int,
        default=None,
        help="samples per raw batch (default: what the acquisition's defaults send at --rate-hz, 10 at 100 Hz)",
    )


def resolve_batch(samples: int | None, rate_hz: float) -> int:
    """``samples`` if given, else the batch the acquisition sends at ``rate_hz`` with its defaults."""
    return samples if samples is not None else samples_per_batch(rate_hz)
