"""Every relative link of the docs, and every .md path named in code comments and docstrings, resolves.

Markdown: every relative link target of docs/**/*.md, README.md and the READMEs of shared/, services/ and
bench/ names a file or folder of the repository (resolved from the linking file's folder, as a renderer
does); links inside fenced code blocks are text, not links. Code: every path to a .md file named in a
comment or docstring of the *.py files under shared/, services/, bench/ and scripts/ exists relative to the
repository root (`docs/model.md#...`, `docs/adr/00xx-....md`) or to the naming file's folder; a bare name
(`README.md`) only relative to that folder. Anchors
(`#...`) are not checked: headings are reworded more often than files move, and a stale anchor still lands
on the right page. Any `adr/NNNN-title.md` named anywhere in the project's text files is an existing ADR.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SKIP_DIRS = {".venv", ".git", "build", "__pycache__", "node_modules", ".pytest_cache", ".ruff_cache"}

_FENCE = re.compile(r"^\s*(```|~~~)")
_INLINE_CODE = re.compile(r"`[^`]*`")
_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_REFERENCE = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$")
_MD_PATH = re.compile(r"(?<![\w./-])((?:\.{1,2}/)?(?:[\w.-]+/)*[\w-][\w.-]*\.md)(?:#[\w.-]*)?(?![\w/-])")
_ADR = re.compile(r"adr/(\d{4}-[-a-z0-9]+\.md)")
_EXTERNAL = re.compile(r"^(?:[a-z][a-z0-9+.-]*:|//|#)", re.I)


def _files(top: str, pattern: str) -> list[Path]:
    base = ROOT / top
    if base.is_file():
        return [base]
    return sorted(p for p in base.rglob(pattern) if p.is_file() and not SKIP_DIRS & set(p.relative_to(ROOT).parts))


def _markdown_files() -> list[Path]:
    files = [*_files("docs", "*.md"), *_files("README.md", "*"), *_files("bench/README.md", "*")]
    files += _files("services", "README.md") + _files("shared", "README.md")
    return files


def _python_files() -> list[Path]:
    return [p for top in ("shared", "services", "bench", "scripts") for p in _files(top, "*.py")]


def _markdown_links(text: str) -> Iterator[tuple[int, str]]:
    fenced = False
    for lineno, line in enumerate(text.splitlines(), 1):
        if _FENCE.match(line):
            fenced = not fenced
            continue
        if fenced:
            continue
        line = _INLINE_CODE.sub("", line)
        for m in [*_LINK.finditer(line), *_REFERENCE.finditer(line)]:
            yield lineno, m.group(1)


def _comments_and_docstrings(source: str) -> Iterator[tuple[int, str]]:
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            yield tok.start[0], tok.string
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            doc = ast.get_docstring(node, clean=False)
            if doc is not None:
                yield node.body[0].lineno, doc


def _resolves(target: str, *bases: Path) -> bool:
    path = target.split("#", 1)[0].split("?", 1)[0]
    return not path or any((base / path).exists() for base in bases)


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def test_the_link_sources_are_found() -> None:
    """A moved folder must not turn this test into one that checks nothing."""
    md = {_rel(p) for p in _markdown_files()}
    assert {
        "README.md",
        "docs/deployment.md",
        "docs/benchmarks.md",
        "shared/README.md",
        "bench/README.md",
        "services/acquisition/README.md",
    } <= md, sorted(md)
    assert any(p.startswith("docs/adr/") for p in md)
    assert len(_python_files()) > 100


@pytest.mark.parametrize("path", _markdown_files(), ids=_rel)
def test_every_relative_markdown_link_resolves(path: Path) -> None:
    dead = [
        f"{_rel(path)}:{n}: {t}"
        for n, t in _markdown_links(path.read_text(encoding="utf-8"))
        if not _EXTERNAL.match(t) and not _resolves(t, path.parent)
    ]
    assert not dead, "dead links:\n" + "\n".join(dead)


def test_every_md_path_in_code_comments_resolves() -> None:
    dead: list[str] = []
    for path in _python_files():
        for lineno, text in _comments_and_docstrings(path.read_text(encoding="utf-8")):
            for m in _MD_PATH.finditer(text):
                bases = (ROOT, path.parent) if "/" in m.group(1) else (path.parent,)
                if not _resolves(m.group(1), *bases):
                    dead.append(f"{_rel(path)}:{lineno}: {m.group(1)}")
    assert not dead, "comments and docstrings name missing files:\n" + "\n".join(dead)


def test_every_named_adr_exists() -> None:
    have = {p.name for p in (ROOT / "docs" / "adr").glob("*.md")}
    dead: list[str] = []
    for top in ("shared", "services", "bench", "scripts", "tests", "docs", "compose", "examples"):
        for path in _files(top, "*"):
            if path.suffix not in {".py", ".md", ".toml", ".yaml", ".yml", ".json5", ".service", ".txt"}:
                continue
            for lineno, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
                dead += [f"{_rel(path)}:{lineno}: {m}" for m in _ADR.findall(line) if m not in have]
    for path in ROOT.glob("*"):
        if path.is_file() and path.suffix in {".md", ".py", ".toml"}:
            text = path.read_text(encoding="utf-8", errors="replace")
            dead += [f"{_rel(path)}: {m}" for m in _ADR.findall(text) if m not in have]
    assert not dead, "ADRs named but missing:\n" + "\n".join(dead)


_TEST_PATH = re.compile(r"(?<![\w/.-])(tests/(?:[\w-]+/)*[\w-]+\.py)(?:::(\w+))?")


def _defines(path: Path, name: str) -> bool:
    return re.search(rf"^\s*(?:async\s+)?(?:def|class)\s+{name}\b", path.read_text(encoding="utf-8"), re.M) is not None


def test_every_test_named_in_the_docs_and_code_exists() -> None:
    """A number in the docs is held against a test named there (``tests/....py`` or ``tests/....py::test_x``):
    that test must exist, or the reference points at nothing (moved files left stale names in ADRs)."""
    sources = [*_markdown_files(), *_python_files()]
    dead: list[str] = []
    named = 0
    for path in sources:
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for m in _TEST_PATH.finditer(line):
                named += 1
                target = ROOT / m.group(1)
                if not target.is_file():
                    dead.append(f"{_rel(path)}:{lineno}: {m.group(1)} (no such file)")
                elif m.group(2) and not _defines(target, m.group(2)):
                    dead.append(f"{_rel(path)}:{lineno}: {m.group(0)} (no such test)")
    assert named > 20, "the pattern no longer finds the tests the docs name"
    assert not dead, "tests named but missing:\n" + "\n".join(dead)
