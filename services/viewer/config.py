"""The viewer's settings, built from the flags by :func:`musclemon.viewer.main.config_from_args`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from musclemon.viewer.alarms import AlarmSettings
from musclemon.viewer.ingest import RecorderSettings
from musclemon.viewer.sinks import SinkPlan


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
    blueprint_debounce_s: float = 1.0
    forget_after_s: float = 600.0
    setup_timeout_s: float = 2.0
    queue_max: int = 50_000
    publish_alarms: bool = True
    application_id: str = "musclemon-viewer"
    recording_id: str | None = None
