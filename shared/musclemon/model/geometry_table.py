"""Ψ4 of eq. (7): l_mt(θ), moment arms and dl_mt/dθ as piecewise cubics on a fine grid of θ.

The exact obstacle-set geometry is far too slow for the live estimator, so every patient model
tabulates the exact geometry once, on a uniform grid of ``step`` (default 0.25°) over the model's
range, and evaluates piecewise cubics:

* l_mt: cubic Hermite through the exact lengths *and* their exact slopes dl/dθ = −r_exc, so
  ``dl_dtheta_m`` (its derivative) and ``excursion_moment_arm_m = −dl_dtheta_m`` are consistent with
  the length itself (fibre velocity from eq. 9 integrates back to the length change);
* the paper's moment arm: a modified Akima cubic (scipy ``Akima1DInterpolator``, ``method="makima"``)
  through the exact values; being local, it does not ring at the kinks where a cable starts or stops
  touching an obstacle.

:func:`max_table_error` measures the error against the exact geometry at the interval midpoints (where
it is largest); the numbers are stored with the table, reported by ``musclemon model curves`` and
documented in docs/model.md (tests bound them over the whole range: length < 1 µm, moment arms
< 0.02 mm).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np
from scipy.interpolate import Akima1DInterpolator

N_MUSCLES = 7


@dataclass(frozen=True)
class GeometryTable:
    """Piecewise-cubic coefficients: ``coef`` (n_intervals, 4, 28), highest power first.

    Columns 0-6 l_mt (m), 7-13 the paper's moment arm (m), 14-20 the excursion moment arm (m),
    21-27 dl_mt/dθ (m/rad), muscles in MUSCLES order.
    """

    theta0_rad: float
    step_rad: float
    coef: np.ndarray

    @property
    def n_intervals(self) -> int:
        return int(self.coef.shape[0])

    def evaluate(self, theta_rad: np.ndarray) -> np.ndarray:
        """All 28 quantities at θ (n,) → (n, 28); θ is assumed inside the table's range.

        An angle outside it takes the nearest end interval's cubic; a non-finite one gives a NaN row.
        """
        theta = np.ascontiguousarray(theta_rad, dtype=float)
        out = np.empty((theta.shape[0], self.coef.shape[2]))
        _evaluate_rows(theta, self.theta0_rad, self.step_rad, self.coef, out)
        return out


@numba.njit(cache=True)
def _evaluate_rows(theta, theta0_rad, step_rad, coef, out) -> None:  # pragma: no cover - compiled
    """Each row's interval cubic ``c0 t³ + c1 t² + c2 t + c3`` at t = θ − θ_i, for every column."""
    n_int = coef.shape[0]
    inv = 1.0 / step_rad
    for r in range(theta.shape[0]):
        x = (theta[r] - theta0_rad) * inv
        if not np.isfinite(x):
            out[r, :] = np.nan
            continue
        i = min(max(int(x), 0), n_int - 1)
        t = (x - i) * step_rad
        t2 = t * t
        t3 = t2 * t
        for c in range(coef.shape[2]):
            out[r, c] = t3 * coef[i, 0, c] + t2 * coef[i, 1, c] + t * coef[i, 2, c] + coef[i, 3, c]


def build_table(
    exact: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]],
    theta_min_rad: float,
    theta_max_rad: float,
    *,
    step_deg: float = 0.25,
) -> GeometryTable:
    """Tabulate ``exact(θ) -> (l_mt, r_paper, r_exc)`` (each (n, 7)) on a uniform grid.

    Parameters
    ----------
    exact : callable
        The exact geometry; must accept a (n,) array of angles in rad.
    theta_min_rad, theta_max_rad : float
        Range of the table.
    step_deg : float
        Grid step in degrees (the range is split into a whole number of equal steps no longer than this).
    """
    n_int = max(1, math.ceil((theta_max_rad - theta_min_rad) / math.radians(step_deg) - 1e-9))
    h = (theta_max_rad - theta_min_rad) / n_int
    knots = theta_min_rad + h * np.arange(n_int + 1)
    length, r_paper, r_exc = exact(knots)
    slope = -r_exc
    y0, y1 = length[:-1], length[1:]
    m0, m1 = slope[:-1], slope[1:]
    d = (y1 - y0) / h
    c2 = (3 * d - 2 * m0 - m1) / h
    c3 = (m0 + m1 - 2 * d) / (h * h)
    coef = np.zeros((n_int, 4, 4 * N_MUSCLES))
    coef[:, 0, 0:7], coef[:, 1, 0:7], coef[:, 2, 0:7], coef[:, 3, 0:7] = c3, c2, m0, y0
    cs = Akima1DInterpolator(knots, r_paper, axis=0, method="makima")
    coef[:, :, 7:14] = np.transpose(cs.c, (1, 0, 2))
    # dl/dθ = derivative of the Hermite cubic; excursion moment arm = −dl/dθ
    coef[:, 1, 21:28], coef[:, 2, 21:28], coef[:, 3, 21:28] = 3 * c3, 2 * c2, m0
    coef[:, :, 14:21] = -coef[:, :, 21:28]
    coef.setflags(write=False)
    return GeometryTable(float(theta_min_rad), float(h), coef)


def max_table_error(
    table: GeometryTable, exact: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
) -> dict[str, float]:
    """Largest |table − exact| at the interval midpoints of the whole range, m.

    Keys: length_m, moment_arm_m, excursion_moment_arm_m. Every interval counts: the exact geometry is
    continuous over the range (docs/adr/0023), so no interval is excluded.
    """
    mids = table.theta0_rad + table.step_rad * (np.arange(table.n_intervals) + 0.5)
    got = table.evaluate(mids)
    length, r_paper, r_exc = exact(mids)
    return {
        "length_m": float(np.abs(got[:, 0:7] - length).max()),
        "moment_arm_m": float(np.abs(got[:, 7:14] - r_paper).max()),
        "excursion_moment_arm_m": float(np.abs(got[:, 14:21] - r_exc).max()),
    }
