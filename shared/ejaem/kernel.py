"""The EJAEM's one implementation: force samples of any mix of beds → θ, ω, α, L, dL/dt and rope power.

One round of the live estimator is a list of beds, each with its constants (:class:`EjaemConstants`:
band, geometry, thresholds, window), its streaming state (:class:`EjaemState`, an immutable value)
and its batch of samples. :func:`step` takes them and returns each bed's :class:`EjaemResult` and its
new state; a single bed (:class:`~musclemon.ejaem.stream.EjaemStream`) is a round of one bed, and
:mod:`musclemon.ejaem.offline` uses the same per-sample map (:func:`sample_map`) and outputs
(:func:`assemble`). Every stage runs once over the rows of the whole round, each row with its own
bed's constants, each bed's rows kept apart by *pieces* (runs of rows that continue one state):

1. **Eq. 1, Ψ1** — ``L = L0 + Σ c_k F^k`` by Horner, the coefficients of lower-degree bands
   zero-padded to the round's highest degree (``0 × F + 0 = +0`` and ``+0 × F + c_d = c_d`` for the
   finite F ≥ 0 a taut row has, so the padded Horner gives the unpadded one's bits; only a
   coefficient −0.0 can change the sign of a zero, which vanishes in ``L0 + ΔL``). Above the
   calibrated range the tangent at ``F_max`` (ADR 0010). :func:`~musclemon.ejaem.band.length_change_m`.
2. **Eq. 2** — ``θ = θ* + acos((H² + S1² + L1² − L²) / R)`` on the physical branch
   (:func:`~musclemon.ejaem.angle.theta_on_branch_rad`); the slack clamp θ0, L0 (ADR 0012).
3. **Bookkeeping** — time order and time-fault runs, seq jumps, time gaps, acquisition's gap flag,
   slack ↔ taut restarts, warm-up (module docstring of :mod:`musclemon.ejaem.stream`). A gap flag or
   a run of N time faults starts a new piece from the reset state.
4. **Eq. 4** — ω, α from the causal local quadratic on device timestamps
   (:func:`~musclemon.ejaem.derivative.local_quadratic`, one call per window length in the round),
   each window inside its piece's segment.
5. dL/dt = (dL/dθ) ω (:func:`~musclemon.ejaem.geometry.length_slope_at_m_per_rad`) and
   ``rope_power_w = −|F| dL/dt`` (Table 2's convention).

Why a bed's values do not depend on the other beds of its round (tests/test_ejaem_stream.py checks
them byte for byte): every float operation is element-wise (IEEE +, −, ×, ÷ of the same operands,
correctly rounded; per-row constants are the bed's own floats, gathered or broadcast), ``np.arccos``,
``np.sin``, ``np.cos`` of an element do not depend on its neighbours, and every reduction in
:func:`~musclemon.ejaem.derivative.local_quadratic` runs along one window of one row. Nor on how a
bed's stream is cut into batches: the state carries exactly what the next sample needs (the last
N − 1 accepted samples of the segment, counts, references).

Early exits skip work that cannot change a value (a mask that is all False, a shift that is the
identity); there is no second copy of any arithmetic.

References
----------
Li et al. (2019), BioMed Research International, doi:10.1155/2019/8963289, eq. (1)-(4), Table 2.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import NamedTuple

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
_ONE = np.uint64(1)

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

_AFTER_GAP = INITIAL_STATE._replace(pending_gap=True)  # after a gap flag or a clock step back

Batch = tuple[np.ndarray, np.ndarray, np.ndarray, "np.ndarray | None"]
"""(seq uint64, t_device_ns int64, force_n float, gap_before bool or None) of one bed, 1-D, equal lengths."""


_TAUT, _SLACK_ALL = 1, 2  # what _map knows of a batch: every row taut and unflagged, or every row slack


def sample_map(
    rows: np.ndarray, f: np.ndarray, *, degree: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """θ (rad), L (m) and flags of forces, each with its row's constants (eq. 1-2, no state).

    Parameters
    ----------
    rows : (15 + n_coef, n) or (15 + n_coef, 1) float ndarray
        Per-row constants (:attr:`EjaemConstants.vector` as columns; one column broadcasts).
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
    rows: np.ndarray, f: np.ndarray, degree: int | None, *, check_min: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int | None]:
    """:func:`sample_map`, and what it found: :data:`_TAUT`, :data:`_SLACK_ALL` or None (a mix).

    ``check_min=False`` when no row's calibrated range starts above its slack threshold (a taut force is
    then never below the range).
    """
    n_coef = rows.shape[0] - _COEF if degree is None else degree + 1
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
        [rows[_COEF + j] for j in range(n_coef)],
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
    if all_taut:
        slack = None
        invalid = np.isnan(theta)
    else:
        slack = (f >= rows[_NEG_N]) & ~taut
        if np.logical_and.reduce(slack):  # θ0 and L0 everywhere (what the masks below would give)
            theta = np.where(slack, rows[_THETA0], theta)
            length = np.where(slack, rows[_L0_M], length)
            return theta, length, np.full(f.shape, SLACK, np.uint32), _SLACK_ALL
        invalid = ~(taut | slack) | (taut & np.isnan(theta))
    out = theta > MAX_ANGLE_RAD
    if below is not None:
        out |= below
    if above is not None:
        out |= above
    out &= taut
    flags = out * np.uint32(FORCE_OUT_OF_RANGE) | invalid * np.uint32(INVALID_INPUT)
    if slack is not None:
        flags |= slack * np.uint32(SLACK)
        theta = np.where(slack, rows[_THETA0], np.where(invalid, np.nan, theta))
        length = np.where(slack, rows[_L0_M], np.where(invalid, np.nan, length))
    elif np.logical_or.reduce(invalid):
        theta = np.where(invalid, np.nan, theta)
        length = np.where(invalid, np.nan, length)
    return theta, length, flags, None


def assemble(
    rows: np.ndarray,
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


@dataclass(frozen=True)
class _Layout:
    """A round's rows cut into pieces (a bed's rows, cut again at gap flags and clock steps)."""

    starts: np.ndarray  # (P,) first row of each piece
    starts_l: list[int]
    sizes: np.ndarray  # (P,) rows per piece
    ends: np.ndarray  # (P,) last row of each piece
    ends_l: list[int]
    bed_of_piece: list[int]
    last_piece: list[int]  # per bed, its last piece
    bed_first: frozenset[int]  # piece starts that are a bed's first row


_LAYOUTS: dict[tuple[tuple[int, ...], tuple[int, ...]], _Layout] = {}


def _layout(bed_sizes: tuple[int, ...], cuts: tuple[int, ...]) -> _Layout:
    """The pieces of a round of beds with ``bed_sizes`` rows, cut before the rows ``cuts`` (cached)."""
    key = (bed_sizes, cuts)
    got = _LAYOUTS.get(key)
    if got is None:
        bed_start = np.zeros(len(bed_sizes), np.intp)
        np.cumsum(bed_sizes[:-1], out=bed_start[1:])
        n = sum(bed_sizes)
        starts = np.union1d(bed_start, np.array(cuts, np.intp)) if cuts else bed_start
        sizes = np.diff(np.append(starts, n))
        ends = starts + sizes - 1
        bed_of_piece = np.searchsorted(bed_start, starts, side="right") - 1
        last_piece = np.append(np.searchsorted(starts, bed_start[1:]), len(starts)) - 1
        got = _Layout(
            starts,
            starts.tolist(),
            sizes,
            ends,
            ends.tolist(),
            bed_of_piece.tolist(),
            last_piece.tolist(),
            frozenset(bed_start.tolist()),
        )
        for a in (starts, sizes, ends):
            a.flags.writeable = False
        if len(_LAYOUTS) >= 1024:  # compositions seen lately; a ward has few without faults
            _LAYOUTS.clear()
        _LAYOUTS[key] = got
    return got


def _seg_max(x: np.ndarray, lay: _Layout, init: np.ndarray, fill: int) -> tuple[np.ndarray, np.ndarray]:
    """Per piece: the maximum of ``init[p]`` and the piece's elements before each element, and over the
    whole piece (a segmented running maximum, laid out as one row per piece)."""
    n_p = len(lay.starts)
    piece = np.repeat(np.arange(n_p), lay.sizes)
    col = np.arange(len(x)) - np.repeat(lay.starts, lay.sizes)
    m = np.full((n_p, int(lay.sizes.max()) + 1), fill, x.dtype)
    m[:, 0] = init
    m[piece, col + 1] = x
    np.maximum.accumulate(m, axis=1, out=m)
    return m[piece, col], m[np.arange(n_p), lay.sizes]


_OFFSETS: dict[int, np.ndarray] = {}


def _offsets(n_window: int) -> np.ndarray:
    """The causal window's offsets ``−N + 1 … 0`` (cached, read-only)."""
    got = _OFFSETS.get(n_window)
    if got is None:
        got = np.arange(-n_window + 1, 1)
        got.flags.writeable = False
        _OFFSETS[n_window] = got
    return got


def step(
    constants: Sequence[EjaemConstants], states: Sequence[EjaemState], batches: Sequence[Batch]
) -> tuple[list[EjaemResult], list[EjaemState]]:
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

    Notes
    -----
    Causal and deterministic; a bed's output depends only on its constants, its state and its batch,
    never on the other beds of the round nor on how its stream was cut into batches (module docstring).
    """
    nb = len(batches)
    new_states = list(states)
    live = [k for k in range(nb) if len(batches[k][2])]
    results: list[EjaemResult] = [None] * nb  # type: ignore[list-item]
    if len(live) < nb:  # empty batches: empty results, nothing changes
        for k in set(range(nb)) - set(live):
            results[k] = EjaemResult.concatenate([])
        if not live:
            return results, new_states
    cs = tuple(constants[k] for k in live)
    bs = [batches[k] for k in live]
    n_beds = len(bs)
    if n_beds == 1:
        seq, t, f = bs[0][0], bs[0][1], bs[0][2]
    else:
        seq = np.concatenate([b[0] for b in bs])
        t = np.concatenate([b[1] for b in bs])
        f = np.concatenate([b[2] for b in bs])
    n = len(f)
    bed_sizes = tuple(len(b[2]) for b in bs)

    # per-row constants: one column broadcast when every bed shares one object, else gathered
    c0 = cs[0]
    one = all(c is c0 for c in cs)
    if one:
        rows = c0.column
        degree = len(c0.vector) - _COEF - 1
        check_min = c0.band.force_min_n > c0.slack_force_n
        gap_ns: int | np.ndarray = c0.gap_ns
        n_window: int | np.ndarray = c0.n_window
        bed_of_row = None
    else:
        table, degree = _table(cs)
        check_min = True  # (whether some bed's range starts above its slack threshold: cheaper to look)
        bed_of_row = np.repeat(np.arange(n_beds), bed_sizes)
        rows = table[:, bed_of_row]
        gap_ns = np.array([c.gap_ns for c in cs], np.int64)[bed_of_row]
        n_window = np.array([c.n_window for c in cs])[bed_of_row]

    # eq. 1 and 2, every row at once
    theta, length, flags, kind = _map(rows, f, degree, check_min=check_min)

    # pieces: each bed's rows from its state, cut where acquisition flags a gap (a new piece from the
    # reset state: after a device reset both seq and clock start again)
    cuts: tuple[int, ...] = ()
    if any(b[3] is not None for b in bs):
        gb = np.concatenate([b[3] if b[3] is not None else np.zeros(len(b[2]), bool) for b in bs])
        cuts = tuple(np.flatnonzero(gb).tolist())
    fresh = set(cuts)  # piece starts from the reset state, GAP_BEFORE
    while True:  # once, or again after a run of N time faults cut a piece (the clock stepped back)
        lay = _layout(bed_sizes, cuts)
        n_p = len(lay.starts_l)
        fault_run = None
        p_state = [
            states[live[lay.bed_of_piece[p]]] if r in lay.bed_first and r not in fresh else _AFTER_GAP
            for p, r in enumerate(lay.starts_l)
        ]
        last_t0 = [_T_NONE if s.last_t_ns is None else s.last_t_ns for s in p_state]
        # time order: usable only if after every earlier time of the piece and its last accepted one
        prev_max = np.empty(n, np.int64)
        prev_max[1:] = t[:-1]
        prev_max[lay.starts if n_p > 1 else 0] = last_t0 if n_p > 1 else last_t0[0]
        time_ok = t > prev_max
        all_time_ok = bool(np.logical_and.reduce(time_ok))
        if all_time_ok:  # increasing: the running maximum is the previous time
            break
        prev_max, _ = _seg_max(t, lay, np.array(last_t0, np.int64), _T_NONE)
        time_ok = t > prev_max
        bad = ~time_ok
        col = np.arange(n) - np.repeat(lay.starts, lay.sizes)
        good_col = np.where(bad, -1, col)
        last_good = np.maximum(_seg_max(good_col, lay, np.full(len(lay.starts), -1), -1)[0], good_col)
        carry = np.repeat(np.array([s.time_fault_run for s in p_state]), lay.sizes)
        fault_run = np.where(last_good < 0, col + 1 + carry, col - last_good) * bad
        hit = fault_run >= n_window
        if not np.logical_or.reduce(hit):
            break
        # N faults in a row: take the new clock there, a new piece from the reset state
        hit_rows = np.flatnonzero(hit)
        hit_piece = np.searchsorted(lay.starts, hit_rows, side="right")
        first_hits = hit_rows[np.flatnonzero(np.diff(hit_piece, prepend=-1))].tolist()
        fresh.update(first_hits)
        cuts = tuple(sorted({*cuts, *first_hits}))
    if not all_time_ok:
        flags[~time_ok] |= TIME_INVALID
    if fresh:
        flags[sorted(fresh)] |= GAP_BEFORE

    # seq: above the highest seq received + 1 is a gap (duplicates and late resends are not)
    unseen = [r for r, s in zip(lay.starts_l, p_state, strict=True) if s.last_seq is None]
    last_seq0 = np.array([0 if s.last_seq is None else s.last_seq for s in p_state], np.uint64)
    prev_seq = np.empty(n, np.uint64)
    prev_seq[1:] = seq[:-1]
    prev_seq[lay.starts if n_p > 1 else 0] = last_seq0 if n_p > 1 else last_seq0[0]
    seq_jump = seq != prev_seq + _ONE
    if unseen:
        seq_jump[unseen] = False
    if np.logical_or.reduce(seq_jump) or (
        not np.minimum.reduce(seq) and not set(np.flatnonzero(seq == 0).tolist()) <= set(unseen)
    ):  # not consecutive (or seq 0 after 2⁶⁴ − 1): the running maximum
        max_before, seq_max = _seg_max(seq, lay, last_seq0, 0)
        seq_jump = seq != max_before + _ONE
        if unseen:
            seq_jump[unseen] = False
    else:
        seq_max = seq[lay.ends]
    # a time step above the gap threshold, from the last accepted time (the running maximum)
    step_ns = t - prev_max
    no_t = prev_max == _T_NONE if not all_time_ok else None
    if no_t is not None:
        step_ns[no_t] = 0
    else:
        no_t_rows = [r for r, s in zip(lay.starts_l, p_state, strict=True) if s.last_t_ns is None]
        if no_t_rows:
            step_ns[no_t_rows] = 0
    event = seq_jump | (step_ns > gap_ns)
    if not all_time_ok:
        event &= time_ok
    any_event = bool(np.logical_or.reduce(event))
    if any_event:
        flags[event] |= GAP_BEFORE
    last_t_end = t[lay.ends] if all_time_ok else np.maximum(prev_max[lay.ends], t[lay.ends])

    # accepted samples (in time order, a finite angle); restarts at events, starts and slack changes
    if all_time_ok and kind is not None:
        acc = None
        n_acc = n
    else:
        acc = np.flatnonzero(time_ok & (theta == theta))
        n_acc = acc.size
        if n_acc == n:
            acc = None
    p_last_slack = [s.last_slack for s in p_state]
    p_pending = [s.pending_restart for s in p_state]
    p_pending_gap = [s.pending_gap for s in p_state]
    p_hist_t = [s.hist_t_ns for s in p_state]
    p_hist_th = [s.hist_theta_rad for s in p_state]
    p_seg = [s.seg_count for s in p_state]
    if acc is None:
        omega = alpha = None
        acc_pieces = list(range(n_p))
        first_i, last_i = lay.starts_l, lay.ends_l
    else:
        omega = np.full(n, np.nan)
        alpha = np.full(n, np.nan)
        piece_of_acc = np.searchsorted(lay.starts, acc, side="right") - 1
        new_piece = np.flatnonzero(np.diff(piece_of_acc, prepend=-1))
        acc_pieces = piece_of_acc[new_piece].tolist()
        first_i = new_piece.tolist()
        last_i = [*(new_piece[1:] - 1).tolist(), n_acc - 1]
    if n_acc:
        acc_rows = slice(None) if acc is None else acc
        restart = None  # (n_acc,) bool once some accepted sample may restart its segment
        gap_restart = None
        if any_event:  # an event on a sample not accepted carries over to the next accepted one
            ev_cum = np.cumsum(event)
            ev_acc = ev_cum[acc_rows]
            since = np.empty(n_acc, ev_cum.dtype)
            since[1:] = ev_acc[:-1]
            piece_starts = lay.starts[acc_pieces]
            since[first_i] = ev_cum[piece_starts] - event[piece_starts]
            restart = ev_acc > since
            gap_restart = restart.copy()
        pend = [i for i, p in zip(first_i, acc_pieces, strict=True) if p_pending[p]]
        if pend:
            if restart is None:
                restart = np.zeros(n_acc, bool)
            restart[pend] = True
            pend_gap = [i for i, p in zip(first_i, acc_pieces, strict=True) if p_pending[p] and p_pending_gap[p]]
            if pend_gap:
                if gap_restart is None:
                    gap_restart = np.zeros(n_acc, bool)
                gap_restart[pend_gap] = True
        # clamped (slack) and observed angles are never mixed in one derivative window
        if kind is None:
            slack_acc = (flags[acc_rows] & np.uint32(SLACK)) != 0
            prev_slack = np.empty(n_acc, bool)
            prev_slack[1:] = slack_acc[:-1]
            prev_slack[first_i] = [p_last_slack[p] for p in acc_pieces]
            changes = slack_acc != prev_slack
            restart = changes if restart is None else restart | changes
            slack_end = slack_acc[last_i].tolist()
        else:  # every row taut, or every row slack: a change only from the state before
            now_slack = kind == _SLACK_ALL
            changed = [i for i, p in zip(first_i, acc_pieces, strict=True) if p_last_slack[p] != now_slack]
            if changed:
                if restart is None:
                    restart = np.zeros(n_acc, bool)
                restart[changed] = True
            slack_end = [now_slack] * len(acc_pieces)
        if gap_restart is not None:
            gap_rows = np.flatnonzero(gap_restart)
            if gap_rows.size:
                flags[gap_rows if acc is None else acc[gap_rows]] |= GAP_BEFORE

        # each piece's window array: its history (unless it restarts at once), then its accepted samples
        any_restart = restart is not None and bool(np.logical_or.reduce(restart))
        restart_first = restart[first_i].tolist() if any_restart else [False] * len(acc_pieces)
        n_a = len(acc_pieces)
        hist_len = [0 if rf else len(p_hist_t[p]) for rf, p in zip(restart_first, acc_pieces, strict=True)]
        seg0 = [0 if rf else p_seg[p] for rf, p in zip(restart_first, acc_pieces, strict=True)]
        k_p = [b - a + 1 for a, b in zip(first_i, last_i, strict=True)]
        t_acc = t if acc is None else t[acc]
        th_acc = theta if acc is None else theta[acc]
        if n_a == 1:
            h = hist_len[0]
            # (a copy even without history: the state must not share memory with the input or the result)
            z_t = np.concatenate((p_hist_t[acc_pieces[0]] if h else _NO_T, t_acc))
            z_th = np.concatenate((p_hist_th[acc_pieces[0]] if h else _NO_THETA, th_acc))
            pos = np.arange(h, h + n_acc)
            blk_starts = [0]
            blk: int | np.ndarray = 0
            blk_h: int | np.ndarray = h
            blk_seg: int | np.ndarray = seg0[0]
        else:
            blk_size = np.add(hist_len, k_p)
            blk_starts_arr = np.zeros(n_a, np.intp)
            np.cumsum(blk_size[:-1], out=blk_starts_arr[1:])
            rank = np.repeat(np.arange(n_a), k_p)
            pos = np.arange(n_acc) + (blk_starts_arr + np.array(hist_len) - np.array(first_i))[rank]
            z_t = np.empty(int(blk_size.sum()), np.int64)
            z_th = np.empty(len(z_t))
            z_t[pos] = t_acc
            z_th[pos] = th_acc
            with_h = [i for i in range(n_a) if hist_len[i]]
            if with_h:
                hh = np.array([hist_len[i] for i in with_h])
                hpos = np.arange(int(hh.sum())) + np.repeat(blk_starts_arr[with_h] - (np.cumsum(hh) - hh), hh)
                z_t[hpos] = np.concatenate([p_hist_t[acc_pieces[i]] for i in with_h])
                z_th[hpos] = np.concatenate([p_hist_th[acc_pieces[i]] for i in with_h])
            blk_starts = blk_starts_arr.tolist()
            blk = blk_starts_arr[rank]
            blk_h = np.array(hist_len)[rank]
            blk_seg = np.array(seg0)[rank]
        win = [cs[lay.bed_of_piece[p]].n_window for p in acc_pieces]
        # the window's segment start (the last restart in its block, else the block's start) and count
        if any_restart:
            last_r = np.maximum.accumulate(np.where(restart, pos, -1))
            started = last_r >= blk
            lo: np.ndarray | None = np.where(started, last_r, blk)
            seg_n = np.where(started, pos - lo + 1, blk_seg + (pos - blk - blk_h) + 1)
            seg_end = seg_n[last_i].tolist()
            lo_end = lo[last_i].tolist()
            warm = seg_n < (n_window if bed_of_row is None or acc is None else n_window[acc])
        else:
            seg_end = [s + k for s, k in zip(seg0, k_p, strict=True)]
            lo_end = blk_starts
            if all(s >= w - 1 for s, w in zip(seg0, win, strict=True)):  # full windows, warm-up over
                lo = None
                warm = None
            else:
                lo = np.broadcast_to(blk, pos.shape) if n_a == 1 else blk
                seg_n = blk_seg + (pos - blk - blk_h) + 1
                warm = seg_n < (n_window if bed_of_row is None or acc is None else n_window[acc])
        if warm is not None and np.logical_or.reduce(warm):
            flags[np.flatnonzero(warm) if acc is None else acc[warm]] |= WARMUP

        # eq. 4: one local quadratic per window length in the round
        if one or len({(c.n_window, c.scale_s, c.min_quadratic) for c in cs}) == 1:
            om, al, _ = local_quadratic(
                z_t, z_th, pos, lo, pos, _offsets(c0.n_window), c0.scale_s, min_quadratic=c0.min_quadratic
            )
        else:
            om = np.empty(n_acc)
            al = np.empty(n_acc)
            key_of_bed = [(c.n_window, c.scale_s, c.min_quadratic) for c in cs]
            bed_acc = bed_of_row if acc is None else bed_of_row[acc]
            for key in dict.fromkeys(key_of_bed):
                c = cs[key_of_bed.index(key)]
                sel = np.flatnonzero(np.isin(bed_acc, [i for i, kk in enumerate(key_of_bed) if kk == key]))
                om[sel], al[sel], _ = local_quadratic(
                    z_t,
                    z_th,
                    pos[sel],
                    None if lo is None else lo[sel],
                    pos[sel],
                    _offsets(c.n_window),
                    c.scale_s,
                    min_quadratic=c.min_quadratic,
                )
        if acc is None:
            omega, alpha = om, al
        else:
            omega[acc] = om
            alpha[acc] = al

        # the pieces' new histories (the last N − 1 samples of the segment), counts and slack states
        z_end = [a + h + k for a, h, k in zip(blk_starts, hist_len, k_p, strict=True)]
        for i, p in enumerate(acc_pieces):
            keep = max(lo_end[i], z_end[i] - (win[i] - 1))
            p_hist_t[p] = z_t[keep : z_end[i]]
            p_hist_th[p] = z_th[keep : z_end[i]]
            p_seg[p] = seg_end[i]
            p_last_slack[p] = slack_end[i]
        # an event after a piece's last accepted sample restarts the next one
        if any_event:
            last_rows = np.asarray(last_i) if acc is None else acc[last_i]
            carry_ev = (ev_cum[lay.ends[acc_pieces]] > ev_cum[last_rows]).tolist()
            for p, c in zip(acc_pieces, carry_ev, strict=True):
                p_pending[p] = p_pending_gap[p] = c
        else:
            for p in acc_pieces:
                p_pending[p] = p_pending_gap[p] = False
    else:
        omega = np.full(n, np.nan)
        alpha = np.full(n, np.nan)
    if any_event and len(acc_pieces) < n_p:  # pieces with no accepted sample: an event restarts later
        with_acc = set(acc_pieces)
        for p, ev in enumerate(np.logical_or.reduceat(event, lay.starts).tolist()):
            if p not in with_acc and ev:
                p_pending[p] = p_pending_gap[p] = True
    run_end = [0] * n_p if fault_run is None else fault_run[lay.ends].tolist()

    # each bed's new state: that of its last piece
    seq_end = seq_max.tolist()
    t_end = last_t_end.tolist()
    for i, k in enumerate(live):
        p = lay.last_piece[i]
        new_states[k] = EjaemState(
            p_hist_t[p],
            p_hist_th[p],
            p_seg[p],
            None if t_end[p] == _T_NONE else t_end[p],
            seq_end[p],
            p_pending[p],
            p_pending_gap[p],
            p_last_slack[p],
            run_end[p],
        )

    res = assemble(rows, theta, omega, alpha, length, f, flags, any_invalid=kind is None)
    if n_beds == 1:
        results[live[0]] = res
    else:
        th, om, al, ln, rt, fo, pw, fl = (
            res.theta_rad, res.omega_rad_s, res.alpha_rad_s2, res.band_length_m,
            res.band_rate_m_s, res.rope_force_n, res.rope_power_w, res.flags,
        )  # fmt: skip
        a = 0
        for k, size in zip(live, bed_sizes, strict=True):
            b = a + size
            results[k] = EjaemResult(th[a:b], om[a:b], al[a:b], ln[a:b], rt[a:b], fo[a:b], pw[a:b], fl[a:b])
            a = b
    return results, new_states
