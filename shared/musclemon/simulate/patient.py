"""A simulated patient: a planned exercise → what the load cell reads (the EJAEM run backwards).

Forward model, per sample (the inverse of paper §2.2):

    plan → θ(t) (minimum-jerk repetitions + tremor) → L(θ) (eq. 2) → |F| = Ψ1⁻¹(L − L0) (eq. 1)
         → measured force |F| + noise → ADC counts = offset + scale · force (+ drift), rounded.

The movement: after a lead-in at rest, ``sets`` sets of ``reps_per_set`` repetitions, each a
concentric flexion from ``theta_min_deg`` to ``theta_max_deg``, a hold, an eccentric extension back
and a pause; a rest follows every set. Each phase is a minimum-jerk profile (Flash & Hogan 1985), so
a phase of range Δ and peak velocity ω_peak lasts ``T = 1.875 Δ / ω_peak``. Fatigue lowers both peak
velocities linearly across a set, down by ``fatigue_velocity_loss_pct`` at its last repetition
(velocity loss is the fatigue marker the paper cites, §4); the next set starts fresh. Physiological
tremor is a sinusoid of ``tremor_amplitude_deg`` at ``tremor_frequency_hz`` with a seeded phase.

Below θ0 the band is slack and the force is exactly zero; the load cell then reads only noise. Above
the band's calibrated range the force follows the band model's tangent (the EJAEM flags it).

:class:`PatientSimulator` repeats the plan for ever (the virtual Arduino, the demo); every call of
:meth:`PatientSimulator.block` returns the next samples, and the same seed gives the same samples
whatever the block sizes. :func:`simulate_trial` is one pass of the plan.

References
----------
Li et al. (2019), BioMed Research International, doi:10.1155/2019/8963289, §2.2 and §3.3 (peak
ω ≈ 50 deg/s, rope force up to 31.27 N, Table 2).
Flash & Hogan (1985), J. Neurosci. 5:1688, doi:10.1523/JNEUROSCI.05-07-01688.1985.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from musclemon.bedsetup import BedSetup, LoadCellCalibration
from musclemon.ejaem.angle import check_observable
from musclemon.ejaem.band import BandModel
from musclemon.ejaem.geometry import band_length_m
from musclemon.errors import ModelError

DEFAULT_LOADCELL = LoadCellCalibration(offset_counts=83000.0, scale_counts_per_n=2280.0)
"""Used when the setup has no [loadcell]: an HX711 at gain 128 with a 20 kg cell (examples/bed.toml)."""

ADC_MIN_COUNTS = -(2**23)
ADC_MAX_COUNTS = 2**23 - 1
"""The HX711's 24-bit two's-complement range; counts are clipped to it (the rails)."""

_MIN_JERK_PEAK = 1.875  # peak velocity of a minimum-jerk move = 1.875 × mean velocity

PHASE_REST = 0
PHASE_CONCENTRIC = 1
PHASE_HOLD = 2
PHASE_ECCENTRIC = 3


@dataclass(frozen=True)
class ExercisePlan:
    """What the patient is asked to do, and how the sensor behaves. Angles in degrees, times in s.

    The defaults reproduce the paper's trial on ``examples/bed.toml``: peak rope force ≈ 31 N at
    ``theta_max_deg`` and peak concentric ω = 50 deg/s (§3.3).

    Attributes
    ----------
    sets, reps_per_set : number of sets and repetitions per set.
    theta_min_deg, theta_max_deg : range of motion; the bottom is below θ0 (slack band).
    peak_omega_deg_s : peak concentric angular velocity of a fresh repetition.
    eccentric_peak_omega_deg_s : peak eccentric (extension) angular velocity of a fresh repetition.
    hold_top_s : pause at the top of each repetition.
    pause_between_reps_s : rest at the bottom after each repetition.
    rest_between_sets_s : rest after each set (also after the last, so the plan repeats cleanly).
    lead_in_s : rest before the first set (the band is slack: a chance to tare).
    fatigue_velocity_loss_pct : velocity loss of the last repetition of a set against its first.
    tremor_amplitude_deg, tremor_frequency_hz : physiological tremor (0 disables).
    force_noise_n : σ of white Gaussian load-cell noise (N); 0 gives only ADC rounding.
    offset_drift_counts_per_s : linear drift of the load cell's zero (counts/s), to exercise re-tare.
    """

    sets: int = 2
    reps_per_set: int = 6
    theta_min_deg: float = 20.0
    theta_max_deg: float = 113.0
    peak_omega_deg_s: float = 50.0
    eccentric_peak_omega_deg_s: float = 40.0
    hold_top_s: float = 0.3
    pause_between_reps_s: float = 1.0
    rest_between_sets_s: float = 30.0
    lead_in_s: float = 1.0
    fatigue_velocity_loss_pct: float = 15.0
    tremor_amplitude_deg: float = 0.03
    tremor_frequency_hz: float = 8.0
    force_noise_n: float = 0.03
    offset_drift_counts_per_s: float = 0.0

    def __post_init__(self) -> None:
        problems = []
        for name in ("sets", "reps_per_set"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                problems.append(f"{name} must be a whole number ≥ 1, got {v!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name not in ("sets", "reps_per_set") and not (isinstance(v, int | float) and math.isfinite(v)):
                problems.append(f"{f.name} must be a finite number, got {v!r}")
        if problems:
            raise ModelError("exercise plan: " + "; ".join(problems))
        checks = [
            (0.0 <= self.theta_min_deg < self.theta_max_deg <= 150.0, "need 0 ≤ theta_min_deg < theta_max_deg ≤ 150"),
            (self.peak_omega_deg_s > 0, "peak_omega_deg_s must be > 0"),
            (self.eccentric_peak_omega_deg_s > 0, "eccentric_peak_omega_deg_s must be > 0"),
            (0.0 <= self.fatigue_velocity_loss_pct < 100.0, "fatigue_velocity_loss_pct must be in [0, 100)"),
            (self.tremor_amplitude_deg >= 0 and self.tremor_frequency_hz >= 0, "tremor must be ≥ 0"),
            (self.force_noise_n >= 0, "force_noise_n must be ≥ 0"),
        ]
        for name in ("hold_top_s", "pause_between_reps_s", "rest_between_sets_s", "lead_in_s"):
            checks.append((getattr(self, name) >= 0, f"{name} must be ≥ 0"))
        bad = [text for ok, text in checks if not ok]
        if bad:
            raise ModelError("exercise plan: " + "; ".join(bad))


@dataclass(frozen=True)
class Trial:
    """Samples of a simulated trial, all (n,) arrays.

    Attributes
    ----------
    t_s : sample time (s) from the start of the simulation.
    theta_rad, omega_rad_s, alpha_rad_s2 : true elbow angle, velocity, acceleration (incl. tremor).
    force_true_n : true band force |F| (N), 0 while slack.
    adc_counts : what the HX711 sends (int64 counts).
    force_n : measured force from the counts with the setup's calibration, (counts − offset) / scale (N).
    set_index, rep_index : global set number (counting on across plan repeats) and repetition within
        the set during a repetition's phases; −1 while resting.
    phase : PHASE_REST, PHASE_CONCENTRIC, PHASE_HOLD or PHASE_ECCENTRIC.
    """

    t_s: np.ndarray
    theta_rad: np.ndarray
    omega_rad_s: np.ndarray
    alpha_rad_s2: np.ndarray
    force_true_n: np.ndarray
    adc_counts: np.ndarray
    force_n: np.ndarray
    set_index: np.ndarray
    rep_index: np.ndarray
    phase: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True)
class _Timeline:
    start_s: np.ndarray
    duration_s: np.ndarray
    theta_a_rad: np.ndarray
    theta_b_rad: np.ndarray
    phase: np.ndarray
    set_index: np.ndarray
    rep_index: np.ndarray
    cycle_s: float


def _timeline(plan: ExercisePlan) -> _Timeline:
    lo, hi = math.radians(plan.theta_min_deg), math.radians(plan.theta_max_deg)
    rom = hi - lo
    segs: list[tuple[float, float, float, int, int, int]] = []  # duration, θa, θb, phase, set, rep

    def rest(duration: float) -> None:
        if duration > 0:
            segs.append((duration, lo, lo, PHASE_REST, -1, -1))

    rest(plan.lead_in_s)
    for s in range(plan.sets):
        for r in range(plan.reps_per_set):
            frac = r / (plan.reps_per_set - 1) if plan.reps_per_set > 1 else 0.0
            v = 1.0 - plan.fatigue_velocity_loss_pct / 100.0 * frac
            t_con = _MIN_JERK_PEAK * rom / (math.radians(plan.peak_omega_deg_s) * v)
            t_ecc = _MIN_JERK_PEAK * rom / (math.radians(plan.eccentric_peak_omega_deg_s) * v)
            segs.append((t_con, lo, hi, PHASE_CONCENTRIC, s, r))
            if plan.hold_top_s > 0:
                segs.append((plan.hold_top_s, hi, hi, PHASE_HOLD, s, r))
            segs.append((t_ecc, hi, lo, PHASE_ECCENTRIC, s, r))
            rest(plan.pause_between_reps_s)
        rest(plan.rest_between_sets_s)
    arr = np.array(segs, dtype=float)
    start = np.concatenate(([0.0], np.cumsum(arr[:, 0])[:-1]))
    return _Timeline(
        start,
        arr[:, 0],
        arr[:, 1],
        arr[:, 2],
        arr[:, 3].astype(np.int8),
        arr[:, 4].astype(np.int32),
        arr[:, 5].astype(np.int32),
        float(np.sum(arr[:, 0])),
    )


class PatientSimulator:
    """A patient repeating ``plan`` for ever at ``rate_hz``; deterministic for a seed.

    Parameters
    ----------
    setup : BedSetup
        Geometry (eq. 2), band (eq. 1) and load cell (``DEFAULT_LOADCELL`` if the setup has none).
    plan : ExercisePlan
        The exercise and the sensor's noise.
    rate_hz : float
        Sample rate (Hz).
    seed : int
        Seeds the tremor phase and the sensor noise.
    """

    def __init__(self, setup: BedSetup, plan: ExercisePlan, *, rate_hz: float, seed: int) -> None:
        if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ModelError(f"rate_hz must be a positive rate, got {rate_hz!r}")
        self.theta0_rad = check_observable(setup.geometry)
        self.setup = setup
        self.plan = plan
        self.rate_hz = float(rate_hz)
        self.seed = int(seed)
        self.band = BandModel.from_setup(setup)
        self.loadcell = setup.loadcell or DEFAULT_LOADCELL
        self._tl = _timeline(plan)
        self._rng = np.random.default_rng(self.seed)
        self._tremor_phase = float(self._rng.uniform(0.0, 2.0 * math.pi))
        self._k = 0  # index of the next sample

    @property
    def cycle_duration_s(self) -> float:
        """Duration (s) of one pass of the plan."""
        return self._tl.cycle_s

    @property
    def samples_per_cycle(self) -> int:
        return math.ceil(self._tl.cycle_s * self.rate_hz)

    def peak_force_n(self) -> float:
        """Force (N) at the top of the range of motion (without tremor or noise)."""
        th = math.radians(self.plan.theta_max_deg)
        return float(self.band.force_n(band_length_m(th, self.setup.geometry)))

    def kinematics(self, t_s: np.ndarray) -> tuple[np.ndarray, ...]:
        """True (θ, ω, α, phase, set_index, rep_index) at times ``t_s`` (s), any order; no noise."""
        tl = self._tl
        t = np.asarray(t_s, dtype=float)
        cycle = np.floor(t / tl.cycle_s)
        tau = t - cycle * tl.cycle_s
        i = np.clip(np.searchsorted(tl.start_s, tau, side="right") - 1, 0, len(tl.start_s) - 1)
        dur = tl.duration_s[i]
        s = np.clip((tau - tl.start_s[i]) / dur, 0.0, 1.0)
        d = tl.theta_b_rad[i] - tl.theta_a_rad[i]
        theta = tl.theta_a_rad[i] + d * s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
        omega = d / dur * 30.0 * s * s * (1.0 - s) ** 2
        alpha = d / (dur * dur) * 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s)
        p = self.plan
        if p.tremor_amplitude_deg > 0 and p.tremor_frequency_hz > 0:
            a = math.radians(p.tremor_amplitude_deg)
            w = 2.0 * math.pi * p.tremor_frequency_hz
            arg = w * t + self._tremor_phase
            theta = theta + a * np.sin(arg)
            omega = omega + a * w * np.cos(arg)
            alpha = alpha - a * w * w * np.sin(arg)
        set_index = np.where(tl.set_index[i] >= 0, tl.set_index[i] + cycle.astype(np.int64) * p.sets, -1)
        return theta, omega, alpha, tl.phase[i], set_index.astype(np.int64), tl.rep_index[i].astype(np.int64)

    def block(self, n: int) -> Trial:
        """The next ``n`` samples (continuing where the previous call stopped).

        Parameters
        ----------
        n : int
            Number of samples (≥ 0).
        """
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ModelError(f"block size must be a whole number ≥ 0, got {n!r}")
        k = self._k + np.arange(n, dtype=np.int64)
        self._k += int(n)
        t = k / self.rate_hz
        theta, omega, alpha, phase, set_index, rep_index = self.kinematics(t)
        force_true = self.band.force_n(band_length_m(theta, self.setup.geometry))
        noise = self._rng.standard_normal(int(n)) * self.plan.force_noise_n
        lc = self.loadcell
        drift = self.plan.offset_drift_counts_per_s * t
        counts_f = lc.offset_counts + drift + lc.scale_counts_per_n * (force_true + noise)
        counts = np.clip(np.round(counts_f), ADC_MIN_COUNTS, ADC_MAX_COUNTS).astype(np.int64)
        force = lc.counts_to_newton(counts.astype(float))
        return Trial(t, theta, omega, alpha, force_true, counts, force, set_index, rep_index, phase)


def simulate_trial(
    setup: BedSetup,
    plan: ExercisePlan,
    *,
    rate_hz: float,
    seed: int,
    duration_s: float | None = None,
) -> Trial:
    """One trial: a single pass of ``plan`` (or ``duration_s`` of it, repeating if longer).

    Same seed, same output; equal to the first samples of a :class:`PatientSimulator` with that seed.

    Parameters
    ----------
    setup : BedSetup
        Geometry, band and load cell of the bed.
    plan : ExercisePlan
        The exercise and the sensor's noise.
    rate_hz : float
        Sample rate (Hz).
    seed : int
        Seeds the tremor phase and the noise.
    duration_s : float, optional
        Length (s); one pass of the plan when None.

    Returns
    -------
    Trial
        ``ceil(duration_s · rate_hz)`` samples.
    """
    sim = PatientSimulator(setup, plan, rate_hz=rate_hz, seed=seed)
    if duration_s is None:
        n = sim.samples_per_cycle
    else:
        if not (math.isfinite(duration_s) and duration_s >= 0):
            raise ModelError(f"duration_s must be ≥ 0 seconds, got {duration_s!r}")
        n = math.ceil(duration_s * sim.rate_hz)
    return sim.block(n)
