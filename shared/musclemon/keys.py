"""The key space: the one module that builds and parses every zenoh key of musclemon.

Layout (each ``<id>`` validated by :func:`musclemon.ids.validate_id`)::

    musclemon/<ward>/bed/<bed>/<stream>                 raw, setup, kinematics, muscles, summary, alarm, cue
    musclemon/<ward>/bed/<bed>/status/<service>         per-bed status of one service
    musclemon/<ward>/bed/<bed>/alive/<service>          liveliness token of a bed's service
    musclemon/<ward>/bed/<bed>/cmd/<verb>               queryable commands (retare, setup)
    musclemon/<ward>/svc/<service>/<instance>/status    health of a service instance
    musclemon/<ward>/svc/<service>/<instance>/alive     liveliness token of a service instance
    musclemon/<ward>/svc/<service>/<instance>/event     events a service records (gaps, file rotation)

The ``bed``/``svc`` chunk keeps the two kinds apart, so access control can give a bed host exactly
``musclemon/<ward>/bed/<its bed>/**`` (docs/adr/0002-key-space.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from musclemon.errors import KeyParseError
from musclemon.ids import validate_id

ROOT = "musclemon"


class Stream(StrEnum):
    """Per-bed data streams, one message type each (see :mod:`musclemon.contract`)."""

    RAW = "raw"
    SETUP = "setup"
    KINEMATICS = "kinematics"
    MUSCLES = "muscles"
    SUMMARY = "summary"
    ALARM = "alarm"
    CUE = "cue"


class Verb(StrEnum):
    """Commands a bed's acquisition answers as a queryable."""

    RETARE = "retare"
    SETUP = "setup"


_BED = "bed"
_SVC = "svc"


def _bed_prefix(ward: str, bed: str) -> str:
    return f"{ROOT}/{validate_id(ward, what='ward')}/{_BED}/{validate_id(bed, what='bed')}"


def bed_stream_key(ward: str, bed: str, stream: Stream | str) -> str:
    """Key of one bed's data stream, e.g. ``musclemon/w1/bed/3/raw``."""
    return f"{_bed_prefix(ward, bed)}/{Stream(stream).value}"


def raw_key(ward: str, bed: str) -> str:
    return bed_stream_key(ward, bed, Stream.RAW)


def setup_key(ward: str, bed: str) -> str:
    return bed_stream_key(ward, bed, Stream.SETUP)


def kinematics_key(ward: str, bed: str) -> str:
    return bed_stream_key(ward, bed, Stream.KINEMATICS)


def muscles_key(ward: str, bed: str) -> str:
    return bed_stream_key(ward, bed, Stream.MUSCLES)


def summary_key(ward: str, bed: str) -> str:
    return bed_stream_key(ward, bed, Stream.SUMMARY)


def alarm_key(ward: str, bed: str) -> str:
    return bed_stream_key(ward, bed, Stream.ALARM)


def cue_key(ward: str, bed: str) -> str:
    """The estimator's set-end cues of one bed (docs/adr/0094-set-end-cues.md)."""
    return bed_stream_key(ward, bed, Stream.CUE)


def bed_status_key(ward: str, bed: str, service: str) -> str:
    return f"{_bed_prefix(ward, bed)}/status/{validate_id(service, what='service')}"


def bed_alive_key(ward: str, bed: str, service: str) -> str:
    return f"{_bed_prefix(ward, bed)}/alive/{validate_id(service, what='service')}"


def command_key(ward: str, bed: str, verb: Verb | str) -> str:
    return f"{_bed_prefix(ward, bed)}/cmd/{Verb(verb).value}"


def _svc_prefix(ward: str, service: str, instance: str) -> str:
    return (
        f"{ROOT}/{validate_id(ward, what='ward')}/{_SVC}/{validate_id(service, what='service')}"
        f"/{validate_id(instance, what='instance')}"
    )


def service_status_key(ward: str, service: str, instance: str) -> str:
    return f"{_svc_prefix(ward, service, instance)}/status"


def service_alive_key(ward: str, service: str, instance: str) -> str:
    return f"{_svc_prefix(ward, service, instance)}/alive"


def service_event_key(ward: str, service: str, instance: str) -> str:
    return f"{_svc_prefix(ward, service, instance)}/event"


# ---- selectors (key expressions with wildcards) --------------------------------------------------


def ward_expr(ward: str) -> str:
    """Everything of one ward."""
    return f"{ROOT}/{validate_id(ward, what='ward')}/**"


def all_wards_expr() -> str:
    return f"{ROOT}/**"


def bed_expr(ward: str, bed: str) -> str:
    """Everything of one bed."""
    return f"{_bed_prefix(ward, bed)}/**"


def stream_expr(ward: str, stream: Stream | str, bed: str | None = None) -> str:
    """One stream of one bed, or of every bed of the ward when ``bed`` is None."""
    b = "*" if bed is None else validate_id(bed, what="bed")
    return f"{ROOT}/{validate_id(ward, what='ward')}/{_BED}/{b}/{Stream(stream).value}"


def bed_alive_expr(ward: str, service: str = "*", bed: str | None = None) -> str:
    b = "*" if bed is None else validate_id(bed, what="bed")
    s = service if service == "*" else validate_id(service, what="service")
    return f"{ROOT}/{validate_id(ward, what='ward')}/{_BED}/{b}/alive/{s}"


def bed_status_expr(ward: str, service: str = "*") -> str:
    s = service if service == "*" else validate_id(service, what="service")
    return f"{ROOT}/{validate_id(ward, what='ward')}/{_BED}/*/status/{s}"


def service_expr(ward: str, service: str) -> str:
    """Everything of one service in the ward: status, alive and event of every instance."""
    return f"{ROOT}/{validate_id(ward, what='ward')}/{_SVC}/{validate_id(service, what='service')}/**"


def command_expr(ward: str, bed: str | None = None) -> str:
    """Every command queryable of one bed, or of every bed of the ward when ``bed`` is None."""
    b = "*" if bed is None else validate_id(bed, what="bed")
    return f"{ROOT}/{validate_id(ward, what='ward')}/{_BED}/{b}/cmd/**"


def adv_expr(expr: str) -> str:
    """The zenoh ``@adv`` keys (AdvancedPublisher caches, heartbeats, liveliness) under a selector.

    ``**`` does not match chunks that begin with ``@``, so access rules for ``musclemon/w/bed/3/**``
    need this companion to allow the cache queries that make streams loss-free.
    """
    if expr.endswith("/**"):
        return f"{expr[: -len('/**')]}/**/@adv/**"
    return f"{expr}/@adv/**"


def service_alive_expr(ward: str, service: str = "*") -> str:
    s = service if service == "*" else validate_id(service, what="service")
    return f"{ROOT}/{validate_id(ward, what='ward')}/{_SVC}/{s}/*/alive"


def service_status_expr(ward: str, service: str = "*") -> str:
    s = service if service == "*" else validate_id(service, what="service")
    return f"{ROOT}/{validate_id(ward, what='ward')}/{_SVC}/{s}/*/status"


# ---- parsing -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ParsedKey:
    """The parts of a concrete musclemon key. ``kind`` is one of the names below."""

    ward: str
    kind: str  # "stream" | "bed_status" | "bed_alive" | "command" | "service_status" | ...
    bed: str | None = None
    stream: Stream | None = None
    service: str | None = None
    instance: str | None = None
    verb: Verb | None = None


def parse_key(key: str) -> ParsedKey:
    """Parse a concrete key (no wildcards) back into its parts, or raise :class:`KeyParseError`."""
    parts = str(key).split("/")
    if len(parts) < 4 or parts[0] != ROOT:
        raise KeyParseError(f"key {key!r} is not in the {ROOT}/<ward>/... key space")
    try:
        ward = validate_id(parts[1], what="ward")
        if parts[2] == _BED and len(parts) >= 5:
            bed = validate_id(parts[3], what="bed")
            rest = parts[4:]
            if len(rest) == 1:
                try:
                    return ParsedKey(ward, "stream", bed=bed, stream=Stream(rest[0]))
                except ValueError:
                    raise KeyParseError(f"key {key!r}: unknown stream {rest[0]!r}") from None
            if len(rest) == 2 and rest[0] in ("status", "alive"):
                return ParsedKey(ward, f"bed_{rest[0]}", bed=bed, service=validate_id(rest[1], what="service"))
            if len(rest) == 2 and rest[0] == "cmd":
                try:
                    return ParsedKey(ward, "command", bed=bed, verb=Verb(rest[1]))
                except ValueError:
                    raise KeyParseError(f"key {key!r}: unknown command {rest[1]!r}") from None
        if parts[2] == _SVC and len(parts) == 6 and parts[5] in ("status", "alive", "event"):
            return ParsedKey(
                ward,
                f"service_{parts[5]}",
                service=validate_id(parts[3], what="service"),
                instance=validate_id(parts[4], what="instance"),
            )
    except KeyParseError:
        raise
    except ValueError as exc:  # InvalidIdError
        raise KeyParseError(f"key {key!r}: {exc}") from None
    raise KeyParseError(f"key {key!r} does not match any musclemon key pattern")
