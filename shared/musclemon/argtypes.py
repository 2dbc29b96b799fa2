"""argparse types for validated flags: ``type=positive_float`` instead of checks after parsing.

A bad value ends in argparse's own usage error (exit 2) that names the flag, the value as typed and the
rule, e.g. ``argument --cache-s: must be positive, got -1``. The value is quoted as the user typed it,
never as a Python repr (``np.float64(1.0)``).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import TypeVar

__all__ = [
    "bed_selection",
    "float_in",
    "fraction",
    "identifier",
    "int_in",
    "non_negative_float",
    "non_negative_int",
    "port_number",
    "positive_float",
    "positive_int",
]

T = TypeVar("T", int, float)


def _float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return v


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text}") from None


def _checked(convert: Callable[[str], T], ok: Callable[[T], bool], rule: str, name: str) -> Callable[[str], T]:
    """A type that converts the text, then refuses a value that breaks ``rule`` (``ok`` False)."""

    def parse(text: str) -> T:
        v = convert(text)
        if not ok(v):
            raise argparse.ArgumentTypeError(f"{rule}, got {text}")
        return v

    parse.__name__ = name
    return parse


positive_float = _checked(_float, lambda v: v > 0, "must be positive", "positive_float")
"""A finite number > 0."""
non_negative_float = _checked(_float, lambda v: v >= 0, "must not be negative", "non_negative_float")
"""A finite number >= 0."""
positive_int = _checked(_int, lambda v: v >= 1, "must be at least 1", "positive_int")
"""A whole number >= 1."""
non_negative_int = _checked(_int, lambda v: v >= 0, "must not be negative", "non_negative_int")
"""A whole number >= 0."""
port_number = _checked(_int, lambda v: 0 <= v <= 65535, "must be a TCP port (0-65535)", "port_number")
"""A TCP or UDP port, 0-65535 (0: the system picks one)."""
fraction = _checked(_float, lambda v: 0.0 <= v <= 1.0, "must be within 0-1", "fraction")
"""A number within 0-1."""


def _within(convert: Callable[[str], T], lo: T, hi: T, unit: str, name: str) -> Callable[[str], T]:
    bounds = (f"{lo:g}-{hi:g}" if isinstance(lo, float) else f"{lo}-{hi}") + (f" {unit}" if unit else "")
    return _checked(convert, lambda v: lo <= v <= hi, f"must be within {bounds}", name)


def float_in(lo: float, hi: float, *, unit: str = "") -> Callable[[str], float]:
    """A type for a finite number within ``lo``-``hi`` (both included); ``unit`` is shown in the message."""
    return _within(_float, lo, hi, unit, f"float_in_{lo:g}_{hi:g}")


def int_in(lo: int, hi: int, *, unit: str = "") -> Callable[[str], int]:
    """A type for a whole number within ``lo``-``hi`` (both included)."""
    return _within(_int, lo, hi, unit, f"int_in_{lo}_{hi}")


def identifier(what: str) -> Callable[[str], str]:
    """A type for a ward, bed, instance or device id (:func:`musclemon.ids.validate_id`): the message says why
    an id is refused, e.g. ``argument --ward: ward id 'a/b' contains '/', which zenoh key expressions reserve``."""
    from musclemon.errors import InvalidIdError
    from musclemon.ids import validate_id

    def parse(text: str) -> str:
        try:
            return validate_id(text, what=what)
        except InvalidIdError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = f"{what}_id"
    return parse


def bed_selection(text: str) -> list[str]:
    """A type for a bed selection such as ``1-20,31,icu-a`` (:func:`musclemon.ids.parse_bed_selection`)."""
    from musclemon.errors import InvalidIdError
    from musclemon.ids import parse_bed_selection

    try:
        return parse_bed_selection(text)
    except InvalidIdError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
