"""The acquisition's setup and commands: answering setup queries, a pushed setup, a re-tare over the bus.

Queries wait in zenoh's FIFO channels (:class:`~musclemon.acquisition.publisher.BedBus`); the
acquisition's one thread answers them between serial reads (:meth:`BedCommands.serve`), never in a
callback. A re-tare collects the raw counts of ``retare_window_s`` and accepts them only at rest.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from musclemon import keys
from musclemon.acquisition.config import AcquisitionConfig
from musclemon.acquisition.publisher import BedBus
from musclemon.acquisition.setup_store import SetupStore
from musclemon.bus.service import Counters
from musclemon.errors import DecodeError, SetupError
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb

log = logging.getLogger("musclemon.acquisition")


@dataclass
class _Retare:
    query: Any
    deadline_ns: int
    counts: list[np.ndarray] = field(default_factory=list)


class BedCommands:
    """Setup and command queries of one bed, answered from the acquisition's thread."""

    def __init__(self, config: AcquisitionConfig, store: SetupStore, counters: Counters) -> None:
        self.cfg = config
        self.store = store
        self.counters = counters
        self.bus: BedBus | None = None
        self._retare: _Retare | None = None

    def note_counts(self, counts: np.ndarray) -> None:
        """Raw counts just read: kept while a re-tare collects them."""
        if self._retare is not None:
            self._retare.counts.append(counts)

    def serve(self, now: int) -> None:
        """Answer the waiting queries; finish a re-tare whose window is over."""
        self._serve_queries()
        self._retare_progress(now)

    def _setup_msg(self) -> pb.Setup:
        assert self.bus is not None
        return self.bus.setup_message(
            self.store.text, sha256=self.store.sha256, revision=self.store.revision, origin=self.store.origin
        )

    def announce_setup(self) -> None:
        assert self.bus is not None
        self.bus.publish_setup(self._setup_msg())

    def _serve_queries(self) -> None:
        bus = self.bus
        if bus is None:
            return
        while (q := bus.setup_queries.try_recv()) is not None:
            self._answer(q, self._setup_msg())
        while (q := bus.setup_cmd_queries.try_recv()) is not None:
            self._on_setup_command(q)
        while (q := bus.retare_queries.try_recv()) is not None:
            self._on_retare_command(q)

    def _answer(self, query: Any, msg: Any) -> None:
        assert self.bus is not None
        try:
            self.bus.reply(query, msg)
        except Exception as exc:  # the querier may be gone; never let that end the service
            self.counters.add("reply_errors")
            log.warning("reply on %s failed: %s", query.key_expr, exc)
        finally:
            query.drop()

    def _decode_request(self, query: Any, verb: str) -> pb.CommandRequest | None:
        payload = query.payload
        key = str(query.key_expr)
        try:
            if payload is None:
                raise DecodeError("query without a payload", key=key, expected=pb.CommandRequest.DESCRIPTOR.full_name)
            req = codec.decode(payload.to_bytes(), pb.CommandRequest, key=key)
            if req.verb != verb:
                raise DecodeError(f"verb {req.verb!r} sent to the {verb!r} command", key=key)
        except DecodeError as exc:
            self._refuse(query, str(exc), counter="decode_errors")
            return None
        return req

    def _refuse(self, query: Any, error: str, *, counter: str | None = None) -> None:
        """Answer a command with ``ok=False`` and ``error`` (counted in ``counter``, if one is named)."""
        if counter is not None:
            self.counters.add(counter)
        assert self.bus is not None
        self._answer(query, self.bus.command_reply(ok=False, error=error))

    def _on_setup_command(self, query: Any) -> None:
        req = self._decode_request(query, keys.Verb.SETUP.value)
        if req is None:
            return
        assert self.bus is not None
        origin = f"push from {req.header.source or 'unknown'}"
        try:
            new = self.store.accept(req.setup_toml, origin=origin)
        except SetupError as exc:
            self._refuse(query, "setup rejected: " + "; ".join(exc.problems), counter="setups_rejected")
            return
        except OSError as exc:
            self._refuse(query, f"cannot write {self.store.path}: {exc}", counter="setups_rejected")
            return
        self.counters.add("setups_accepted")
        self.announce_setup()
        detail = f"revision {self.store.revision}, saved to {self.store.path}"
        if new.loadcell is None:
            detail += "; warning: no [loadcell] calibration, forces will be NaN"
        for w in new.warnings:
            detail += f"; warning: {w}"
        self._answer(query, self.bus.command_reply(ok=True, detail=detail))

    def _on_retare_command(self, query: Any) -> None:
        req = self._decode_request(query, keys.Verb.RETARE.value)
        if req is None:
            return
        if self._retare is not None:
            self._refuse(query, "a re-tare is already running")
        elif self.store.setup.loadcell is None:
            self._refuse(query, "no [loadcell] calibration to re-tare: run musclemon calibrate loadcell first")
        else:
            self._retare = _Retare(query, time.monotonic_ns() + int(self.cfg.retare_window_s * 1e9))

    def _retare_progress(self, now: int) -> None:
        rt = self._retare
        if rt is None or now < rt.deadline_ns:
            return
        self._retare = None
        assert self.bus is not None
        counts = np.concatenate(rt.counts) if rt.counts else np.zeros(0)
        lc = self.store.setup.loadcell
        window = f"{self.cfg.retare_window_s:g} s"
        if lc is None:
            self._refuse(rt.query, "the load-cell calibration was removed")
            return
        if counts.size < 3:
            error = f"only {counts.size} samples in {window}: is the device connected?"
            self._refuse(rt.query, error, counter="retares_rejected")
            return
        spread_n = float(np.ptp(counts)) / abs(lc.scale_counts_per_n)
        if spread_n > self.cfg.retare_max_spread_n:
            self._refuse(
                rt.query,
                f"band not at rest: force varied by {spread_n:.2f} N over {window}"
                f" (limit {self.cfg.retare_max_spread_n:g} N); nothing changed",
                counter="retares_rejected",
            )
            return
        mean = float(counts.mean())
        old = lc.offset_counts
        try:
            self.store.retare(mean, origin="retare over the bus")
        except (SetupError, OSError) as exc:
            self._refuse(rt.query, str(exc), counter="retares_rejected")
            return
        self.counters.add("retares")
        self.announce_setup()
        detail = (
            f"offset {old:.1f} -> {mean:.1f} counts (n={counts.size}, spread {spread_n:.3f} N),"
            f" revision {self.store.revision}"
        )
        self._answer(rt.query, self.bus.command_reply(ok=True, detail=detail))
