"""Writing MCAP recordings: the exact bytes from the bus, one channel per key, protobuf schemas.

A :class:`RecordingWriter` wraps ``mcap.writer.Writer`` (zstd chunks) and adds what the logger needs:

- one schema per message type, registered with ``mcap_protobuf.schema.register_schema`` (a
  FileDescriptorSet, so Foxglove and Rerun decode the channel);
- one channel per key, refusing a second message type on a key already bound to another
  (as ``mcap_protobuf/writer.py`` does);
- explicit ``log_time`` and ``publish_time`` on every message (never the helper writer's
  ``time.time_ns()`` default);
- chunks bounded in size **and** in time: the open chunk is closed when it holds ``chunk_size_bytes``
  or when its first message is ``chunk_duration_s`` old, so a SIGKILL loses at most that much;
- metadata records (:data:`METADATA_NAME`, ``setup/<bed>``) written outside chunks, so a file
  describes itself even when it was never finished.

Every failure of the file system is a :class:`musclemon.errors.RecordingError` naming the path and the
reason (``errno`` kept), never a bare ``OSError``.
"""

from __future__ import annotations

import errno as _errno
import os
import time
from pathlib import Path
from typing import Any

from google.protobuf.message import Message
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from musclemon._version import __version__
from musclemon.errors import RecordingError

METADATA_NAME = "musclemon"
"""Name of the metadata record describing the file (ward, software and model versions, ...)."""
SETUP_METADATA_PREFIX = "setup/"
"""Metadata records ``setup/<bed>`` carry a bed's setup (toml, sha256, revision, origin)."""
PROFILE = ""
LIBRARY = f"musclemon/{__version__}"
MESSAGE_ENCODING = "protobuf"

DEFAULT_CHUNK_SIZE_BYTES = 256 * 1024
_MESSAGE_RECORD_OVERHEAD = 31  # opcode, length, channel id, sequence, log and publish time
DEFAULT_CHUNK_DURATION_S = 0.5


class RecordingWriter:
    """An MCAP file being written.

    Parameters
    ----------
    path
        The file to create; an existing file is never overwritten (:class:`RecordingError`).
    chunk_size_bytes
        Uncompressed size at which the open chunk is closed.
    chunk_duration_s
        Age (s, monotonic clock) of the open chunk's first message at which it is closed. Callers that
        may go quiet call :meth:`maybe_flush` periodically so the bound holds without new messages.
    compression
        ``"zstd"`` (default) or ``"none"``.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_size_bytes: int = DEFAULT_CHUNK_SIZE_BYTES,
        chunk_duration_s: float = DEFAULT_CHUNK_DURATION_S,
        compression: str = "zstd",
    ) -> None:
        if chunk_size_bytes <= 0:
            raise RecordingError(f"chunk_size_bytes must be positive, got {chunk_size_bytes}")
        if not chunk_duration_s > 0:
            raise RecordingError(f"chunk_duration_s must be positive, got {chunk_duration_s}")
        comp = {"zstd": CompressionType.ZSTD, "none": CompressionType.NONE}.get(compression)
        if comp is None:
            raise RecordingError(f"compression {compression!r}: expected 'zstd' or 'none'")
        self.path = Path(path)
        self._chunk_duration_ns = int(chunk_duration_s * 1e9)
        try:
            self._file = open(self.path, "xb")  # noqa: SIM115 (closed in close())
        except OSError as exc:
            raise _os_error(self.path, "cannot create", exc) from None
        # the size bound is kept here, not by mcap's writer, so every chunk closes through flush()
        # and ``chunks_closed`` tells callers which messages are on disk
        self._chunk_size = int(chunk_size_bytes)
        self._open_bytes = 0
        self.chunks_closed = 0
        self._writer = Writer(self._file, chunk_size=1 << 62, compression=comp)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._chunk_open_since_ns: int | None = None
        self._closed = False
        self.message_count = 0
        self.payload_bytes = 0
        self.start_log_time_ns: int | None = None
        self.end_log_time_ns: int | None = None
        self._guard(self._writer.start, PROFILE, LIBRARY)

    # ---- channels -----------------------------------------------------------------------------

    def channel(self, topic: str, message_class: type[Message]) -> int:
        """The channel id of ``topic`` carrying ``message_class``, registering schema and channel once.

        Raises :class:`RecordingError` if ``topic`` already carries another message type.
        """
        name = message_class.DESCRIPTOR.full_name
        known = self._channels.get(topic)
        if known is not None:
            if known[1] != name:
                raise RecordingError(
                    f"{self.path.name}: topic {topic!r} carries {known[1]}, refusing a second type {name}"
                )
            return known[0]
        schema_id = self._schemas.get(name)
        if schema_id is None:
            schema_id = self._guard(register_schema, self._writer, message_class)
            self._schemas[name] = schema_id
        channel_id = self._guard(self._writer.register_channel, topic, MESSAGE_ENCODING, schema_id, {})
        self._channels[topic] = (channel_id, name)
        return channel_id

    @property
    def topics(self) -> dict[str, str]:
        """Topic → message type name of every channel so far."""
        return {t: n for t, (_, n) in self._channels.items()}

    # ---- messages -----------------------------------------------------------------------------

    def write(
        self,
        topic: str,
        message_class: type[Message],
        data: bytes,
        *,
        log_time_ns: int,
        publish_time_ns: int,
        sequence: int = 0,
        now_ns: int | None = None,
    ) -> None:
        """Append ``data`` (the serialized message, stored unchanged) to the channel of ``topic``.

        ``log_time_ns`` is when the logger received it, ``publish_time_ns`` when its publisher sent it
        (both UTC ns). ``sequence`` is stored modulo 2**32 (MCAP's field is uint32).
        """
        if log_time_ns < 0 or publish_time_ns < 0:
            raise RecordingError(
                f"{topic!r}: times must be ns since the epoch, got log {log_time_ns}, publish {publish_time_ns}"
            )
        channel_id = self.channel(topic, message_class)
        self._guard(
            self._writer.add_message,
            channel_id,
            log_time=int(log_time_ns),
            data=data,
            publish_time=int(publish_time_ns),
            sequence=int(sequence) & 0xFFFFFFFF,
        )
        self.message_count += 1
        self.payload_bytes += len(data)
        if self.start_log_time_ns is None or log_time_ns < self.start_log_time_ns:
            self.start_log_time_ns = int(log_time_ns)
        if self.end_log_time_ns is None or log_time_ns > self.end_log_time_ns:
            self.end_log_time_ns = int(log_time_ns)
        now = time.monotonic_ns() if now_ns is None else now_ns
        if self._chunk_open_since_ns is None:
            self._chunk_open_since_ns = now
        self._open_bytes += len(data) + _MESSAGE_RECORD_OVERHEAD
        if self._open_bytes >= self._chunk_size:
            self.flush()
        else:
            self.maybe_flush(now)

    def write_message(
        self, topic: str, msg: Message, *, log_time_ns: int, publish_time_ns: int | None = None, sequence: int = 0
    ) -> None:
        """Serialize ``msg`` deterministically and :meth:`write` it (for messages the logger makes)."""
        from musclemon.messages import codec

        pt = publish_time_ns
        if pt is None:
            header = getattr(msg, "header", None)
            pt = int(header.publish_time_ns) if header is not None and header.publish_time_ns else log_time_ns
        self.write(topic, type(msg), codec.encode(msg), log_time_ns=log_time_ns, publish_time_ns=pt, sequence=sequence)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record, written at once outside any chunk (it survives a SIGKILL)."""
        bad = {k: type(v).__name__ for k, v in data.items() if not isinstance(v, str) or not isinstance(k, str)}
        if bad:
            raise RecordingError(f"metadata {name!r}: keys and values must be strings, got {bad}")
        self._guard(self._writer.add_metadata, name, dict(data))
        self._guard(self._file.flush)

    # ---- chunks, size, end --------------------------------------------------------------------

    def maybe_flush(self, now_ns: int | None = None) -> bool:
        """Close the open chunk if it is ``chunk_duration_s`` old; True if it did."""
        since = self._chunk_open_since_ns
        if since is None:
            return False
        now = time.monotonic_ns() if now_ns is None else now_ns
        if now - since >= self._chunk_duration_ns:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the open chunk and hand everything to the operating system (no fsync)."""
        self._guard(self._writer.flush)
        if self._chunk_open_since_ns is not None:
            self.chunks_closed += 1
        self._chunk_open_since_ns = None
        self._open_bytes = 0

    @property
    def bytes_written(self) -> int:
        """Bytes in the file so far (closed chunks and records; the open chunk is not counted)."""
        try:
            return self._file.tell()
        except (OSError, ValueError):
            return 0

    def close(self) -> None:
        """Finish the file (summary, indexes, footer) and close it. Safe to call twice."""
        if self._closed:
            return
        try:
            self._guard(self._writer.finish)
            self._guard(self._file.flush)
            self._guard(os.fsync, self._file.fileno())
        finally:
            self._closed = True
            try:
                self._file.close()
            except OSError:
                pass

    def abandon(self) -> None:
        """Close the file descriptor without finishing (after a write error); it stays recoverable."""
        self._closed = True
        try:
            self._file.close()
        except OSError:
            pass

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        if exc[0] is None:
            self.close()
        else:
            self.abandon()

    def _guard(self, fn: Any, *args: Any, **kw: Any) -> Any:
        if self._closed:
            raise RecordingError(f"{self.path}: the recording is already closed")
        try:
            return fn(*args, **kw)
        except OSError as exc:
            raise _os_error(self.path, "cannot write", exc) from None


def _os_error(path: Path, what: str, exc: OSError) -> RecordingError:
    code = exc.errno
    hint = ""
    if code in (_errno.ENOSPC, _errno.EDQUOT, _errno.EFBIG):
        hint = " (disk full or file size limit reached)"
    elif code in (_errno.EACCES, _errno.EPERM, _errno.EROFS):
        hint = " (folder not writable)"
    elif code in (_errno.ENOENT, _errno.ENOTDIR):
        hint = " (folder missing)"
    err = RecordingError(f"{what} {path}: {exc.strerror or exc}{hint}")
    err.errno = code  # type: ignore[attr-defined]
    return err
