#!/usr/bin/env python3
"""The README's two commands, with nothing but Python 3.11 on the machine:

    python3.11 dev.py demo [demo options]     # the simulated ward on loopback (Ctrl-C stops it)
    python3.11 dev.py test [pytest options]   # lint and the whole test suite

Both create ``.venv`` and install the project into it on first use; later runs skip the install
unless a pyproject.toml changed, so they are fast and idempotent. Every folder of the repository that
is a distribution (shared/, services/*/, bench/) is installed editable, by path, in one pip call.
"""

from __future__ import annotations

import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / "bin"
STAMP = VENV / ".installed"
DISTRIBUTIONS = (
    "shared",
    "services/acquisition",
    "services/estimator",
    "services/logger",
    "services/viewer",
    "services/replay",
    "bench",
)
"""The folders with a pyproject.toml of their own; the root one ties them together (tests/layout/test_packaging.py)."""


def _run(*cmd: str | Path) -> int:
    return subprocess.call([str(c) for c in cmd], cwd=ROOT)


def ensure_env() -> None:
    if sys.version_info < (3, 11):  # noqa: UP036 - the bootstrap may be started by an older python3
        raise SystemExit(f"musclemon needs Python 3.11 or newer, this is {sys.version.split()[0]}")
    if not (BIN / "python").exists():
        print("dev.py: creating .venv", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    pyproject = ROOT / "pyproject.toml"
    newest = max((ROOT / d / "pyproject.toml").stat().st_mtime for d in (".", *DISTRIBUTIONS))
    if STAMP.exists() and STAMP.stat().st_mtime >= newest:
        return
    print("dev.py: installing musclemon and its test tools into .venv", flush=True)
    if _run(BIN / "python", "-m", "pip", "install", "--quiet", "--upgrade", "pip") != 0:
        raise SystemExit("dev.py: could not upgrade pip in .venv")
    # A checkout from before the layout of ADR 0100 installed the root project itself, through an import hook
    # that still maps `musclemon` to the old folders: take it out first.
    if any(VENV.glob("lib/python*/site-packages/musclemon-*.dist-info")):
        _run(BIN / "python", "-m", "pip", "uninstall", "--quiet", "--yes", "musclemon")
    editable = [arg for d in DISTRIBUTIONS for arg in ("-e", f"./{d}")]
    # The root project only ties the folders together: its test tools are installed, not the project
    # itself (it has no code, and an editable install of it would need setuptools' import hook).
    import tomllib  # here: an older python3 running this file gets the version message above

    test_tools = tomllib.loads(pyproject.read_text(encoding="utf-8"))["project"]["optional-dependencies"]["test"]
    if _run(BIN / "python", "-m", "pip", "install", "--quiet", *editable, *test_tools) != 0:
        raise SystemExit("dev.py: pip install of the repository's distributions failed (see above)")
    STAMP.touch()


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("demo", "test", "env"):
        print(__doc__)
        return 2
    ensure_env()
    what, rest = argv[0], argv[1:]
    if what == "env":
        return 0
    if what == "demo":
        os.execv(str(BIN / "musclemon"), [str(BIN / "musclemon"), "demo", *rest])
    rc = _run(BIN / "python", ROOT / "scripts" / "ensure_test_deps.py")
    rc = rc or _run(BIN / "ruff", "check", ".")
    rc = rc or _run(BIN / "ruff", "format", "--check", ".")
    if rc:
        return rc
    return _run(BIN / "python", "-m", "pytest", *rest)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
