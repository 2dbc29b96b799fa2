"""Ψ1 of eq. (1): the band fit, its cross-validation, its range flags and its inverse."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from musclemon.bedsetup import BandFit, load_setup
from musclemon.ejaem.band import BandModel, cross_validate, fit_band, length_change_m, residuals_m
from musclemon.errors import CalibrationError

from helpers.paths import REPO

EXAMPLE = REPO / "examples" / "bed.toml"


@pytest.fixture(scope="module")
def setup():
    return load_setup(EXAMPLE)


def _cubic_points() -> np.ndarray:
    f = np.linspace(0.0, 30.0, 10)
    dl = 0.01 * f - 2e-4 * f**2 + 5e-6 * f**3  # monotonic on 0-30 N (slope > 0)
    return np.column_stack([dl, f])


def test_exact_cubic_is_recovered_and_chosen_by_cross_validation():
    pts = _cubic_points()
    assert cross_validate(pts).chosen == 3
    fit = fit_band(pts)
    assert fit.degree == 3
    np.testing.assert_allclose(fit.coefficients, [0.0, 0.01, -2e-4, 5e-6], rtol=1e-9, atol=1e-15)
    assert (fit.force_min_n, fit.force_max_n) == (0.0, 30.0)
    assert fit.rms_residual_m < 1e-12


def test_example_points_fit_within_a_millimetre(setup):
    pts = np.array(setup.band.points)
    fit = fit_band(pts)
    cv = cross_validate(pts)
    assert fit.degree == cv.chosen == 5  # leave-one-out RMS 0.70 mm vs 1.78 mm for degree 3
    assert fit.rms_residual_m < 1e-3
    assert np.max(np.abs(residuals_m(fit, pts))) < 1e-3
    assert fit.coefficients[0] == 0.0  # ΔL(0) = 0: meets the slack clamp


def test_given_degree_is_used(setup):
    assert fit_band(setup.band.points, 3).degree == 3


def test_points_order_does_not_matter():
    pts = _cubic_points()
    rng = np.random.default_rng(3)
    shuffled = pts[rng.permutation(len(pts))]
    assert fit_band(shuffled, 3).coefficients == pytest.approx(fit_band(pts, 3).coefficients, rel=1e-12)


@pytest.mark.parametrize(
    ("points", "match"),
    [
        ([[0, 0], [0.01, 1], [0.02, 2]], "3 calibration points; at least 4"),
        ([[0, 0], [0.01, 1], [0.01, 1.5], [0.03, 3]], "two calibration points at length change 10 mm"),
        ([[0, 0], [0.01, 2], [0.02, 1], [0.03, 3]], "not monotonic: force falls from 2 N at 10 mm to 1 N at 20 mm"),
        ([[0, 0], [0.01, float("nan")], [0.02, 2], [0.03, 3]], "calibration point 1 .* is not finite"),
        ([[0, 0], [-0.01, 1], [0.02, 2], [0.03, 3]], "negative length change or force"),
        ([[0, 0, 0], [1, 1, 1]], r"shape \(n, 2\)"),
        ([[0, 0], [0.01, 0], [0.02, 1], [0.03, 2]], "force stays at 0 N from 0 mm to 10 mm"),
    ],
)
def test_bad_points_are_refused(points, match):
    with pytest.raises(CalibrationError, match=match):
        fit_band(points)


@pytest.mark.parametrize("degree", [0, 7, 2.5, True])
def test_bad_degree_is_refused(degree):
    with pytest.raises(CalibrationError, match="degree must be a whole number from 1 to 6"):
        fit_band(_cubic_points(), degree)


def test_degree_too_high_for_the_points():
    pts = [[0, 0], [0.01, 1], [0.02, 2], [0.03, 3]]
    with pytest.raises(CalibrationError, match="degree 4 needs at least 5 points with non-zero force, got 3"):
        fit_band(pts, 4)


def test_non_monotonic_fit_is_rejected_but_a_lower_degree_is_chosen():
    # A band that is stiff, then soft, then stiff again: the points rise, high-degree fits turn over.
    pts = np.array([[0, 0], [1, 5], [2, 10], [3, 15], [150, 16], [300, 17], [301, 30], [302, 40]], float)
    pts[:, 0] *= 1e-3
    with pytest.raises(
        CalibrationError, match=r"degree-3 fit of eq\. 1 is not monotonic over the calibrated range 0-40 N"
    ):
        fit_band(pts, 3)
    cv = cross_validate(pts)
    assert cv.monotonic[2:] == (False,) * 4
    assert cv.chosen == 1
    assert fit_band(pts).degree == 1


def test_length_flags_out_of_range_and_follows_the_tangent(setup):
    band = BandModel.from_setup(setup)
    f = np.array([0.0, 10.0, 35.0, 36.0, 50.0, -1.0, np.nan])
    length, in_range = band.length_m(f)
    assert in_range.tolist() == [True, True, True, False, False, False, False]
    assert length[0] == pytest.approx(setup.geometry.l0_m)
    # Above the range: the tangent at F_max, never the polynomial.
    eps = 1e-6
    slope = (band.length_m(35.0)[0] - band.length_m(35.0 - eps)[0]) / eps
    assert length[4] == pytest.approx(length[2] + slope * 15.0, rel=1e-6)
    assert np.isnan(length[6])


def test_force_is_the_exact_inverse_inside_and_beyond_the_range(setup):
    band = BandModel.from_setup(setup)
    f = np.concatenate([np.linspace(0.001, 35.0, 500), np.linspace(35.0, 60.0, 50)])
    length, _ = band.length_m(f)
    np.testing.assert_allclose(band.force_n(length), f, rtol=0, atol=1e-9)
    assert band.force_n(np.array([0.5, setup.geometry.l0_m])).tolist() == [0.0, 0.0]  # slack: no force


def test_from_setup_uses_the_stored_fit(setup):
    stored = BandFit(2, (0.0, 0.01, 1e-4), 0.0, 20.0, 0.0)
    s = dataclasses.replace(setup, band=dataclasses.replace(setup.band, fit=stored))
    band = BandModel.from_setup(s)
    assert band.force_max_n == 20.0
    assert band.length_m(10.0)[0] == pytest.approx(setup.geometry.l0_m + 0.1 + 0.01)


def test_a_stored_non_monotonic_fit_is_refused(setup):
    bad = BandFit(2, (0.0, 0.01, -1e-3), 0.0, 20.0)
    with pytest.raises(CalibrationError, match="not monotonic"):
        BandModel(bad, setup.geometry.l0_m)


def test_inputs_are_not_mutated():
    pts = _cubic_points()
    before = pts.copy()
    fit_band(pts)
    np.testing.assert_array_equal(pts, before)


def test_one_horner_for_one_band_and_for_rows_of_many(setup):
    # length_change_m is eq. 1's one implementation: BandModel calls it with its numbers, the EJAEM's
    # kernel with one value per sample (the beds of a round, coefficients zero-padded to the highest
    # degree). The padding must not change a bit: 0·F + 0 = +0, then +0·F + c = c for finite F ≥ 0.
    pts = np.array(setup.band.points)
    bands = [BandModel(fit_band(pts, d), setup.geometry.l0_m) for d in (1, 2, 3, 5)]
    bands.append(BandModel(BandFit(3, (0.0, 0.0096, 1e-5, -0.0), 0.0, 30.0), setup.geometry.l0_m))  # top −0.0
    rng = np.random.default_rng(3)
    f = [np.concatenate([rng.uniform(0.1, 1.3 * b.force_max_n, 40), [b.force_max_n, 1e-3]]) for b in bands]
    width = max(len(b.coefficients) for b in bands)
    sizes = [len(x) for x in f]
    rows = np.repeat(np.array([list(b.coefficients) + [0.0] * (width - len(b.coefficients)) for b in bands]), sizes, 0)
    per_row = [np.repeat([getattr(b, a) for b in bands], sizes) for a in ("force_max_n", "length_change_max_m")]
    slope = np.repeat([b.slope_max_m_per_n for b in bands], sizes)
    got, above = length_change_m(np.concatenate(f), list(rows.T), per_row[0], per_row[1], slope)
    want = np.concatenate([b.length_change_m(x)[0] for b, x in zip(bands, f, strict=True)])
    assert got.tobytes() == want.tobytes()
    assert above is not None and above.sum() == sum(
        int((x > b.force_max_n).sum()) for b, x in zip(bands, f, strict=True)
    )
    # and the tangent above the range is the one of ADR 0010
    b = bands[-1]
    dl, _ = b.length_change_m(np.array([b.force_max_n + 5.0]))
    assert dl[0] == pytest.approx(b.length_change_max_m + 5.0 * b.slope_max_m_per_n, rel=1e-15)
    assert length_change_m(np.array([1.0, 2.0]), b.coefficients, 30.0, 0.3, 0.01)[1] is None
