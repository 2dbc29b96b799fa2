"""The live EJAEM of several beds in one round: :func:`process_many` (the estimator's entry, through
:func:`process_round`, which also gives the round's rows).

One call of the kernel (:func:`musclemon.ejaem.kernel.step`) over the rows of every bed's batch, each
row with its own bed's constants; each bed gets what its own
:meth:`EjaemStream.process <musclemon.ejaem.stream.EjaemStream.process>` gives, bit for bit, whatever
the other beds of the round (tests/shared/ejaem/test_ejaem_stream.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from musclemon.ejaem.kernel import Batch, step
from musclemon.ejaem.stream import EjaemResult, EjaemStream, checked_batch
from musclemon.errors import ModelError

BatchIn = tuple[np.ndarray, np.ndarray, np.ndarray, "np.ndarray | None"]
"""(seq, t_device_ns, force_n, gap_before) of one batch, as :meth:`EjaemStream.process` takes them."""


def process_many(streams: Sequence[EjaemStream], batches: Sequence[BatchIn]) -> list[EjaemResult | Exception]:
    """``[stream.process(*batch) for each bed]`` in one :func:`~musclemon.ejaem.kernel.step`, bit for bit.

    Parameters
    ----------
    streams : the beds' EJAEM streams. A stream listed more than once has its batches processed in
        order (one round per repetition).
    batches : per stream, (seq, t_device_ns, force_n, gap_before) of its batch.

    Returns
    -------
    list
        Per stream its :class:`EjaemResult`, or the :class:`~musclemon.errors.ModelError` its
        malformed batch raised (the others are unaffected).

    Raises
    ------
    ValueError
        When there are not as many batches as streams (before any stream is touched).
    """
    return process_round(streams, batches)[0]


def process_round(
    streams: Sequence[EjaemStream], batches: Sequence[BatchIn]
) -> tuple[list[EjaemResult | Exception], EjaemResult | None]:
    """:func:`process_many`, and the round's rows: every stream's result one after the other (theirs are
    views of it) when all came from one kernel call, for a caller that goes on over the rows (the live
    chain's muscle model); None when not (a malformed batch, a stream listed twice, an empty batch)."""
    if len(streams) != len(batches):
        raise ValueError(f"{len(streams)} streams for {len(batches)} batches")
    out: list[EjaemResult | Exception | None] = [None] * len(streams)
    todo: list[int] = []
    checked: list[Batch] = []
    for k, batch in enumerate(batches):
        try:
            checked.append(checked_batch(*batch))
            todo.append(k)
        except ModelError as exc:  # this bed's failure only
            out[k] = exc
    rows: EjaemResult | None = None
    whole = len(todo) == len(streams)
    while todo:  # one round, or more when a stream is listed twice (its batches in order)
        if len({id(streams[k]) for k in todo}) == len(todo):  # each stream once: one round
            group, now, todo = todo, checked, []
        else:
            whole = False
            seen: set[int] = set()
            first, later = [], []
            for i, k in enumerate(todo):
                (later if id(streams[k]) in seen else first).append(i)
                seen.add(id(streams[k]))
            group, now = [todo[i] for i in first], [checked[i] for i in first]
            todo, checked = [todo[i] for i in later], [checked[i] for i in later]
        try:
            results, states, rows = step([streams[k].constants for k in group], [streams[k].state for k in group], now)
        except Exception:  # find the bed it was: each alone, so the others get their results
            whole = False
            results, states = [], []
            for k, batch in zip(group, now, strict=True):
                try:
                    (res,), (st,), _ = step((streams[k].constants,), (streams[k].state,), (batch,))
                except Exception as exc:
                    res, st = exc, streams[k].state
                results.append(res)
                states.append(st)
        for k, res, st in zip(group, results, states, strict=True):
            streams[k].state = st
            out[k] = res
    return out, (rows if whole else None)  # type: ignore[return-value]
