"""Files the tests read, from any depth of tests/."""

from __future__ import annotations

from pathlib import Path

TESTS = Path(__file__).resolve().parent.parent
REPO = TESTS.parent
DATA = TESTS / "data"
EXAMPLE_SETUP = REPO / "examples" / "bed.toml"
SHARED_REFERENCE = REPO.parent / "shared" / "reference"
