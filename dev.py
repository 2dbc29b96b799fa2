#!/usr/bin/env python3
"""The README's two commands, with nothing but Python 3.11 on the machine:

    python3.11 dev.py demo [demo options]     # the simulated ward on loopback (Ctrl-C stops it)
    python3.11 dev.py test [pytest options]   # lint and the whole test suite

Both create ``.venv`` and install the project into it on first use; later runs skip the install
unless pyproject.toml changed, so they are fast and idempotent.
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


def _run(*cmd: str | Path) -> int:
    return subprocess.call([str(c) for c in cmd], cwd=ROOT)


def ensure_env() -> None:
    if sys.version_info < (3, 11):  # noqa: UP036 - the bootstrap may be started by an older python3
        raise SystemExit(f"musclemon needs Python 3.11 or newer, this is {sys.version.split()[0]}")
    if not (BIN / "python").exists():
        print("dev.py: creating .venv", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    pyproject = ROOT / "pyproject.toml"
    if STAMP.exists() and STAMP.stat().st_mtime >= pyproject.stat().st_mtime:
        return
    print("dev.py: installing musclemon and its test tools into .venv", flush=True)
    if _run(BIN / "python", "-m", "pip", "install", "--quiet", "--upgrade", "pip") != 0:
        raise SystemExit("dev.py: could not upgrade pip in .venv")
    if _run(BIN / "python", "-m", "pip", "install", "--quiet", "-e", ".[test]") != 0:
        raise SystemExit("dev.py: pip install -e '.[test]' failed (see above)")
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
    rc = _run(BIN / "python", ROOT / "tools" / "ensure_test_deps.py")
    rc = rc or _run(BIN / "ruff", "check", ".")
    if rc:
        return rc
    return _run(BIN / "python", "-m", "pytest", *rest)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
