"""Packaging: every import package is listed in pyproject.toml and lands in the wheel with its data."""

from __future__ import annotations

import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from helpers.paths import REPO

PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
MAPPING = PYPROJECT["tool"]["setuptools"]["package-dir"]
LISTED = set(PYPROJECT["tool"]["setuptools"]["packages"])


def _package_of(folder: Path) -> str:
    best = max(
        (pkg for pkg, d in MAPPING.items() if folder == REPO / d or (REPO / d) in folder.parents),
        key=lambda pkg: len(MAPPING[pkg]),
    )
    rel = folder.relative_to(REPO / MAPPING[best])
    return ".".join([best, *rel.parts]) if rel.parts else best


def _source_packages() -> set[str]:
    found = set()
    for top in ("shared", "services"):
        for init in (REPO / top).rglob("__init__.py"):
            found.add(_package_of(init.parent))
    return found


def _data_packages() -> set[str]:
    """Listed packages that are data folders (no Python in them), e.g. musclemon.model.data."""
    out = set()
    for pkg in LISTED:
        base = max((p for p in MAPPING if pkg == p or pkg.startswith(p + ".")), key=len)
        folder = (REPO / MAPPING[base]).joinpath(*pkg.split(".")[len(base.split(".")) :])
        if folder.is_dir() and not any(folder.glob("*.py")):
            out.add(pkg)
    return out


def test_every_folder_with_an_init_is_a_listed_package() -> None:
    missing = _source_packages() - LISTED
    assert not missing, f"add to [tool.setuptools] packages in pyproject.toml: {sorted(missing)}"
    stale = LISTED - _source_packages() - _data_packages()
    assert not stale, f"listed but no folder: {sorted(stale)}"
    assert "musclemon.model.data" in _data_packages(), "the model's data folder is listed (no setuptools warning)"


@pytest.mark.slow
def test_wheel_holds_every_module_and_data_file(tmp_path: Path) -> None:
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(REPO),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    (wheel,) = tmp_path.glob("musclemon-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for pkg in LISTED:
        folder = REPO / MAPPING[max((p for p in MAPPING if pkg == p or pkg.startswith(p + ".")), key=len)]
        sub = pkg.split(".")[
            len(max((p for p in MAPPING if pkg == p or pkg.startswith(p + ".")), key=len).split(".")) :
        ]
        src = folder.joinpath(*sub)
        for f in src.iterdir():
            if f.suffix in (
                ".py",
                ".proto",
                ".json",
                ".csv",
                ".toml",
                ".ino",
                ".h",
                ".cpp",
                ".json5",
            ) or f.name.endswith(".pyi"):
                arc = "/".join([*pkg.split("."), f.name])
                assert arc in names, f"{arc} missing from the wheel"
        for data_dir in ("data",):
            d = src / data_dir
            if d.is_dir():
                for f in d.iterdir():
                    arc = "/".join([*pkg.split("."), data_dir, f.name])
                    assert arc in names, f"data file {arc} missing from the wheel"
    assert "musclemon/messages/musclemon.proto" in names
