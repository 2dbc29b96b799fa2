"""Muscle architecture: the paper's Table 1 in SI, and tendon slack lengths that fit the model's paths.

Table 1 (Garner & Pandy 2003 via the paper) gives, per muscle part, PCSA (cm²), optimal fibre length
l0 (cm; the table's header says "(N)", a typo), v0 = 10 l0 (cm/s), tendon slack length (cm), F0 (N)
and pennation (deg). :data:`TABLE1` holds the numbers exactly as printed; :func:`table1_si` converts
them once to m, m², m/s, rad.

Table 1's slack lengths belong to Garner & Pandy's Visible-Human paths. On the MoBL/MyoArm paths used
here some of them give impossible fibre lengths; :func:`check_slack` finds those and
:func:`rederive_slack` replaces them by a documented rule (docs/adr/0022-tendon-slack-rule.md):

    a muscle whose normalized fibre length ``l̃ = (l_mt − l_ts) / (l0 cos φ)`` (rigid tendon, eq. 8)
    leaves [L_MIN, L_MAX] = [0.5, 1.7] anywhere over the model's elbow range gets the slack length
    nearest to Table 1's that keeps l̃ inside [L_MIN, L_MAX] over the whole range, i.e. Table 1's
    value clipped to ``[l_mt,max − L_MAX·l0 cos φ, l_mt,min − L_MIN·l0 cos φ]``. If that interval is
    empty (the path's excursion is too long for l0), the fibre is put at optimal length at the middle
    of its muscle-tendon length range: ``l_ts = (l_mt,min + l_mt,max)/2 − l0 cos φ``.

PCSA, F0, l0, v0 and pennation are always Table 1's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from musclemon.errors import ModelError

TABLE1: tuple[tuple[str, float, float, float, float, float, float], ...] = (
    # name, PCSA cm², l0 cm, v0 cm/s, slack cm, F0 N, pennation deg  (paper Table 1, as printed)
    ("TRClg", 19.07, 15.24, 152.4, 19.05, 629.21, 15.00),
    ("TRClt", 38.45, 6.17, 61.7, 19.64, 1268.87, 15.00),
    ("TRCm", 18.78, 4.90, 49.0, 12.19, 619.67, 15.00),
    ("BRA", 25.88, 10.28, 102.8, 1.75, 853.90, 15.00),
    ("BRD", 3.08, 27.03, 270.3, 6.04, 101.58, 5.00),
    ("BICl", 11.91, 15.36, 153.6, 22.93, 392.91, 10.00),
    ("BICs", 13.99, 13.07, 130.7, 22.98, 461.76, 10.00),
)
L_MIN = 0.5
"""Shortest plausible normalized fibre length over the range (the Gordon active curve is ~0 below 0.4)."""
L_MAX = 1.7
"""Longest plausible normalized fibre length (passive force is already about F0 at 1.6-1.7)."""


@dataclass(frozen=True)
class MuscleArchitecture:
    """One muscle part's Hill-model parameters in SI (paper Table 1; slack possibly re-derived).

    Attributes
    ----------
    name : the paper's abbreviation (TRClg, ..., BICs).
    pcsa_m2 : physiological cross-sectional area A_i of eq. (5), m².
    f0_n : maximum isometric fibre force F0, N.
    l0_m : optimal fibre length, m.
    v0_m_s : maximum fibre shortening velocity, m/s (= 10 l0 per second).
    tendon_slack_m : tendon slack length (rigid tendon length of eq. 8), m.
    pennation_rad : constant pennation angle φ, rad.
    """

    name: str
    pcsa_m2: float
    f0_n: float
    l0_m: float
    v0_m_s: float
    tendon_slack_m: float
    pennation_rad: float


def table1_si() -> tuple[MuscleArchitecture, ...]:
    """Table 1 converted to SI (cm → m, cm² → m², cm/s → m/s, deg → rad), MUSCLES order."""
    out = []
    for name, pcsa, l0, v0, lts, f0, pen in TABLE1:
        out.append(MuscleArchitecture(name, pcsa * 1e-4, f0, l0 * 1e-2, v0 * 1e-2, lts * 1e-2, math.radians(pen)))
    return tuple(out)


def validate(arch: tuple[MuscleArchitecture, ...]) -> None:
    """Raise :class:`ModelError` naming the muscle and value when a parameter is unusable."""
    for a in arch:
        for field in ("pcsa_m2", "f0_n", "l0_m", "v0_m_s"):
            v = getattr(a, field)
            if not (math.isfinite(v) and v > 0):
                raise ModelError(f"{a.name}: {field} must be positive and finite, got {v!r}")
        if not (math.isfinite(a.tendon_slack_m) and a.tendon_slack_m >= 0):
            raise ModelError(f"{a.name}: tendon_slack_m must be >= 0, got {a.tendon_slack_m!r}")
        if not (math.isfinite(a.pennation_rad) and 0 <= a.pennation_rad < math.pi / 2):
            raise ModelError(f"{a.name}: pennation_rad must be in [0, pi/2), got {a.pennation_rad!r}")


def normalized_fibre_length(mt_length_m: np.ndarray, arch: tuple[MuscleArchitecture, ...]) -> np.ndarray:
    """l̃ = (l_mt − l_ts) / (l0 cos φ), (n, 7), for a rigid tendon and constant pennation (eq. 8)."""
    lts = np.array([a.tendon_slack_m for a in arch])
    l0c = np.array([a.l0_m * math.cos(a.pennation_rad) for a in arch])
    return (mt_length_m - lts) / l0c


def check_slack(mt_length_m: np.ndarray, arch: tuple[MuscleArchitecture, ...]) -> list[str]:
    """Names of muscles whose fibre length leaves [L_MIN, L_MAX]·l0 over the sampled l_mt (n, 7)."""
    lt = normalized_fibre_length(mt_length_m, arch)
    bad = (lt.min(axis=0) < L_MIN) | (lt.max(axis=0) > L_MAX)
    return [a.name for a, b in zip(arch, bad, strict=True) if b]


def rederive_slack(
    mt_length_m: np.ndarray, arch: tuple[MuscleArchitecture, ...]
) -> tuple[tuple[MuscleArchitecture, ...], list[str]]:
    """Apply the slack rule of the module docstring; returns the new architecture and the changed names."""
    bad = set(check_slack(mt_length_m, arch))
    out = []
    for k, a in enumerate(arch):
        if a.name in bad:
            lo_mt, hi_mt = float(mt_length_m[:, k].min()), float(mt_length_m[:, k].max())
            l0c = a.l0_m * math.cos(a.pennation_rad)
            lo, hi = hi_mt - L_MAX * l0c, lo_mt - L_MIN * l0c
            lts = min(max(a.tendon_slack_m, lo), hi) if lo <= hi else 0.5 * (lo_mt + hi_mt) - l0c
            out.append(replace(a, tendon_slack_m=lts))
        else:
            out.append(a)
    return tuple(out), [a.name for a in arch if a.name in bad]
