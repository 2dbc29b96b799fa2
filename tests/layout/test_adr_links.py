"""Every ADR a file of the project names exists: a renamed or renumbered ADR leaves no dead link."""

from __future__ import annotations

import re

from helpers.paths import REPO

ROOT = REPO
ADR = re.compile(r"adr/(\d{4}-[-a-z0-9]+\.md)")
SOURCES = ("shared", "services", "tests", "tools", "docs", "compose", "README.md")


def test_every_named_adr_exists() -> None:
    have = {p.name for p in (ROOT / "docs" / "adr").glob("*.md")}
    dead: list[str] = []
    for top in SOURCES:
        base = ROOT / top
        for path in [base] if base.is_file() else sorted(base.rglob("*")):
            if path.suffix not in {".py", ".md", ".toml", ".yaml", ".yml"} or not path.is_file():
                continue
            for lineno, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
                dead += [f"{path.relative_to(ROOT)}:{lineno}: {m}" for m in ADR.findall(line) if m not in have]
    assert not dead, "ADRs named but missing:\n" + "\n".join(dead)
