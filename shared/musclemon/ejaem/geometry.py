"""The EJAEM's planar geometry of the bed (the paper's Fig. 3, eq. 2).

The elbow B is the origin of the sagittal plane; the hand C sits at ``L1 (cos θ, sin θ)``, the band's
anchor D (load cell hook) at ``(S1, H)``, so the band length is (eq. 2)

    L(θ)² = (H − L1 sin θ)² + (S1 − L1 cos θ)².

θ = 0 is full extension. ``L`` has its minimum at ``θ* = atan2(H, S1)``; above θ* it grows with θ, so
the band is taut (``L > L0``) from an angle θ0 on, and the physical branch is θ ∈ [θ0, π].

References
----------
Li et al. (2019), Integrated System for Monitoring Muscular States during Elbow Flexor Resistance
Training in Bedridden Patients, BioMed Research International, doi:10.1155/2019/8963289.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MAX_ANGLE_RAD = math.radians(150.0)
"""Upper end of the elbow range the setup is checked over (the paper's Figs. 9-10 span 0-150°)."""


@dataclass(frozen=True)
class BedGeometry:
    """Ruler measurements of the bed, in metres (the paper's Fig. 3).

    Attributes
    ----------
    s1_m : x of the elbow from the anchor D (paper: S1).
    s2_m : x of the shoulder from the anchor D (paper: S2); S2 − S1 is the upper-arm length.
    l1_m : forearm length, elbow to hand C (paper: L1).
    l2_m : upper-arm length, shoulder to elbow (paper: L2).
    l0_m : band's slack (initial) length (paper: L0).
    h_m : height of the anchor D above the forearm's plane of rotation origin (paper: H).
    """

    s1_m: float
    s2_m: float
    l1_m: float
    l2_m: float
    l0_m: float
    h_m: float


def band_length_m(theta_rad: np.ndarray | float, g: BedGeometry) -> np.ndarray:
    """Band length L(θ) of eq. (2), in metres, for elbow angles ``theta_rad`` (any shape)."""
    th = np.asarray(theta_rad, dtype=float)
    return np.hypot(g.h_m - g.l1_m * np.sin(th), g.s1_m - g.l1_m * np.cos(th))


def min_length_angle_rad(g: BedGeometry) -> float:
    """θ* = atan2(H, S1), where L(θ) is shortest and the band's moment about the elbow changes sign."""
    return math.atan2(g.h_m, g.s1_m)


def taut_angle_rad(g: BedGeometry) -> float | None:
    """θ0: the angle on the physical branch (θ ≥ θ*) at which L(θ) = L0, or None if never taut by 150°.

    Solves eq. (2) with L = L0 in closed form: ``a sin θ + b cos θ = c`` with a = 2 H L1, b = 2 S1 L1,
    c = H² + S1² + L1² − L0²; ``θ = atan2(a, b) + acos(c / hypot(a, b))`` is the root above θ*.
    If the band is already taut at θ*, returns θ* (the caller reports that as ambiguous).
    """
    a = 2.0 * g.h_m * g.l1_m
    b = 2.0 * g.s1_m * g.l1_m
    c = g.h_m**2 + g.s1_m**2 + g.l1_m**2 - g.l0_m**2
    r = math.hypot(a, b)
    if c / r >= 1.0:  # L0 <= min L: taut everywhere
        return min_length_angle_rad(g)
    if c / r <= -1.0:  # L0 >= max L: never taut
        return None
    theta = math.atan2(a, b) + math.acos(c / r)
    return theta if theta <= MAX_ANGLE_RAD else None


def length_slope_m_per_rad(theta_rad: np.ndarray | float, g: BedGeometry) -> np.ndarray:
    """dL/dθ of eq. (2) in m/rad: ``L1 (S1 sin θ − H cos θ) / L``; positive above θ*.

    The band's elongation rate is ``dL/dt = (dL/dθ) ω``.
    """
    th = np.asarray(theta_rad, dtype=float)
    return length_slope_at_m_per_rad(th, band_length_m(th, g), g.l1_m, g.s1_m, g.h_m)


def length_slope_at_m_per_rad(
    theta_rad: np.ndarray,
    length_m: np.ndarray,
    l1_m: float | np.ndarray,
    s1_m: float | np.ndarray,
    h_m: float | np.ndarray,
) -> np.ndarray:
    """dL/dθ of eq. (2) at angles θ (rad) whose band length L (m) is known: ``L1 (S1 sin θ − H cos θ) / L``.

    The geometry (m) is a number or one value per sample (the EJAEM's kernel, which has L from eq. 1).
    """
    return l1_m * (s1_m * np.sin(theta_rad) - h_m * np.cos(theta_rad)) / length_m


def band_moment_nm(theta_rad: np.ndarray | float, force_n: np.ndarray | float, g: BedGeometry) -> np.ndarray:
    """Moment of the band force about the elbow (N·m), + flexion: ``|F| L1 (H cos θ − S1 sin θ) / L``.

    The force pulls the hand C towards the anchor D; its moment is ``−|F| dL/dθ`` (virtual work),
    so it extends the elbow (negative) for θ > θ*.
    """
    return -np.asarray(force_n, dtype=float) * length_slope_m_per_rad(theta_rad, g)
