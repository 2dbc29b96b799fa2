"""The bed's setup as the acquisition keeps it: the file on disk, its revision, and changes to it.

The file given with ``--setup`` is the one source of truth: a pushed setup that passes validation
replaces it (written atomically, verbatim, so the pusher's comments stay), a re-tare rewrites its
load-cell offset; a restart reads it again, so accepted changes survive. A state file keeps what the
TOML cannot: the revision (+1 per accepted change), where the current text came from, and the last
device session number used (so session numbers keep growing across restarts). A rejected setup
changes nothing, on disk or in memory.

The state file lives in a state folder, never beside the setup (which may be a tracked file such as
``examples/bed.toml``): ``--state-dir``, else ``$MUSCLEMON_STATE_DIR``, else systemd's
``$STATE_DIRECTORY`` (``StateDirectory=musclemon`` in the unit), else ``$XDG_STATE_HOME/musclemon``,
else ``~/.local/state/musclemon`` (:func:`default_state_dir`). Its name is the setup's file name and a
digest of its absolute path, ``bed.toml.<12 hex>.state.json``, so two beds' ``bed.toml`` never share
one. A state file left beside the setup by an older version is read once if the new one is missing.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from datetime import UTC, datetime
from pathlib import Path

from musclemon.bedsetup import BedSetup, LoadCellCalibration, parse_setup, setup_to_toml
from musclemon.errors import SetupError

STATE_DIR_ENV = "MUSCLEMON_STATE_DIR"


def default_state_dir() -> Path:
    """Where state files go when no ``--state-dir`` is given (see the module docstring for the order)."""
    if os.environ.get(STATE_DIR_ENV):
        return Path(os.environ[STATE_DIR_ENV]).expanduser()
    if os.environ.get("STATE_DIRECTORY"):  # systemd: colon-separated when the unit lists several
        return Path(os.environ["STATE_DIRECTORY"].split(":")[0])
    xdg = os.path.expanduser(os.environ.get("XDG_STATE_HOME", ""))
    base = Path(xdg) if os.path.isabs(xdg) else Path.home() / ".local" / "state"  # the XDG spec ignores a relative one
    return base / "musclemon"


def state_path_for(setup_path: Path, state_dir: Path | None = None) -> Path:
    """The state file of ``setup_path``: ``<state dir>/<name>.<digest of the absolute path>.state.json``."""
    absolute = os.path.abspath(setup_path)
    digest = hashlib.sha256(absolute.encode("utf-8", "surrogateescape")).hexdigest()[:12]
    return (state_dir if state_dir is not None else default_state_dir()) / f"{setup_path.name}.{digest}.state.json"


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)


class SetupStore:
    """Load, replace and re-tare one bed's setup file.

    Parameters
    ----------
    path : str or Path
        The setup TOML (``--setup``); it must exist and be valid at start.
    state_dir : str or Path or None
        Folder of the state file (``--state-dir``); None: :func:`default_state_dir`.

    Raises
    ------
    SetupError
        If the file is missing or invalid (every problem listed).
    """

    def __init__(self, path: str | Path, *, state_dir: str | Path | None = None) -> None:
        self.path = Path(path)
        self.state_path = state_path_for(self.path, None if state_dir is None else Path(state_dir))
        self._legacy_state_path = self.path.with_name(self.path.name + ".state.json")
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise SetupError(f"setup file {str(self.path)!r} does not exist") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise SetupError(f"setup file {str(self.path)!r} cannot be read: {exc}") from None
        self.setup: BedSetup = parse_setup(text, source=str(self.path))
        self.text = text
        state = self._read_state()
        sha = _sha(text)
        self.revision = int(state.get("revision", 0))
        self.origin = str(state.get("origin", str(self.path)))
        if state.get("sha256") != sha:
            # Edited by hand since we last wrote it: a new revision from the file.
            self.revision = self.revision + 1 if state else 0
            self.origin = str(self.path)
        self.last_device_session = int(state.get("last_device_session", 0))
        self._write_state()

    @property
    def sha256(self) -> str:
        return _sha(self.text)

    def _read_state(self) -> dict:
        for path in (self.state_path, self._legacy_state_path):  # the legacy one only if the new one is missing
            try:
                doc = json.loads(path.read_text(encoding="utf-8"))
            except FileNotFoundError:
                continue
            except (OSError, ValueError):
                return {}
            return doc if isinstance(doc, dict) else {}
        return {}

    def _write_state(self) -> None:
        doc = {
            "setup": os.path.abspath(self.path),
            "revision": self.revision,
            "sha256": self.sha256,
            "origin": self.origin,
            "last_device_session": self.last_device_session,
        }
        try:
            self.state_path.parent.mkdir(parents=True, exist_ok=True)
            _atomic_write(self.state_path, json.dumps(doc, indent=2) + "\n")
        except OSError:
            pass  # the state is a convenience; the setup file itself is what must persist

    def first_device_session(self) -> int:
        """A device session number larger than any used before (wall-clock seconds, or last + 1)."""
        s = max(int(time.time()), self.last_device_session + 1)
        self.note_device_session(s)
        return s

    def note_device_session(self, session: int) -> None:
        if session > self.last_device_session:
            self.last_device_session = int(session)
            self._write_state()

    def accept(self, text: str, *, origin: str) -> BedSetup:
        """Validate ``text``; if valid, write it and bump the revision; raise :class:`SetupError` if not."""
        new = parse_setup(text, source=origin)
        _atomic_write(self.path, text)
        self.text = text
        self.setup = new
        self.revision += 1
        self.origin = origin
        self._write_state()
        return new

    def retare(self, offset_counts: float, *, origin: str) -> BedSetup:
        """Replace the load-cell offset (scale kept), write the file, bump the revision."""
        lc = self.setup.loadcell
        if lc is None:
            raise SetupError("the setup has no [loadcell] calibration to re-tare (run musclemon calibrate loadcell)")
        stamp = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
        loadcell = LoadCellCalibration(float(offset_counts), lc.scale_counts_per_n, stamp, lc.known_mass_kg)
        new = dataclasses.replace(self.setup, loadcell=loadcell)
        text = setup_to_toml(new)
        return self.accept(text, origin=origin)


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()
