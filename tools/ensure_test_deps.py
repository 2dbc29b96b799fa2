"""Install the system packages the test suite needs (g++ for the firmware test, chromium for browser
tests) when they are missing. Runs as part of `make test`; does nothing when all are present."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

# executable -> Debian package
NEEDED = {"g++": "g++", "chromium": "chromium"}


def main() -> int:
    missing = sorted({pkg for exe, pkg in NEEDED.items() if shutil.which(exe) is None})
    if not missing:
        return 0
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        print(f"ensure_test_deps: missing {missing}; tests that need them will be skipped", file=sys.stderr)
        return 0
    print(f"ensure_test_deps: installing {missing} with apt-get", file=sys.stderr)
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    subprocess.run(["apt-get", "update", "-qq"], check=False, env=env)
    r = subprocess.run(["apt-get", "install", "-y", "-qq", "--no-install-recommends", *missing], env=env)
    if r.returncode != 0:
        print(f"ensure_test_deps: apt-get failed for {missing}; dependent tests will be skipped", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
