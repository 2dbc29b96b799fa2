"""``musclemon compare A.mcap B.mcap``: say where two recordings differ.

Messages are decoded and compared per topic, in their order on that topic. The header fields that
say only where and when a message was made — ``publish_time_ns``, ``source`` and ``mode`` — are
**provenance**: differences there are counted and reported separately, never as data differences (a
replay is marked ``GENERATION_MODE_REPLAY`` and published later by another process, yet its data
must be the same). Status and event topics (``…/status/…``, ``…/svc/…``) describe the services, not
the patient, and are skipped unless ``--include-status``.

Exit code 0 when the data are equal, 1 when they differ, 2 for bad arguments or unreadable files.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from google.protobuf.message import Message

from musclemon import keys
from musclemon.errors import DecodeError, KeyParseError, MusclemonError
from musclemon.messages import musclemon_pb2 as pb
from musclemon.messages.batches import MUSCLE_QUANTITIES
from musclemon.recording.estimates import read_with_estimates
from musclemon.recording.reader import unique

PROVENANCE_FIELDS = ("publish_time_ns", "source", "mode")


@dataclass
class TopicDiff:
    topic: str
    count_a: int
    count_b: int
    first_difference: str = ""  # "" when the data agree on the common messages
    differing_messages: int = 0
    provenance_differences: dict[str, int] = field(default_factory=dict)


@dataclass
class Comparison:
    only_in_a: list[str]
    only_in_b: list[str]
    topics: list[TopicDiff]
    decode_errors: int = 0

    @property
    def equal(self) -> bool:
        return (
            not self.only_in_a
            and not self.only_in_b
            and self.decode_errors == 0
            and all(t.count_a == t.count_b and not t.first_difference for t in self.topics)
        )


def _is_status(topic: str) -> bool:
    try:
        kind = keys.parse_key(topic).kind
    except KeyParseError:
        return False
    return kind in ("bed_status", "service_status", "service_event")


def _load(paths: Iterable[Path], include_status: bool, topics: set[str] | None) -> tuple[dict[str, list[Message]], int]:
    out: dict[str, list[Message]] = {}
    errors = 0

    def keep(t: str) -> bool:
        if topics is not None and t not in topics:
            return False
        return include_status or not _is_status(t)

    for m in unique(read_with_estimates(list(paths), topic_filter=keep)):
        try:
            out.setdefault(m.topic, []).append(m.decode())
        except DecodeError:
            errors += 1
    return out, errors


def _split_provenance(msg: Message) -> tuple[Message, dict[str, object]]:
    c = type(msg)()
    c.CopyFrom(msg)
    prov: dict[str, object] = {}
    if c.HasField("header"):
        for f in PROVENANCE_FIELDS:
            prov[f] = getattr(c.header, f)
            c.header.ClearField(f)
    return c, prov


def _values_equal(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def first_field_difference(a: Message, b: Message, prefix: str = "") -> str:
    """The path and values of the first field where ``a`` and ``b`` differ ("" if equal)."""
    for fd in a.DESCRIPTOR.fields:
        name = f"{prefix}{fd.name}"
        va, vb = getattr(a, fd.name), getattr(b, fd.name)
        if fd.message_type is not None and not fd.is_repeated:
            if a.HasField(fd.name) != b.HasField(fd.name):
                return f"{name}: set in {'A' if a.HasField(fd.name) else 'B'} only"
            d = first_field_difference(va, vb, name + ".")
            if d:
                return d
        elif fd.is_repeated:
            if fd.message_type is not None and fd.message_type.GetOptions().map_entry:
                da, db = dict(va), dict(vb)
                if da != db:
                    ks = sorted(set(da) ^ set(db)) or sorted(k for k in da if da[k] != db.get(k))
                    return f"{name}[{ks[0]!r}]: {da.get(ks[0])!r} != {db.get(ks[0])!r}"
                continue
            if len(va) != len(vb):
                return f"{name}: {len(va)} elements != {len(vb)}"
            for i, (xa, xb) in enumerate(zip(va, vb, strict=True)):
                if fd.message_type is not None:
                    d = first_field_difference(xa, xb, f"{name}[{i}].")
                    if d:
                        return d
                elif not _values_equal(xa, xb):
                    return f"{name}[{_index_name(a, fd.name, i)}]: {xa!r} != {xb!r}"
        elif not _values_equal(va, vb):
            return f"{name}: {va!r} != {vb!r}"
    return ""


def _index_name(msg: Message, field_name: str, i: int) -> str:
    """Element ``i`` of a repeated field as a reader names it: a MuscleBatch's per-muscle fields are
    muscle-major (``force_n[BRA, sample 3]``), every other field by its index."""
    if isinstance(msg, pb.MuscleBatch) and field_name in MUSCLE_QUANTITIES:
        n, names = len(msg.seq), list(msg.muscle_names)
        if n and len(names) * n == len(getattr(msg, field_name)):
            return f"{names[i // n]}, sample {i % n}"
    return str(i)


def compare(
    a: Iterable[Path], b: Iterable[Path], *, include_status: bool = False, topics: set[str] | None = None
) -> Comparison:
    """Compare the recordings ``a`` (one or several files) and ``b``; see the module docstring."""
    ma, ea = _load(a, include_status, topics)
    mb, eb = _load(b, include_status, topics)
    out = Comparison(
        only_in_a=sorted(set(ma) - set(mb)), only_in_b=sorted(set(mb) - set(ma)), topics=[], decode_errors=ea + eb
    )
    for topic in sorted(set(ma) & set(mb)):
        la, lb = ma[topic], mb[topic]
        td = TopicDiff(topic, len(la), len(lb))
        for i, (xa, xb) in enumerate(zip(la, lb, strict=False)):
            ca, pa = _split_provenance(xa)
            cb, pb_ = _split_provenance(xb)
            for f in PROVENANCE_FIELDS:
                if pa.get(f) != pb_.get(f):
                    td.provenance_differences[f] = td.provenance_differences.get(f, 0) + 1
            if ca != cb:
                d = first_field_difference(ca, cb)
                if not d:  # NaN == NaN for us, not for protobuf
                    continue
                td.differing_messages += 1
                if not td.first_difference:
                    td.first_difference = f"message {i}: {d}"
        out.topics.append(td)
    return out


def format_comparison(c: Comparison) -> str:
    lines = []
    for t in c.only_in_a:
        lines.append(f"only in A: {t}")
    for t in c.only_in_b:
        lines.append(f"only in B: {t}")
    for td in c.topics:
        if td.count_a != td.count_b:
            lines.append(f"DIFFERENT {td.topic}: {td.count_a} messages in A, {td.count_b} in B")
        if td.first_difference:
            lines.append(
                f"DIFFERENT {td.topic}: {td.differing_messages} messages differ; first at {td.first_difference}"
            )
        if td.count_a == td.count_b and not td.first_difference:
            lines.append(f"same      {td.topic}: {td.count_a} messages")
    prov = [td for td in c.topics if td.provenance_differences]
    if prov:
        lines.append("provenance only (publish_time_ns, source, mode; not data):")
        for td in prov:
            what = ", ".join(f"{k} in {n}" for k, n in sorted(td.provenance_differences.items()))
            lines.append(f"  {td.topic}: {what}")
    if c.decode_errors:
        lines.append(f"{c.decode_errors} messages could not be decoded")
    lines.append("the recordings hold the same data" if c.equal else "the recordings DIFFER")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="musclemon compare",
        description="Say where two MCAP recordings differ: decoded messages per topic, provenance-only header "
        "fields (publish_time_ns, source, mode) reported separately. Exit 0 if equal, 1 if not.",
    )
    p.add_argument("a", metavar="A.mcap", help="first recording (use --a-more for rotated files)")
    p.add_argument("b", metavar="B.mcap", help="second recording")
    p.add_argument("--a-more", action="append", default=[], metavar="FILE", help="more files of recording A")
    p.add_argument("--b-more", action="append", default=[], metavar="FILE", help="more files of recording B")
    p.add_argument(
        "--streams", default=None, metavar="LIST", help="compare only these streams, e.g. kinematics,muscles,summary"
    )
    p.add_argument("--include-status", action="store_true", help="compare status and event topics too")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    a = [Path(args.a), *map(Path, args.a_more)]
    b = [Path(args.b), *map(Path, args.b_more)]
    for f in (*a, *b):
        if not f.is_file():
            parser.error(f"{f}: no such file")
    topics = None
    if args.streams:
        try:
            wanted = {keys.Stream(s.strip()) for s in args.streams.split(",")}
        except ValueError as exc:
            parser.error(f"--streams {args.streams!r}: {exc} (streams: {', '.join(s.value for s in keys.Stream)})")
        from musclemon.recording.reader import overview

        topics = set()
        try:
            overviews = [overview(f)[2] for f in (*a, *b)]
        except MusclemonError as exc:
            print(f"musclemon compare: {exc}", file=sys.stderr)
            return 2
        for found in overviews:
            for t in found:
                try:
                    p = keys.parse_key(t)
                except KeyParseError:
                    continue
                if p.kind == "stream" and p.stream in wanted:
                    topics.add(t)
    try:
        c = compare(a, b, include_status=args.include_status, topics=topics)
    except MusclemonError as exc:
        print(f"musclemon compare: {exc}", file=sys.stderr)
        return 2
    print(format_comparison(c))
    return 0 if c.equal else 1


if __name__ == "__main__":
    raise SystemExit(main())
