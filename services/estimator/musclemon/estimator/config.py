"""What the estimator runs with: :class:`EstimatorConfig` and the model chain it builds per bed."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from musclemon.estimator.beds import ChainFactory


def real_chain_factory(setup: Any, nominal_rate_hz: float | None = None) -> Any:
    """The model chain of one bed: ``musclemon.model.chain.BedChain`` at the device's nominal rate.

    ``nominal_rate_hz`` None (no raw batch seen yet) builds it at the chain's default rate; the bed
    rebuilds it when the first batch tells the real rate.
    """
    from musclemon.model.chain import BedChain

    if nominal_rate_hz is None:
        return BedChain(setup)
    return BedChain(setup, nominal_rate_hz=nominal_rate_hz)


@dataclass
class EstimatorConfig:
    """Everything :func:`run` needs (times in seconds, sizes in messages).

    ``beds`` None serves every bed of the ward; a list serves only those (a shard).
    ``chain_factory`` None uses :func:`real_chain_factory`.
    """

    ward: str
    zenoh_config: Any
    instance: str
    beds: list[str] | None = None
    status_period_s: float = 2.0
    history_batches: int = 5
    queue_max_batches: int = 20_000
    max_pending_batches: int = 50
    setup_timeout_s: float = 2.0
    setup_retry_s: float = 5.0
    forget_after_s: float = 300.0
    cache_batches: int = 100
    gil_switch_interval_s: float | None = None
    gather_s: float = 0.008
    stacked: bool = True
    chain_factory: ChainFactory | None = field(default=None, repr=False)
