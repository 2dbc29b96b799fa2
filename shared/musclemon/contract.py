"""The bus contract: which message type each key carries, and how it is encoded.

One table, read by every publisher and subscriber, by the logger (MCAP channels and schemas) and by
replay. Nothing else pairs keys with message types.
"""

from __future__ import annotations

from dataclasses import dataclass

from google.protobuf.message import Message

from musclemon.errors import DecodeError, KeyParseError
from musclemon.keys import ParsedKey, Stream, parse_key
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb

PROTOBUF_ENCODING = "application/protobuf"


@dataclass(frozen=True)
class Topic:
    """What one kind of key carries."""

    kind: str
    message: type[Message]

    @property
    def schema_name(self) -> str:
        return self.message.DESCRIPTOR.full_name

    @property
    def encoding(self) -> str:
        """Zenoh encoding string, ``application/protobuf;<full type name>``."""
        return f"{PROTOBUF_ENCODING};{self.schema_name}"


STREAM_TOPICS: dict[Stream, Topic] = {
    Stream.RAW: Topic("raw", pb.RawBatch),
    Stream.SETUP: Topic("setup", pb.Setup),
    Stream.KINEMATICS: Topic("kinematics", pb.KinematicsBatch),
    Stream.MUSCLES: Topic("muscles", pb.MuscleBatch),
    Stream.SUMMARY: Topic("summary", pb.Summary),
    Stream.ALARM: Topic("alarm", pb.Alarm),
    Stream.CUE: Topic("cue", pb.Cue),
}

KIND_TOPICS: dict[str, Topic] = {
    "bed_status": Topic("bed_status", pb.Status),
    "service_status": Topic("service_status", pb.Status),
    "service_event": Topic("service_event", pb.Event),
    "command": Topic("command", pb.CommandRequest),
}

COMMAND_REPLY = Topic("command_reply", pb.CommandReply)


def topic_for(parsed: ParsedKey) -> Topic:
    if parsed.kind == "stream":
        assert parsed.stream is not None
        return STREAM_TOPICS[parsed.stream]
    try:
        return KIND_TOPICS[parsed.kind]
    except KeyError:
        raise KeyParseError(f"no message is published on {parsed.kind} keys") from None


def topic_for_key(key: str) -> Topic:
    """The topic of a concrete key; raises :class:`KeyParseError` for keys outside the contract."""
    return topic_for(parse_key(key))


def decode_for_key(key: str, payload: bytes | bytearray | memoryview) -> Message:
    """Decode a payload received on ``key`` as the key's message type (:class:`DecodeError` if not)."""
    try:
        topic = topic_for_key(key)
    except KeyParseError as exc:
        raise DecodeError(str(exc), key=key) from None
    return codec.decode(payload, topic.message, key=key)


def all_topics() -> list[Topic]:
    return [*STREAM_TOPICS.values(), *KIND_TOPICS.values(), COMMAND_REPLY]
