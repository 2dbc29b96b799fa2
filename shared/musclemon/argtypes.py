"""argparse types for validated flags: ``type=positive_float`` instead of checks after parsing.

A bad value ends in argparse's own usage error (exit 2) that names the flag, the value as typed and the
rule, e.g. ``argument --cache-s: must be positive, got -1``. The value is quoted as the user typed it,
never as a Python repr (``np.float64(1.0)``).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

__all__ = [
    "float_in",
    "fraction",
    "int_in",
    "non_negative_float",
    "non_negative_int",
    "port_number",
    "positive_float",
    "positive_int",
]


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


def positive_float(text: str) -> float:
    """A finite number > 0."""
    v = _float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return v


def non_negative_float(text: str) -> float:
    """A finite number >= 0."""
    v = _float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must not be negative, got {text}")
    return v


def positive_int(text: str) -> int:
    """A whole number >= 1."""
    v = _int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text}")
    return v


def non_negative_int(text: str) -> int:
    """A whole number >= 0."""
    v = _int(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must not be negative, got {text}")
    return v


def port_number(text: str) -> int:
    """A TCP or UDP port, 0-65535 (0: the system picks one)."""
    v = _int(text)
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"must be a TCP port (0-65535), got {text}")
    return v


def fraction(text: str) -> float:
    """A number within 0-1."""
    v = _float(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must be within 0-1, got {text}")
    return v


def _bounds(lo: float, hi: float, unit: str) -> str:
    return f"{lo:g}-{hi:g}" + (f" {unit}" if unit else "")


def float_in(lo: float, hi: float, *, unit: str = "") -> Callable[[str], float]:
    """A type for a finite number within ``lo``-``hi`` (both included); ``unit`` is shown in the message."""

    def parse(text: str) -> float:
        v = _float(text)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be within {_bounds(lo, hi, unit)}, got {text}")
        return v

    parse.__name__ = f"float_in_{lo:g}_{hi:g}"
    return parse


def int_in(lo: int, hi: int, *, unit: str = "") -> Callable[[str], int]:
    """A type for a whole number within ``lo``-``hi`` (both included)."""

    def parse(text: str) -> int:
        v = _int(text)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be within {_bounds(lo, hi, unit)}, got {text}")
        return v

    parse.__name__ = f"int_in_{lo}_{hi}"
    return parse
