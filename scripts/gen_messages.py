"""Regenerate shared/musclemon/messages/musclemon_pb2.py(.pyi) from musclemon.proto with grpcio-tools' protoc.

Run after editing the .proto: ``.venv/bin/python scripts/gen_messages.py``. tests/shared/messages/test_messages.py
regenerates into a temporary folder and fails if the committed files differ.
"""

from __future__ import annotations

import sys
from pathlib import Path

MESSAGES = Path(__file__).resolve().parent.parent / "shared" / "musclemon" / "messages"


def generate(out_dir: Path) -> None:
    from grpc_tools import protoc

    rc = protoc.main(
        [
            "protoc",
            f"-I{MESSAGES}",
            f"--python_out={out_dir}",
            f"--pyi_out={out_dir}",
            str(MESSAGES / "musclemon.proto"),
        ]
    )
    if rc != 0:
        raise SystemExit(f"protoc failed with exit code {rc}")


if __name__ == "__main__":
    generate(Path(sys.argv[1]) if len(sys.argv) > 1 else MESSAGES)
