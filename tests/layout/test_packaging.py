"""Packaging: one distribution per folder, every module at a path that ends with its import path, editable
installs by path, wheels that hold every module and data file, and a bed host that installs only its own."""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import tomllib
import venv
import zipfile
from pathlib import Path

import pytest

from helpers.paths import REPO

sys.path.insert(0, str(REPO))
from dev import DISTRIBUTIONS  # the list the README's commands install
from musclemon._version import __version__

DATA_SUFFIXES = (".py", ".pyi", ".proto", ".json", ".csv", ".toml", ".ino", ".h", ".cpp", ".json5")
HEAVY = ("rerun-sdk", "matplotlib", "piqp", "mcap", "cryptography")
"""What a bed host must not install (issue 21): the viewer, plots, the solver, recordings, the PKI."""


def _pyproject(folder: str) -> dict:
    return tomllib.loads((REPO / folder / "pyproject.toml").read_text(encoding="utf-8"))


def _modules(folder: str) -> list[Path]:
    root = REPO / folder
    return sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts and "build" not in p.parts)


def test_the_distributions_are_the_folders_of_the_layout() -> None:
    assert set(DISTRIBUTIONS) == {
        "shared",
        "services/acquisition",
        "services/estimator",
        "services/logger",
        "services/viewer",
        "services/replay",
        "bench",
    }
    names = set()
    for folder in DISTRIBUTIONS:
        project = _pyproject(folder)["project"]
        assert project["version"] == __version__, f"{folder}/pyproject.toml has {project['version']}, not {__version__}"
        names.add(project["name"])
        find = _pyproject(folder)["tool"]["setuptools"]["packages"]["find"]
        assert find["namespaces"] and find["include"] == ["musclemon*"], f"{folder}: packages are found, not listed"
    root = _pyproject(".")["project"]
    assert root["version"] == __version__
    tied = {d.split("[")[0].split("=")[0] for d in root["dependencies"]}
    assert tied == names, f"the root pyproject ties together {sorted(tied)}, the folders are {sorted(names)}"


@pytest.mark.parametrize("folder", DISTRIBUTIONS)
def test_every_module_lives_at_its_import_path(folder: str) -> None:
    root = REPO / folder
    assert not (root / "musclemon" / "__init__.py").exists(), "musclemon is a namespace package (no __init__.py)"
    for path in _modules(folder):
        rel = path.relative_to(root)
        assert rel.parts[0] == "musclemon", f"{path.relative_to(REPO)} is outside {folder}/musclemon/"
        name = ".".join(rel.with_suffix("").parts).removesuffix(".__init__")
        if name == "musclemon.messages.musclemon_pb2":
            continue  # generated; imported by the codec
        spec = importlib.util.find_spec(name)
        assert spec is not None and spec.origin is not None, f"{name} is not importable"
        assert Path(spec.origin).resolve() == path.resolve(), f"{name} resolves to {spec.origin}, not {path}"


def test_editable_installs_are_paths_not_import_hooks() -> None:
    import site

    pths = [p for d in site.getsitepackages() for p in Path(d).glob("__editable__*musclemon*")]
    assert pths, "dev.py installs the folders editable"
    hooks = [p.name for p in pths if p.suffix == ".py" or "import " in p.read_text(encoding="utf-8")]
    assert not hooks, f"editable installs through setuptools' import hook: {hooks}"
    lines = {line.strip() for p in pths for line in p.read_text(encoding="utf-8").splitlines() if line.strip()}
    assert lines == {str(REPO / d) for d in DISTRIBUTIONS}, lines


@pytest.mark.slow
@pytest.mark.parametrize("folder", DISTRIBUTIONS)
def test_wheel_holds_every_module_and_data_file(folder: str, tmp_path: Path) -> None:
    # Built from a copy: setuptools' build/ folder must not land in the checkout (a stale copy of every module).
    src = tmp_path / "src"
    shutil.copytree(REPO / folder, src, ignore=shutil.ignore_patterns("__pycache__", "build", "*.egg-info"))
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
            str(src),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert "warning" not in r.stderr.lower(), r.stderr
    (wheel,) = tmp_path.glob("*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for path in (REPO / folder / "musclemon").rglob("*"):
        if path.is_file() and "__pycache__" not in path.parts and path.name.endswith(DATA_SUFFIXES):
            arc = path.relative_to(REPO / folder).as_posix()
            assert arc in names, f"{arc} missing from {wheel.name}"
    if folder == "shared":
        assert "musclemon/messages/musclemon.proto" in names
        assert any(n.startswith("musclemon/model/data/") for n in names)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_bed_host_installs_the_acquisition_alone(tmp_path: Path) -> None:
    """``pip install ./shared ./services/acquisition`` into a fresh virtual environment: the bed host's command
    works and none of the heavy packages is there."""
    env_dir = tmp_path / "bedhost"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    copies = []
    for folder in ("shared", "services/acquisition"):  # from copies: no build/ folder left in the checkout
        dst = tmp_path / folder.replace("/", "_")
        shutil.copytree(REPO / folder, dst, ignore=shutil.ignore_patterns("__pycache__", "build", "*.egg-info"))
        copies.append(str(dst))
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", *copies], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    help_run = subprocess.run(
        [str(env_dir / "bin" / "musclemon"), "acquisition", "--help"], capture_output=True, text=True, env=env
    )
    assert help_run.returncode == 0 and "--port" in help_run.stdout, help_run.stderr
    listed = subprocess.run(
        [str(py), "-m", "pip", "list", "--format=freeze"], capture_output=True, text=True, env=env, check=True
    ).stdout.lower()
    installed = {line.split("==")[0] for line in listed.splitlines()}
    assert "musclemon-acquisition" in installed and "pyserial" in installed
    present = [h for h in HEAVY if h in installed]
    assert not present, f"a bed host installed {present}"
    # and a command of another host says it is not installed here, by name
    other = subprocess.run(
        [str(env_dir / "bin" / "musclemon"), "viewer", "--help"], capture_output=True, text=True, env=env
    )
    assert other.returncode == 2 and "not available" in other.stderr, other.stderr
