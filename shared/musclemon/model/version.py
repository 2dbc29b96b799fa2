"""The muscle model's version: what a recording names, and what re-estimation compares it with."""

from __future__ import annotations

import hashlib
from importlib import resources

from musclemon._version import __version__


def model_version() -> str:
    """The muscle model's version: ``musclemon.model.MODEL_VERSION`` if the package declares one, else the
    software version with a digest of the model's data files (geometry, curves), so two recordings say
    whether they were made with the same model; ``"unknown"`` if the model's data is not installed."""
    try:
        import musclemon.model as model

        declared = getattr(model, "MODEL_VERSION", None)
        if declared:
            return str(declared)
        digest = hashlib.sha256()
        data = resources.files("musclemon.model") / "data"
        for entry in sorted(data.iterdir(), key=lambda e: e.name):
            if entry.is_file() and not entry.name.endswith(".md"):
                digest.update(entry.name.encode())
                digest.update(entry.read_bytes())
        return f"{__version__}+data.{digest.hexdigest()[:12]}"
    except Exception:  # the model's data files are optional on a logger host
        return "unknown"
