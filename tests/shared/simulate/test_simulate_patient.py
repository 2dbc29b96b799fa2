"""The simulated patient: the paper's trial, determinism, the endless stream, ADC counts, the round trip."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from musclemon.bedsetup import load_setup
from musclemon.ejaem.stream import SLACK, EjaemResult, EjaemStream
from musclemon.errors import ModelError
from musclemon.simulate.patient import (
    DEFAULT_LOADCELL,
    PHASE_CONCENTRIC,
    PHASE_ECCENTRIC,
    ExercisePlan,
    PatientSimulator,
    simulate_trial,
)

from helpers.paths import REPO

EXAMPLE = REPO / "examples" / "bed.toml"
RATE = 100.0
SHORT = ExercisePlan(sets=1, reps_per_set=3, rest_between_sets_s=2.0)  # ~25 s


@pytest.fixture(scope="module")
def setup():
    return load_setup(EXAMPLE)


def test_defaults_reproduce_the_paper_trial(setup):
    # Li et al. 2019 §3.3 / Table 2: rope force up to 31.27 N, peak ω about 50 deg/s.
    tr = simulate_trial(setup, dataclasses.replace(ExercisePlan(), tremor_amplitude_deg=0.0), rate_hz=RATE, seed=1)
    assert tr.force_true_n.max() == pytest.approx(31.3, abs=0.3)
    assert math.degrees(tr.omega_rad_s.max()) == pytest.approx(50.0, abs=0.05)
    assert set(np.unique(tr.set_index).tolist()) == {-1, 0, 1}
    assert set(np.unique(tr.rep_index).tolist()) == {-1, 0, 1, 2, 3, 4, 5}
    theta0 = EjaemStream(setup, nominal_rate_hz=RATE).theta0_rad
    assert (tr.force_true_n[tr.theta_rad < theta0] == 0).all()
    assert (tr.force_true_n[tr.theta_rad > theta0 + 1e-3] > 0).all()


def test_fatigue_is_velocity_loss_across_a_set(setup):
    plan = dataclasses.replace(ExercisePlan(), tremor_amplitude_deg=0.0, fatigue_velocity_loss_pct=20.0)
    tr = simulate_trial(setup, plan, rate_hz=RATE, seed=0)
    peak = {}
    for s in (0, 1):
        for r in range(plan.reps_per_set):
            m = (tr.set_index == s) & (tr.rep_index == r) & (tr.phase == PHASE_CONCENTRIC)
            peak[s, r] = math.degrees(tr.omega_rad_s[m].max())
    assert peak[0, 0] == pytest.approx(50.0, abs=0.05)
    assert peak[0, 5] == pytest.approx(40.0, abs=0.05)  # 20 % slower by the last rep
    assert peak[1, 0] == pytest.approx(50.0, abs=0.05)  # fresh after the rest
    ecc = (tr.set_index == 0) & (tr.rep_index == 0) & (tr.phase == PHASE_ECCENTRIC)
    assert math.degrees(tr.omega_rad_s[ecc].min()) == pytest.approx(-40.0, abs=0.05)


def test_same_seed_same_samples_whatever_the_block_sizes(setup):
    whole = simulate_trial(setup, SHORT, rate_hz=RATE, seed=7)
    sim = PatientSimulator(setup, SHORT, rate_hz=RATE, seed=7)
    sizes = [1, 9, 100, 1234]
    parts = [sim.block(k) for k in [*sizes, len(whole) - sum(sizes)]]
    for f in dataclasses.fields(whole):
        np.testing.assert_array_equal(np.concatenate([getattr(p, f.name) for p in parts]), getattr(whole, f.name))
    other = simulate_trial(setup, SHORT, rate_hz=RATE, seed=8)
    assert not np.array_equal(other.adc_counts, whole.adc_counts)


def test_the_stream_repeats_the_plan_for_ever(setup):
    plan = dataclasses.replace(SHORT, tremor_amplitude_deg=0.0)
    sim = PatientSimulator(setup, plan, rate_hz=RATE, seed=0)
    n = sim.samples_per_cycle
    first, second = sim.block(n), sim.block(n)
    shift = round(sim.cycle_duration_s * RATE)
    assert shift == n or shift == n - 1
    t_back = second.t_s - sim.cycle_duration_s
    np.testing.assert_allclose(sim.kinematics(t_back)[0], second.theta_rad, atol=1e-9)
    assert first.set_index.max() == 0 and second.set_index.max() == 1  # sets count on
    np.testing.assert_array_equal(second.t_s, (np.arange(n) + n) / RATE)


def test_adc_counts_use_the_setup_calibration_and_noise(setup):
    tr = simulate_trial(setup, SHORT, rate_hz=RATE, seed=3)
    lc = setup.loadcell
    assert tr.adc_counts.dtype == np.int64
    np.testing.assert_allclose(tr.force_n, (tr.adc_counts - lc.offset_counts) / lc.scale_counts_per_n)
    resid = tr.force_n - tr.force_true_n
    assert np.std(resid) == pytest.approx(SHORT.force_noise_n, rel=0.1)
    quiet = simulate_trial(setup, dataclasses.replace(SHORT, force_noise_n=0.0), rate_hz=RATE, seed=3)
    assert np.abs(quiet.force_n - quiet.force_true_n).max() <= 0.5 / lc.scale_counts_per_n + 1e-12  # rounding


def test_default_loadcell_when_the_setup_has_none(setup):
    s = dataclasses.replace(setup, loadcell=None)
    tr = simulate_trial(s, dataclasses.replace(SHORT, force_noise_n=0.0), rate_hz=RATE, seed=0, duration_s=1.0)
    assert len(tr) == 100
    assert tr.adc_counts[0] == round(DEFAULT_LOADCELL.offset_counts)  # lead-in: band slack


def test_drift_moves_the_zero(setup):
    plan = dataclasses.replace(SHORT, force_noise_n=0.0, offset_drift_counts_per_s=10.0)
    tr = simulate_trial(setup, plan, rate_hz=RATE, seed=0, duration_s=2.0)
    assert tr.adc_counts[-1] - tr.adc_counts[0] == pytest.approx(20, abs=1)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"sets": 0}, "sets must be a whole number ≥ 1, got 0"),
        ({"reps_per_set": 2.5}, "reps_per_set must be a whole number"),
        ({"theta_min_deg": 120.0}, "theta_min_deg < theta_max_deg"),
        ({"peak_omega_deg_s": 0.0}, "peak_omega_deg_s must be > 0"),
        ({"force_noise_n": -1.0}, "force_noise_n must be ≥ 0"),
        ({"hold_top_s": float("nan")}, "hold_top_s must be a finite number, got nan"),
        ({"fatigue_velocity_loss_pct": 100.0}, "fatigue_velocity_loss_pct must be in"),
    ],
)
def test_bad_plans_are_refused(change, match):
    with pytest.raises(ModelError, match=match):
        dataclasses.replace(ExercisePlan(), **change)


def test_bad_rate_and_block_size(setup):
    with pytest.raises(ModelError, match="rate_hz must be a positive rate, got -1"):
        PatientSimulator(setup, SHORT, rate_hz=-1, seed=0)
    with pytest.raises(ModelError, match="block size must be a whole number ≥ 0, got -3"):
        PatientSimulator(setup, SHORT, rate_hz=RATE, seed=0).block(-3)


def _estimate(setup, tr, force):
    stream = EjaemStream(setup, nominal_rate_hz=RATE)
    seq = np.arange(len(tr), dtype=np.uint64)
    t_ns = np.round(tr.t_s * 1e9).astype(np.int64)
    return EjaemResult.concatenate(
        [stream.process(seq[i : i + 10], t_ns[i : i + 10], force[i : i + 10]) for i in range(0, len(tr), 10)]
    )


def test_round_trip_meets_the_targets(setup):
    # docs/validation.md: θ(t) → force → EJAEM → θ̂(t); noise-free < 0.01°, realistic noise < 0.5° RMS.
    tr = simulate_trial(setup, SHORT, rate_hz=RATE, seed=11)
    clean = _estimate(setup, tr, tr.force_true_n)
    taut = (tr.force_true_n > 0.1) & ~clean.has(SLACK)
    assert taut.mean() > 0.3
    err = np.degrees(clean.theta_rad - tr.theta_rad)[taut]
    assert np.abs(err).max() < 0.01
    noisy = _estimate(setup, tr, tr.force_n)
    taut_n = (tr.force_true_n > 0.1) & ~noisy.has(SLACK)
    err_n = np.degrees(noisy.theta_rad - tr.theta_rad)[taut_n]
    assert np.sqrt(np.mean(err_n**2)) < 0.5
    assert ((tr.force_true_n > 0.5) & noisy.has(SLACK)).sum() == 0


def test_a_plan_beyond_the_calibration_is_flagged_not_extrapolated_silently(setup):
    from musclemon.ejaem.stream import FORCE_OUT_OF_RANGE

    plan = dataclasses.replace(SHORT, theta_max_deg=130.0, force_noise_n=0.0, tremor_amplitude_deg=0.0)
    tr = simulate_trial(setup, plan, rate_hz=RATE, seed=0)
    assert tr.force_true_n.max() > 35.0  # the example band is calibrated to 35 N (121.2°)
    res = _estimate(setup, tr, tr.force_true_n)
    beyond = tr.force_true_n > 35.0
    assert res.has(FORCE_OUT_OF_RANGE)[beyond].all() and not res.has(FORCE_OUT_OF_RANGE)[~beyond].any()
    np.testing.assert_allclose(res.theta_rad[beyond], tr.theta_rad[beyond], atol=1e-9)  # same tangent both ways
