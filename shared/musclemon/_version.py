"""The one place the version is kept (pyproject reads it from here)."""

__version__ = "0.1.0"
