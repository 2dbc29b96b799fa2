"""compose/compose.yaml as plain processes: each service's command line with its volumes mapped.

A container path is replaced by a host folder the way the volume would mount it: named volumes
become folders under ``root/volumes``, ``tmpfs`` folders under ``root/tmpfs/<service>``, bind
mounts are the repository's files (a bind-mounted zenoh configuration is copied with the same
mapping applied to the paths inside it), and the image's own files are the repository's (the
Dockerfile's COPY lines). Nothing else of a command line changes, host names included: the
network namespaces give each service its host name table (tests/helpers/netns.py).
"""

from __future__ import annotations

import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

import yaml

from helpers.paths import REPO

COMPOSE_DIR = REPO / "compose"
COMPOSE_FILE = COMPOSE_DIR / "compose.yaml"
# the image's own files (compose/Dockerfile COPY lines) -> repository files
IMAGE_FILES = {"/usr/share/musclemon/bed.toml": REPO / "examples" / "bed.toml"}


def load_compose() -> dict:
    return yaml.safe_load(COMPOSE_FILE.read_text())


def musclemon_invocations(command: list[str]) -> list[list[str]]:
    """The ``musclemon ...`` argument lists in a command (a list, or ``sh -c "a & b; exec c"``)."""
    if command[:1] == ["musclemon"]:
        return [command[1:]]
    if command[:2] == ["sh", "-c"]:
        out = []
        script = command[2].replace("&&", ";").replace("||", ";").replace("&", ";")
        for part in script.split(";"):
            words = shlex.split(part)
            if words[:1] == ["exec"]:
                words = words[1:]
            if words[:1] == ["musclemon"]:
                out.append(words[1:])
        return out
    raise AssertionError(f"unexpected command form {command!r}")


@dataclass
class PlannedService:
    name: str
    argv: list[str]  # runnable here: musclemon replaced by this venv's console script
    mounts: dict[str, Path]


def _exe() -> str:
    exe = Path(sys.executable).with_name("musclemon")
    return str(exe) if exe.exists() else f"{sys.executable} -m musclemon.cli"


def _map(text: str, mounts: dict[str, Path]) -> str:
    for container in sorted(mounts, key=len, reverse=True):
        text = text.replace(container, str(mounts[container]))
    return text


def plan(root: Path, compose: dict | None = None) -> dict[str, PlannedService]:
    """Every service of the compose file as a runnable argument list, its folders made under ``root``."""
    compose = compose or load_compose()
    out: dict[str, PlannedService] = {}
    for name, svc in compose["services"].items():
        mounts: dict[str, Path] = {k: v for k, v in IMAGE_FILES.items()}
        for vol in svc.get("volumes", []):
            source, target, *_ = vol.split(":")
            if source.startswith("."):
                src = (COMPOSE_DIR / source).resolve()
                copy = root / "binds" / name / src.name
                copy.parent.mkdir(parents=True, exist_ok=True)
                mounts[target] = copy
            else:
                mounts[target] = root / "volumes" / source
                mounts[target].mkdir(parents=True, exist_ok=True)
        for t in svc.get("tmpfs", []):
            mounts[t] = root / "tmpfs" / name / t.strip("/").replace("/", "_")
            mounts[t].mkdir(parents=True, exist_ok=True)
        out[name] = PlannedService(name, [], mounts)
    # bind-mounted files: copies with the container paths inside mapped (after every volume is known)
    for name, svc in compose["services"].items():
        mounts = out[name].mounts
        for vol in svc.get("volumes", []):
            source, target, *_ = vol.split(":")
            if source.startswith("."):
                src = (COMPOSE_DIR / source).resolve()
                mounts[target].write_text(_map(src.read_text(), mounts))
        command = [_map(c, mounts) for c in svc["command"]]
        exe = _exe()
        if command[:1] == ["musclemon"]:
            argv = [*shlex.split(exe), *command[1:]]
        else:
            argv = [command[0], command[1], command[2].replace("musclemon ", f"{exe} ")]
        out[name].argv = argv
    return out


def on_loopback(services: dict[str, PlannedService], *, router_port: int, web_port: int, grpc_port: int) -> None:
    """Where no network namespaces can be made: the same command lines on loopback.

    Only what a container's own network would otherwise provide changes: the router listens on
    ``tls/127.0.0.1:<router_port>``, every client connects to ``tls/localhost:<router_port>`` (the
    router's certificate names localhost too), and the viewer binds 127.0.0.1 on free ports.
    """
    import json

    exe_args = {"router", "estimator", "logger", "viewer"}
    for name, s in services.items():
        if name == "pki":
            continue
        endpoint = json.dumps([f"tls/localhost:{router_port}"])
        if name == "router":
            s.argv += ["--listen", f"tls/127.0.0.1:{router_port}"]
        elif name in exe_args:
            s.argv += ["--cfg", f"connect/endpoints:{endpoint}"]
        else:  # a bed: sh -c "... exec musclemon acquisition ..."
            s.argv[2] += f" --cfg 'connect/endpoints:{endpoint}'"
        if name == "viewer":
            a = s.argv
            a[a.index("--bind") + 1] = "127.0.0.1"
            a[a.index("--web-port") + 1] = str(web_port)
            a[a.index("--grpc-port") + 1] = str(grpc_port)
