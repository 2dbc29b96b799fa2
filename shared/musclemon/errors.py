"""One error tree. Every message names the offending value, so a nurse or an engineer can act on it."""

from __future__ import annotations


class MusclemonError(Exception):
    """Base of every error musclemon raises on purpose."""


class InvalidIdError(MusclemonError, ValueError):
    """A ward, bed or service id that cannot be used in a key expression."""


class KeyParseError(MusclemonError, ValueError):
    """A key expression that does not belong to the musclemon key space."""


class SetupError(MusclemonError, ValueError):
    """A bed setup file or message that fails validation.

    ``problems`` lists every problem found, each naming the field, so that one run of
    ``musclemon setup check`` explains all of them at once.
    """

    def __init__(self, problems: list[str] | str, *, source: str | None = None) -> None:
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(where + "; ".join(self.problems))


class DecodeError(MusclemonError, ValueError):
    """A payload that is not a valid message of the type its key carries.

    Raised for malformed, truncated, wrong-version and wrong-type payloads alike; services catch it,
    count it and report it on their status key.
    """

    def __init__(self, reason: str, *, key: str | None = None, expected: str | None = None) -> None:
        self.reason = reason
        self.key = key
        self.expected = expected
        parts = []
        if key:
            parts.append(f"key {key!r}")
        if expected:
            parts.append(f"expected {expected}")
        prefix = (", ".join(parts) + ": ") if parts else ""
        super().__init__(prefix + reason)


class ConfigError(MusclemonError, ValueError):
    """A bus or service configuration value that cannot be used (names the key and the reason)."""


class CalibrationError(MusclemonError, ValueError):
    """Calibration points or a fit that cannot be used (too few, duplicated, non-monotonic...)."""


class ModelError(MusclemonError, ValueError):
    """A musculoskeletal model file or an input outside the model's domain."""


class SerialProtocolError(MusclemonError, ValueError):
    """A line from the device that does not follow docs/serial-protocol.md."""


class RecordingError(MusclemonError):
    """An MCAP file that cannot be written or read back."""
