"""Gaps the logger tries to fill from the publishers' caches before it calls them lost.

Zenoh's AdvancedSubscriber fills holes from a publisher's cache, but not in every order of events:
when a publisher's declarations reach the router after the logger's history query (a router restart
with a logger restart soon after, on a loaded host) the late-publisher history is answered after
live samples were delivered and is dropped, so a hole stays (docs/reliability.md). The messages carry
their own counter (``header.batch_seq`` per key and source), so the logger sees the exact hole
(:mod:`musclemon.logger.gaps`); this book keeps it open, has the service ask the key's caches once
(``<key>/@adv/**``, every cached message of every publisher on the key), takes the replies that fall
in the hole and, when the query ends, reports what is still missing as lost for good.

Pure bookkeeping (no zenoh, no clock): the service runs the queries (docs/adr/0083-logger-backfill.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from musclemon.logger.gaps import Gap


@dataclass
class _Open:
    gap: Gap
    query: int | None = None  # the query that will settle it (None: not asked yet)
    filled: set[int] = field(default_factory=set)


@dataclass(frozen=True)
class Settled:
    """A gap after its query: how many of its messages came back, and the ranges still missing."""

    gap: Gap
    recovered: int
    missing: list[Gap]


MAX_IN_FLIGHT = 4
"""Cache queries out at once by default (each fetches a whole cache)."""


class BackfillBook:
    """Open gaps by key; each asked for once in a query of its key's caches."""

    def __init__(self, *, max_in_flight: int = MAX_IN_FLIGHT) -> None:
        self._open: dict[str, list[_Open]] = {}
        self._next_query = 0
        self._in_flight: set[int] = set()
        self.max_in_flight = max(1, int(max_in_flight))

    def add(self, gap: Gap) -> None:
        self._open.setdefault(gap.key, []).append(_Open(gap))

    def requests(self) -> list[tuple[str, int]]:
        """(key, query id) of the queries to send now: one per key with gaps not yet asked for, at most
        ``max_in_flight`` out at once (a router restart can open a hole in every stream of a ward: each
        query fetches a whole cache, so they go a few at a time; the others wait their turn).

        A gap found while its key's query is out waits for the next one: the reply may have been made
        before the gap's messages were in the cache.
        """
        out = []
        for key, gaps in self._open.items():
            if len(self._in_flight) >= self.max_in_flight:
                break
            new = [g for g in gaps if g.query is None]
            if new:
                qid = self._next_query
                self._next_query += 1
                self._in_flight.add(qid)
                for g in new:
                    g.query = qid
                out.append((key, qid))
        return out

    def offer(self, key: str, source: str, batch_seq: int) -> bool:
        """A cached message came back: True when it fills an open hole (write it), False when not needed."""
        for g in self._open.get(key, ()):
            gap = g.gap
            if gap.source == source and gap.first_seq <= batch_seq <= gap.last_seq and batch_seq not in g.filled:
                g.filled.add(batch_seq)
                return True
        return False

    def settle(self, key: str, query: int) -> list[Settled]:
        """The query ``query`` of ``key`` ended: its gaps are closed with what came back."""
        self._in_flight.discard(query)
        gaps = self._open.get(key, [])
        done = [g for g in gaps if g.query == query]
        rest = [g for g in gaps if g.query != query]
        if rest:
            self._open[key] = rest
        else:
            self._open.pop(key, None)
        return [_settled(g) for g in done]

    def settle_all(self) -> list[Settled]:
        """Stopping: every open gap is closed with what came back so far."""
        out = [_settled(g) for gaps in self._open.values() for g in gaps]
        self._open.clear()
        self._in_flight.clear()
        return out

    @property
    def open_gaps(self) -> int:
        return sum(len(g) for g in self._open.values())


def _settled(g: _Open) -> Settled:
    gap = g.gap
    missing: list[Gap] = []
    nxt = gap.first_seq  # first batch_seq not yet accounted for
    for s in sorted(g.filled):  # the holes between the messages that came back
        if s > nxt:
            missing.append(Gap(gap.key, gap.source, nxt, s - 1))
        nxt = s + 1
    if nxt <= gap.last_seq:
        missing.append(Gap(gap.key, gap.source, nxt, gap.last_seq))
    return Settled(gap, len(g.filled), missing)
