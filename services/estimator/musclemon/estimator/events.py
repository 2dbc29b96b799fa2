"""What the estimator's worker takes, in order: raw batches from the rings, the rest from callbacks."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class RawIn:
    """A raw batch taken from a ring; it arrived after ``arrived_after_s`` (monotonic s: the rings'
    previous drain, since a ring cannot tell when)."""

    key: str
    payload: bytes
    arrived_after_s: float


@dataclass(frozen=True, slots=True)
class SetupUpdate:
    """A Setup published on a bed's setup key."""

    key: str
    payload: bytes


@dataclass(frozen=True, slots=True)
class SetupReply:
    """One reply to a setup query: the Setup's bytes, or None and the acquisition's error text."""

    bed: str
    payload: bytes | None
    error: str


@dataclass(frozen=True, slots=True)
class SetupDone:
    """A setup query ended (after its replies, or at its timeout)."""

    bed: str


@dataclass(frozen=True, slots=True)
class Alive:
    """An acquisition's liveliness token appeared (True) or went away (False)."""

    key: str
    alive: bool


Event = RawIn | SetupUpdate | SetupReply | SetupDone | Alive
"""What the worker takes, in order: raw batches from the rings, the rest from the callbacks' queue."""
