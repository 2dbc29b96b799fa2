"""The offline EJAEM: zero-phase derivatives, the same flags as the live stream, bad times."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from musclemon.bedsetup import load_setup
from musclemon.ejaem.band import BandModel
from musclemon.ejaem.geometry import band_length_m
from musclemon.ejaem.offline import estimate_kinematics
from musclemon.ejaem.stream import GAP_BEFORE, INVALID_INPUT, SLACK, TIME_INVALID, WARMUP, EjaemResult, EjaemStream
from musclemon.errors import ModelError

from helpers.paths import REPO

EXAMPLE = REPO / "examples" / "bed.toml"


@pytest.fixture(scope="module")
def setup():
    return load_setup(EXAMPLE)


def _force(setup, theta):
    return BandModel.from_setup(setup).force_n(band_length_m(theta, setup.geometry))


def test_zero_phase_has_no_lag_on_a_sinusoid(setup):
    t = np.arange(1000) / 100.0
    w = 2 * math.pi * 0.5
    theta = np.radians(80.0) + np.radians(30.0) * np.sin(w * t)
    omega = np.radians(30.0) * w * np.cos(w * t)
    force = _force(setup, theta)
    off = estimate_kinematics(setup, t, force)
    live = estimate_kinematics(setup, t, force, zero_phase=False)
    ok = ~off.has(WARMUP) & ~live.has(WARMUP)
    err_off = np.abs(off.omega_rad_s - omega)[ok].max()
    err_live = np.abs(live.omega_rad_s - omega)[ok].max()
    assert err_off < 0.012 * np.abs(omega).max()  # gain 0.989 at 0.5 Hz, no delay
    assert err_off < err_live
    np.testing.assert_allclose(off.theta_rad, theta, atol=1e-12)
    assert off.has(WARMUP)[:10].all() and off.has(WARMUP)[-10:].all()  # one-sided windows at the ends


def test_causal_mode_equals_the_live_stream(setup):
    t = np.arange(500) / 100.0
    force = _force(setup, np.radians(70 + 40 * np.sin(t)))
    off = estimate_kinematics(setup, t, force, zero_phase=False)
    live = EjaemStream(setup, nominal_rate_hz=100.0).process(
        np.arange(500, dtype=np.uint64), np.round(t * 1e9).astype(np.int64), force
    )
    for f in dataclasses.fields(EjaemResult):  # the rate is the median step of float times: rounding only
        np.testing.assert_allclose(getattr(off, f.name), getattr(live, f.name), rtol=1e-11, atol=1e-12)


def test_flags_and_boundaries(setup):
    t = np.arange(600) / 100.0
    theta = np.radians(60.0 + 35.0 * np.sin(2 * math.pi * 0.3 * t))  # dips below θ0 (38.2°)
    force = _force(setup, theta)
    force[100] = np.nan
    t = t.copy()
    t[200] = t[199]  # repeated time
    t[400:] += 0.1  # 100 ms gap
    t[450] = np.nan
    res = estimate_kinematics(setup, t, force)
    assert res.has(INVALID_INPUT)[100] and np.isnan(res.theta_rad[100])
    assert res.has(TIME_INVALID)[200] and res.has(TIME_INVALID)[450]
    assert np.isnan(res.omega_rad_s[[200, 450]]).all()
    assert res.has(GAP_BEFORE).nonzero()[0].tolist() == [400]
    assert res.has(WARMUP)[400] and res.has(WARMUP)[399]  # both sides of the gap are one-sided
    slack = res.has(SLACK)
    assert slack.any() and np.all(
        res.theta_rad[slack] == pytest.approx(EjaemStream(setup, nominal_rate_hz=100).theta0_rad)
    )
    assert np.all(res.omega_rad_s[slack & ~res.has(WARMUP)] == 0.0)


def test_nan_times_in_causal_mode(setup):
    t = np.arange(100) / 100.0
    t[50] = np.nan
    res = estimate_kinematics(setup, t, np.full(100, 10.0), zero_phase=False)
    assert res.has(TIME_INVALID).nonzero()[0].tolist() == [50]
    assert np.isfinite(res.theta_rad).all()


def test_shapes_are_checked(setup):
    with pytest.raises(ModelError, match=r"equal length, got \(3,\) and \(2,\)"):
        estimate_kinematics(setup, np.arange(3.0), np.ones(2))


def test_zero_phase_equals_savitzky_golay_on_uniform_samples(setup):
    # Cross-check against scipy.signal.savgol_filter (21 samples, order 2) away from the ends.
    from scipy.signal import savgol_filter

    t = np.arange(800) / 100.0
    theta = np.radians(75.0 + 30.0 * np.sin(2 * math.pi * 0.4 * t)) + np.random.default_rng(9).normal(0, 1e-3, 800)
    force = _force(setup, theta)
    res = estimate_kinematics(setup, t, force)
    ref_w = savgol_filter(res.theta_rad, 21, 2, deriv=1, delta=0.01)
    ref_a = savgol_filter(res.theta_rad, 21, 2, deriv=2, delta=0.01)
    np.testing.assert_allclose(res.omega_rad_s[10:-10], ref_w[10:-10], rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.alpha_rad_s2[10:-10], ref_a[10:-10], rtol=0, atol=1e-6)


def test_an_unflagged_clock_step_back_is_accepted_after_a_window_of_faults(setup):
    t = np.concatenate([np.arange(200), np.arange(200)]) / 100.0  # the recorder's clock restarted
    force = _force(setup, np.radians(np.linspace(60, 90, 400)))
    for zero_phase in (True, False):
        res = estimate_kinematics(setup, t, force, zero_phase=zero_phase)
        assert res.has(TIME_INVALID)[200:220].all() and not res.has(TIME_INVALID)[220:].any()
        assert res.has(GAP_BEFORE)[220] and np.isfinite(res.omega_rad_s[230:]).all()
