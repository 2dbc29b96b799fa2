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
through every knot exactly (tests/shared/model/test_hill.py). Outside the knot range the argument is clamped to the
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
from functools import cached_property, lru_cache
from importlib import resources

import numba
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
        # The spline's piecewise cubic, evaluated here by a compiled loop (scipy's per-call overhead exceeds
        # the arithmetic on a live batch). Same knots, same coefficients and the same operation order as
        # scipy's PPoly evaluation, so the values are bit-identical (tests/shared/model/test_hill.py). One column per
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
        return _evaluate(self._cols, self._inner, self._lo, self._hi, x, 1.0)

    def negated(self, x: np.ndarray | float) -> np.ndarray:
        """The curve at ``−x`` (the force-velocity curve takes OpenSim's sign, the paper's is opposite)."""
        return _evaluate(self._cols, self._inner, self._lo, self._hi, x, -1.0)


def _evaluate(cols: np.ndarray, inner: np.ndarray, lo: float, hi: float, x, sign: float) -> np.ndarray:
    xa = np.asarray(x, dtype=float)
    flat = np.ascontiguousarray(xa).reshape(-1)
    out = np.empty(flat.shape[0])
    _pieces(cols, inner, lo, hi, flat, sign, out)
    return out.reshape(xa.shape)


@numba.njit(cache=True)
def _pieces(cols, inner, lo, hi, x, sign, out) -> None:  # pragma: no cover - compiled
    """:func:`piece_at` of ``sign·x[e]`` into ``out[e]``, for every element."""
    for e in range(x.shape[0]):
        out[e] = piece_at(cols, inner, lo, hi, sign * x[e])


@numba.njit(cache=True)
def piece_at(cols, inner, lo, hi, x):  # pragma: no cover - compiled
    """The piecewise cubic at ``x``, clamped to [lo, hi], in power form, clipped at 0 (one value).

    ``cols`` is (5, k): the cubic, square, linear and constant coefficients and the left knot of each of
    the k intervals (:class:`Curve`); ``inner`` the k − 1 inner knots. Interval i holds x_i <= x < x_i+1
    (x = x_k and NaN fall in the last one); the operation order is scipy's PPoly evaluation, so the
    values are bit-identical to scipy's (tests/shared/model/test_hill.py). The one evaluation of every curve: the
    curves' methods and the compiled fibre loop (:func:`musclemon.model.hill.fiber_state`) call it.
    """
    n_inner = inner.shape[0]
    xc = x
    if xc < lo:
        xc = lo
    if xc > hi:
        xc = hi
    if xc != xc:
        i = n_inner
    else:
        a = 0
        b = n_inner
        while a < b:  # searchsorted(inner, xc, side="right")
            mid = (a + b) // 2
            if inner[mid] <= xc:
                a = mid + 1
            else:
                b = mid
        i = a
    s = xc - cols[4, i]
    y = cols[2, i] * s
    y += cols[3, i]
    s2 = s * s
    y += cols[1, i] * s2
    s2 *= s
    y += cols[0, i] * s2
    if y < 0.0:
        y = 0.0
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
        velocity = self.velocity
        if type(velocity) is Curve:
            return velocity.negated(v_norm)
        return velocity(-np.asarray(v_norm, dtype=float))

    @cached_property
    def tables(self) -> tuple:
        """(cols, inner, lo, hi) of the active, passive and velocity curves, in that order: what the
        compiled loops pass to :func:`piece_at`."""
        return tuple(t for c in (self.active, self.passive, self.velocity) for t in (c._cols, c._inner, c._lo, c._hi))

    def all_forces(self, l_norm: np.ndarray, v_norm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(f_A(l), f_P(l), f(v)) of (n, m) arrays at once: the same values as the three methods.

        Parameters
        ----------
        l_norm, v_norm : (n, m) ndarray
            l_m / l0 and v_m / v0 (+ shortening), as for the methods above.
        """
        return self.active_force_length(l_norm), self.passive_force_length(l_norm), self.force_velocity(v_norm)


@lru_cache(maxsize=32)
def default_curves(
    *, active: str = DEFAULT_ACTIVE, passive: str = DEFAULT_PASSIVE, velocity: str = DEFAULT_VELOCITY
) -> HillCurves:
    """The Hill curves by CSV name (default: the Delp 1990 / SIMM Gordon-type set).

    One (immutable) object per choice of names: the beds of a round share it, and the muscle-state
    kernel stacks the beds that share their curves into one pass (``muscle_states_many``).
    """
    table = packaged_curves()
    missing = [n for n in (active, passive, velocity) if n not in table]
    if missing:
        raise ModelError(f"no curve named {missing[0]!r} in {CURVES_RESOURCE} (have: {', '.join(sorted(table))})")
    return HillCurves(table[active], table[passive], table[velocity])
