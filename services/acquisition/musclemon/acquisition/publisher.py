"""Everything one bed's acquisition declares on the bus, in one context manager.

* raw batches: ``zenoh.ext`` AdvancedPublisher on :func:`musclemon.keys.raw_key` with a cache of at
  least ``cache_s`` seconds of samples, sample-miss detection (heartbeat) and publisher detection,
  reliable and with blocking congestion control, so the logger's AdvancedSubscriber recovers what a
  network blip cost it (docs/adr/0042-acquisition-on-the-bus.md);
* the liveliness token ``bed_alive_key(ward, bed, "acquisition")``;
* status on ``bed_status_key(ward, bed, "acquisition")``;
* the setup: a queryable on ``setup_key`` and a put on every accepted change;
* command queryables on ``command_key(..., Verb.RETARE)`` and ``command_key(..., Verb.SETUP)``.

Queries arrive on FIFO channels and are answered from the service's loop: no zenoh call and no
blocking happens inside a zenoh callback.
"""

from __future__ import annotations

import math
from contextlib import ExitStack
from typing import Any

import zenoh
import zenoh.ext

from musclemon import keys
from musclemon.contract import COMMAND_REPLY, KIND_TOPICS, STREAM_TOPICS
from musclemon.keys import Stream, Verb
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb

SERVICE = "acquisition"
QUERY_CHANNEL_SIZE = 64


def cache_messages(cache_s: float, rate_hz: float, batch_max_samples: int, batch_max_latency_s: float) -> int:
    """Messages the publisher cache must hold for ``cache_s`` seconds of samples.

    A batch closes at ``batch_max_samples`` or after ``batch_max_latency_s``, whichever comes first,
    so at most ``max(rate / batch, 1 / latency)`` messages are published per second (plus one per
    flush at a session change, covered by the 10 % margin).
    """
    per_s = max(rate_hz / max(1, batch_max_samples), 1.0 / max(batch_max_latency_s, 1e-3))
    return max(16, math.ceil(cache_s * per_s * 1.1))


class BedBus:
    """The declarations of one bed's acquisition on an open session.

    Parameters
    ----------
    session : zenoh.Session
    ward, bed : str
        Validated ids.
    instance : str
        This process's instance id (``source`` of the messages).
    cache_samples : int
        Messages kept by the AdvancedPublisher cache (see :func:`cache_messages`).
    heartbeat_s : float
        Period of the sample-miss heartbeat, s.
    mode : int
        GenerationMode of published messages.
    """

    def __init__(
        self,
        session: Any,
        *,
        ward: str,
        bed: str,
        instance: str,
        cache_samples: int,
        heartbeat_s: float = 0.5,
        mode: int = pb.GENERATION_MODE_LIVE,
    ) -> None:
        self.session = session
        self.ward = ward
        self.bed = bed
        self.instance = instance
        self.source = f"{SERVICE}/{instance}"
        self.cache_samples = int(cache_samples)
        self.heartbeat_s = float(heartbeat_s)
        self.mode = mode
        self.raw_key = keys.raw_key(ward, bed)
        self.setup_key = keys.setup_key(ward, bed)
        self.status_key = keys.bed_status_key(ward, bed, SERVICE)
        self.alive_key = keys.bed_alive_key(ward, bed, SERVICE)
        self.retare_key = keys.command_key(ward, bed, Verb.RETARE)
        self.setup_cmd_key = keys.command_key(ward, bed, Verb.SETUP)
        self._stack = ExitStack()
        self._raw_seq = 0
        self._setup_seq = 0
        self._status_seq = 0

    def __enter__(self) -> BedBus:
        s = self.session
        st = self._stack
        self.raw_pub = st.enter_context(
            zenoh.ext.declare_advanced_publisher(
                s,
                self.raw_key,
                encoding=STREAM_TOPICS[Stream.RAW].encoding,
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
                express=True,  # hand each batch to the link at once: batches are already batches
                cache=zenoh.ext.CacheConfig(self.cache_samples),
                sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=self.heartbeat_s),
                publisher_detection=True,
            )
        )
        self.status_pub = st.enter_context(
            s.declare_publisher(self.status_key, encoding=KIND_TOPICS["bed_status"].encoding)
        )
        self.setup_pub = st.enter_context(
            s.declare_publisher(
                self.setup_key,
                encoding=STREAM_TOPICS[Stream.SETUP].encoding,
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
        )
        self.setup_queries = st.enter_context(
            s.declare_queryable(self.setup_key, zenoh.handlers.FifoChannel(QUERY_CHANNEL_SIZE))
        )
        self.retare_queries = st.enter_context(
            s.declare_queryable(self.retare_key, zenoh.handlers.FifoChannel(QUERY_CHANNEL_SIZE))
        )
        self.setup_cmd_queries = st.enter_context(
            s.declare_queryable(self.setup_cmd_key, zenoh.handlers.FifoChannel(QUERY_CHANNEL_SIZE))
        )
        self.token = st.enter_context(s.liveliness().declare_token(self.alive_key))
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

    # ---- publishing ------------------------------------------------------------------------------

    def publish_raw(self, msg: pb.RawBatch) -> None:
        """Fill the header (batch_seq counts raw messages from 0) and publish."""
        msg.header.CopyFrom(
            codec.make_header(
                pb.RawBatch, ward=self.ward, bed=self.bed, source=self.source, mode=self.mode, batch_seq=self._raw_seq
            )
        )
        self.raw_pub.put(codec.encode(msg))
        self._raw_seq += 1

    @property
    def raw_messages(self) -> int:
        return self._raw_seq

    def setup_message(self, toml_text: str, *, sha256: str, revision: int, origin: str) -> pb.Setup:
        msg = pb.Setup(
            header=codec.make_header(
                pb.Setup, ward=self.ward, bed=self.bed, source=self.source, mode=self.mode, batch_seq=self._setup_seq
            ),
            toml=toml_text,
            sha256=sha256,
            revision=revision,
            origin=origin,
        )
        return msg

    def publish_setup(self, msg: pb.Setup) -> None:
        self.setup_pub.put(codec.encode(msg))
        self._setup_seq += 1

    def publish_status(self, msg: pb.Status) -> None:
        self.status_pub.put(codec.encode(msg))
        self._status_seq += 1

    @property
    def status_seq(self) -> int:
        return self._status_seq

    def reply(self, query: Any, msg: Any) -> None:
        """Answer a query on this bed's own concrete key (a wildcard query such as
        ``musclemon/w/bed/*/setup`` must get replies that say which bed answered)."""
        query.reply(self._reply_key(query, msg), codec.encode(msg), encoding=_encoding_of(msg))

    def _reply_key(self, query: Any, msg: Any) -> str:
        if isinstance(msg, pb.Setup):
            return self.setup_key
        asked = zenoh.KeyExpr(str(query.key_expr))
        for key in (self.setup_cmd_key, self.retare_key):
            if asked.intersects(zenoh.KeyExpr(key)):
                return key
        return str(query.key_expr)

    def command_reply(self, *, ok: bool, error: str = "", detail: str = "") -> pb.CommandReply:
        return pb.CommandReply(
            header=codec.make_header(pb.CommandReply, ward=self.ward, bed=self.bed, source=self.source, mode=self.mode),
            ok=ok,
            error=error,
            detail=detail,
        )


def _encoding_of(msg: Any) -> str:
    if isinstance(msg, pb.CommandReply):
        return COMMAND_REPLY.encoding
    if isinstance(msg, pb.Setup):
        return STREAM_TOPICS[Stream.SETUP].encoding
    return f"application/protobuf;{msg.DESCRIPTOR.full_name}"
