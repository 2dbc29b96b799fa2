"""Embedded defaults shipped with the package: the example bed setup the demo and tests start from."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def default_setup_path() -> Path:
    """Path of the packaged example setup (the paper's configuration, ``examples/bed.toml``)."""
    return Path(str(resources.files(__package__).joinpath("bed.toml")))
