"""Validation of the ids that become chunks of key expressions (ward, bed, service, instance)."""

from __future__ import annotations

import re

from musclemon.errors import InvalidIdError

MAX_ID_LENGTH = 64
# Letters, digits, '-', '_' and '.': nothing zenoh treats specially (*, $, #, ?, /, @) and no spaces.
_ID_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*$")


def validate_id(value: object, *, what: str) -> str:
    """Return ``value`` if it is a usable id, else raise :class:`InvalidIdError` naming it and why."""
    if not isinstance(value, str):
        raise InvalidIdError(f"{what} id must be a string, got {type(value).__name__} {value!r}")
    if value == "":
        raise InvalidIdError(f"{what} id is empty")
    if len(value) > MAX_ID_LENGTH:
        raise InvalidIdError(f"{what} id {value!r} is {len(value)} characters long (at most {MAX_ID_LENGTH})")
    for bad, name in (("*", "'*'"), ("$", "'$'"), ("#", "'#'"), ("?", "'?'"), ("/", "'/'"), ("@", "'@'")):
        if bad in value:
            raise InvalidIdError(f"{what} id {value!r} contains {name}, which zenoh key expressions reserve")
    if any(ch.isspace() for ch in value):
        raise InvalidIdError(f"{what} id {value!r} contains white space")
    if not _ID_RE.match(value):
        raise InvalidIdError(
            f"{what} id {value!r} has characters other than letters, digits, '-', '_' and '.',"
            " or starts with '-' or '.'"
        )
    return value


def parse_bed_selection(text: str) -> list[str]:
    """Parse a bed selection such as ``"1-20,31,icu-a"`` into a list of bed ids.

    Numeric ranges ``a-b`` expand to every integer id between them; other items are taken as ids.
    """
    beds: list[str] = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            raise InvalidIdError(f"bed selection {text!r} has an empty item")
        m = re.fullmatch(r"(\d+)-(\d+)", item)
        if m:
            lo, hi = int(m.group(1)), int(m.group(2))
            if hi < lo:
                raise InvalidIdError(f"bed range {item!r} runs backwards")
            if hi - lo > 10_000:
                raise InvalidIdError(f"bed range {item!r} is larger than 10000 beds")
            beds.extend(str(b) for b in range(lo, hi + 1))
        else:
            beds.append(validate_id(item, what="bed"))
    return list(dict.fromkeys(beds))
