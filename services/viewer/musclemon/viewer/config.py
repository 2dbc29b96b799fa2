"""The viewer's settings, built from the flags by :func:`musclemon.viewer.main.config_from_args`.

Plain dataclasses, importable without rerun or zenoh (``musclemon viewer --help`` loads neither).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from musclemon.viewer.alarms import AlarmSettings

DEFAULT_WEB_PORT = 9090
DEFAULT_GRPC_PORT = 9876
DEFAULT_BIND = "127.0.0.1"


@dataclass(frozen=True)
class RecorderSettings:
    """Rates in Hz (≤ 0: every sample), periods in seconds."""

    overview_rate_hz: float = 5.0
    detail_rate_hz: float = 20.0  # the browser ingests every series, shown or not (docs/benchmarks.md)
    arm_rate_hz: float = 2.0
    flush_period_s: float = 1.0
    detail_period_s: float = 1.0  # the detail tabs' series and the arm are sent this often


@dataclass(frozen=True)
class SinkPlan:
    """The sinks the flags ask for. Memory limits in rerun's syntax (``1GiB``, ``25%``)."""

    serve_web: bool = False
    bind: str = DEFAULT_BIND
    web_port: int = DEFAULT_WEB_PORT
    grpc_port: int = DEFAULT_GRPC_PORT
    server_memory_limit: str = "1GiB"
    spawn: bool = False
    spawn_port: int = 0
    viewer_memory_limit: str = "2GiB"
    connect: str | None = None
    save: Path | None = None
    save_footer: bool = True
    advertise_host: str | None = None  # host browsers use to reach the gRPC port (default: from bind)

    @property
    def any(self) -> bool:
        return self.serve_web or self.spawn or self.connect is not None or self.save is not None


@dataclass
class ViewerConfig:
    """Everything :func:`musclemon.viewer.main.run` needs. Times in seconds.

    ``beds`` None shows every bed of the ward as it appears; a list shows exactly those beds, from the
    start (a listed bed that never comes online raises ``bed_offline``).
    """

    ward: str
    zenoh_config: Any
    instance: str
    beds: list[str] | None = None
    sinks: SinkPlan = field(default_factory=SinkPlan)
    alarms: AlarmSettings = field(default_factory=AlarmSettings)
    recorder: RecorderSettings = field(default_factory=RecorderSettings)
    status_period_s: float = 2.0
    evaluate_period_s: float = 0.5
    tile_plots: int | None = None  # plots per overview tile (0, 1, 2); None: by the ward's size (blueprint)
    tile_period_s: float = 1.0  # tiles' numbers and data age are rewritten this often (only if changed)
    blueprint_debounce_s: float = 1.0
    forget_after_s: float = 600.0
    setup_timeout_s: float = 2.0
    setup_retry_s: float = 5.0  # a shown bed without a setup is asked for again this often
    queue_max: int = 50_000
    publish_alarms: bool = True
    application_id: str = "musclemon-viewer"
    recording_id: str | None = None
