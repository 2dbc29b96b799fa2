"""The EJAEM's one implementation: force samples of any mix of beds → θ, ω, α, L, dL/dt and rope power.

One round of the live estimator is a list of beds, each with its constants (:class:`EjaemConstants`:
band, geometry, thresholds, window), its streaming state (:class:`EjaemState`, an immutable value)
and its batch of samples. :func:`step` takes them and returns each bed's :class:`EjaemResult` and its
new state; a single bed (:class:`~musclemon.ejaem.stream.EjaemStream`) is a round of one bed, and
:mod:`musclemon.ejaem.offline` uses the same per-sample map (:func:`sample_map`) and outputs
(:func:`assemble`). Steps 1, 2, 4 and 5 run once over the rows of the whole round, each row with its
own bed's constants; step 3 walks each bed's rows in order (a compiled loop, :func:`_bookkeeping`),
cutting them into *pieces* (runs of rows that continue one state):

1. **Eq. 1, Ψ1** — ``L = L0 + Σ c_k F^k`` by Horner, the coefficients of lower-degree bands
   zero-padded to the round's highest degree (``0 × F + 0 = +0`` and ``+0 × F + c_d = c_d`` for the
   finite F ≥ 0 a taut row has, so the padded Horner gives the unpadded one's bits; only a
   coefficient −0.0 can change the sign of a zero, which vanishes in ``L0 + ΔL``). Above the
   calibrated range the tangent at ``F_max`` (ADR 0010). :func:`~musclemon.ejaem.band.length_change_m`.
2. **Eq. 2** — ``θ = θ* + acos((H² + S1² + L1² − L²) / R)`` on the physical branch
   (:func:`~musclemon.ejaem.angle.theta_on_branch_rad`); the slack clamp θ0, L0 (ADR 0012).
3. **Bookkeeping** — time order and time-fault runs, seq jumps, time gaps, acquisition's gap flag,
   slack ↔ taut restarts, warm-up (module docstring of :mod:`musclemon.ejaem.stream`). A gap flag or
   a run of N time faults starts a new piece from the reset state. It writes each accepted sample
   after its segment's history, with the bounds of its derivative window.
4. **Eq. 4** — ω, α from the causal local quadratic on device timestamps
   (:func:`~musclemon.ejaem.derivative.local_quadratic`, one call per window length in the round),
   each window inside its piece's segment.
5. dL/dt = (dL/dθ) ω (:func:`~musclemon.ejaem.geometry.length_slope_at_m_per_rad`) and
   ``rope_power_w = −|F| dL/dt`` (Table 2's convention).

Why a bed's values do not depend on the other beds of its round (tests/shared/ejaem/test_ejaem_stream.py checks
them byte for byte): every float operation is element-wise (IEEE +, −, ×, ÷ of the same operands,
correctly rounded; per-row constants are the bed's own floats, gathered or broadcast), ``np.arccos``,
``np.sin``, ``np.cos`` of an element do not depend on its neighbours, and every reduction in
:func:`~musclemon.ejaem.derivative.local_quadratic` runs along one window of one row. Nor on how a
bed's stream is cut into batches: the state carries exactly what the next sample needs (the last
N − 1 accepted samples of the segment, counts, references).

Early exits skip work that cannot change a value (a mask that is all False); there is no second
copy of any arithmetic.

References
----------
Li et al. (2019), BioMed Research International, doi:10.1155/2019/8963289, eq. (1)-(4), Table 2.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import NamedTuple

import numba
import numpy as np

from musclemon.bedsetup import BedSetup
from musclemon.ejaem.angle import AngleSolver, theta_on_branch_rad
from musclemon.ejaem.band import BandModel, length_change_m
from musclemon.ejaem.derivative import local_quadratic, window_samples
from musclemon.ejaem.geometry import MAX_ANGLE_RAD, length_slope_at_m_per_rad
from musclemon.errors import ModelError
from musclemon.messages.musclemon_pb2 import EstimateFlag

SLACK = int(EstimateFlag.ESTIMATE_FLAG_SLACK)
FORCE_OUT_OF_RANGE = int(EstimateFlag.ESTIMATE_FLAG_FORCE_OUT_OF_RANGE)
GAP_BEFORE = int(EstimateFlag.ESTIMATE_FLAG_GAP_BEFORE)
TIME_INVALID = int(EstimateFlag.ESTIMATE_FLAG_TIME_INVALID)
WARMUP = int(EstimateFlag.ESTIMATE_FLAG_WARMUP)
INVALID_INPUT = int(EstimateFlag.ESTIMATE_FLAG_INVALID_INPUT)

DEFAULT_SLACK_FORCE_N = 0.1
"""Forces at or below this (N) count as a slack band: about 3 σ of the simulated sensor noise
(0.03 N); a taut band at 0.1 N is < 0.3° above θ0 on the paper's setup."""

DEFAULT_NEGATIVE_TOLERANCE_N = 0.5
"""Readings down to −0.5 N are noise or tare drift around a slack band; below that, invalid input."""

DEFAULT_WINDOW_S = 0.2
"""Length of the causal derivative window (s): 21 samples at 100 Hz (see docs/ejaem.md for lag/noise)."""

DEFAULT_GAP_FACTOR = 2.5
"""A time step above this many nominal periods is a gap."""

WARMUP_LINEAR_FRACTION = 0.55
"""During warm-up, ω comes from a straight line until the window holds 55 % of its samples (12 of 21):
a quadratic endpoint fit over 3-11 samples has 35-350 s⁻¹ of noise gain, a line 9.5-71 s⁻¹."""

_T_NONE = np.iinfo(np.int64).min  # "no accepted time yet": every time is after it

# columns of a constants vector (EjaemConstants.vector); the band's coefficients follow from _COEF
_SLACK_N, _NEG_N, _FMIN_N, _FMAX_N, _DL_MAX_M, _SLOPE_M_N, _L0_M, _K_M2, _R_M2 = range(9)
_THETA_STAR, _THETA0, _L1_M, _S1_M, _H_M, _COEF = range(9, 15)


@dataclass(frozen=True)
class EjaemResult:
    """EJAEM output, one element per input sample (all arrays shape (n,)).

    Attributes
    ----------
    theta_rad : elbow angle θ (rad), 0 = full extension, + flexion; θ0 while slack.
    omega_rad_s : ω = dθ/dt (rad/s), eq. (4).
    alpha_rad_s2 : α = d²θ/dt² (rad/s²).
    band_length_m : L (m), eq. (1); L0 while slack.
    band_rate_m_s : dL/dt (m/s), + elongation.
    rope_force_n : |F_rope| (N), ≥ 0.
    rope_power_w : −|F_rope| dL/dt (W), power of the band on the hand (Table 2 convention).
    flags : uint32 EstimateFlag bits.
    """

    theta_rad: np.ndarray
    omega_rad_s: np.ndarray
    alpha_rad_s2: np.ndarray
    band_length_m: np.ndarray
    band_rate_m_s: np.ndarray
    rope_force_n: np.ndarray
    rope_power_w: np.ndarray
    flags: np.ndarray

    def __len__(self) -> int:
        return len(self.theta_rad)

    @classmethod
    def concatenate(cls, parts: list[EjaemResult]) -> EjaemResult:
        """One result from consecutive batches."""
        if not parts:
            return cls(*(np.empty(0) for _ in range(7)), np.empty(0, np.uint32))
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))

    def has(self, flag: int) -> np.ndarray:
        """(n,) bool: samples carrying ``flag``."""
        return (self.flags & flag) != 0


def run_lengths(mask: np.ndarray, carry: int) -> np.ndarray:
    """Length of the run of True ending at each element (0 where False).

    Parameters
    ----------
    mask : (n,) bool ndarray
        The condition per sample.
    carry : int
        Length of the run that ended just before ``mask[0]`` (continued by leading True values).
    """
    idx = np.arange(len(mask))
    last_false = np.maximum.accumulate(np.where(mask, -1, idx))
    run = idx - last_false
    return np.where(last_false < 0, run + carry, run) * mask


@dataclass(frozen=True, eq=False)
class EjaemConstants:
    """What the EJAEM of one bed never changes: band, geometry, thresholds, derivative window.

    Build it with :meth:`from_setup`. Compared by identity (``eq=False``): the kernel groups and
    caches rounds by the constants objects taking part.

    Attributes
    ----------
    setup : BedSetup
        The bed.
    band : BandModel
        Ψ1 of eq. (1) and its calibrated range.
    solver : AngleSolver
        Eq. (2) inverted; ``solver.theta0_rad`` is θ0, where the band becomes taut.
    nominal_rate_hz : float
        Device sample rate (Hz).
    slack_force_n, negative_tolerance_n : float
        Slack band at ``−negative_tolerance_n ≤ F ≤ slack_force_n`` (N); below, invalid input.
    n_window : int
        Samples N of the causal derivative window (``window_s`` at the nominal rate, ≥ 3).
    min_quadratic : int
        Warm-up windows with fewer samples take ω from a line (:data:`WARMUP_LINEAR_FRACTION`).
    scale_s : float
        Time scale of the fit (s): the window's length.
    gap_ns : int
        A time step above this (ns) is a gap.
    vector : (15 + n_coef,) float ndarray
        The per-row constants the kernel gathers: thresholds, band range and tangent, L0, the
        solver's k = H² + S1² + L1² (m²), R (m²) and θ*, θ0, L1, S1, H (m), then Ψ1's coefficients
        (ascending, SI).
    """

    setup: BedSetup
    band: BandModel
    solver: AngleSolver
    nominal_rate_hz: float
    slack_force_n: float
    negative_tolerance_n: float
    n_window: int
    min_quadratic: int
    scale_s: float
    gap_ns: int
    vector: np.ndarray = field(repr=False)

    @classmethod
    def from_setup(
        cls,
        setup: BedSetup,
        *,
        nominal_rate_hz: float,
        slack_force_n: float = DEFAULT_SLACK_FORCE_N,
        negative_tolerance_n: float = DEFAULT_NEGATIVE_TOLERANCE_N,
        window_s: float = DEFAULT_WINDOW_S,
        gap_factor: float = DEFAULT_GAP_FACTOR,
    ) -> EjaemConstants:
        """The constants of one bed (see :class:`~musclemon.ejaem.stream.EjaemStream` for the options).

        Raises
        ------
        ModelError
            For a rate, window, gap factor or threshold out of its range (the message names it).
        SetupError
            When the setup's angle is not observable (:func:`~musclemon.ejaem.angle.check_observable`).
        CalibrationError
            When the band's fit is not monotonic.
        """
        if not (np.isfinite(nominal_rate_hz) and nominal_rate_hz > 0):
            raise ModelError(f"nominal_rate_hz must be a positive rate, got {nominal_rate_hz!r}")
        if not (np.isfinite(window_s) and window_s > 0 and np.isfinite(gap_factor) and gap_factor > 1):
            raise ModelError(f"window_s ({window_s!r}) must be > 0 s and gap_factor ({gap_factor!r}) > 1 period")
        if not slack_force_n >= 0 or not negative_tolerance_n >= 0:
            raise ModelError(
                f"slack_force_n ({slack_force_n!r}) and negative_tolerance_n ({negative_tolerance_n!r}) must be ≥ 0"
            )
        solver = AngleSolver(setup.geometry)
        band = BandModel.from_setup(setup)
        g = setup.geometry
        rate = float(nominal_rate_hz)
        n_window = window_samples(window_s, rate)
        vector = np.array(
            [
                float(slack_force_n),
                -float(negative_tolerance_n),
                band.force_min_n,
                band.force_max_n,
                band.length_change_max_m,
                band.slope_max_m_per_n,
                band.l0_m,
                solver.k_m2,
                solver.r_m2,
                solver.theta_star_rad,
                solver.theta0_rad,
                g.l1_m,
                g.s1_m,
                g.h_m,
                *band.coefficients,
            ]
        )
        vector.flags.writeable = False
        return cls(
            setup=setup,
            band=band,
            solver=solver,
            nominal_rate_hz=rate,
            slack_force_n=float(slack_force_n),
            negative_tolerance_n=float(negative_tolerance_n),
            n_window=n_window,
            min_quadratic=max(3, round(WARMUP_LINEAR_FRACTION * n_window)),
            scale_s=(n_window - 1) / rate,
            gap_ns=round(gap_factor * 1e9 / rate),
            vector=vector,
        )

    @property
    def theta0_rad(self) -> float:
        """θ0 (rad): the angle at which the band becomes taut, reported while it is slack."""
        return self.solver.theta0_rad

    @property
    def column(self) -> np.ndarray:
        """:attr:`vector` as a (15 + n_coef, 1) column: the per-row constants of a batch of this bed alone."""
        return self._column

    def __post_init__(self) -> None:
        object.__setattr__(self, "_column", self.vector[:, None])


class EjaemState(NamedTuple):
    """The streaming state of one bed's EJAEM: everything the next sample depends on (an immutable value).

    :func:`step` takes one per bed and returns the next; :data:`INITIAL_STATE` starts a stream.

    Attributes
    ----------
    hist_t_ns : (h,) int64 ndarray
        Device times (ns) of the last h ≤ N − 1 accepted samples of the current segment.
    hist_theta_rad : (h,) float ndarray
        Their angles θ (rad).
    seg_count : int
        Accepted samples since the segment's (re)start (warm-up while < N).
    last_t_ns : int or None
        Last accepted device time (ns); None after a (re)start.
    last_seq : int or None
        Highest seq received; None after a (re)start.
    pending_restart : bool
        The next accepted sample starts a segment (start, reset, or a gap on a sample not accepted).
    pending_gap : bool
        ... and carries ``GAP_BEFORE``.
    last_slack : bool
        Whether the last accepted sample was slack (a change restarts the segment).
    time_fault_run : int
        Consecutive ``TIME_INVALID`` samples up to the last one (N in a row: a clock step).
    """

    hist_t_ns: np.ndarray
    hist_theta_rad: np.ndarray
    seg_count: int
    last_t_ns: int | None
    last_seq: int | None
    pending_restart: bool
    pending_gap: bool
    last_slack: bool
    time_fault_run: int


_NO_T = np.empty(0, np.int64)
_NO_T.flags.writeable = False
_NO_THETA = np.empty(0, float)
_NO_THETA.flags.writeable = False

INITIAL_STATE = EjaemState(_NO_T, _NO_THETA, 0, None, None, True, False, False, 0)
"""A stream that has seen nothing: the first accepted sample starts a segment."""


Batch = tuple[np.ndarray, np.ndarray, np.ndarray, "np.ndarray | None"]
"""(seq uint64, t_device_ns int64, force_n float, gap_before bool or None) of one bed, 1-D, equal lengths."""


Rows = np.ndarray | Sequence[np.ndarray]
"""Per-row constants: a (15 + n_coef, n or 1) array (columns :attr:`EjaemConstants.vector`) or its rows."""

_TAUT, _SLACK_ALL = 1, 2  # what _map knows of a batch: every row taut and unflagged, or every row slack


def sample_map(rows: Rows, f: np.ndarray, *, degree: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """θ (rad), L (m) and flags of forces, each with its row's constants (eq. 1-2, no state).

    Parameters
    ----------
    rows : (15 + n_coef, n) or (15 + n_coef, 1) float ndarray, or the sequence of its rows
        Per-row constants (:attr:`EjaemConstants.vector` as columns; one column broadcasts). A round
        passes its rows as a tuple: a tuple item is cheaper to get than an array's row.
    f : (n,) float ndarray
        Band force |F_rope| (N).
    degree : int, optional
        Highest polynomial degree to evaluate (the rows' coefficients above it are 0); all by default.

    Returns
    -------
    theta_rad : (n,) ndarray
        θ; θ0 where slack, NaN where invalid.
    band_length_m : (n,) ndarray
        L; L0 where slack, NaN where invalid.
    flags : (n,) uint32 ndarray
        ``SLACK``, ``FORCE_OUT_OF_RANGE``, ``INVALID_INPUT``.

    Notes
    -----
    Eq. (1) inside ``[force_min, force_max]`` and its tangent above
    (:func:`~musclemon.ejaem.band.length_change_m`, ADR 0010); eq. (2) on the branch θ ≥ θ*
    (:func:`~musclemon.ejaem.angle.theta_on_branch_rad`); ``−tolerance ≤ F ≤ slack`` is the slack
    clamp θ0, L0; NaN, ±inf, F < −tolerance and lengths no angle reaches are invalid (all NaN); F
    outside the calibrated range or θ > 150° is out of range (ADR 0012).
    """
    theta, length, flags, _ = _map(rows, f, degree, check_min=True)
    return theta, length, flags


def _map(
    rows: Rows, f: np.ndarray, degree: int | None, *, check_min: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int | None]:
    """:func:`sample_map`, and what it found: :data:`_TAUT`, :data:`_SLACK_ALL` or None (a mix).

    ``check_min=False`` when no row's calibrated range starts above its slack threshold (a taut force is
    then never below the range).
    """
    n_coef = len(rows) - _COEF if degree is None else degree + 1
    taut = f > rows[_SLACK_N]  # NaN compares False everywhere
    all_taut = bool(np.logical_and.reduce(taut))
    if not all_taut and not np.logical_or.reduce(taut):  # no band taut: no eq. 1-2 to evaluate
        slack = f >= rows[_NEG_N]
        theta = np.where(slack, rows[_THETA0], np.nan)
        length = np.where(slack, rows[_L0_M], np.nan)
        if np.logical_and.reduce(slack):
            return theta, length, np.full(f.shape, SLACK, np.uint32), _SLACK_ALL
        return theta, length, slack * np.uint32(SLACK) | ~slack * np.uint32(INVALID_INPUT), None
    # slack and invalid rows are overwritten below: evaluate eq. 1 at 0 N there, not at NaN or -inf
    dl, above = length_change_m(
        f if all_taut else np.where(taut, f, 0.0),
        rows[_COEF : _COEF + n_coef],
        rows[_FMAX_N],
        rows[_DL_MAX_M],
        rows[_SLOPE_M_N],
    )
    length = rows[_L0_M] + dl
    theta = theta_on_branch_rad(length, rows[_K_M2], rows[_R_M2], rows[_THETA_STAR])
    below = (f < rows[_FMIN_N]) if check_min else None
    if (
        all_taut
        and above is None
        and np.logical_and.reduce(theta <= MAX_ANGLE_RAD)  # False for NaN too
        and (below is None or not np.logical_or.reduce(below))
    ):
        return theta, length, np.zeros(f.shape, np.uint32), _TAUT
    # a mix, or flags to set: each row's masks in one compiled pass (theta, length overwritten in place)
    none = _NO_ROWS
    flags = _classify(
        _writable(f),
        theta,
        length,
        _writable(rows[_SLACK_N]),
        _writable(rows[_NEG_N]),
        _writable(rows[_FMIN_N]) if check_min else none,
        _writable(rows[_FMAX_N]) if above is not None else none,
        _writable(rows[_THETA0]),
        _writable(rows[_L0_M]),
        all_taut,
    )
    return theta, length, flags, None


_NO_ROWS = np.empty(0)  # a bound not checked


def _writable(a: np.ndarray) -> np.ndarray:
    """``a``, or a copy when it is read-only: one compiled signature per loop (ADR 0096)."""
    return a if a.flags.writeable else a.copy()


@numba.njit(cache=True)
def _classify(f, theta, length, slack_n, neg_n, fmin_n, fmax_n, theta0, l0, all_taut):  # pragma: no cover - compiled
    """The flags of :func:`sample_map` per row (eq. 1-2's domain, ADR 0010 and 0012), with θ0, L0 where
    slack and NaN where invalid (in place).

    A row is taut above its slack threshold; slack from ``−tolerance`` (``neg_n``) up to it; invalid
    when neither (NaN, −inf, below ``−tolerance``) or taut with no angle (θ NaN); ``FORCE_OUT_OF_RANGE``
    when taut and θ > 150°, above ``fmax_n`` or below ``fmin_n`` (each bound checked when given: an
    empty array skips it). ``all_taut``: every row is known taut. The constants are per row or one
    (1,) value for every row.
    """
    n = f.shape[0]
    c = 1 if slack_n.shape[0] == n else 0
    check_min = fmin_n.shape[0] > 0
    check_max = fmax_n.shape[0] > 0
    flags = np.zeros(n, np.uint32)
    for i in range(n):
        j = i * c
        fi = f[i]
        th = theta[i]
        if all_taut:
            taut = True
            slack = False
            invalid = th != th
        else:
            taut = fi > slack_n[j]
            slack = not taut and fi >= neg_n[j]
            invalid = (not taut and not slack) or (taut and th != th)
        if taut and (th > _MAX_ANGLE_C or (check_max and fi > fmax_n[j]) or (check_min and fi < fmin_n[j])):
            flags[i] |= _OUT_OF_RANGE_C
        if invalid:
            flags[i] |= _INVALID_C
        if slack:
            flags[i] |= _SLACK_C
            theta[i] = theta0[j]
            length[i] = l0[j]
        elif invalid:
            theta[i] = np.nan
            length[i] = np.nan
    return flags


def assemble(
    rows: Rows,
    theta: np.ndarray,
    omega: np.ndarray,
    alpha: np.ndarray,
    length: np.ndarray,
    f: np.ndarray,
    flags: np.ndarray,
    *,
    any_invalid: bool = True,
) -> EjaemResult:
    """The result from θ, ω, α (rad…), L (m), measured force (N) and flags: adds dL/dt and the power.

    ``rows`` are the per-row constants (as for :func:`sample_map`). dL/dt = (dL/dθ) ω with dL/dθ
    of eq. (2) at the measured L (:func:`~musclemon.ejaem.geometry.length_slope_at_m_per_rad`);
    ``rope_force_n = max(F, 0)``, NaN where ``INVALID_INPUT``; ``rope_power_w = −|F| dL/dt``
    (Table 2's convention, ADR 0012). ``any_invalid=False`` says no flag is ``INVALID_INPUT``.
    """
    rate = length_slope_at_m_per_rad(theta, length, rows[_L1_M], rows[_S1_M], rows[_H_M]) * omega
    force = np.maximum(f, 0.0)
    if any_invalid:
        invalid = (flags & np.uint32(INVALID_INPUT)) != 0
        if np.logical_or.reduce(invalid):
            force[invalid] = np.nan
    return EjaemResult(theta, omega, alpha, length, rate, force, -force * rate, flags)


def _table(consts: tuple[EjaemConstants, ...]) -> tuple[np.ndarray, int]:
    """The beds' constants as a (15 + n_coef, n_beds) table (coefficients zero-padded) and the top degree."""
    width = len(consts[0].vector)
    if all(len(c.vector) == width for c in consts):  # bands of one degree: one concatenation
        return np.concatenate([c.vector for c in consts]).reshape(len(consts), width).T, width - _COEF - 1
    width = max(len(c.vector) for c in consts)
    table = np.zeros((width, len(consts)))
    for k, c in enumerate(consts):
        table[: len(c.vector), k] = c.vector
    return table, width - _COEF - 1


_OFFSETS: dict[int, np.ndarray] = {}


def _offsets(n_window: int) -> np.ndarray:
    """The causal window's offsets ``−N + 1 … 0`` (cached, read-only)."""
    got = _OFFSETS.get(n_window)
    if got is None:
        got = np.arange(-n_window + 1, 1)
        got.flags.writeable = False
        _OFFSETS[n_window] = got
    return got


class _Plan(NamedTuple):
    """What a round's beds and batch lengths fix, whatever their samples and states (see :func:`_plan`)."""

    rows: tuple[np.ndarray, ...]  # the per-row constants' rows (writable for _classify; never written)
    degree: int  # highest band degree of the round
    check_min: bool  # whether a taut force can fall below its calibrated range
    bed_start: np.ndarray  # (n_beds + 1,) intp: the beds' first rows, then n
    cuts: tuple[int, ...]  # the same as Python ints (to slice the results)
    n_window: np.ndarray  # (n_beds,) int64
    gap_ns: np.ndarray  # (n_beds,) int64
    windows: tuple[tuple[EjaemConstants, np.ndarray | None], ...]  # per window shape: a bed giving it, its beds


_PLANS: dict[tuple[tuple[EjaemConstants, ...], tuple[int, ...]], _Plan] = {}
_PLANS_MAX = 256  # a bound: a live ward's rounds are new compositions, cleared when full
_PLAN_ROWS_MAX = 4096  # larger rounds (a whole recording) are neither cached nor given a gathered column


def _plan(cs: tuple[EjaemConstants, ...], lengths: tuple[int, ...]) -> _Plan:
    """The round's :class:`_Plan`, cached by the constants objects taking part (by identity) and their
    batch lengths: a bed's stream alone (replay, re-estimation, a bed by itself) repeats its plan every
    batch; a live ward's rounds seldom repeat one, and pay one lookup.

    Every row gets its constants as full rows, one bed's too: numpy's loops over two arrays of one
    shape cost a fraction of those broadcasting a (1,) column over a short batch."""
    key = (cs, lengths)
    got = _PLANS.get(key)
    if got is not None:
        return got
    n_beds = len(cs)
    cuts = (0, *itertools.accumulate(lengths))
    bed_start = np.array(cuts, np.intp)
    small = cuts[-1] <= _PLAN_ROWS_MAX
    c0 = cs[0]
    if all(c is c0 for c in cs):
        rows = np.repeat(c0.column, cuts[-1], axis=1) if small else c0.column
        degree = len(c0.vector) - _COEF - 1
        check_min = c0.band.force_min_n > c0.slack_force_n
    else:
        table, degree = _table(cs)
        check_min = any(c.band.force_min_n > c.slack_force_n for c in cs)
        rows = np.ascontiguousarray(table[:, np.repeat(np.arange(n_beds), lengths)])  # C-ordered rows
    shape_of_bed = [(c.n_window, c.scale_s, c.min_quadratic) for c in cs]
    shapes = dict.fromkeys(shape_of_bed)
    if len(shapes) == 1:
        windows: tuple[tuple[EjaemConstants, np.ndarray | None], ...] = ((c0, None),)
    else:
        beds_with = {s: [i for i, b in enumerate(shape_of_bed) if b == s] for s in shapes}
        windows = tuple((cs[b[0]], np.array(b, np.intp)) for b in beds_with.values())
    got = _Plan(
        tuple(rows),
        degree,
        check_min,
        bed_start,
        cuts,
        np.array([c.n_window for c in cs], np.int64),
        np.array([c.gap_ns for c in cs], np.int64),
        windows,
    )
    if small:
        if len(_PLANS) >= _PLANS_MAX:
            _PLANS.clear()
        _PLANS[key] = got
    return got


def step(
    constants: Sequence[EjaemConstants], states: Sequence[EjaemState], batches: Sequence[Batch]
) -> tuple[list[EjaemResult], list[EjaemState], EjaemResult | None]:
    """One round of the live EJAEM: every bed's batch through eq. 1-4 at once.

    Parameters
    ----------
    constants : per bed, its :class:`EjaemConstants`.
    states : per bed, its :class:`EjaemState` before the batch.
    batches : per bed, (seq uint64, t_device_ns int64, force_n float, gap_before bool or None):
        1-D arrays of equal length, already checked (:func:`musclemon.ejaem.stream.checked_batch`).
        ``gap_before`` marks acquisition's RAW_FLAG_GAP_BEFORE, DEVICE_RESET or CLOCK_STEP.

    Returns
    -------
    results : per bed, its :class:`EjaemResult` (one element per sample; problems are flags).
    states : per bed, its state after the batch.
    rows : every bed's results one after the other (the per-bed results are views of it), or None when a
        batch was empty.

    Notes
    -----
    Causal and deterministic; a bed's output depends only on its constants, its state and its batch,
    never on the other beds of the round nor on how its stream was cut into batches (module docstring).
    """
    nb = len(batches)
    new_states = list(states)
    lengths = tuple(len(b[2]) for b in batches)
    live: Sequence[int]
    if 0 in lengths:  # empty batches: empty results, nothing changes
        live = [k for k in range(nb) if lengths[k]]
        results: list[EjaemResult] = [EjaemResult.concatenate([]) if not m else None for m in lengths]  # type: ignore[misc]
        if not live:
            return results, new_states, None
        cs = tuple(constants[k] for k in live)
        bs = [batches[k] for k in live]
        st = [states[k] for k in live]
        lengths = tuple(lengths[k] for k in live)
    else:
        live = range(nb)
        results = [None] * nb  # type: ignore[list-item]
        cs, bs, st = tuple(constants), batches, states
    plan = _plan(cs, lengths)
    rows, bed_start = plan.rows, plan.bed_start
    n_beds = len(bs)
    if n_beds == 1:
        seq, t, f, gap_before = bs[0]
        if gap_before is None:
            gap_before = np.zeros(len(f), bool)
    else:
        seq, t, f, gb = zip(*bs, strict=True)
        seq = np.concatenate(seq)
        t = np.concatenate(t)
        f = np.concatenate(f)
        if all(g is None for g in gb):
            gap_before = np.zeros(len(f), bool)
        else:
            gap_before = np.concatenate(
                [np.zeros(m, bool) if g is None else g for m, g in zip(lengths, gb, strict=True)]
            )
    n = len(f)

    # eq. 1 and 2, every row at once
    theta, length, flags, kind = _map(rows, f, plan.degree, check_min=plan.check_min)

    # 3. bookkeeping, bed by bed and sample by sample (compiled): which samples enter which window
    if n_beds == 1:
        hist_t, hist_th = st[0].hist_t_ns, st[0].hist_theta_rad
    else:
        hist_t = np.concatenate([s.hist_t_ns for s in st])
        hist_th = np.concatenate([s.hist_theta_rad for s in st])
    n_hist = len(hist_t)
    n_of = [len(s.hist_t_ns) for s in st]
    scalars = np.array(
        [
            (
                s.seg_count,
                _T_NONE if s.last_t_ns is None else s.last_t_ns,
                s.last_seq is not None,
                s.pending_restart,
                s.pending_gap,
                s.last_slack,
                s.time_fault_run,
                at,
                h,
            )
            for s, at, h in zip(st, itertools.accumulate(n_of, initial=0), n_of, strict=False)
        ],
        np.int64,
    )
    last_seq = np.array([0 if s.last_seq is None else s.last_seq for s in st], np.uint64)
    cap = n + n_hist
    z_t = np.empty(cap, np.int64)
    z_th = np.empty(cap)
    out = np.empty((3, n), np.intp)  # per accepted sample: its row, its position in z, its window's lower bound
    n_out = _bookkeeping(
        np.asarray(seq, np.uint64),
        np.asarray(t, np.int64),
        theta,
        gap_before,
        flags,
        bed_start,
        plan.n_window,
        plan.gap_ns,
        hist_t if hist_t.flags.writeable else hist_t.copy(),  # one compiled signature: writable arrays
        hist_th if hist_th.flags.writeable else hist_th.copy(),
        scalars,
        last_seq,
        z_t,
        z_th,
        out,
    )

    # 4. eq. 4: one local quadratic per window shape in the round
    if n_out == n and len(plan.windows) == 1:  # every row accepted, in order: the fit gives ω and α as they are
        c = plan.windows[0][0]
        pos, lo = out[1], out[2]
        omega, alpha, _ = local_quadratic(
            z_t, z_th, pos, lo, pos, _offsets(c.n_window), c.scale_s, min_quadratic=c.min_quadratic
        )
    else:
        omega = np.full(n, np.nan)
        alpha = np.full(n, np.nan)
        if n_out:
            acc, pos, lo = out[0, :n_out], out[1, :n_out], out[2, :n_out]
            bed_of_out = None if len(plan.windows) == 1 else np.searchsorted(bed_start, acc, side="right") - 1
            for c, beds in plan.windows:
                sel = slice(None) if beds is None else np.flatnonzero(np.isin(bed_of_out, beds))
                om, al, _ = local_quadratic(
                    z_t, z_th, pos[sel], lo[sel], pos[sel], _offsets(c.n_window), c.scale_s,
                    min_quadratic=c.min_quadratic,
                )  # fmt: skip
                omega[acc[sel]] = om
                alpha[acc[sel]] = al

    # each bed's new state: its history a view of the round's own buffers (no caller's array, no other state's)
    n_hist = 0
    for k, sc, ls in zip(live, scalars.tolist(), last_seq.tolist(), strict=True):
        seg, last_t, has_seq, pending, pending_gap, last_slack, fault_run, a, h = sc
        n_hist += h
        new_states[k] = EjaemState(
            z_t[a : a + h],
            z_th[a : a + h],
            seg,
            None if last_t == _T_NONE else last_t,
            ls if has_seq else None,
            pending != 0,
            pending_gap != 0,
            last_slack != 0,
            fault_run,
        )

    res = assemble(rows, theta, omega, alpha, length, f, flags, any_invalid=kind is None)
    if n_beds == 1:
        results[live[0]] = res
    else:
        th, om, al, ln, rt, fo, pw, fl = (
            res.theta_rad, res.omega_rad_s, res.alpha_rad_s2, res.band_length_m,
            res.band_rate_m_s, res.rope_force_n, res.rope_power_w, res.flags,
        )  # fmt: skip
        cuts = plan.cuts
        for i, k in enumerate(live):
            a, b = cuts[i], cuts[i + 1]
            results[k] = EjaemResult(th[a:b], om[a:b], al[a:b], ln[a:b], rt[a:b], fo[a:b], pw[a:b], fl[a:b])
    return results, new_states, (res if len(live) == nb else None)


# columns of the state scalars handed to _bookkeeping: EjaemState's fields but the history, then where the
# history starts in hist_* and its length (on return: in z)
_SEG, _LAST_T, _HAS_SEQ, _PENDING, _PENDING_GAP, _LAST_SLACK, _FAULT_RUN, _HIST_AT, _HIST_LEN = range(9)


@numba.njit(cache=True)
def _bookkeeping(
    seq,
    t,
    theta,
    gap_before,
    flags,
    bed_start,
    n_window,
    gap_ns,
    hist_t,
    hist_th,
    scalars,
    last_seq,
    z_t,
    z_th,
    out,
):  # pragma: no cover - compiled
    """Step 3 of the module docstring for every bed of a round, in sample order; returns the count of
    accepted samples.

    Per bed (rows ``bed_start[k]:bed_start[k+1]``, state in ``scalars[k]``, ``last_seq[k]`` and its
    history, ``scalars[k, _HIST_LEN]`` elements of ``hist_*`` from ``scalars[k, _HIST_AT]``), each sample
    in turn (slack: its ``SLACK`` flag):

    - a ``gap_before`` flag starts a new piece from the reset state (``GAP_BEFORE``);
    - time: usable when after every earlier time since the piece's start (``TIME_INVALID`` otherwise);
      N unusable times in a row: the clock stepped back, a new piece from the reset state at that sample;
    - an event (``GAP_BEFORE``): a seq above the highest received + 1, or a step above ``gap_ns`` from
      the latest time, on a usable sample; it restarts the segment at the next accepted sample;
    - accepted (a usable time and a finite θ): it restarts the segment if an event came since the last
      accepted one, if the state said so (``pending_restart``; ``GAP_BEFORE`` with ``pending_gap``), or
      if its slack state differs from the last accepted one's; the first N − 1 of a segment are
      ``WARMUP``.

    The accepted samples are written to ``z_t``/``z_th`` after the bed's history (one block per piece),
    with their row, position and their window's lower bound (the segment's start in the block) in the
    columns of ``out`` (rows 0, 1, 2);
    ``scalars`` (the new history's start in ``z`` and length too) and ``last_seq`` are updated in place.
    """
    one = np.uint64(1)
    zlen = 0
    k_out = 0
    for k in range(bed_start.shape[0] - 1):
        w = n_window[k]
        seg = scalars[k, _SEG]
        last_t = scalars[k, _LAST_T]
        has_seq = scalars[k, _HAS_SEQ] != 0
        max_seq = last_seq[k]
        pending = scalars[k, _PENDING] != 0
        pending_gap = scalars[k, _PENDING_GAP] != 0
        last_slack = scalars[k, _LAST_SLACK] != 0
        fault = scalars[k, _FAULT_RUN]
        # the state's history opens the bed's first block
        zb = zlen
        for q in range(scalars[k, _HIST_AT], scalars[k, _HIST_AT] + scalars[k, _HIST_LEN]):
            z_t[zlen] = hist_t[q]
            z_th[zlen] = hist_th[q]
            zlen += 1
        seg_lo = zb
        first_acc = True  # no sample of this piece accepted yet
        ev_since = False  # an event since the last accepted sample (or the piece's start)
        r = bed_start[k]
        while r < bed_start[k + 1]:
            fresh = gap_before[r]
            time_ok = last_t == _T_NONE_C or t[r] > last_t
            if not fresh and not time_ok and fault + 1 >= w:
                fresh = True  # N time faults in a row: take the new clock here
            if fresh:  # a new piece from the reset state
                seg = 0
                last_t = _T_NONE_C
                has_seq = False
                max_seq = np.uint64(0)
                pending = True
                pending_gap = True
                last_slack = False
                fault = 0
                zb = zlen
                seg_lo = zb
                first_acc = True
                ev_since = False
                flags[r] |= _GAP_BEFORE_C
                time_ok = True
            if time_ok:
                fault = 0
                step_ns = 0 if last_t == _T_NONE_C else t[r] - last_t
                last_t = t[r]
            else:
                fault += 1
                step_ns = 0
                flags[r] |= _TIME_INVALID_C
            jump = has_seq and seq[r] != max_seq + one
            if not has_seq or seq[r] > max_seq:
                max_seq = seq[r]
            has_seq = True
            if time_ok and (jump or step_ns > gap_ns[k]):
                flags[r] |= _GAP_BEFORE_C
                ev_since = True
            if time_ok and theta[r] == theta[r]:
                slack = (flags[r] & _SLACK_C) != 0
                restart = ev_since
                gap_restart = ev_since
                if first_acc and pending:
                    restart = True
                    if pending_gap:
                        gap_restart = True
                if slack != last_slack:
                    restart = True
                if gap_restart:
                    flags[r] |= _GAP_BEFORE_C
                pos = zlen
                z_t[pos] = t[r]
                z_th[pos] = theta[r]
                zlen += 1
                if restart:
                    seg_lo = pos
                    seg = 1
                else:
                    seg += 1
                if seg < w:
                    flags[r] |= _WARMUP_C
                out[0, k_out] = r
                out[1, k_out] = pos
                out[2, k_out] = seg_lo
                k_out += 1
                last_slack = slack
                first_acc = False
                ev_since = False
            r += 1
        # an event after the last accepted sample restarts the next one
        if first_acc:
            if ev_since:
                pending = True
                pending_gap = True
        else:
            pending = ev_since
            pending_gap = ev_since
        kept = max(seg_lo, zlen - (w - 1))
        scalars[k, _HIST_AT] = kept
        scalars[k, _HIST_LEN] = zlen - kept
        scalars[k, _SEG] = seg
        scalars[k, _LAST_T] = last_t
        scalars[k, _HAS_SEQ] = has_seq
        scalars[k, _PENDING] = pending
        scalars[k, _PENDING_GAP] = pending_gap
        scalars[k, _LAST_SLACK] = last_slack
        scalars[k, _FAULT_RUN] = fault
        last_seq[k] = max_seq
    return k_out


_T_NONE_C = _T_NONE
_SLACK_C = np.uint32(SLACK)
_OUT_OF_RANGE_C = np.uint32(FORCE_OUT_OF_RANGE)
_INVALID_C = np.uint32(INVALID_INPUT)
_MAX_ANGLE_C = MAX_ANGLE_RAD
_GAP_BEFORE_C = np.uint32(GAP_BEFORE)
_TIME_INVALID_C = np.uint32(TIME_INVALID)
_WARMUP_C = np.uint32(WARMUP)
