"""Static optimization (eq. 5): the closed form against piqp and SLSQP, KKT optimality, least violation, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from musclemon.ejaem.geometry import BedGeometry
from musclemon.ejaem.geometry import band_moment_nm as ejaem_band_moment
from musclemon.errors import ModelError
from musclemon.model import static_opt as so

PCSA = np.array([19.07, 38.45, 18.78, 25.88, 3.08, 11.91, 13.99]) * 1e-4  # Table 1
F0 = np.array([629.21, 1268.87, 619.67, 853.90, 101.58, 392.91, 461.76])


def random_problems(
    n: int, seed: int, *, feasible: bool = True, with_offset: bool = True, degenerate: bool = True
) -> so.Problem:
    """Random eq.-(5) problems shaped like the elbow's: mixed-sign arms (some ≈ 0), random caps and offsets."""
    rng = np.random.default_rng(seed)
    m = 7
    r = rng.uniform(-0.05, 0.05, (n, m))
    if degenerate:
        r[rng.random((n, m)) < 0.05] = 0.0  # a muscle with no moment arm: its force is set by the cost alone
        r[rng.random((n, m)) < 0.05] *= 1e-4  # and nearly none
    else:
        r = np.where(np.abs(r) < 1e-3, np.copysign(1e-3, r), r)  # every arm at least 1 mm
    upper = F0[None, :] * rng.uniform(0.05, 1.0, (n, m))
    offset = rng.uniform(0.0, 80.0, (n, m)) * (rng.random((n, m)) < 0.3) if with_offset else np.zeros((n, m))
    lo_cap = np.minimum(0.0, r * upper).sum(axis=1)
    hi_cap = np.maximum(0.0, r * upper).sum(axis=1)
    if feasible:
        b = lo_cap + (hi_cap - lo_cap) * rng.uniform(0.0, 1.0, n)
        b[:20] = hi_cap[:20]  # exactly at capacity: every muscle that helps is at its bound
        b[20:40] = lo_cap[20:40]
    else:
        b = np.where(rng.random(n) < 0.5, hi_cap + rng.uniform(0.1, 50, n), lo_cap - rng.uniform(0.1, 50, n))
    pcsa = PCSA * rng.uniform(0.5, 2.0, m)
    return so.make_problem(r, b, pcsa, upper, offset_n=offset)


def _rel_err(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    scale = np.maximum(np.abs(b).max(axis=1), 1.0)  # relative to the row's largest force (at least 1 N)
    return np.abs(a - b).max(axis=1) / scale


def test_closed_form_matches_piqp_on_thousands_of_random_feasible_problems():
    p = random_problems(3000, seed=1, degenerate=False)
    w = so.solve_waterfill(p)
    q = so.solve_piqp(p)
    assert (q.status == so.SOLVED).all(), np.unique(q.status, return_counts=True)
    assert (w.status == so.SOLVED).all()
    err = _rel_err(w.force_n, q.force_n)
    assert err.max() < 1e-6, f"worst relative difference {err.max():.2e} at problem {int(err.argmax())}"


def _cost(p: so.Problem, x: np.ndarray) -> np.ndarray:
    return (p.weight[None, :] * (x + p.offset_n) ** 2).sum(axis=1)


def test_closed_form_is_never_worse_than_piqp_on_degenerate_problems():
    # Zero or near-zero moment arms: the optimum of such a muscle sits on its bound with a (near-)zero
    # multiplier, no strict complementarity, and piqp (interior point) stops up to ~1e-4 N away from it.
    # There the closed form must reach the same optimal cost or a lower one, with the same feasibility.
    p = random_problems(2000, seed=11, degenerate=True)
    w = so.solve_waterfill(p)
    q = so.solve_piqp(p)
    assert (q.status == so.SOLVED).all() and (w.status == so.SOLVED).all()
    cw, cq = _cost(p, w.force_n), _cost(p, q.force_n)
    assert (cw <= cq * (1 + 1e-12) + 1e-9).all(), "the closed form found a worse optimum than piqp"
    assert (np.abs(cw - cq) <= 1e-8 * cq).all()
    scale = p.upper_n.max(axis=1)  # the row's force scale
    assert (np.abs(w.force_n - q.force_n).max(axis=1) / scale).max() < 1e-5  # piqp within ~1e-3 N


def test_closed_form_matches_slsqp():
    p = random_problems(60, seed=2)
    w = so.solve_waterfill(p)
    s = so.solve_slsqp(p)
    ok = s.status == so.SOLVED
    assert ok.mean() > 0.9
    assert (np.abs(w.force_n[ok] - s.force_n[ok]).max(axis=1) / p.upper_n[ok].max(axis=1)).max() < 1e-5


@pytest.mark.parametrize("seed", [3, 4])
def test_kkt_conditions_hold_for_every_solution(seed):
    p = random_problems(2000, seed=seed)
    sol = so.solve_waterfill(p)
    x, r, lo, hi, off = sol.force_n, p.moment_arm_m, p.lower_n, p.upper_n, p.offset_n
    scale = np.maximum(np.abs(x).max(axis=1), 1.0)[:, None]
    # bounds
    assert (x >= lo - 1e-9 * scale).all() and (x <= hi + 1e-9 * scale).all()
    # balance
    assert np.abs(sol.moment_residual_nm).max() < 1e-8 * (1 + np.abs(p.required_moment_nm).max())
    # stationarity: grad = 2 w (x + p) = λ r on free muscles; at a bound the multiplier has the right sign
    grad = 2.0 * p.weight[None, :] * (x + off)
    tol = 1e-7 * scale
    free = (x > lo + tol) & (x < hi - tol) & (np.abs(r) > 1e-9)
    lam = np.full(p.n_samples, np.nan)
    rows = free.any(axis=1)
    k = np.argmax(free, axis=1)
    idx = np.arange(p.n_samples)
    lam[rows] = grad[idx[rows], k[rows]] / r[idx[rows], k[rows]]
    g_scale = np.abs(grad).max(axis=1, keepdims=True) + 1.0
    resid = grad - lam[:, None] * r  # = μ_lo − μ_hi
    assert np.nanmax(np.abs(np.where(free, resid, 0.0)) / g_scale) < 1e-6
    at_lo = (x <= lo + tol) & ~free & rows[:, None]
    at_hi = (x >= hi - tol) & ~free & rows[:, None] & ~at_lo
    assert (np.where(at_lo, resid, 0.0) / g_scale >= -1e-6).all(), "negative multiplier on a lower bound"
    assert (np.where(at_hi, resid, 0.0) / g_scale <= 1e-6).all(), "negative multiplier on an upper bound"
    # a muscle with no moment arm sits where its own cost is least: clip(−p, lo, hi)
    zero = r == 0.0
    assert np.allclose(x[zero], np.clip(-off, lo, hi)[zero])


def test_load_beyond_capacity_gives_least_violation_never_an_exception():
    p = random_problems(500, seed=5, feasible=False)
    w = so.solve_waterfill(p)
    q = so.solve_piqp(p)
    assert (w.status == so.LEAST_VIOLATION).all() and (q.status == so.LEAST_VIOLATION).all()
    g_lo, g_hi = so.moment_capacity_nm(p)
    b = p.required_moment_nm
    expected = np.where(b > g_hi, g_hi - b, g_lo - b)
    assert np.allclose(w.moment_residual_nm, expected, atol=1e-9)
    assert np.allclose(w.force_n, q.force_n, atol=1e-9)
    assert (np.abs(w.moment_residual_nm) > 0.09).all()


def test_batch_equals_loop_and_one_bad_sample_is_skipped():
    p = random_problems(50, seed=6)
    b = p.required_moment_nm.copy()
    b[7] = np.nan
    arms = p.moment_arm_m.copy()
    arms[11, 3] = np.inf
    bad = so.make_problem(arms, b, 1 / np.sqrt(p.weight), p.upper_n, offset_n=p.offset_n)
    arms_before = bad.moment_arm_m.copy()
    sol = so.solve_waterfill(bad)
    np.testing.assert_array_equal(bad.moment_arm_m, arms_before)  # inputs are not mutated
    assert sol.status[7] == so.SKIPPED and sol.status[11] == so.SKIPPED
    assert np.isnan(sol.force_n[[7, 11]]).all() and np.isnan(sol.moment_residual_nm[[7, 11]]).all()
    for i in (0, 6, 8, 12, 49):
        one = so.solve_waterfill(
            so.make_problem(
                arms[i : i + 1],
                b[i : i + 1],
                1 / np.sqrt(p.weight),
                p.upper_n[i : i + 1],
                offset_n=p.offset_n[i : i + 1],
            )
        )
        np.testing.assert_allclose(one.force_n[0], sol.force_n[i], rtol=0, atol=1e-12)
    ps = so.solve_piqp(bad)
    assert ps.status[7] == so.SKIPPED and ps.status[11] == so.SKIPPED


def test_zero_or_negative_pcsa_is_a_model_error_naming_the_value():
    r = np.full((1, 7), 0.02)
    pcsa = PCSA.copy()
    pcsa[4] = 0.0
    with pytest.raises(ModelError, match=r"PCSA must be positive.*0\.0.*muscle index 4"):
        so.make_problem(r, np.array([1.0]), pcsa, F0)
    pcsa[4] = np.nan
    with pytest.raises(ModelError, match="nan"):
        so.weights_from_pcsa(pcsa)


def test_shape_errors_name_the_shapes():
    with pytest.raises(ModelError, match=r"required_moment_nm has shape \(2,\), expected \(3,\)"):
        so.make_problem(np.zeros((3, 7)), np.zeros(2), PCSA, F0)
    with pytest.raises(ModelError, match="upper_n"):
        so.make_problem(np.zeros((3, 7)), np.zeros(3), PCSA, np.zeros(5))


def test_second_equilibrium_component_option_with_piqp():
    rng = np.random.default_rng(8)
    n = 40
    base = random_problems(n, seed=7, degenerate=False)
    x_feasible = base.upper_n * rng.uniform(0.1, 0.9, base.upper_n.shape)  # strictly inside the box
    b = np.einsum("nm,nm->n", base.moment_arm_m, x_feasible)
    p = so.make_problem(base.moment_arm_m, b, 1 / np.sqrt(base.weight), base.upper_n, offset_n=base.offset_n)
    extra = rng.uniform(-0.01, 0.01, (n, 1, 7))
    c = np.einsum("nkm,nm->nk", extra, x_feasible)
    sol = so.solve_piqp(p, extra_moment_arm_m=extra, extra_moment_nm=c)
    assert (sol.status == so.SOLVED).all()
    second = np.einsum("nkm,nm->nk", extra, sol.force_n)[:, 0] - c[:, 0]
    assert np.abs(second).max() < 1e-8
    assert np.abs(sol.moment_residual_nm).max() < 1e-8
    one_row = so.solve_waterfill(p)
    assert _cost(p, sol.force_n).min() >= 0 and (_cost(p, sol.force_n) >= _cost(p, one_row.force_n) * (1 - 1e-9)).all()
    # an unreachable second row: least violation, not an exception
    far = so.solve_piqp(p, extra_moment_arm_m=extra, extra_moment_nm=c + 1e3)
    assert (far.status == so.LEAST_VIOLATION).all()
    with pytest.raises(ModelError, match="extra rows have shapes"):
        so.solve_piqp(p, extra_moment_arm_m=extra[:, :, :3], extra_moment_nm=c)


def test_moments_of_eq5_have_the_documented_signs():
    g = BedGeometry(s1_m=1.08, s2_m=1.384, l1_m=0.27, l2_m=0.304, l0_m=0.87, h_m=0.23)
    th = np.radians([45.0, 90.0, 130.0])
    mb = ejaem_band_moment(th, np.full(3, 20.0), g)
    assert (mb < 0).all(), "the band resists flexion above θ* = atan2(H, S1) ≈ 12°"
    # at 90°: |F| L1 (H·0 − S1·1) / L
    length = np.hypot(g.h_m - g.l1_m, g.s1_m)
    assert mb[1] == pytest.approx(-20.0 * 0.27 * 1.08 / length)
    mg = so.gravity_moment_nm(np.radians([0.0, 90.0, 120.0]), mass_kg=1.5, com_from_elbow_m=0.18)
    assert mg[0] == pytest.approx(-1.5 * so.GRAVITY_M_S2 * 0.18)  # supine, extended: gravity extends
    assert abs(mg[1]) < 1e-12 and mg[2] > 0  # past vertical it flexes
    b = so.required_active_moment_nm(
        inertia_kg_m2=0.08,
        alpha_rad_s2=np.array([2.0]),
        band_moment_nm=np.array([-5.0]),
        gravity_moment_nm=np.array([-1.0]),
        passive_force_n=np.full((1, 7), 10.0),
        moment_arm_m=np.full((1, 7), 0.01),
    )
    assert b[0] == pytest.approx(0.16 + 5.0 + 1.0 - 0.7)
