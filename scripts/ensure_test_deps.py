"""Install the system packages the test suite needs (g++ for the firmware's host test, chromium for
browser tests and tesseract to read a tile's numbers off their screenshots, the AVR toolchain and simavr
for the firmware built for the Uno and run on an emulated one) when they are missing. Runs as part of
`make test`; does nothing when all are present."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

# executable, or absolute path of a file -> Debian package
NEEDED = {
    "g++": "g++",
    "chromium": "chromium",
    "tesseract": "tesseract-ocr",  # with its English data: the browser test reads a tile's numbers by OCR
    # services/acquisition/musclemon/acquisition/firmware: make builds the sketch for the Uno and the emulator
    "make": "make",
    "gcc": "gcc",
    "pkg-config": "pkg-config",
    "avr-g++": "gcc-avr",
    "/usr/lib/avr/include/avr/io.h": "avr-libc",
    "/usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h": "arduino-core-avr",
    "/usr/share/arduino/Arduino.mk": "arduino-mk",
    "simavr": "simavr",
    "/usr/include/simavr/sim_avr.h": "libsimavr-dev",
    "/usr/include/libelf.h": "libelf-dev",
}


def _present(what: str) -> bool:
    return os.path.exists(what) if what.startswith("/") else shutil.which(what) is not None


def main() -> int:
    missing = sorted({pkg for what, pkg in NEEDED.items() if not _present(what)})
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
