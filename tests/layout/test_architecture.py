"""The layout rules of STYLE.md: services never import one another, shared code never imports a
service, a bed host loads no model/solver/viewer code, and only musclemon.keys names keys."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from helpers.paths import REPO

SERVICES = ("acquisition", "estimator", "logger", "viewer", "replay")


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return out


def _py_files(root: Path) -> list[Path]:
    return [p for p in root.rglob("*.py") if "_pb2" not in p.name]


@pytest.mark.parametrize("service", SERVICES)
def test_services_never_import_one_another(service: str) -> None:
    others = [s for s in SERVICES if s != service]
    for path in _py_files(REPO / "services" / service):
        for mod in _imports(path):
            for other in others:
                assert not (mod == f"musclemon.{other}" or mod.startswith(f"musclemon.{other}.")), (
                    f"{path.relative_to(REPO)} imports {mod}: services talk over the bus, not by import"
                )


def test_shared_code_never_imports_a_service() -> None:
    for path in _py_files(REPO / "shared"):
        if path.relative_to(REPO).as_posix() == "shared/musclemon/cli.py":
            continue  # the dispatcher names service modules as strings and imports the chosen one at call time
        for mod in _imports(path):
            for svc in SERVICES:
                assert not (mod == f"musclemon.{svc}" or mod.startswith(f"musclemon.{svc}.")), (
                    f"{path.relative_to(REPO)} imports {mod}: shared code must not depend on a service"
                )


def test_bed_host_loads_no_model_solver_or_viewer() -> None:
    code = (
        "import sys, musclemon.acquisition.main as m\n"
        "m.build_parser()\n"
        "heavy = ('scipy', 'piqp', 'rerun', 'matplotlib', 'mujoco', 'musclemon.model')\n"
        "bad = sorted(n for n in heavy if n in sys.modules)\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"musclemon.acquisition loaded {out}: a bed host must carry only what it runs"


def test_only_the_keys_module_spells_keys() -> None:
    offenders = []
    for root in (REPO / "shared", REPO / "services"):
        for path in _py_files(root):
            if path.relative_to(REPO).as_posix() == "shared/musclemon/keys.py":
                continue
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                text = None
                if isinstance(node, ast.Constant) and isinstance(node.value, str):
                    text = node.value
                elif isinstance(node, ast.JoinedStr):
                    text = "".join(v.value if isinstance(v, ast.Constant) else "{}" for v in node.values)
                # a key has at least musclemon/<ward>/<kind>/...; "musclemon/<version>" is not one
                if text and text.startswith("musclemon/") and text.count("/") >= 2:
                    offenders.append(f"{path.relative_to(REPO)}:{node.lineno}: {text!r}")
    assert not offenders, "keys must be built by musclemon.keys only:\n" + "\n".join(offenders)
