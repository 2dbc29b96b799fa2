"""Static optimization of eq. (5): share the elbow moment among the muscles, sample by sample.

For each sample the muscles' **active** contributions to the muscle-tendon force, ``x_i = F_A,i cos φ_i``,
solve (docs/adr/0030-static-optimization-reading.md gives the reading of eq. 5 this implements)::

    minimize    Σ_i w_i (x_i + p_i)²            w_i = 1 / A_i²  (A: PCSA);  p_i = F_P,i cos φ_i or 0
    subject to  Σ_i r_i x_i = b                 r: moment arm (+ flexion), b: moment the active forces owe
                lo_i ≤ x_i ≤ hi_i               paper: 0 ≤ x ≤ F0;  physiological: hi = f_A f(v) F0 cos φ

so the muscle-tendon force is ``F_mt,i = x_i + p_i`` and the cost is the paper's Σ (F_mt / A)² when
``p`` is the passive force ("total" cost, the default) or OpenSim's activation-like Σ (x / A)² when it
is zero ("active" cost). ``b = [I]·α − M_band − M_gravity − Σ r_i p_i`` collects eq. (5)'s M'
(:func:`required_active_moment_nm`; the band's moment is
:func:`musclemon.ejaem.geometry.band_moment_nm`).

Two solvers give the same answer:

- :func:`solve_piqp` — piqp (dense interior point), the solver of record; a loop over samples with one
  solver set up once and updated in place.
- :func:`solve_waterfill` — exact closed form of the KKT conditions for one equality and box bounds,
  vectorized over samples. With multiplier λ the stationarity condition gives
  ``x_i(λ) = clip(λ r_i / (2 w_i) − p_i, lo_i, hi_i)``; ``g(λ) = Σ r_i x_i(λ)`` is continuous,
  piecewise linear and non-decreasing, with breakpoints where a muscle reaches a bound, so λ follows
  from evaluating g at the 2m breakpoints and interpolating linearly on the bracketing piece.
  tests/shared/model/test_static_opt.py checks it against piqp to 1e-6 relative on thousands of random problems.

A moment the muscles cannot supply (b outside [Σ min(r lo, r hi), Σ max(r lo, r hi)]) is solved for the
closest achievable moment, with status ``LEAST_VIOLATION`` and the residual reported; never an exception.
Samples with non-finite inputs get status ``SKIPPED`` and NaN forces.

References
----------
Li et al. (2019), BioMed Res Int, doi:10.1155/2019/8963289, eq. (5).
Crowninshield & Brand (1981), J Biomech 14:793, doi:10.1016/0021-9290(81)90035-X (stress-squared cost).
Anderson & Pandy (2001), J Biomech 34:153, doi:10.1016/S0021-9290(00)00155-X (static optimization).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from musclemon.errors import ModelError
from musclemon.messages import musclemon_pb2 as pb

SOLVED = int(pb.SOLVER_STATUS_SOLVED)
LEAST_VIOLATION = int(pb.SOLVER_STATUS_LEAST_VIOLATION)
FAILED = int(pb.SOLVER_STATUS_FAILED)
SKIPPED = int(pb.SOLVER_STATUS_SKIPPED)

GRAVITY_M_S2 = 9.80665
"""Standard gravity; the patient lies supine, so gravity is −y in the EJAEM's sagittal plane."""

FEASIBILITY_TOL_NM = 1e-9
"""A required moment within this of the muscles' capacity counts as feasible (then solved at the bound)."""

PIQP_EPS = 1e-15
"""piqp's absolute/relative residual and duality-gap tolerance (in the scaled problem): tight enough that piqp
and the closed form agree to 1e-6 relative (tests/shared/model/test_static_opt.py); piqp converges in about 16
iterations."""

_FORCE_SCALE_N = 1000.0  # piqp works on x / 1 kN and weights / max(weight): well-conditioned KKT systems


@dataclass(frozen=True)
class Problem:
    """A batch of eq.-(5) problems, one per sample.

    Attributes
    ----------
    moment_arm_m : (n, m) ndarray
        Moment arm of each muscle about the elbow axis, m; + = flexion.
    required_moment_nm : (n,) ndarray
        b: the moment the active forces must produce, N·m (:func:`required_active_moment_nm`).
    weight : (m,) or (n, m) ndarray
        w_i = 1 / A_i² (1/m⁴), for all rows or per row (rows of several beds); only ratios within a row matter.
    lower_n, upper_n : (n, m) ndarray
        Bounds of the active force contribution x, N.
    offset_n : (n, m) ndarray
        p in the cost Σ w (x + p)², N (the passive muscle-tendon force, or zeros).
    """

    moment_arm_m: np.ndarray
    required_moment_nm: np.ndarray
    weight: np.ndarray
    lower_n: np.ndarray
    upper_n: np.ndarray
    offset_n: np.ndarray

    @property
    def n_samples(self) -> int:
        return int(self.moment_arm_m.shape[0])

    @property
    def n_muscles(self) -> int:
        return int(self.moment_arm_m.shape[1])


@dataclass(frozen=True)
class Solution:
    """Per-sample answers of a :class:`Problem` batch.

    Attributes
    ----------
    force_n : (n, m) ndarray
        x, the active contribution to each muscle-tendon force, N (NaN where SKIPPED).
    status : (n,) ndarray of int
        ``musclemon_pb2.SolverStatus`` values.
    moment_residual_nm : (n,) ndarray
        Σ r x − b, N·m (0 when solved; the unmet moment when LEAST_VIOLATION).
    """

    force_n: np.ndarray
    status: np.ndarray
    moment_residual_nm: np.ndarray


def weights_from_pcsa(pcsa_m2: np.ndarray) -> np.ndarray:
    """w_i = 1 / A_i² for eq. (5)'s stress cost; raises :class:`ModelError` naming a non-positive PCSA."""
    a = np.asarray(pcsa_m2, dtype=float)
    bad = np.flatnonzero(~(np.isfinite(a) & (a > 0)))
    if bad.size:
        raise ModelError(f"PCSA must be positive and finite, got {float(a[bad[0]])!r} m² for muscle index {bad[0]}")
    return 1.0 / a**2


def make_problem(
    moment_arm_m: np.ndarray,
    required_moment_nm: np.ndarray,
    pcsa_m2: np.ndarray,
    upper_n: np.ndarray,
    *,
    lower_n: np.ndarray | None = None,
    offset_n: np.ndarray | None = None,
) -> Problem:
    """Validate shapes and build a :class:`Problem` (bounds and offsets broadcast to (n, m)).

    Parameters
    ----------
    moment_arm_m : (n, m) array_like
        Moment arms, m, + flexion.
    required_moment_nm : (n,) array_like
        b, N·m.
    pcsa_m2 : (m,) array_like
        Physiological cross-sectional areas, m² (must be > 0: :class:`ModelError` otherwise).
    upper_n : array_like, broadcastable to (n, m)
        Upper bounds of x, N.
    lower_n : array_like, broadcastable to (n, m), optional
        Lower bounds of x, N (default 0).
    offset_n : array_like, broadcastable to (n, m), optional
        p of the cost, N (default 0).
    """
    r = np.atleast_2d(np.asarray(moment_arm_m, dtype=float))
    n, m = r.shape
    b = np.asarray(required_moment_nm, dtype=float).reshape(-1)
    if b.shape != (n,):
        raise ModelError(f"required_moment_nm has shape {b.shape}, expected ({n},) to match moment_arm_m {r.shape}")
    w = weights_from_pcsa(pcsa_m2)
    if w.shape != (m,):
        raise ModelError(f"pcsa_m2 has shape {w.shape}, expected ({m},)")

    def _full(v: np.ndarray | None, name: str) -> np.ndarray:
        if v is None:
            return np.zeros((n, m))
        try:
            return np.broadcast_to(np.asarray(v, dtype=float), (n, m))
        except ValueError as exc:
            raise ModelError(f"{name} has shape {np.shape(v)}, cannot broadcast to {(n, m)}") from exc

    return Problem(r, b, w, _full(lower_n, "lower_n"), _full(upper_n, "upper_n"), _full(offset_n, "offset_n"))


# ---- moments of eq. (5) ---------------------------------------------------------------------------------


def gravity_moment_nm(theta_rad: np.ndarray, *, mass_kg: float, com_from_elbow_m: float) -> np.ndarray:
    """Moment of forearm-hand gravity about the elbow, supine (gravity −y): ``−m g d cos θ``, N·m, + = flexion.

    Parameters
    ----------
    theta_rad : (n,) array_like
        Elbow angle, rad.
    mass_kg : float
        Forearm-hand mass m.
    com_from_elbow_m : float
        Distance d of its centre of mass from the elbow axis, m.
    """
    return -mass_kg * GRAVITY_M_S2 * com_from_elbow_m * np.cos(np.asarray(theta_rad, dtype=float))


def required_active_moment_nm(
    *,
    inertia_kg_m2: float | np.ndarray,
    alpha_rad_s2: np.ndarray,
    band_moment_nm: np.ndarray,
    gravity_moment_nm: np.ndarray,
    passive_force_n: np.ndarray,
    moment_arm_m: np.ndarray,
) -> np.ndarray:
    """b of eq. (5): ``[I]·α − M_band − M_gravity − Σ_i r_i p_i`` (N·m), the moment the active forces owe.

    Parameters
    ----------
    inertia_kg_m2 : float or (n,) array_like
        [I], the forearm-hand moment of inertia about the elbow axis (0 for the paper's α = 0).
    alpha_rad_s2 : (n,) array_like
        Angular acceleration α, rad/s².
    band_moment_nm, gravity_moment_nm : (n,) array_like
        Moments of the band and of gravity, N·m, + flexion.
    passive_force_n : (n, m) array_like
        Passive muscle-tendon force F_P cos φ, N, which eq. (5) counts in M'.
    moment_arm_m : (n, m) array_like
        Moment arms used in the balance, m.

    Notes
    -----
    Each row is :func:`required_moment_row`, the one home of this equation (the muscle states' compiled
    pass calls it too).
    """
    r = np.ascontiguousarray(moment_arm_m, dtype=float)
    n = r.shape[0]
    cols = [
        np.ascontiguousarray(np.broadcast_to(np.asarray(v, float), (n,)))
        for v in (inertia_kg_m2, alpha_rad_s2, band_moment_nm, gravity_moment_nm)
    ]
    passive = np.ascontiguousarray(np.broadcast_to(np.asarray(passive_force_n, float), r.shape))
    out = np.empty(n)
    _required_rows(*cols, passive, r, out)
    return out


@numba.njit(cache=True)
def required_moment_row(inertia, alpha, band, gravity, passive_row, r_row) -> float:  # pragma: no cover - compiled
    """b of eq. (5) for one sample: ``I α − M_band − M_gravity − Σ_i r_i p_i`` (N·m); the sum in muscle order."""
    s = 0.0
    for j in range(r_row.shape[0]):
        s += r_row[j] * passive_row[j]
    return inertia * alpha - band - gravity - s


@numba.njit(cache=True)
def _required_rows(inertia, alpha, band, gravity, passive, r, out) -> None:  # pragma: no cover - compiled
    for i in range(r.shape[0]):
        out[i] = required_moment_row(inertia[i], alpha[i], band[i], gravity[i], passive[i], r[i])


# ---- the closed-form (water-filling) solver -------------------------------------------------------------


def _valid_rows(p: Problem) -> np.ndarray:
    ok = np.isfinite(p.required_moment_nm)
    for a in (p.moment_arm_m, p.lower_n, p.upper_n, p.offset_n):
        ok &= np.isfinite(a).all(axis=1)
    return ok


def moment_capacity_nm(p: Problem) -> tuple[np.ndarray, np.ndarray]:
    """(n,) lowest and highest moment Σ r x the box allows, N·m."""
    with np.errstate(invalid="ignore"):  # rows with inf/NaN are skipped by the solvers
        lo_m = p.moment_arm_m * p.lower_n
        hi_m = p.moment_arm_m * p.upper_n
    return np.minimum(lo_m, hi_m).sum(axis=1), np.maximum(lo_m, hi_m).sum(axis=1)


def solve_waterfill(p: Problem) -> Solution:
    """Exact solution of every problem in the batch from the KKT conditions (one compiled loop over rows).

    Notes
    -----
    Per row: one sort of the 2m breakpoints and a running sum, O(m log m) with m = 7 muscles
    (:func:`_waterfill_rows`). Rows with non-finite input are ``SKIPPED`` (NaN forces, NaN residual).
    """
    ok = _valid_rows(p)
    hi = np.maximum(p.upper_n, p.lower_n)
    if ok.all():
        return solve_waterfill_valid(p.moment_arm_m, p.required_moment_nm, p.lower_n, hi, p.offset_n, 0.5 / p.weight)
    okc = ok[:, None]
    sol = solve_waterfill_valid(
        np.where(okc, p.moment_arm_m, 0.0),
        np.where(ok, p.required_moment_nm, 0.0),
        np.where(okc, p.lower_n, 0.0),
        np.where(okc, hi, 0.0),
        np.where(okc, p.offset_n, 0.0),
        0.5 / p.weight,
    )
    sol.status[~ok] = SKIPPED
    sol.force_n[~ok] = np.nan
    sol.moment_residual_nm[~ok] = np.nan
    return sol


def solve_waterfill_valid(
    r: np.ndarray,
    b: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    off: np.ndarray,
    half_inv_weight: np.ndarray,
) -> Solution:
    """The closed form of :func:`solve_waterfill` on rows already known to be finite (its kernel).

    Parameters
    ----------
    r, lo, hi, off : (n, m) ndarray
        Moment arms (m), bounds with ``hi ≥ lo`` (N) and cost offsets (N), all finite.
    b : (n,) ndarray
        Required moments, N·m, finite.
    half_inv_weight : (m,) or (n, m) ndarray
        ``0.5 / w`` (w = 1 / A²); per row when the rows are several beds' samples.
    """
    n, m = r.shape
    hiw = np.asarray(half_inv_weight, dtype=float)
    if hiw.ndim == 1:
        hiw = hiw[None, :]
    x = np.empty((n, m))
    status = np.empty(n, dtype=np.int32)
    resid = np.empty(n)
    _waterfill_rows(
        np.asarray(r, dtype=float),
        np.asarray(b, dtype=float),
        np.asarray(lo, dtype=float),
        np.asarray(hi, dtype=float),
        np.asarray(off, dtype=float),
        hiw,
        x,
        status,
        resid,
    )
    return Solution(x, status, resid)


@numba.njit(cache=True)
def _extreme_corner(r, lo, hi, off, direction, out) -> None:  # pragma: no cover - compiled
    """Forces at λ → ±∞ (``direction`` ±1): the box corner that maximises ±Σ r x at least cost.

    A muscle with zero moment arm cannot help and sits at its cost minimum, clip(−p, lo, hi).
    """
    for j in range(r.shape[0]):
        rd = r[j] * direction
        if rd > 0.0:
            out[j] = hi[j]
        elif rd < 0.0:
            out[j] = lo[j]
        else:
            out[j] = min(max(-off[j], lo[j]), hi[j])


@numba.njit(cache=True)
def _waterfill_rows(r, b, lo, hi, off, hiw, x, status, resid) -> None:  # pragma: no cover - compiled
    """Every row of :func:`solve_waterfill_valid`, written into ``x``, ``status`` and ``resid``.

    Muscle i is free between its breakpoints (lo_i + p_i)/s_i and (hi_i + p_i)/s_i (s_i = r_i / 2w_i);
    there ``d(r_i x_i)/dλ = r_i s_i ≥ 0`` and elsewhere 0. So g(λ) = Σ r_i x_i(λ) starts at the smallest
    moment the box allows, g_lo, at the lowest breakpoint, and its slope between sorted breakpoints is the
    running sum of +r_i s_i (a muscle becomes free) and −r_i s_i (it reaches its other bound). λ follows
    by linear interpolation on the piece that brackets b; then one exact re-solve of λ on the active set
    found (the polish) removes the interpolation's round-off. A b outside [g_lo, g_hi] (beyond the
    tolerance) takes the box corner that pushes hardest towards it (``LEAST_VIOLATION``).
    """
    n, m = r.shape
    m2 = 2 * m
    per_row_w = hiw.shape[0] > 1
    slope = np.empty(m)
    brk = np.empty(m2)
    dsl = np.empty(m2)
    order = np.empty(m2, np.intp)
    g_at = np.empty(m2)
    x_new = np.empty(m)
    for i in range(n):
        wi = i if per_row_w else 0
        g_lo = 0.0
        g_hi = 0.0
        for j in range(m):
            s_j = r[i, j] * hiw[wi, j]
            slope[j] = s_j
            safe = s_j if s_j != 0.0 else 1.0
            brk[j] = (lo[i, j] + off[i, j]) / safe
            brk[m + j] = (hi[i, j] + off[i, j]) / safe
            d0 = r[i, j] * abs(s_j)
            dsl[j] = d0
            dsl[m + j] = -d0
            r_lo = r[i, j] * lo[i, j]
            r_hi = r[i, j] * hi[i, j]
            g_lo += min(r_lo, r_hi)
            g_hi += max(r_lo, r_hi)
        # insertion sort of the breakpoints (2m = 14: cheaper than a general sort), stable
        for k in range(m2):
            order[k] = k
        for k in range(1, m2):
            o = order[k]
            v = brk[o]
            q = k - 1
            while q >= 0 and brk[order[q]] > v:
                order[q + 1] = order[q]
                q -= 1
            order[q + 1] = o
        # g at every breakpoint: slope of g just above each breakpoint is the running sum of dsl
        g_at[0] = g_lo
        run_slope = 0.0
        acc = 0.0
        for k in range(m2 - 1):
            run_slope += dsl[order[k]]
            acc += run_slope * (brk[order[k + 1]] - brk[order[k]])
            g_at[k + 1] = acc + g_lo
        bi = b[i]
        tol = FEASIBILITY_TOL_NM * (1.0 + abs(bi))
        above = bi > g_hi + tol
        below = bi < g_lo - tol
        bt = min(max(bi, g_lo), g_hi)
        kk = 0
        for k in range(m2):
            if g_at[k] < bt:
                kk += 1
        if kk <= 0:
            lam = brk[order[0]]
        elif kk >= m2:
            lam = brk[order[m2 - 1]]
        else:
            b0 = brk[order[kk - 1]]
            b1 = brk[order[kk]]
            dg = g_at[kk] - g_at[kk - 1]
            frac = (bt - g_at[kk - 1]) / dg if dg > 0.0 else 0.0
            lam = b0 + min(max(frac, 0.0), 1.0) * (b1 - b0)
        infeasible = above or below
        if infeasible:
            _extreme_corner(r[i], lo[i], hi[i], off[i], 1.0 if above else -1.0, x[i])
            status[i] = LEAST_VIOLATION
        else:
            status[i] = SOLVED
            for j in range(m):
                x[i, j] = min(max(lam * slope[j] - off[i, j], lo[i, j]), hi[i, j])
            # polish: on the bracketing piece the free muscles carry exactly the remaining moment
            denom = 0.0
            fixed = 0.0
            for j in range(m):
                if lo[i, j] < x[i, j] < hi[i, j] and slope[j] != 0.0:
                    denom += r[i, j] * slope[j]
                    fixed -= r[i, j] * off[i, j]
                else:
                    fixed += r[i, j] * x[i, j]
            if denom > 0.0:
                lam2 = (bt - fixed) / denom
                same = True
                for j in range(m):
                    v = min(max(lam2 * slope[j] - off[i, j], lo[i, j]), hi[i, j])
                    x_new[j] = v
                    free_old = lo[i, j] < x[i, j] < hi[i, j] and slope[j] != 0.0
                    free_new = lo[i, j] < v < hi[i, j] and slope[j] != 0.0
                    if free_old != free_new:
                        same = False
                if same:
                    for j in range(m):
                        if lo[i, j] < x[i, j] < hi[i, j] and slope[j] != 0.0:
                            x[i, j] = x_new[j]
        res = 0.0
        for j in range(m):
            res += x[i, j] * r[i, j]
        resid[i] = res - bi


# ---- piqp, the solver of record -------------------------------------------------------------------------


def _new_piqp(eps: float):
    import piqp

    solver = piqp.DenseSolver()
    st = solver.settings
    st.verbose = False
    st.eps_abs = st.eps_rel = eps
    # the duality-gap test decides when bound-touching forces are exact: piqp's defaults (1e-8/1e-9) leave
    # errors of ~1e-2 N on muscles with near-zero moment arm
    st.eps_duality_gap_abs = st.eps_duality_gap_rel = eps
    st.max_iter = 200
    return piqp, solver


def solve_piqp(
    p: Problem,
    *,
    extra_moment_arm_m: np.ndarray | None = None,
    extra_moment_nm: np.ndarray | None = None,
    eps: float = PIQP_EPS,
) -> Solution:
    """Solve each sample with piqp (dense), the solver of record: a loop over samples (docs/benchmarks.md).

    Parameters
    ----------
    p : the batch.
    extra_moment_arm_m : (n, k, m) ndarray, optional
        Further equilibrium rows ``Σ_i R_ji x_i = c_j``: eq. (5)'s second component (moments about the axes
        perpendicular to the elbow axis, "along the rotation axis" in §2.3.2) when the joint reaction moment
        is assumed zero. Off by default (docs/adr/0030-static-optimization-reading.md).
    extra_moment_nm : (n, k) ndarray, optional
        Right-hand sides c of those rows, N·m.
    eps : piqp's absolute and relative tolerance.

    Notes
    -----
    The moment is clipped to the muscles' capacity first, so an impossible load is solved as the closest
    possible one (``LEAST_VIOLATION``). With extra rows, a problem piqp finds infeasible is re-solved with
    penalised slacks on all rows (also ``LEAST_VIOLATION``).
    """
    n, m = p.n_samples, p.n_muscles
    ok = _valid_rows(p)
    k = 0
    if extra_moment_arm_m is not None:
        extra_moment_arm_m = np.asarray(extra_moment_arm_m, dtype=float)
        extra_moment_nm = np.asarray(extra_moment_nm, dtype=float)
        k = extra_moment_arm_m.shape[1]
        if extra_moment_arm_m.shape != (n, k, m) or extra_moment_nm.shape != (n, k):
            raise ModelError(
                f"extra rows have shapes {extra_moment_arm_m.shape} and {extra_moment_nm.shape},"
                f" expected ({n}, k, {m}) and ({n}, k)"
            )
        ok &= np.isfinite(extra_moment_arm_m).all(axis=(1, 2)) & np.isfinite(extra_moment_nm).all(axis=1)
    piqp, solver = _new_piqp(eps)
    s = _FORCE_SCALE_N
    w_rows = np.broadcast_to(p.weight, (n, m))
    w_rows = w_rows / w_rows.max(axis=1, keepdims=True)
    w_now: np.ndarray | None = None
    g_lo, g_hi = moment_capacity_nm(p)
    x_out = np.full((n, m), np.nan)
    status = np.full(n, SKIPPED, dtype=np.int32)
    is_setup = False
    for i in np.flatnonzero(ok):
        w = w_rows[i]
        new_weights = w_now is None or not np.array_equal(w, w_now)
        if new_weights:
            w_now = w
            P = np.asfortranarray(np.diag(2.0 * w))
        c = 2.0 * w * p.offset_n[i] / s
        lo = p.lower_n[i] / s
        hi = np.maximum(p.upper_n[i], p.lower_n[i]) / s
        b_i = p.required_moment_nm[i]
        least = False
        if k == 0:
            bt = min(max(b_i, g_lo[i]), g_hi[i])
            least = abs(bt - b_i) > FEASIBILITY_TOL_NM * (1.0 + abs(b_i))
            A = np.asfortranarray(p.moment_arm_m[i][None, :])
            rhs = np.array([bt / s])
        else:
            A = np.asfortranarray(np.vstack([p.moment_arm_m[i][None, :], extra_moment_arm_m[i]]))
            rhs = np.concatenate([[b_i], extra_moment_nm[i]]) / s
        tol = FEASIBILITY_TOL_NM * (1.0 + abs(b_i))
        if k == 0 and (least or bt >= g_hi[i] - tol or bt <= g_lo[i] + tol):
            # at or beyond the muscles' capacity the answer is the box corner that pushes hardest towards b
            # (unique; an interior-point method has no interior to work in there)
            _extreme_corner(
                p.moment_arm_m[i],
                p.lower_n[i],
                np.maximum(p.upper_n[i], p.lower_n[i]),
                p.offset_n[i],
                1.0 if bt >= g_hi[i] - tol else -1.0,
                x_out[i],
            )
            status[i] = LEAST_VIOLATION if least else SOLVED
            continue
        if not is_setup:
            solver.setup(P, c, A, rhs, None, None, None, lo, hi)
            is_setup = True
        elif new_weights:
            solver.update(P=P, c=c, A=A, b=rhs, x_l=lo, x_u=hi)
        else:
            solver.update(c=c, A=A, b=rhs, x_l=lo, x_u=hi)
        st = solver.solve()
        if st == piqp.PIQP_SOLVED:
            x_out[i] = solver.result.x * s
            status[i] = LEAST_VIOLATION if least else SOLVED
        elif st == piqp.PIQP_PRIMAL_INFEASIBLE and k > 0:
            x_out[i] = _piqp_penalised(piqp, P, c, A, rhs, lo, hi, eps) * s
            status[i] = LEAST_VIOLATION
        else:
            x_out[i] = solver.result.x * s
            status[i] = FAILED
    resid = np.einsum("nm,nm->n", np.where(ok[:, None], x_out, 0.0), p.moment_arm_m) - p.required_moment_nm
    resid[~ok] = np.nan
    return Solution(x_out, status, resid)


def row_subset(p: Problem, rows: slice) -> Problem:
    """The problems of ``rows`` (a slice of the batch)."""
    w = p.weight if p.weight.ndim == 1 else np.broadcast_to(p.weight, p.moment_arm_m.shape)[rows]
    return Problem(
        p.moment_arm_m[rows], p.required_moment_nm[rows], w, p.lower_n[rows], p.upper_n[rows], p.offset_n[rows]
    )


def _piqp_penalised(piqp, P, c, A, rhs, lo, hi, eps, rho: float = 1e6) -> np.ndarray:
    """min cost + ρ‖s‖² subject to A x + s = rhs, box on x: least violation of several equality rows."""
    m, k = P.shape[0], A.shape[0]
    P2 = np.zeros((m + k, m + k))
    P2[:m, :m] = P
    P2[m:, m:] = 2.0 * rho * np.eye(k)
    A2 = np.hstack([A, np.eye(k)])
    _, solver = _new_piqp(eps)
    big = np.full(k, np.inf)
    solver.setup(
        np.asfortranarray(P2),
        np.concatenate([c, np.zeros(k)]),
        np.asfortranarray(A2),
        rhs,
        None,
        None,
        None,
        np.concatenate([lo, -big]),
        np.concatenate([hi, big]),
    )
    solver.solve()
    return solver.result.x[:m]


# ---- the naive baseline (benchmark and cross-check only) -----------------------------------------------


def solve_slsqp(p: Problem) -> Solution:
    """Per-sample scipy SLSQP with analytic gradients: the naive baseline of ``musclemon bench model``."""
    from scipy.optimize import minimize

    n, m = p.n_samples, p.n_muscles
    ok = _valid_rows(p)
    w_rows = np.broadcast_to(p.weight, (n, m))
    w_rows = w_rows / w_rows.max(axis=1, keepdims=True)
    s = _FORCE_SCALE_N
    x_out = np.full((n, m), np.nan)
    status = np.full(n, SKIPPED, dtype=np.int32)
    g_lo, g_hi = moment_capacity_nm(p)
    for i in np.flatnonzero(ok):
        w = w_rows[i]
        off = p.offset_n[i] / s
        r = p.moment_arm_m[i]
        b_i = p.required_moment_nm[i]
        bt = min(max(b_i, g_lo[i]), g_hi[i])
        hi = np.maximum(p.upper_n[i], p.lower_n[i]) / s
        bounds = list(zip(p.lower_n[i] / s, hi, strict=True))
        res = minimize(
            lambda u, off=off, w=w: float(np.sum(w * (u + off) ** 2)),
            np.clip(np.zeros(m), p.lower_n[i] / s, hi),
            jac=lambda u, off=off, w=w: 2.0 * w * (u + off),
            method="SLSQP",
            bounds=bounds,
            constraints=[{"type": "eq", "fun": lambda u, r=r, bt=bt: r @ u - bt / s, "jac": lambda u, r=r: r}],
            options={"ftol": 1e-12, "maxiter": 200},
        )
        x_out[i] = res.x * s
        least = abs(bt - b_i) > FEASIBILITY_TOL_NM * (1.0 + abs(b_i))
        status[i] = (LEAST_VIOLATION if least else SOLVED) if res.success else FAILED
    resid = np.einsum("nm,nm->n", np.where(ok[:, None], x_out, 0.0), p.moment_arm_m) - p.required_moment_nm
    resid[~ok] = np.nan
    return Solution(x_out, status, resid)
