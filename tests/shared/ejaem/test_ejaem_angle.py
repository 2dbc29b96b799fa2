"""Eq. (2) solved exactly on the physical branch; observability of a setup; the band's moment."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from musclemon.bedsetup import load_setup
from musclemon.ejaem.angle import AngleSolver, check_observable, theta_on_branch_rad
from musclemon.ejaem.geometry import (
    MAX_ANGLE_RAD,
    band_length_m,
    band_moment_nm,
    length_slope_m_per_rad,
    min_length_angle_rad,
)
from musclemon.errors import SetupError

from helpers.paths import REPO

EXAMPLE = REPO / "examples" / "bed.toml"


@pytest.fixture(scope="module")
def geometry():
    return load_setup(EXAMPLE).geometry


def test_paper_setup_theta0(geometry):
    # S1 1080, H 230, L1 270, L0 870 mm: the band becomes taut at 38.16°; θ* = atan2(230, 1080) = 12.02°.
    solver = AngleSolver(geometry)
    assert math.degrees(solver.theta0_rad) == pytest.approx(38.160, abs=1e-3)
    assert math.degrees(min_length_angle_rad(geometry)) == pytest.approx(12.022, abs=1e-3)
    theta, ok = solver.theta_rad(geometry.l0_m)
    assert ok and theta == pytest.approx(solver.theta0_rad, abs=1e-12)


def test_round_trip_over_the_whole_taut_branch(geometry):
    solver = AngleSolver(geometry)
    th = np.linspace(solver.theta0_rad, MAX_ANGLE_RAD, 2001)
    back, ok = solver.theta_rad(band_length_m(th, geometry))
    assert ok.all()
    np.testing.assert_allclose(back, th, rtol=0, atol=1e-12)


def test_branch_is_the_one_above_theta_star(geometry):
    # An angle below θ* has the same length as one above it; the solver returns the physical one.
    solver = AngleSolver(geometry)
    ts = min_length_angle_rad(geometry)
    below = ts - 0.1
    theta, ok = solver.theta_rad(band_length_m(below, geometry))
    assert ok and theta == pytest.approx(ts + 0.1, abs=1e-12)


def test_unreachable_lengths_are_invalid_not_clamped(geometry):
    solver = AngleSolver(geometry)
    too_long = geometry.s1_m + geometry.l1_m + 0.5
    theta, ok = solver.theta_rad(np.array([0.1, too_long, np.nan]))
    assert ok.tolist() == [False, False, False]
    assert np.isnan(theta).all()


def test_always_slack_and_always_taut_geometries_are_refused(geometry):
    with pytest.raises(SetupError, match="never becomes taut over 0-150 degrees"):
        check_observable(dataclasses.replace(geometry, l0_m=2.0))
    with pytest.raises(SetupError, match="taut at every angle"):
        check_observable(dataclasses.replace(geometry, l0_m=0.5))


def test_length_slope_and_moment(geometry):
    th = np.radians(np.linspace(15.0, 140.0, 60))
    eps = 1e-7
    numeric = (band_length_m(th + eps, geometry) - band_length_m(th - eps, geometry)) / (2 * eps)
    np.testing.assert_allclose(length_slope_m_per_rad(th, geometry), numeric, rtol=1e-6)
    m = band_moment_nm(th, 20.0, geometry)
    g = geometry
    expected = 20.0 * g.l1_m * (g.h_m * np.cos(th) - g.s1_m * np.sin(th)) / band_length_m(th, g)
    np.testing.assert_allclose(m, expected, rtol=1e-12)
    assert (m < 0).all()  # above θ* the band extends the elbow


def test_closed_form_agrees_with_a_root_finder(geometry):
    # Cross-check eq. 2's closed form against scipy's bracketing solver on the branch [θ*, 150°].
    from scipy.optimize import brentq

    solver = AngleSolver(geometry)
    ts = min_length_angle_rad(geometry)
    for length in np.linspace(geometry.l0_m, float(band_length_m(MAX_ANGLE_RAD, geometry)), 25):
        root = brentq(lambda th, ell=length: float(band_length_m(th, geometry)) - ell, ts, MAX_ANGLE_RAD, xtol=1e-14)
        assert float(solver.theta_rad(length)[0]) == pytest.approx(root, abs=1e-11)


def test_one_inverse_for_one_geometry_and_for_rows_of_many(geometry):
    # theta_on_branch_rad is eq. 2's one inverse: AngleSolver and the EJAEM's kernel (per-row constants).
    geoms = [geometry, dataclasses.replace(geometry, s1_m=1.05, h_m=0.22), dataclasses.replace(geometry, h_m=0.26)]
    solvers = [AngleSolver(g) for g in geoms]
    rng = np.random.default_rng(2)
    lengths = [np.append(rng.uniform(g.l0_m, 1.35, 30), [5.0, np.nan]) for g in geoms]  # the last two: no angle
    sizes = [len(x) for x in lengths]
    k, r, ts = (np.repeat([getattr(s, a) for s in solvers], sizes) for a in ("k_m2", "r_m2", "theta_star_rad"))
    got = theta_on_branch_rad(np.concatenate(lengths), k, r, ts)
    want = np.concatenate([s.theta_rad(x)[0] for s, x in zip(solvers, lengths, strict=True)])
    assert np.array_equal(got, want, equal_nan=True) and np.isnan(got).sum() == 2 * len(geoms)
    for s, g, x in zip(solvers, geoms, lengths, strict=True):  # and it is the inverse of eq. 2
        th, ok = s.theta_rad(x[:-2])
        assert ok.all() and np.allclose(band_length_m(th, g), x[:-2], rtol=0, atol=1e-12)
