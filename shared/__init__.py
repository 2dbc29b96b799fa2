"""musclemon: live muscle-state monitoring for elbow-flexor resistance training, ward-wide.

The top-level package is the shared library every service uses (bus contract, messages, setup, the
model chain). Importing it loads nothing heavy: each submodule is imported where it is used.
"""

from musclemon._version import __version__

__all__ = ["__version__"]
