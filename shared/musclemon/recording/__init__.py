"""MCAP recordings of the bus: one channel per key, protobuf schemas, self-describing metadata.

- :mod:`musclemon.recording.writer`: :class:`RecordingWriter`, zstd chunks bounded in size and time.
- :mod:`musclemon.recording.reader`: :func:`read_messages`, :func:`scan`, :func:`recover` (seeking for
  finished files, non-seeking with ``log_time_order=False`` for files of a killed writer).
- :mod:`musclemon.recording.naming`: file names with the ward and the UTC start time.
- :mod:`musclemon.recording.policy`: the ward's recording policy (which streams are written in full).
- :mod:`musclemon.recording.estimates`: :func:`read_with_estimates`, the estimates a policy left out
  recomputed on reading (docs/adr/0091-recording-policy.md).
- :mod:`musclemon.recording.cues`: :func:`read_cues`, the set-end cues of a recording, raised and cleared.

Decisions: docs/adr/0050-mcap-recording-format.md.
"""

from musclemon.recording.cues import RecordedCue, read_cues
from musclemon.recording.naming import parse_recording_name, recording_name
from musclemon.recording.reader import (
    RecordedMessage,
    RecordingInfo,
    message_class_for,
    read_messages,
    read_metadata,
    recover,
    scan,
)
from musclemon.recording.writer import (
    METADATA_NAME,
    SETUP_METADATA_PREFIX,
    RecordingWriter,
)

__all__ = [
    "METADATA_NAME",
    "SETUP_METADATA_PREFIX",
    "RecordedCue",
    "RecordedMessage",
    "RecordingInfo",
    "RecordingWriter",
    "message_class_for",
    "parse_recording_name",
    "read_cues",
    "read_messages",
    "read_metadata",
    "recording_name",
    "recover",
    "scan",
]
