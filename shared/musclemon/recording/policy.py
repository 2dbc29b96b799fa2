"""The recording policy of a ward: which streams a logger writes in full, written into each file.

Two policies (docs/adr/0091-recording-policy.md):

- ``recompute`` (the default): the raw streams, setups, summaries, alarms, status and events in full; the
  per-sample estimates (kinematics, muscles) are left out. They are a deterministic function of the raw
  stream, the setup and the model version, and readers recompute them
  (:mod:`musclemon.recording.estimates`).
- ``full``: every stream as the bus carried it (what every logger wrote before this policy existed).

The policy goes into the file's ``musclemon`` metadata record (:data:`POLICY_KEY`, :data:`OMITTED_KEY`), so a
reader knows what it must recompute; a file without it (older loggers) is ``full``.
"""

from __future__ import annotations

from collections.abc import Iterable
from enum import StrEnum

from musclemon import keys
from musclemon.errors import KeyParseError, RecordingError


class EstimatePolicy(StrEnum):
    """How a recording keeps the estimator's per-sample outputs."""

    FULL = "full"
    RECOMPUTE = "recompute"


DEFAULT_POLICY = EstimatePolicy.RECOMPUTE
ESTIMATE_STREAMS: tuple[keys.Stream, ...] = (keys.Stream.KINEMATICS, keys.Stream.MUSCLES)
"""The streams a reader can recompute from raw, setup and model (the summaries are kept: they are small)."""
POLICY_KEY = "record_estimates"
"""Key of the policy in the file's ``musclemon`` metadata record."""
OMITTED_KEY = "streams_omitted"
"""Key of the comma-separated stream names the policy left out (empty for ``full``)."""


def parse_policy(text: str, *, where: str = "--record-estimates") -> EstimatePolicy:
    """The policy named ``text``; :class:`RecordingError` naming ``where`` and the choices if unknown."""
    try:
        return EstimatePolicy(text.strip().lower())
    except ValueError:
        choices = ", ".join(p.value for p in EstimatePolicy)
        raise RecordingError(f"{where}: unknown recording policy {text!r} (choose {choices})") from None


def omitted_streams(policy: EstimatePolicy) -> tuple[keys.Stream, ...]:
    """The streams ``policy`` does not write."""
    return ESTIMATE_STREAMS if policy is EstimatePolicy.RECOMPUTE else ()


def records_key(policy: EstimatePolicy, key: str) -> bool:
    """True if a logger with ``policy`` writes messages of ``key`` (keys outside the contract: True, so
    the logger's own checks name them)."""
    if policy is EstimatePolicy.FULL:
        return True
    try:
        parsed = keys.parse_key(key)
    except KeyParseError:
        return True
    return not (parsed.kind == "stream" and parsed.stream in omitted_streams(policy))


def policy_metadata(policy: EstimatePolicy) -> dict[str, str]:
    """What a logger adds to the ``musclemon`` metadata record of each file."""
    return {POLICY_KEY: policy.value, OMITTED_KEY: ",".join(s.value for s in omitted_streams(policy))}


def policy_of(metadata: Iterable[tuple[str, dict[str, str]]], *, path: object = "") -> EstimatePolicy:
    """The policy a file was recorded with, from its metadata records (``full`` if it names none)."""
    from musclemon.recording.writer import METADATA_NAME

    for name, data in metadata:
        if name == METADATA_NAME and POLICY_KEY in data:
            return parse_policy(data[POLICY_KEY], where=f"{path}: metadata {METADATA_NAME}.{POLICY_KEY}")
    return EstimatePolicy.FULL
