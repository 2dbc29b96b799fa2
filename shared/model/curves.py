"""Normalised Hill-model curves f_A(l), f_P(l), f(v) of eq. (6) as natural cubic splines.

The paper (§2.4.1) uses "curves created by cubic spline interpolation of points defined on the Gordon
curve [31, 32]". The knots we use are OpenSim's SIMM defaults, read from
``opensim-core/OpenSim/Actuators/Delp1990Muscle_Deprecated.cpp`` (Gordon, Huxley & Julian 1966 through
Delp 1990 / Zajac 1989) and shipped unchanged in ``musclemon/model/data/opensim_muscle_curves.csv``:

- ``delp1990_default_active_force_length`` (21 knots): f_A against l = l_m / l0;
- ``delp1990_default_passive_force_length`` (13 knots): f_P against l;
- ``delp1990_default_force_velocity`` (42 knots): f against v_os = v / (10 l0 / s) with **negative =
  shortening** (OpenSim's convention).

Interpolation is a natural cubic spline through the knots, as OpenSim's ``SimmSpline``; the splines pass
through every knot exactly (tests/test_hill.py). Outside the knot range the argument is clamped to the
end knot (the knots already extend to l = −5…10 and to |v| = v0, where the curves are flat), and values
are clipped at 0 from below, so a force is never negative.

References
----------
Gordon, Huxley & Julian (1966), J Physiol 184:170, doi:10.1113/jphysiol.1966.sp007909.
Delp et al. (1990), IEEE Trans Biomed Eng 37:757, doi:10.1109/10.102791.
Zajac (1989), Crit Rev Biomed Eng 17:359.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np
from scipy.interpolate import CubicSpline

from musclemon.errors import ModelError

CURVES_RESOURCE = "opensim_muscle_curves.csv"
DEFAULT_ACTIVE = "delp1990_default_active_force_length"
DEFAULT_PASSIVE = "delp1990_default_passive_force_length"
DEFAULT_VELOCITY = "delp1990_default_force_velocity"


@dataclass(frozen=True)
class Curve:
    """One natural cubic spline through (x, y) knots, clamped to the knot range.

    Attributes
    ----------
    name : the CSV curve name.
    x, y : (k,) knots, x strictly increasing.
    source : provenance string from the CSV.
    """

    name: str
    x: np.ndarray
    y: np.ndarray
    source: str
    _spline: CubicSpline

    def __post_init__(self) -> None:
        # The spline's piecewise cubic, evaluated here directly (scipy's call overhead is ~20 µs a call,
        # more than the arithmetic on a batch). Same knots, same coefficients and the same operation order
        # as scipy's PPoly evaluation, so the values are bit-identical (tests/test_hill.py). One column per
        # interval: rows (c0, c1, c2, c3, left knot), c0 the cubic coefficient.
        sp = self._spline
        cols = np.empty((5, sp.x.size - 1))
        cols[0:4] = np.asarray(sp.c, dtype=float)
        cols[4] = sp.x[:-1]
        object.__setattr__(self, "_cols", cols)
        object.__setattr__(self, "_inner", np.ascontiguousarray(sp.x[1:-1], dtype=float))
        object.__setattr__(self, "_lo", float(sp.x[0]))
        object.__setattr__(self, "_hi", float(sp.x[-1]))

    def __call__(self, x: np.ndarray | float) -> np.ndarray:
        """Evaluate at ``x`` (any shape): clamp to [x_0, x_k], spline, clip at 0."""
        xc = np.minimum(np.maximum(np.asarray(x, dtype=float), self._lo), self._hi)
        # interval i with x_i <= x < x_i+1; x = x_k (and NaN) fall in the last one
        return _pieces(self._cols, xc, np.searchsorted(self._inner, xc, side="right"))


def _pieces(cols: np.ndarray, x: np.ndarray, interval: np.ndarray) -> np.ndarray:
    """The piecewise cubic at clamped ``x`` in ``interval`` (same shape), in power form, clipped at 0.

    ``cols`` is (5, k): the cubic, square, linear and constant coefficients and the left knot of each of
    the k intervals (:class:`Curve`); the operation order is scipy's PPoly evaluation.
    """
    s = x - cols[4].take(interval)
    y = cols[2].take(interval)
    y *= s
    y += cols[3].take(interval)
    s2 = s * s
    term = cols[1].take(interval)
    term *= s2
    y += term
    s2 *= s
    term = cols[0].take(interval)
    term *= s2
    y += term
    np.maximum(y, 0.0, out=y)
    return y


def _make_curve(name: str, x: np.ndarray, y: np.ndarray, source: str) -> Curve:
    if x.size < 3:
        raise ModelError(f"curve {name!r} has {x.size} knots; a cubic spline needs at least 3")
    if not np.all(np.diff(x) > 0):
        bad = int(np.argmin(np.diff(x)))
        raise ModelError(f"curve {name!r}: knot x values must increase, but x[{bad}]={x[bad]!r} >= x[{bad + 1}]")
    return Curve(name, x, y, source, CubicSpline(x, y, bc_type="natural", extrapolate=False))


def read_curves_csv(text: str, *, origin: str = "<csv>") -> dict[str, Curve]:
    """Parse the curve table (columns ``curve, point_index, x, y, source``) into splines by name.

    Raises
    ------
    ModelError
        For a missing column, a non-numeric or non-finite value, or knots that do not increase; the message
        names the origin, the row and the value.
    """
    rows = list(csv.DictReader(text.splitlines()))
    need = {"curve", "point_index", "x", "y"}
    if not rows or not need <= set(rows[0]):
        raise ModelError(f"{origin}: a curve table needs the columns {sorted(need)}")
    groups: dict[str, list[tuple[int, float, float, str]]] = {}
    for lineno, row in enumerate(rows, start=2):
        try:
            idx, x, y = int(row["point_index"]), float(row["x"]), float(row["y"])
        except (TypeError, ValueError) as exc:
            raise ModelError(f"{origin}:{lineno}: unreadable knot {row!r} ({exc})") from exc
        if not (np.isfinite(x) and np.isfinite(y)):
            raise ModelError(f"{origin}:{lineno}: knot ({x!r}, {y!r}) is not finite")
        groups.setdefault(row["curve"], []).append((idx, x, y, row.get("source") or ""))
    out = {}
    for name, pts in groups.items():
        pts.sort()
        x = np.array([p[1] for p in pts])
        y = np.array([p[2] for p in pts])
        out[name] = _make_curve(name, x, y, pts[0][3])
    return out


@lru_cache(maxsize=1)
def packaged_curves() -> dict[str, Curve]:
    """The curves shipped in ``musclemon/model/data/opensim_muscle_curves.csv`` (read once)."""
    text = resources.files("musclemon.model").joinpath("data", CURVES_RESOURCE).read_text(encoding="utf-8")
    return read_curves_csv(text, origin=f"musclemon.model/data/{CURVES_RESOURCE}")


@dataclass(frozen=True)
class HillCurves:
    """The three normalised curves of eq. (6), with the paper's velocity sign.

    ``force_velocity(v_norm)`` takes v = v_m / v0 with the paper's eq. (9) sign (**+ = shortening**) and
    evaluates OpenSim's curve at −v; with v0 = 10 l0 (§2.4.1) OpenSim's normalisation l0/0.1 s is the same.
    """

    active: Curve
    passive: Curve
    velocity: Curve

    def active_force_length(self, l_norm: np.ndarray) -> np.ndarray:
        """f_A(l), l = l_m / l0 (dimensionless), eq. (6)."""
        return self.active(l_norm)

    def passive_force_length(self, l_norm: np.ndarray) -> np.ndarray:
        """f_P(l), l = l_m / l0, eq. (6)."""
        return self.passive(l_norm)

    def force_velocity(self, v_norm: np.ndarray) -> np.ndarray:
        """f(v), v = v_m / v0 with + = shortening (eq. 9): 1 at rest, 0 at v = 1, ≈ 1.77 in fast lengthening."""
        return self.velocity(-np.asarray(v_norm, dtype=float))

    def __post_init__(self) -> None:
        fused = None
        if all(type(c) is Curve for c in (self.active, self.passive, self.velocity)):
            curves = (self.active, self.passive, self.velocity)
            sizes = [c._cols.shape[1] for c in curves]
            fused = (
                np.concatenate([c._cols for c in curves], axis=1),
                np.array([c._lo for c in curves])[:, None, None],
                np.array([c._hi for c in curves])[:, None, None],
                sizes[0],
                sizes[0] + sizes[1],
            )
        object.__setattr__(self, "_fused", fused)

    def all_forces(self, l_norm: np.ndarray, v_norm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(f_A(l), f_P(l), f(v)) of (n, m) arrays at once: the same values as the three methods, in one pass.

        Parameters
        ----------
        l_norm, v_norm : (n, m) ndarray
            l_m / l0 and v_m / v0 (+ shortening), as for the methods above.
        """
        if self._fused is None or np.ndim(l_norm) != 2 or np.shape(v_norm) != np.shape(l_norm):
            return self.active_force_length(l_norm), self.passive_force_length(l_norm), self.force_velocity(v_norm)
        rows, lo, hi, start_p, start_v = self._fused
        x = np.empty((3, *np.shape(l_norm)))
        x[0] = l_norm
        x[1] = l_norm
        np.negative(v_norm, out=x[2])
        np.maximum(x, lo, out=x)  # each curve's clamp to its knot range
        np.minimum(x, hi, out=x)
        idx = np.empty(x.shape, np.intp)
        idx[0] = np.searchsorted(self.active._inner, x[0], side="right")
        idx[1] = np.searchsorted(self.passive._inner, x[1], side="right")
        idx[2] = np.searchsorted(self.velocity._inner, x[2], side="right")
        idx[1] += start_p
        idx[2] += start_v
        y = _pieces(rows, x, idx)  # the three curves' intervals side by side in one table
        return y[0], y[1], y[2]


def default_curves(
    *, active: str = DEFAULT_ACTIVE, passive: str = DEFAULT_PASSIVE, velocity: str = DEFAULT_VELOCITY
) -> HillCurves:
    """The Hill curves by CSV name (default: the Delp 1990 / SIMM Gordon-type set)."""
    table = packaged_curves()
    missing = [n for n in (active, passive, velocity) if n not in table]
    if missing:
        raise ModelError(f"no curve named {missing[0]!r} in {CURVES_RESOURCE} (have: {', '.join(sorted(table))})")
    return HillCurves(table[active], table[passive], table[velocity])
