"""The EJAEM and simulator modules' numpydoc "Parameters" sections name exactly the function's parameters."""

from __future__ import annotations

import inspect
import re

import pytest

from musclemon.ejaem import angle, band, derivative, loadcell, offline, stream
from musclemon.simulate import patient
from musclemon.tools import bench_ejaem, calibrate, simulate

MODULES = (angle, band, derivative, loadcell, offline, stream, patient, calibrate, simulate, bench_ejaem)


def _documented(doc: str) -> list[str] | None:
    m = re.search(r"\n\s*Parameters\n\s*-+\n(.*?)(\n\s*\n\s*[A-Z][a-z]+\n\s*-+\n|\Z)", doc, re.S)
    if not m:
        return None
    names = []
    for line in m.group(1).splitlines():
        hit = re.match(r"^\s{0,8}(\*{0,2}[a-z_][a-z0-9_]*(?:\s*,\s*[a-z_][a-z0-9_]*)*)\s*:", line)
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
    assert len(CASES) >= 12


@pytest.mark.parametrize(("qualname", "func", "doc"), CASES, ids=[c[0] for c in CASES])
def test_parameters_section_matches_signature(qualname, func, doc):
    documented = set(_documented(doc))
    params = {
        p.name
        for p in inspect.signature(func).parameters.values()
        if p.name not in ("self", "cls") and p.kind is not inspect.Parameter.VAR_POSITIONAL
    }
    assert documented == params, f"{qualname}: documented {sorted(documented)} vs signature {sorted(params)}"


def test_validation_numbers_are_what_the_roundtrip_computes():
    # docs/validation.md's movement-only table comes from `musclemon simulate roundtrip --tremor-amplitude-deg 0`.
    import dataclasses
    from pathlib import Path

    from musclemon.bedsetup import load_setup
    from musclemon.simulate.patient import ExercisePlan

    repo = Path(__file__).resolve().parent.parent
    doc = (repo / "docs" / "validation.md").read_text(encoding="utf-8")
    m = simulate.roundtrip(
        load_setup(repo / "examples" / "bed.toml"), dataclasses.replace(ExercisePlan(), tremor_amplitude_deg=0.0)
    )
    clean, noisy = m["noise-free"], m["realistic noise"]
    rows = [
        f"| θ RMS error, taut part (deg) | {clean['theta_rms_deg']:.1e} | {noisy['theta_rms_deg']:.3f} |",
        f"| θ max error, taut part (deg) | {clean['theta_max_deg']:.1e} | {noisy['theta_max_deg']:.2f} |",
        f"| ω RMS error, live causal (deg/s) | {clean['omega_rms_deg_s']:.2f} | {noisy['omega_rms_deg_s']:.2f} |",
        f"| ω RMS error, offline zero-phase (deg/s) | {clean['omega_offline_rms_deg_s']:.2f}"
        f" | {noisy['omega_offline_rms_deg_s']:.2f} |",
        f"| ω lag, live (ms) | {clean['omega_lag_ms']:.0f} | {noisy['omega_lag_ms']:.0f} |",
    ]
    for row in rows:
        assert row in doc, f"docs/validation.md should contain {row!r}"
    assert clean["theta_max_deg"] < 0.01 and noisy["theta_rms_deg"] < 0.5
