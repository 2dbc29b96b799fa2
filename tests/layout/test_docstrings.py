"""Docs in step with code: every numpydoc "Parameters" section names exactly the function's parameters.

Checked over every module of the shared library and the services (STYLE.md: "lint that parameter docs
match signatures").
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re

import pytest

import musclemon

_PACKAGES = ("musclemon", "musclemon.acquisition", "musclemon.estimator", "musclemon.logger", "musclemon.viewer")


def _modules():
    seen = {}
    for pkg_name in _PACKAGES:
        pkg = importlib.import_module(pkg_name)
        for info in pkgutil.walk_packages(pkg.__path__, prefix=pkg_name + "."):
            if info.name.endswith("_pb2") or info.name in seen:
                continue
            seen[info.name] = importlib.import_module(info.name)
    return list(seen.values())


MODULES = tuple(_modules())
assert musclemon.__name__ in {m.__name__.split(".")[0] for m in MODULES}


def _documented(doc: str) -> list[str] | None:
    """Parameter names of the numpydoc section: lines at the section's own indent, ``name`` or ``name : type``."""
    m = re.search(r"\n\s*Parameters\n\s*-+\n(.*?)(\n\s*\n\s*[A-Z][a-z]+\n\s*-+\n|\Z)", doc, re.S)
    if not m:
        return None
    lines = [ln for ln in m.group(1).splitlines() if ln.strip()]
    if not lines:
        return []
    base = min(len(ln) - len(ln.lstrip()) for ln in lines)
    names = []
    for line in lines:
        if len(line) - len(line.lstrip()) != base:
            continue
        hit = re.match(r"^\s*(\*{0,2}[a-z_][a-z0-9_]*(?:\s*,\s*[a-z_][a-z0-9_]*)*)\s*(?::.*)?$", line)
        if hit:
            names += [n.strip().lstrip("*") for n in hit.group(1).split(",")]
    return names


def _callables():
    for mod in MODULES:
        for name, obj in vars(mod).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != mod.__name__:
                continue
            if inspect.isfunction(obj):
                yield f"{mod.__name__}.{name}", obj, obj.__doc__ or ""
            elif inspect.isclass(obj):
                yield f"{mod.__name__}.{name}", obj.__init__, obj.__doc__ or ""
                for mname, meth in vars(obj).items():
                    if inspect.isfunction(meth) and not mname.startswith("_"):
                        yield f"{mod.__name__}.{name}.{mname}", meth, meth.__doc__ or ""


CASES = [(q, f, d) for q, f, d in _callables() if _documented(d) is not None]


def test_there_are_documented_functions_to_check():
    assert len(CASES) >= 40


@pytest.mark.parametrize(("qualname", "func", "doc"), CASES, ids=[c[0] for c in CASES])
def test_parameters_section_matches_signature(qualname, func, doc):
    documented = set(_documented(doc))
    params = {
        p.name
        for p in inspect.signature(func).parameters.values()
        if p.name not in ("self", "cls") and p.kind is not inspect.Parameter.VAR_POSITIONAL
    }
    assert documented == params, f"{qualname}: documented {sorted(documented)} vs signature {sorted(params)}"
