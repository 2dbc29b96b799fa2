"""``musclemon mcap info|recover FILE``: what a recording holds, and a finished copy of a torn one.

``info`` works on finished and torn files alike (a torn file is read up to its last complete chunk).
``recover`` reads a file whose writer was killed (non-seeking reader, records in file order) and
writes a finished copy: every complete chunk and metadata record, the open chunk is lost.
"""

from __future__ import annotations

import argparse
import sys
from datetime import UTC, datetime
from pathlib import Path

from musclemon import keys
from musclemon.errors import KeyParseError, MusclemonError
from musclemon.recording import METADATA_NAME, recover, scan
from musclemon.recording.policy import POLICY_KEY


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="musclemon mcap", description="inspect and recover MCAP recordings")
    sub = p.add_subparsers(dest="cmd", required=True)
    i = sub.add_parser("info", help="topics, message counts, each stream's share of the bytes, times, metadata")
    i.add_argument("files", nargs="+", metavar="FILE.mcap")
    i.add_argument("--metadata", action="store_true", help="print every metadata value (setups in full)")
    r = sub.add_parser("recover", help="write a finished copy of a torn file (its writer was killed)")
    r.add_argument("file", metavar="FILE.mcap")
    r.add_argument("-o", "--out", default=None, metavar="OUT.mcap", help="output (default: FILE.recovered.mcap)")
    return p


def _utc(ns: int | None) -> str:
    if ns is None:
        return "-"
    return datetime.fromtimestamp(ns / 1e9, tz=UTC).isoformat(timespec="milliseconds")


def _share(part: int, total: int) -> str:
    return f"{100.0 * part / total:5.1f} %" if total else "    - %"


def stream_bytes(topic_bytes: dict[str, int]) -> dict[str, int]:
    """Payload bytes per stream kind (raw, muscles, bed status, ...), summed over beds and services."""
    out: dict[str, int] = {}
    for topic, b in topic_bytes.items():
        try:
            p = keys.parse_key(topic)
            name = p.stream.value if p.kind == "stream" and p.stream is not None else p.kind
        except KeyParseError:
            name = "other"
        out[name] = out.get(name, 0) + b
    return out


def _info(path: Path, full_metadata: bool) -> None:
    info = scan(path)
    state = "finished" if info.complete else f"NOT finished ({info.stopped_by}); {info.lost_bytes} bytes unreadable"
    if info.complete and info.stopped_by:
        state = f"finished but DAMAGED ({info.stopped_by})"
    print(f"{path}: {info.file_bytes} bytes, {state}")
    print(f"  writer   {info.library}")
    dur = (
        (info.end_log_time_ns - info.start_log_time_ns) / 1e9
        if info.start_log_time_ns is not None and info.end_log_time_ns is not None
        else 0.0
    )
    print(
        f"  messages {info.message_count} from {_utc(info.start_log_time_ns)} to {_utc(info.end_log_time_ns)}"
        f" ({dur:.3f} s)"
    )
    if info.complete:
        print(f"  chunks   {info.chunk_count}")
    total = sum(info.topic_bytes.values())
    print(f"  topics   {len(info.topics)} (messages, payload bytes and share of all payload bytes)")
    for topic, (schema, n) in sorted(info.topics.items()):
        b = info.topic_bytes.get(topic, 0)
        print(f"    {n:9d}  {b:12d} B {_share(b, total)}  {topic}  [{schema}]")
    print(f"  streams  (payload {total} B; the file's {info.file_bytes} B are these after zstd)")
    for stream, b in sorted(stream_bytes(info.topic_bytes).items(), key=lambda kv: -kv[1]):
        print(f"    {_share(b, total)}  {b:12d} B  {stream}")
    policy = next((d.get(POLICY_KEY) for n, d in info.metadata if n == METADATA_NAME and POLICY_KEY in d), None)
    print(
        f"  policy   {policy or 'not named (full)'}"
        + (" (estimates recomputed on reading)" if policy == "recompute" else "")
    )
    print(f"  metadata {len(info.metadata)}")
    for name, data in info.metadata:
        if full_metadata:
            print(f"    {name}:")
            for k, v in data.items():
                print(f"      {k} = {v}")
        else:
            short = {k: (v if len(v) <= 40 else v[:37] + "...") for k, v in data.items() if k != "toml"}
            print(f"    {name}: {short}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.cmd == "info":
            for f in args.files:
                _info(Path(f), args.metadata)
            return 0
        src = Path(args.file)
        dst = Path(args.out) if args.out else src.with_suffix(".recovered.mcap")
        before = scan(src)
        after = recover(src, dst)
        print(
            f"recovered {after.message_count} messages in {len(after.topics)} topics and {len(after.metadata)}"
            f" metadata records from {src} into {dst}"
        )
        if before.complete:
            print("  (the source was finished already; the copy is complete)")
        else:
            print(f"  the source stopped at byte {before.readable_bytes} of {before.file_bytes}: {before.stopped_by}")
        return 0
    except MusclemonError as exc:
        print(f"musclemon mcap: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
