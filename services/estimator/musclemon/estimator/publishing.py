"""The estimator's publishers: per bed its kinematics, muscles, summary, cue and status keys.

Outputs go through zenoh's AdvancedPublisher with a cache (``cache_batches`` messages per key),
sample-miss detection with heartbeat and publisher detection, so that the logger and the viewer can
recover what they missed during a blip, as they do from the acquisition (docs/adr/0072-estimator-bus-and-worker.md).
Status keys keep only their latest message in the cache: a late subscriber with history gets the
current status at once.

Only this module stamps the provenance fields of the header (``publish_time_ns``, ``source``).
"""

from __future__ import annotations

import time
from typing import Any

from google.protobuf.message import Message

from musclemon import keys
from musclemon.contract import topic_for_key
from musclemon.estimator.beds import Output
from musclemon.estimator.outputs import OUTPUT_STREAMS
from musclemon.keys import Stream
from musclemon.messages import codec

HEARTBEAT_S = 1.0
LAZY_STREAMS = frozenset({Stream.CUE})
"""Declared at a bed's first message on them: only a bed with a prescription has cues, and every
publisher costs each bed's arrival (its cache, miss detection and liveliness token)."""


def declare_publisher(session: Any, key: str, *, cache_messages: int) -> Any:
    """An AdvancedPublisher on ``key`` with the contract's encoding and a cache of ``cache_messages``."""
    import zenoh
    import zenoh.ext as zx

    encoding = zenoh.Encoding(topic_for_key(key).encoding)
    if cache_messages <= 0:
        return session.declare_publisher(key, encoding=encoding)
    return zx.declare_advanced_publisher(
        session,
        key,
        encoding=encoding,
        cache=zx.CacheConfig(max_samples=cache_messages),
        sample_miss_detection=zx.MissDetectionConfig(heartbeat=HEARTBEAT_S),
        publisher_detection=True,
    )


class BedPublishers:
    """The publishers of one bed's outputs (declared on the worker thread, never in a callback)."""

    def __init__(self, session: Any, ward: str, bed: str, *, source: str, cache_batches: int) -> None:
        self.source = source
        self._session, self._ward, self._bed, self._cache = session, ward, bed, cache_batches
        self._pubs = {stream: self._declare(stream) for stream in OUTPUT_STREAMS if stream not in LAZY_STREAMS}
        self._status = declare_publisher(session, keys.bed_status_key(ward, bed, "estimator"), cache_messages=1)

    def _declare(self, stream: Stream) -> Any:
        return declare_publisher(
            self._session, keys.bed_stream_key(self._ward, self._bed, stream), cache_messages=self._cache
        )

    def publish(self, out: Output) -> int:
        """Stamp and put one output; returns its publish time (UTC ns)."""
        pub = self._pubs.get(out.stream)
        if pub is None:  # a lazy stream's first message
            pub = self._pubs[out.stream] = self._declare(out.stream)
        t = time.time_ns()
        pub.put(out.payload(source=self.source, publish_time_ns=t))
        return t

    def publish_status(self, msg: Message) -> None:
        stamp_and_put(self._status, msg, self.source)

    def close(self) -> None:
        for p in [*self._pubs.values(), self._status]:
            try:
                p.undeclare()
            except Exception:  # already undeclared with the session
                pass


def stamp_and_put(publisher: Any, msg: Message, source: str) -> int:
    """Fill the header's provenance fields, encode and put; returns the publish time (UTC ns)."""
    t = time.time_ns()
    h = msg.header  # type: ignore[attr-defined]
    h.publish_time_ns = t
    h.source = source
    publisher.put(codec.encode(msg))
    return t
