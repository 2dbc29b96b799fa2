"""tests/ keeps the rule of tests/README.md: folders without ``__init__.py``, unique test basenames, shared code
in tests/helpers, and the README's table names every folder."""

from __future__ import annotations

import ast
from collections import Counter
from pathlib import Path

from helpers.paths import TESTS

NOT_TEST_FOLDERS = {"helpers", "data", "__pycache__"}


def _test_files() -> list[Path]:
    return sorted(p for p in TESTS.rglob("test_*.py") if "__pycache__" not in p.parts)


def test_test_basenames_are_unique() -> None:
    # pytest's default import mode imports each test file by its basename
    twice = [name for name, n in Counter(p.name for p in _test_files()).items() if n > 1]
    assert not twice, f"test files that share a basename: {twice}"


def test_only_helpers_is_a_package() -> None:
    inits = [p.relative_to(TESTS).as_posix() for p in TESTS.rglob("__init__.py")]
    assert inits == ["helpers/__init__.py"], f"__init__.py outside tests/helpers: {inits}"


def _imported(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def test_tests_share_code_through_helpers_only() -> None:
    bad = []
    for path in _test_files():
        for mod in _imported(path):
            top = mod.split(".")[0]
            if top in ("tests", "conftest") or (top.startswith("test_") and not (path.parent / f"{top}.py").is_file()):
                bad.append(f"{path.relative_to(TESTS)} imports {mod}")
    assert not bad, "a test imports another folder's test module or conftest; move the code to tests/helpers:\n" + (
        "\n".join(bad)
    )


def test_no_test_file_lies_at_the_top() -> None:
    top = sorted(p.name for p in TESTS.glob("test_*.py"))
    assert not top, f"put these in the folder of the code they exercise (tests/README.md): {top}"


def test_the_readme_names_every_folder() -> None:
    readme = (TESTS / "README.md").read_text(encoding="utf-8")
    folders = {
        p.parent.relative_to(TESTS).as_posix()
        for p in _test_files()
        if p.parent != TESTS and p.parent.name not in NOT_TEST_FOLDERS
    }
    missing = sorted(f for f in folders if f"`{f}/`" not in readme)
    assert not missing, f"tests/README.md does not list: {missing}"
