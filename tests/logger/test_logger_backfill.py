"""The logger's book of holes waiting for a cache query: each asked once, settled with what came back."""

from __future__ import annotations

from musclemon.logger.backfill import BackfillBook
from musclemon.logger.gaps import Gap

KEY = "musclemon/w1/bed/2/raw"


def test_a_hole_is_asked_once_and_settled_with_what_came_back() -> None:
    book = BackfillBook()
    book.add(Gap(KEY, "acquisition/a", 10, 19))
    ((key, q),) = book.requests()
    assert key == KEY and book.requests() == [], "asked once"
    assert book.offer(KEY, "acquisition/a", 12) and book.offer(KEY, "acquisition/a", 13)
    assert not book.offer(KEY, "acquisition/a", 12), "a second copy is not needed"
    assert not book.offer(KEY, "acquisition/b", 14), "another source's batch 14 is not this hole's"
    assert not book.offer(KEY, "acquisition/a", 25), "outside the hole"
    (s,) = book.settle(KEY, q)
    assert s.recovered == 2
    assert [(g.first_seq, g.last_seq) for g in s.missing] == [(10, 11), (14, 19)]
    assert book.open_gaps == 0


def test_a_hole_found_while_its_key_is_queried_waits_for_the_next_query() -> None:
    book = BackfillBook()
    book.add(Gap(KEY, "s", 0, 0))
    ((_, q1),) = book.requests()
    book.add(Gap(KEY, "s", 5, 6))  # the first reply may predate these in the cache
    ((_, q2),) = book.requests()
    assert q2 != q1
    assert [s.gap.first_seq for s in book.settle(KEY, q1)] == [0]
    assert book.open_gaps == 1
    assert book.offer(KEY, "s", 5) and book.offer(KEY, "s", 6)
    (s,) = book.settle(KEY, q2)
    assert s.recovered == 2 and s.missing == []


def test_stopping_settles_every_open_hole() -> None:
    book = BackfillBook()
    book.add(Gap(KEY, "s", 3, 4))
    book.add(Gap(KEY + "x", "s", 7, 7))
    settled = book.settle_all()
    assert sorted(g.first_seq for s in settled for g in s.missing) == [3, 7] and book.open_gaps == 0


def test_only_a_few_cache_queries_are_out_at_once() -> None:
    book = BackfillBook(max_in_flight=2)
    for b in range(5):
        book.add(Gap(f"{KEY}{b}", "s", 1, 1))
    first = book.requests()
    assert len(first) == 2 and book.requests() == [], "the others wait"
    book.settle(*first[0])
    (nxt,) = book.requests()
    assert nxt[0] not in {k for k, _ in first}
    assert book.open_gaps == 4
