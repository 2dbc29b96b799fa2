"""The band's load-length curve: Ψ1 of eq. (1), fitted from the calibration points of Fig. 4.

The paper writes ``L = Ψ1(|F_rope|)`` with Ψ1 a polynomial. We fit the length *change*
``ΔL(F) = L − L0 = Σ_{k=1..d} c_k F^k`` (metres, newtons) by least squares, with no constant term:
ΔL(0) = 0 is the definition of the slack length L0 measured on the bed, so the curve meets the
slack clamp continuously (docs/adr/0010-band-fit.md). The degree is given, or chosen by
leave-one-out cross-validation. A fit whose slope dΔL/dF is not positive everywhere on the
calibrated range ``[0, F_max]`` is rejected: the angle would not be a function of the force.

Outside the calibrated range the model continues along the tangent at ``F_max`` and says so
(``in_range`` is False), so a force beyond calibration is never silently extrapolated by a
polynomial that may turn over.

References
----------
Li et al. (2019), BioMed Research International, doi:10.1155/2019/8963289, eq. (1) and Fig. 4.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from musclemon.bedsetup import MIN_CALIBRATION_POINTS, BandFit, BedSetup
from musclemon.errors import CalibrationError

MAX_DEGREE = 6
"""Highest polynomial degree tried or accepted (bedsetup's ``band.fit_degree`` allows 1-6)."""

CV_TOLERANCE = 1.10
CV_ABS_TOLERANCE_M = 1e-5
"""Cross-validation picks the lowest degree whose leave-one-out RMS error is within 10 % (or 10 µm,
well below a ruler's resolution) of the best one: a higher degree must earn its keep."""

_MONOTONIC_GRID = 2001  # slope checked at this many forces over [0, F_max]
_INVERSE_TABLE = 4097  # knots of the force(length) lookup table before Newton refinement


@dataclass(frozen=True)
class CrossValidation:
    """Leave-one-out results per candidate degree (``rms_m`` NaN where the fit was not monotonic)."""

    degrees: tuple[int, ...]
    rms_m: tuple[float, ...]
    monotonic: tuple[bool, ...]
    chosen: int


def _as_points(points_m_n: object) -> tuple[np.ndarray, np.ndarray]:
    """Validate calibration points; return (length change in m, force in N) sorted by length."""
    try:
        p = np.array(points_m_n, dtype=float)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"calibration points must be (length change m, force N) pairs: {exc}") from None
    if p.ndim != 2 or p.shape[1] != 2:
        raise CalibrationError(f"calibration points must have shape (n, 2) [length change m, force N], got {p.shape}")
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise CalibrationError(f"calibration point {i} = {p[i].tolist()} is not finite")
    neg = (p < 0).any(axis=1)
    if neg.any():
        i = int(np.flatnonzero(neg)[0])
        raise CalibrationError(f"calibration point {i} = {p[i].tolist()} has a negative length change or force")
    if len(p) < MIN_CALIBRATION_POINTS:
        raise CalibrationError(
            f"{len(p)} calibration points; at least {MIN_CALIBRATION_POINTS} are needed to fit eq. 1"
        )
    order = np.lexsort((p[:, 1], p[:, 0]))
    dl, f = p[order, 0], p[order, 1]
    for i in range(1, len(dl)):
        if dl[i] == dl[i - 1]:
            raise CalibrationError(
                f"two calibration points at length change {dl[i] * 1e3:g} mm"
                f" (forces {f[i - 1]:g} N and {f[i]:g} N): remove the duplicate"
            )
        if f[i] == f[i - 1]:
            raise CalibrationError(
                f"calibration points are not monotonic: force stays at {f[i]:g} N from {dl[i - 1] * 1e3:g} mm"
                f" to {dl[i] * 1e3:g} mm (a slack stretch belongs in L0, not in the curve)"
            )
        if f[i] < f[i - 1]:
            raise CalibrationError(
                f"calibration points are not monotonic: force falls from {f[i - 1]:g} N at {dl[i - 1] * 1e3:g} mm"
                f" to {f[i]:g} N at {dl[i] * 1e3:g} mm"
            )
    if f[-1] <= 0:
        raise CalibrationError("every calibration point has zero force: the band was never stretched")
    return dl, f


def _design(f_scaled: np.ndarray, degree: int) -> np.ndarray:
    # Columns x, x², …, x^d (no constant: ΔL(0) = 0).
    return np.stack([f_scaled**k for k in range(1, degree + 1)], axis=1)


def _fit_scaled(x: np.ndarray, dl: np.ndarray, degree: int) -> np.ndarray:
    coef, *_ = np.linalg.lstsq(_design(x, degree), dl, rcond=None)
    return coef


def _first_non_increasing(coef_scaled: np.ndarray) -> float | None:
    """Scaled force in [0, 1] where dΔL/dx ≤ 0 first happens, or None if the fit is monotonic."""
    g = np.linspace(0.0, 1.0, _MONOTONIC_GRID)
    slope = sum(k * coef_scaled[k - 1] * g ** (k - 1) for k in range(1, len(coef_scaled) + 1))
    bad = np.flatnonzero(slope <= 0.0)
    return float(g[bad[0]]) if bad.size else None


def cross_validate(points_m_n: object, degrees: tuple[int, ...] | None = None) -> CrossValidation:
    """Leave-one-out RMS error of the fits of each degree (non-monotonic fits are not eligible).

    Parameters
    ----------
    points_m_n : (n, 2) array_like
        Calibration points [length change in m, force in N].
    degrees : tuple of int, optional
        Candidates; default 1 … min(6, n − 2), so that every left-out fit is overdetermined.
    """
    dl, f = _as_points(points_m_n)
    fmax = float(f[-1])
    x = f / fmax
    n = len(dl)
    if degrees is None:
        degrees = tuple(range(1, min(MAX_DEGREE, n - 2) + 1))
    rms: list[float] = []
    mono: list[bool] = []
    for d in degrees:
        coef = _fit_scaled(x, dl, d)
        ok = _first_non_increasing(coef) is None
        err = np.empty(n)
        for i in range(n):
            keep = np.arange(n) != i
            c = _fit_scaled(x[keep], dl[keep], d)
            err[i] = _design(x[i : i + 1], d)[0] @ c - dl[i]
        mono.append(ok)
        rms.append(float(np.sqrt(np.mean(err**2))) if ok else float("nan"))
    eligible = [(r, d) for r, d, ok in zip(rms, degrees, mono, strict=True) if ok]
    if not eligible:
        raise CalibrationError(
            f"no polynomial of degree {', '.join(map(str, degrees))} is monotonic over 0-{fmax:g} N;"
            " check the calibration points"
        )
    best = min(r for r, _ in eligible)
    chosen = min(d for r, d in eligible if r <= max(CV_TOLERANCE * best, best + CV_ABS_TOLERANCE_M))
    return CrossValidation(tuple(degrees), tuple(rms), tuple(mono), chosen)


def fit_band(points_m_n: object, degree: int | None = None) -> BandFit:
    """Fit Ψ1 of eq. (1): band length change as a polynomial of force.

    Parameters
    ----------
    points_m_n : (n, 2) array_like
        Calibration points [length change ΔL in m, force in N] (Fig. 4), any order; at least
        ``MIN_CALIBRATION_POINTS`` (4), no two at the same length, force rising with length.
    degree : int, optional
        Polynomial degree 1-6; chosen by leave-one-out cross-validation when None
        (:func:`cross_validate`).

    Returns
    -------
    BandFit
        ``coefficients`` ascending powers in SI (c_0 = 0), calibrated range ``[0, F_max]`` N and
        the RMS residual (m) at the points.

    Raises
    ------
    CalibrationError
        Too few, non-finite, negative, duplicated or non-monotonic points; a degree out of range or
        too high for the number of points; a fit that is not monotonic over the calibrated range.

    Notes
    -----
    ΔL(F) = Σ_{k=1..d} c_k F^k, least squares in ΔL on forces scaled by F_max (for conditioning).
    """
    dl, f = _as_points(points_m_n)
    if degree is None:
        degree = cross_validate(np.column_stack([dl, f])).chosen
    if isinstance(degree, bool) or not isinstance(degree, int | np.integer) or not 1 <= degree <= MAX_DEGREE:
        raise CalibrationError(f"band fit degree must be a whole number from 1 to {MAX_DEGREE}, got {degree!r}")
    degree = int(degree)
    n_nonzero = int(np.count_nonzero(f > 0))
    if n_nonzero < degree + 1:
        raise CalibrationError(
            f"degree {degree} needs at least {degree + 1} points with non-zero force, got {n_nonzero}"
        )
    fmax = float(f[-1])
    x = f / fmax
    coef_scaled = _fit_scaled(x, dl, degree)
    bad = _first_non_increasing(coef_scaled)
    if bad is not None:
        raise CalibrationError(
            f"the degree-{degree} fit of eq. 1 is not monotonic over the calibrated range 0-{fmax:g} N"
            f" (length stops growing with force near {bad * fmax:.3g} N); use a lower degree or check the points"
        )
    coef = [0.0] + [float(coef_scaled[k - 1] / fmax**k) for k in range(1, degree + 1)]
    resid = _design(x, degree) @ coef_scaled - dl
    return BandFit(degree, tuple(coef), 0.0, fmax, float(np.sqrt(np.mean(resid**2))))


def residuals_m(fit: BandFit, points_m_n: object) -> np.ndarray:
    """Fitted minus measured length change (m) at each point, in the points' given order."""
    p = np.asarray(points_m_n, dtype=float)
    return np.polynomial.polynomial.polyval(p[:, 1], fit.coefficients) - p[:, 0]


def length_change_m(
    force_n: np.ndarray,
    coefficients: Sequence[float | np.ndarray],
    force_max_n: float | np.ndarray,
    length_change_max_m: float | np.ndarray,
    slope_max_m_per_n: float | np.ndarray,
) -> tuple[np.ndarray, np.ndarray | None]:
    """ΔL = Ψ1(F) of eq. (1) by Horner, along the tangent at ``force_max_n`` above it (ADR 0010).

    The one implementation of eq. (1): :class:`BandModel` calls it with its own constants, the EJAEM's
    kernel (:func:`musclemon.ejaem.kernel.sample_map`) with one value per sample for every constant.

    Parameters
    ----------
    force_n : (n,) float ndarray
        Band force |F_rope| (N).
    coefficients : sequence of float or (n,) ndarray
        c_0 … c_d (m / N^k, ascending), each a number or one per sample; per-sample rows of a band of
        lower degree are zero-padded (``0 × F + 0 = +0``, then ``+0 × F + c = c`` for finite F: the
        same bits as without the padding).
    force_max_n, length_change_max_m, slope_max_m_per_n : float or (n,) ndarray
        Top of the calibrated range (N), ΔL there (m) and dΔL/dF there (m/N).

    Returns
    -------
    length_change_m : (n,) ndarray
        ΔL (m); NaN where the force is NaN.
    above : (n,) bool ndarray or None
        Where the force is above ``force_max_n``; None when no force is.
    """
    above = force_n > force_max_n  # NaN: False
    if not np.logical_or.reduce(above, axis=None):
        above = None
    fc = force_n if above is None else np.minimum(force_n, force_max_n)  # the polynomial up to F_max only
    dl = fc * coefficients[-1]
    dl += coefficients[-2]
    for c in coefficients[-3::-1]:
        dl *= fc
        dl += c
    if above is not None:
        dl = np.where(above, length_change_max_m + slope_max_m_per_n * (force_n - force_max_n), dl)
    return dl, above


@lru_cache(maxsize=256)
def _fit_of_setup(points: tuple[tuple[float, float], ...], degree: int | None) -> BandFit:
    """:func:`fit_band` of a setup's calibration points, once per set of points: a ward's beds and a
    bed's rebuilt chains share the same (immutable) fit instead of cross-validating it again each time."""
    return fit_band(points, degree)


class BandModel:
    """The band of one bed: force ↔ band length (eq. 1), vectorized.

    Parameters
    ----------
    fit : BandFit
        Ψ1 coefficients (ascending powers, SI) and calibrated range.
    l0_m : float
        Slack length L0 (m).

    Notes
    -----
    Inside ``[force_min_n, force_max_n]``: L = L0 + Σ c_k F^k. Above ``force_max_n`` the curve goes on
    along its tangent there (``in_range`` False). The inverse :meth:`force_n` is exact to ~1e-12 m
    (table look-up then Newton steps) and follows the same tangent above the range.
    """

    def __init__(self, fit: BandFit, l0_m: float) -> None:
        if not (math.isfinite(l0_m) and l0_m > 0):
            raise CalibrationError(f"band slack length L0 must be a positive length, got {l0_m!r} m")
        self.fit = fit
        self.l0_m = float(l0_m)
        self._c = np.asarray(fit.coefficients, dtype=float)
        self.coefficients = tuple(self._c.tolist())
        self._dc = np.polynomial.polynomial.polyder(self._c) if len(self._c) > 1 else np.zeros(1)
        self.force_min_n = float(fit.force_min_n)
        self.force_max_n = float(fit.force_max_n)
        self.length_change_max_m = float(np.polynomial.polynomial.polyval(self.force_max_n, self._c))
        self.slope_max_m_per_n = float(np.polynomial.polynomial.polyval(self.force_max_n, self._dc))
        f_tab = np.linspace(self.force_min_n, self.force_max_n, _INVERSE_TABLE)
        dl_tab = np.polynomial.polynomial.polyval(f_tab, self._c)
        if not (np.all(np.diff(dl_tab) > 0) and self.slope_max_m_per_n > 0):
            raise CalibrationError(
                f"band fit {list(fit.coefficients)} is not monotonic over {self.force_min_n:g}-{self.force_max_n:g} N"
            )
        self._f_tab = f_tab
        self._dl_tab = dl_tab

    @classmethod
    def from_setup(cls, setup: BedSetup) -> BandModel:
        """The setup's ``[band.fit]`` if present, else a fit of its calibration points (degree as set)."""
        fit = setup.band.fit
        if fit is None:
            fit = _fit_of_setup(setup.band.points, setup.band.fit_degree)
        return cls(fit, setup.geometry.l0_m)

    @property
    def length_max_m(self) -> float:
        """Band length at the top of the calibrated range (m)."""
        return self.l0_m + self.length_change_max_m

    def length_change_m(self, force_n: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """ΔL (m) for forces (N), and whether each force is inside the calibrated range."""
        f = np.asarray(force_n, dtype=float)
        in_range = (f >= self.force_min_n) & (f <= self.force_max_n)
        dl, _ = length_change_m(
            f, self.coefficients, self.force_max_n, self.length_change_max_m, self.slope_max_m_per_n
        )
        return dl, in_range

    def length_m(self, force_n: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Band length L = L0 + Ψ1(|F|) of eq. (1).

        Parameters
        ----------
        force_n : (n,) array_like
            Band force |F_rope| (N).

        Returns
        -------
        band_length_m : (n,) ndarray
            L (m); NaN where the force is NaN.
        in_range : (n,) bool ndarray
            False where the force is outside the calibrated range (or NaN).
        """
        dl, in_range = self.length_change_m(force_n)
        return self.l0_m + dl, in_range

    def force_n(self, length_m: np.ndarray | float) -> np.ndarray:
        """The inverse of :meth:`length_m`: band force (N) for band lengths (m); 0 where L ≤ L0.

        Used by the simulated patient. Above the calibrated range it follows the same tangent as
        :meth:`length_m`, so the two are inverse everywhere.

        Parameters
        ----------
        length_m : (n,) array_like
            Band length L (m).
        """
        dl = np.asarray(length_m, dtype=float) - self.l0_m
        f = np.interp(dl, self._dl_tab, self._f_tab)
        for _ in range(3):  # Newton on the polynomial: the table is good to ~1e-7 N already
            r = np.polynomial.polynomial.polyval(f, self._c) - dl
            f = f - r / np.polynomial.polynomial.polyval(f, self._dc)
        f = np.where(dl <= self._dl_tab[0], self.force_min_n, f)
        above = dl > self.length_change_max_m
        f = np.where(above, self.force_max_n + (dl - self.length_change_max_m) / self.slope_max_m_per_n, f)
        return np.where(dl <= 0.0, 0.0, np.clip(f, 0.0, None))
