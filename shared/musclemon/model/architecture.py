"""Muscle architecture: the paper's Table 1 in SI, fitted to the model's paths by one written rule.

Table 1 (Garner & Pandy 2003 via the paper) gives, per muscle part, PCSA (cm²), optimal fibre length
l0 (cm; the table's header says "(N)", a typo), v0 = 10 l0 (cm/s), tendon slack length (cm), F0 (N)
and pennation (deg). :data:`TABLE1` holds the numbers exactly as printed; :func:`table1_si` converts
them once to m, m², m/s, rad.

Table 1's slack lengths (and for short-fibred heads its l0) belong to Garner & Pandy's Visible-Human
paths. On the MoBL/MyoArm paths used here they stretch some muscles far onto the passive curve (the
relaxed arm becomes a stiff spring) and squeeze others off the active curve. :func:`fit_to_paths`
applies the rule of docs/adr/0024-passive-operating-range.md, with a rigid tendon (eq. 8) and the
normalized fibre length ``l̃ = (l_mt − l_ts) / (l0 cos φ)`` over the model's elbow range (0-150°,
generic model, neutral rotation):

1. **Optimal fibre length.** If the path's excursion is longer than the operating span,
   ``(l_mt,max − l_mt,min) / (l0 cos φ) > L_LONG − L_SHORT``, l0 is lengthened to
   ``(l_mt,max − l_mt,min) / ((L_LONG − L_SHORT) cos φ)`` (v0 = 10 l0 follows); otherwise Table 1's l0.
2. **Tendon slack length.** ``l_ts = l_mt,max − L_LONG · l0 cos φ``: the fibre reaches L_LONG = 1.17 l0
   at the end of the range where the muscle is longest (full flexion for the triceps, full extension
   for the flexors), so its passive force (zero up to l0 on the Delp curve, 0.09 F0 at 1.17 l0) rises
   only over the last part of the range, and it never gets shorter than L_SHORT = 0.57 l0.

PCSA and F0 are always Table 1's: they are eq. (5)'s cost and bound.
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
L_LONG = 1.17
"""Longest normalized fibre length over the range, reached at its end: passive force f_P(1.17) = 0.09 F0 there
(less than a tenth of F0), zero below l0 (Delp 1990 curve), so the relaxed arm's passive moment is small through
mid-range."""
L_SHORT = 0.57
"""Shortest normalized fibre length over the range, L_LONG − 0.6: the Gordon active curve gives 0.38 F0 there and
at least half of F0 from 0.6 l0 on."""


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


@dataclass(frozen=True)
class FitChange:
    """What :func:`fit_to_paths` changed for one muscle: Table 1's and the fitted l0 and l_ts, m."""

    name: str
    l0_table_m: float
    l0_m: float
    tendon_slack_table_m: float
    tendon_slack_m: float

    @property
    def l0_changed(self) -> bool:
        return self.l0_m != self.l0_table_m


def fit_to_paths(
    mt_length_m: np.ndarray, arch: tuple[MuscleArchitecture, ...]
) -> tuple[tuple[MuscleArchitecture, ...], tuple[FitChange, ...]]:
    """The rule of the module docstring (ADR 0024) applied to every muscle.

    Parameters
    ----------
    mt_length_m : (n, m) ndarray
        l_mt sampled over the model's elbow range (generic model, neutral rotation), m.
    arch : Table 1 in SI (:func:`table1_si`), MUSCLES order.

    Returns
    -------
    (architecture, changes)
        The fitted architecture (PCSA and F0 unchanged, v0 = 10 l0) and one :class:`FitChange` per muscle.
    """
    lmt = np.asarray(mt_length_m, float)
    out, changes = [], []
    span = L_LONG - L_SHORT
    for k, a in enumerate(arch):
        lo_mt, hi_mt = float(lmt[:, k].min()), float(lmt[:, k].max())
        cos_p = math.cos(a.pennation_rad)
        l0 = a.l0_m
        if (hi_mt - lo_mt) / (l0 * cos_p) > span:
            l0 = (hi_mt - lo_mt) / (span * cos_p)
        lts = hi_mt - L_LONG * l0 * cos_p
        out.append(replace(a, l0_m=l0, v0_m_s=10.0 * l0, tendon_slack_m=lts))
        changes.append(FitChange(a.name, a.l0_m, l0, a.tendon_slack_m, lts))
    return tuple(out), tuple(changes)
