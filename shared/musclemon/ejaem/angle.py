"""Elbow angle from band length: eq. (2) solved exactly, on the physical branch.

Expanding eq. (2), ``(H − L1 sin θ)² + (S1 − L1 cos θ)² = L²``, gives ``a sin θ + b cos θ = c`` with

    a = 2 H L1,   b = 2 S1 L1,   c = H² + S1² + L1² − L².

With ``R = hypot(a, b)`` and ``θ* = atan2(a, b) = atan2(H, S1)`` this is ``R cos(θ − θ*) = c``, so

    θ = θ* ± acos(c / R).

L(θ) is shortest at θ* and grows with θ above it; the setup is validated so that the band is slack
at θ* (L(θ*) < L0), hence every taut length L ≥ L0 has exactly one root above θ*, the ``+`` one. That
root is a continuous, strictly increasing function of L, so consecutive samples stay on the same
branch by construction: there is no branch switching to track. A length no angle can produce
(``|c| > R``) is reported invalid, never clamped into a made-up angle.

References
----------
Li et al. (2019), BioMed Research International, doi:10.1155/2019/8963289, eq. (2)-(3), Fig. 3.
"""

from __future__ import annotations

import math

import numpy as np

from musclemon.ejaem.geometry import (
    MAX_ANGLE_RAD,
    BedGeometry,
    band_length_m,
    min_length_angle_rad,
    taut_angle_rad,
)
from musclemon.errors import SetupError


def check_observable(g: BedGeometry) -> float:
    """θ0 of a geometry whose angle is observable from the band; raise :class:`SetupError` otherwise.

    Raises when the band is never taut over 0-150° (always slack) or is already taut at θ*
    (always taut: an angle below θ* would give the same length as one above it).
    """
    theta_star = min_length_angle_rad(g)
    l_min = float(band_length_m(theta_star, g))
    if l_min >= g.l0_m:
        raise SetupError(
            f"geometry: the band is taut at every angle (L0 = {g.l0_m * 1e3:.1f} mm is not longer than the"
            f" shortest hand-to-anchor distance {l_min * 1e3:.1f} mm at {math.degrees(theta_star):.1f} degrees),"
            " so the angle is ambiguous"
        )
    theta0 = taut_angle_rad(g)
    if theta0 is None:
        l_max = float(band_length_m(MAX_ANGLE_RAD, g))
        raise SetupError(
            f"geometry: the band never becomes taut over 0-150 degrees (L0 = {g.l0_m * 1e3:.1f} mm, but the"
            f" hand-to-anchor distance reaches only {l_max * 1e3:.1f} mm at 150 degrees)"
        )
    return theta0


def theta_on_branch_rad(
    length_m: np.ndarray, k_m2: float | np.ndarray, r_m2: float | np.ndarray, theta_star_rad: float | np.ndarray
) -> np.ndarray:
    """θ = θ* + acos((k − L²) / R) of eq. (2), k = H² + S1² + L1², R = 2 L1 hypot(H, S1); NaN where |c/R| > 1.

    The one implementation of eq. (2) inverted: :class:`AngleSolver` calls it with its constants, the
    EJAEM's kernel (:func:`musclemon.ejaem.kernel.sample_map`) with one value per sample.

    Parameters
    ----------
    length_m : (n,) float ndarray
        Band length L (m).
    k_m2, r_m2, theta_star_rad : float or (n,) ndarray
        The geometry's k (m²), R (m²) and θ* (rad).

    Returns
    -------
    (n,) ndarray
        θ (rad) on the branch θ ≥ θ*; NaN where no angle gives that length (or L is NaN).
    """
    ratio = (k_m2 - length_m * length_m) / r_m2
    with np.errstate(invalid="ignore"):  # |ratio| > 1: no angle (NaN), reported by the caller
        return theta_star_rad + np.arccos(ratio)


class AngleSolver:
    """θ(L) of eq. (2) for one bed geometry, vectorized over samples.

    Parameters
    ----------
    g : BedGeometry
        The bed; must be observable (:func:`check_observable`).
    """

    def __init__(self, g: BedGeometry) -> None:
        self.geometry = g
        self.theta0_rad = check_observable(g)
        self.theta_star_rad = min_length_angle_rad(g)
        a = 2.0 * g.h_m * g.l1_m
        b = 2.0 * g.s1_m * g.l1_m
        self.k_m2 = g.h_m**2 + g.s1_m**2 + g.l1_m**2
        self.r_m2 = math.hypot(a, b)

    def theta_rad(self, length_m: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Elbow angle (rad, 0 = full extension) for band lengths (m) on the branch θ ≥ θ*.

        Parameters
        ----------
        length_m : (n,) array_like
            Band length L (m).

        Returns
        -------
        theta_rad : (n,) ndarray
            θ = θ* + acos((H² + S1² + L1² − L²) / R); NaN where no angle gives that length.
        valid : (n,) bool ndarray
            False where ``|c| > R`` (L shorter than the hand can come to D, or longer than it can
            reach) or L is NaN.
        """
        theta = theta_on_branch_rad(np.asarray(length_m, dtype=float), self.k_m2, self.r_m2, self.theta_star_rad)
        return theta, theta == theta

    def length_m(self, theta_rad: np.ndarray | float) -> np.ndarray:
        """L(θ) of eq. (2) (m); the forward map the solver inverts."""
        return band_length_m(theta_rad, self.geometry)
