"""Which beds' setups a recording still lacks, and when to ask their acquisition for them again.

A file is recomputable only if it holds the setup of every bed whose messages it holds (the
``setup/<bed>`` metadata). The logger asks for all setups once at start, but that one query can
miss: the router may not have told the new session of the acquisitions' queryables yet, or its
reply may come after a short-lived logger stopped. So every bed seen without its setup is asked for
on its own key, again every ``retry_s`` while its messages keep coming, as the estimator and the
viewer do; a file closed without a bed's setup gets a ``setup_missing`` event naming the bed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from musclemon.messages import musclemon_pb2 as pb


@dataclass
class SetupBook:
    """The latest setup of each bed, and the beds seen (in the open file, since their last query)
    without one. Times are monotonic nanoseconds, handed in by the caller."""

    retry_ns: int
    setups: dict[str, pb.Setup] = field(default_factory=dict)
    in_file: set[str] = field(default_factory=set)  # beds with messages in the open file
    _seen_unknown: set[str] = field(default_factory=set)  # seen without a setup since their last query
    _next_ask_ns: dict[str, int] = field(default_factory=dict)

    def saw(self, bed: str) -> None:
        """A message of ``bed`` is going into the open file."""
        self.in_file.add(bed)
        if bed not in self.setups:
            self._seen_unknown.add(bed)

    def got(self, bed: str, msg: pb.Setup) -> bool:
        """``bed``'s setup came; True when it is new or changed (its metadata is then to be written)."""
        old = self.setups.get(bed)
        self.setups[bed] = msg
        self._seen_unknown.discard(bed)
        self._next_ask_ns.pop(bed, None)
        return old is None or old.sha256 != msg.sha256 or old.revision != msg.revision

    def due(self, now_ns: int) -> list[str]:
        """The beds to ask now: seen without a setup, first at once, then every ``retry_ns``."""
        beds = sorted(b for b in self._seen_unknown if self._next_ask_ns.get(b, 0) <= now_ns)
        for b in beds:
            self._seen_unknown.discard(b)
            self._next_ask_ns[b] = now_ns + self.retry_ns
        return beds

    def missing_in_file(self) -> list[str]:
        """The beds whose messages are in the open file but whose setup is not."""
        return sorted(self.in_file - self.setups.keys())

    def new_file(self) -> None:
        self.in_file.clear()
