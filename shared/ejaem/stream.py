"""The live EJAEM of one bed: force samples in, elbow kinematics out, causally (paper §2.2).

Per sample: force → band length (eq. 1, :class:`~musclemon.ejaem.band.BandModel`) → θ (eq. 2,
:class:`~musclemon.ejaem.angle.AngleSolver`) → ω, α (eq. 4, causal local quadratic on device
timestamps, :mod:`musclemon.ejaem.derivative`) → band elongation rate and rope power.

Rules, each sample flagged with :class:`musclemon.messages.musclemon_pb2.EstimateFlag` bits:

- **Slack** (``-negative_tolerance_n ≤ F ≤ slack_force_n``): θ is not observable. θ = θ0, L = L0
  (the paper's clamp, §3.1) and ``SLACK``. ω and α keep coming from the differentiator, which sees the
  constant θ0, so they decay to 0.
- **Invalid force** (NaN, ±inf, or below ``-negative_tolerance_n``): every output NaN,
  ``INVALID_INPUT``; the sample is left out of the derivative window.
- **Out of range** (F above the band's calibrated range): θ from the tangent continuation of the fit,
  ``FORCE_OUT_OF_RANGE``; a length no angle reaches gives NaN with ``INVALID_INPUT`` as well.
- **Time**: a device time not after the last accepted one (repeated, out of order) is
  ``TIME_INVALID``: θ is reported, ω/α are NaN, the sample is left out of the window. After N such
  samples in a row the clock is taken to have stepped back unflagged: a discontinuity, ``GAP_BEFORE``.
- **Gaps** (``gap_before`` from acquisition, a jump in ``seq``, or a time step above
  ``gap_factor`` nominal periods): the derivative restarts, ``GAP_BEFORE`` on that sample; the first
  N − 1 samples of every (re)start are ``WARMUP`` (fits over fewer samples; ω NaN on the very first).
  A ``gap_before`` sample also restarts the time and seq references (a device reset or clock step
  starts both again), as :meth:`EjaemStream.reset` does.

Sign conventions (the paper's Table 2: elongation along the rope is positive): ``rope_force_n`` is
|F_rope| ≥ 0; the band force on the hand, in that convention, is −|F_rope|; ``band_rate_m_s`` is
dL/dt, + elongation; ``rope_power_w = −|F_rope| · dL/dt``, the power the band delivers to the hand,
negative while the patient stretches the band (concentric flexion), positive while it recoils.

References
----------
Li et al. (2019), BioMed Research International, doi:10.1155/2019/8963289, eq. (1)-(4), Table 2.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, fields

import numpy as np

from musclemon.bedsetup import BedSetup
from musclemon.ejaem.angle import AngleSolver
from musclemon.ejaem.band import BandModel
from musclemon.ejaem.derivative import endpoint_on_grid, local_quadratic, window_samples
from musclemon.ejaem.geometry import MAX_ANGLE_RAD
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


_FAST_IDX_MAX_BATCH = 256  # window indices of batches up to this size are kept (a few kB each)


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


class EjaemStream:
    """Causal, stateful EJAEM of one bed (deterministic; batches of any size give the same output).

    Parameters
    ----------
    setup : BedSetup
        The bed (geometry, band fit or points). Its angle must be observable.
    nominal_rate_hz : float
        Device sample rate (Hz): sets the window length in samples and the gap threshold.
    slack_force_n, negative_tolerance_n : float
        Slack and invalid thresholds (N), see the module docstring.
    window_s : float
        Causal derivative window (s).
    gap_factor : float
        A time step above ``gap_factor / nominal_rate_hz`` restarts the derivatives.
    """

    def __init__(
        self,
        setup: BedSetup,
        *,
        nominal_rate_hz: float,
        slack_force_n: float = DEFAULT_SLACK_FORCE_N,
        negative_tolerance_n: float = DEFAULT_NEGATIVE_TOLERANCE_N,
        window_s: float = DEFAULT_WINDOW_S,
        gap_factor: float = DEFAULT_GAP_FACTOR,
    ) -> None:
        if not (np.isfinite(nominal_rate_hz) and nominal_rate_hz > 0):
            raise ModelError(f"nominal_rate_hz must be a positive rate, got {nominal_rate_hz!r}")
        if not (np.isfinite(window_s) and window_s > 0 and np.isfinite(gap_factor) and gap_factor > 1):
            raise ModelError(f"window_s ({window_s!r}) must be > 0 s and gap_factor ({gap_factor!r}) > 1 period")
        if not slack_force_n >= 0 or not negative_tolerance_n >= 0:
            raise ModelError(
                f"slack_force_n ({slack_force_n!r}) and negative_tolerance_n ({negative_tolerance_n!r}) must be ≥ 0"
            )
        self.setup = setup
        self.solver = AngleSolver(setup.geometry)
        self.band = BandModel.from_setup(setup)
        self.theta0_rad = self.solver.theta0_rad
        self.nominal_rate_hz = float(nominal_rate_hz)
        self.slack_force_n = float(slack_force_n)
        self.negative_tolerance_n = float(negative_tolerance_n)
        self.n_window = window_samples(window_s, nominal_rate_hz)
        self._offsets = np.arange(-self.n_window + 1, 1)
        self._min_quadratic = max(3, round(WARMUP_LINEAR_FRACTION * self.n_window))
        self._scale_s = (self.n_window - 1) / self.nominal_rate_hz
        self._gap_ns = round(gap_factor * 1e9 / self.nominal_rate_hz)
        self._fast_idx: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}  # (history, batch) → indices
        self.reset()

    def reset(self) -> None:
        """Forget all history (device restart): the next sample starts a new warm-up."""
        self._hist_t = np.empty(0, np.int64)
        self._hist_theta = np.empty(0, float)
        self._seg_count = 0  # accepted samples since the last restart
        self._last_t: int | None = None  # last time-accepted device time (ns)
        self._last_seq: int | None = None  # highest seq received
        self._pending_restart = True  # the next accepted sample starts a segment
        self._pending_gap = False  # ... and was preceded by a gap (not just a reset)
        self._last_slack = False  # slack state of the last accepted sample
        self._time_fault_run = 0  # consecutive time-invalid samples up to the last one processed

    # ---- per-sample maps, no state -----------------------------------------------------------

    def angle(self, force_n: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """θ (rad), L (m) and flags for forces (N), without derivatives or state."""
        f = np.asarray(force_n, dtype=float)
        taut = f > self.slack_force_n  # NaN compares False everywhere
        if taut.all():
            length, in_range = self.band.length_m(f)
            theta, ok = self.solver.theta_rad(length)
            if in_range.all() and ok.all() and not (theta > MAX_ANGLE_RAD).any():
                return theta, length, np.zeros(f.shape, np.uint32)
            slack = np.zeros(f.shape, bool)
            invalid = ~ok
        else:
            slack = (f >= -self.negative_tolerance_n) & ~taut
            invalid = ~(taut | slack)
            length, in_range = self.band.length_m(np.where(taut, f, 0.0))
            theta, ok = self.solver.theta_rad(length)
            invalid |= taut & ~ok
        out = taut & (~in_range | (theta > MAX_ANGLE_RAD))
        flags = slack * np.uint32(SLACK) | out * np.uint32(FORCE_OUT_OF_RANGE) | invalid * np.uint32(INVALID_INPUT)
        theta = np.where(slack, self.theta0_rad, np.where(invalid, np.nan, theta))
        length = np.where(slack, self.band.l0_m, np.where(invalid, np.nan, length))
        return theta, length, flags

    # ---- the stream ---------------------------------------------------------------------------

    def process(
        self,
        seq: np.ndarray,
        t_device_ns: np.ndarray,
        force_n: np.ndarray,
        gap_before: np.ndarray | None = None,
    ) -> EjaemResult:
        """Estimate the kinematics of the next batch of samples.

        Parameters
        ----------
        seq : (n,) uint64 ndarray
            Device sequence numbers (consecutive unless samples were lost).
        t_device_ns : (n,) int64 ndarray
            Device times (ns).
        force_n : (n,) float ndarray
            Band force |F_rope| (N) from the load-cell calibration.
        gap_before : (n,) bool ndarray, optional
            A discontinuity before the sample: acquisition's RAW_FLAG_GAP_BEFORE, DEVICE_RESET or
            CLOCK_STEP. Derivatives, time and seq references restart there.

        Returns
        -------
        EjaemResult
            One element per sample; problems are flags, never exceptions.

        Raises
        ------
        ModelError
            Only for a malformed batch (arrays of different lengths or not 1-D).
        """
        try:
            seq = np.asarray(seq, dtype=np.uint64)
            t = np.asarray(t_device_ns, dtype=np.int64)
            f = np.asarray(force_n, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise ModelError(f"EJAEM batch: seq, t_device_ns and force_n must be numeric arrays: {exc}") from None
        if f.ndim != 1 or seq.shape != f.shape or t.shape != f.shape:
            raise ModelError(
                f"EJAEM batch arrays must be 1-D and of equal length: seq {seq.shape}, t_device_ns {t.shape},"
                f" force_n {f.shape}"
            )
        n = len(f)
        gb = None
        if gap_before is not None:
            gb = np.asarray(gap_before, dtype=bool)
            if gb.shape != f.shape:
                raise ModelError(f"gap_before has shape {gb.shape}, expected {f.shape}")
            if not gb.any():
                gb = None
        if gb is None and n and not self._pending_restart:
            steady = self._steady(seq, t, f)
            if steady is not None:
                return steady
        if gb is not None:
            # A gap from acquisition (lost samples, device reset, clock step) is a discontinuity: the
            # derivatives restart and so do the time and seq references (after a device reset both
            # start again near 0). Each piece is processed on its own, so batching cannot matter.
            bounds = [0, *np.flatnonzero(gb).tolist(), n]
            parts = []
            for a, b in itertools.pairwise(bounds):
                if b > a:
                    if gb[a]:
                        self._discontinuity()
                    part = self._process(seq[a:b], t[a:b], f[a:b])
                    if gb[a]:
                        part.flags[0] |= GAP_BEFORE
                    parts.append(part)
            return EjaemResult.concatenate(parts)
        return self._process(seq, t, f)

    def _discontinuity(self) -> None:
        self.reset()
        self._pending_gap = True

    def _process(self, seq: np.ndarray, t: np.ndarray, f: np.ndarray) -> EjaemResult:
        n = len(f)
        theta, length, flags = self.angle(f)
        if n == 0:
            return self.assemble(theta, np.empty(0), np.empty(0), length, f, flags)
        if self._fast_ok(seq, t, flags):
            return self._fast(t, theta, length, f, flags)

        # Time order: a sample is usable only if its time is after every earlier one.
        prev_max = np.empty(n, np.int64)
        prev_max[0] = np.iinfo(np.int64).min if self._last_t is None else self._last_t
        if n > 1:
            np.maximum.accumulate(t[:-1], out=prev_max[1:])
            np.maximum(prev_max[1:], prev_max[0], out=prev_max[1:])
        time_ok = t > prev_max
        if not time_ok.all():
            # A run of n_window time faults in a row: the device clock stepped back and acquisition did
            # not flag it. Accept the new clock there (a discontinuity) rather than refuse it for ever.
            bad = ~time_ok
            run = run_lengths(bad, self._time_fault_run)
            hit = np.flatnonzero(run >= self.n_window)
            if hit.size:
                j = int(hit[0])
                head = self._process(seq[:j], t[:j], f[:j]) if j else None
                self._discontinuity()
                tail = self._process(seq[j:], t[j:], f[j:])
                tail.flags[0] |= GAP_BEFORE
                return EjaemResult.concatenate([head, tail] if head is not None else [tail])
            self._time_fault_run = int(run[-1])
        else:
            self._time_fault_run = 0
        flags[~time_ok] |= TIME_INVALID
        ok_idx = np.flatnonzero(time_ok)

        # Events that restart the derivatives (besides acquisition's gap flag): a seq jump, a long time step.
        event = np.zeros(n, bool)
        # A seq jump: above the highest seq received so far + 1 (duplicates and late resends are not gaps).
        first = self._last_seq is None
        max_before = np.empty(n, np.uint64)
        max_before[0] = 0 if first else self._last_seq
        if n > 1:
            np.maximum.accumulate(seq[:-1], out=max_before[1:])
            np.maximum(max_before[1:], max_before[0], out=max_before[1:])
        seq_jump = seq != max_before + np.uint64(1)
        if first:
            seq_jump[0] = False
        self._last_seq = int(max(max_before[-1], seq[-1]))
        if ok_idx.size:
            t_ok = t[ok_idx]
            prev_t = np.empty(ok_idx.size, np.int64)
            prev_t[1:] = t_ok[:-1]
            prev_t[0] = t_ok[0] if self._last_t is None else self._last_t
            jump = seq_jump[ok_idx] | (t_ok - prev_t > self._gap_ns)
            event[ok_idx[jump]] = True
            self._last_t = int(t_ok[-1])
        flags[event] |= GAP_BEFORE

        accepted = time_ok & np.isfinite(theta)
        acc_idx = np.flatnonzero(accepted)
        omega = np.full(n, np.nan)
        alpha = np.full(n, np.nan)
        if acc_idx.size:
            # An event on a sample that is not accepted carries over to the next accepted one.
            ev_cum = np.cumsum(event)
            before = np.concatenate(([0], ev_cum[acc_idx[:-1]]))
            restart = (ev_cum[acc_idx] - before) > 0
            gap_restart = restart.copy()
            if self._pending_restart:
                restart[0] = True
                gap_restart[0] |= self._pending_gap
            # Clamped (slack) and observed angles are never mixed in one derivative window.
            slack_acc = (flags[acc_idx] & SLACK) != 0
            prev_slack = np.concatenate(([self._last_slack], slack_acc[:-1]))
            restart |= slack_acc != prev_slack
            self._last_slack = bool(slack_acc[-1])
            carry = bool(ev_cum[-1] - ev_cum[acc_idx[-1]] > 0)
            self._pending_restart = self._pending_gap = carry
            flags[acc_idx[gap_restart]] |= GAP_BEFORE
            if restart[0]:
                self._hist_t = self._hist_t[:0]
                self._hist_theta = self._hist_theta[:0]
                self._seg_count = 0
            h = len(self._hist_t)
            k = acc_idx.size
            pos = h + np.arange(k)
            all_t = np.concatenate((self._hist_t, t[acc_idx]))
            all_th = np.concatenate((self._hist_theta, theta[acc_idx]))
            if restart.any():
                lo = np.maximum.accumulate(np.where(restart, pos, 0))
                started = np.maximum.accumulate(restart)
                seg_n = np.where(started, pos - lo + 1, self._seg_count + pos - h + 1)
            else:
                lo = np.zeros(k, np.int64)
                seg_n = self._seg_count + pos - h + 1
            self._seg_count = int(seg_n[-1])
            om, al, _ = local_quadratic(
                all_t, all_th, pos, lo, pos, self._offsets, self._scale_s, min_quadratic=self._min_quadratic
            )
            omega[acc_idx] = om
            alpha[acc_idx] = al
            flags[acc_idx[seg_n < self.n_window]] |= WARMUP
            keep_from = max(int(lo[-1]), len(all_t) - (self.n_window - 1))
            self._hist_t = all_t[keep_from:]
            self._hist_theta = all_th[keep_from:]
        elif event.any():
            self._pending_restart = self._pending_gap = True
        return self.assemble(theta, omega, alpha, length, f, flags)

    def _steady(self, seq: np.ndarray, t: np.ndarray, f: np.ndarray) -> EjaemResult | None:
        """The common batch in one pass, or None (nothing changed) when it is not that batch.

        In order after a finished warm-up, and either taut and in the calibrated range after a taut
        sample, or slack after a slack one: what :meth:`angle`, :meth:`_fast_ok`, :meth:`_fast` and
        :meth:`assemble` compute there, with the same arithmetic (so the same bits) and without their
        per-sample masks.
        """
        if not self._steady_follows(seq, t):
            return None
        n = len(f)
        # _fast_ok's order and gap checks within the batch
        if n > 2 and not np.logical_and.reduce(seq[1:] - seq[:-1] == 1):
            return None
        if n > 1:
            dt = t[1:] - t[:-1]
            if not (np.minimum.reduce(dt) > 0 and np.maximum.reduce(dt) <= self._gap_ns):
                return None
        f_min = np.minimum.reduce(f)  # ndarray.min/max without their wrappers
        f_max = np.maximum.reduce(f)  # NaN makes every comparison below False
        band = self.band
        if self._last_slack:
            if not (f_min >= -self.negative_tolerance_n and f_max <= self.slack_force_n):
                return None
            # angle(): every sample slack, θ = θ0 and L = L0
            theta = np.full(n, self.theta0_rad)
            length = np.full(n, band.l0_m)
            flags = np.full(n, SLACK, np.uint32)
            return self._fast(t, theta, length, f, flags)
        if not (f_min > self.slack_force_n and f_min >= band.force_min_n and f_max <= band.force_max_n):
            return None
        horner = band._c_horner
        if not horner:
            return None
        # BandModel.length_m: its Horner steps (no clamp or tangent below force_max_n)
        length = f * band._c[-1]
        length += horner[0]
        for c in horner[1:]:
            length *= f
            length += c
        length = band.l0_m + length
        # AngleSolver.theta_rad, every length valid
        solver = self.solver
        ratio = (solver._k - length * length) / solver._r
        if not (np.minimum.reduce(ratio) >= -1.0 and np.maximum.reduce(ratio) <= 1.0):
            return None
        theta = solver.theta_star_rad + np.arccos(ratio)
        if np.maximum.reduce(theta) > MAX_ANGLE_RAD:
            return None
        return self._fast(t, theta, length, f, np.zeros(n, np.uint32))

    def _steady_follows(self, seq: np.ndarray, t: np.ndarray) -> bool:
        """:meth:`_steady`'s scalar checks (also :mod:`musclemon.ejaem.stacked`'s): warm-up over, and the
        non-empty batch continues the last one (next seq, its last seq n − 1 later, a first time step in
        (0, gap])."""
        if self._seg_count < self.n_window or self._last_t is None:
            return False
        if int(seq[0]) != self._last_seq + 1 or int(seq[-1]) - int(seq[0]) != len(seq) - 1:
            return False
        t0 = int(t[0])
        return self._last_t < t0 and t0 - self._last_t <= self._gap_ns

    def _fast_ok(self, seq: np.ndarray, t: np.ndarray, flags: np.ndarray) -> bool:
        """True for the common batch: in order, no gap, no invalid sample, warm-up over, no slack change."""
        if self._pending_restart or self._seg_count < self.n_window or self._last_t is None:
            return False
        if int(seq[0]) != self._last_seq + 1 or int(seq[-1]) - int(seq[0]) != len(seq) - 1:
            return False
        if len(seq) > 2 and not bool((seq[1:] - seq[:-1] == 1).all()):
            return False
        if not int(t[0]) - self._last_t <= self._gap_ns:
            return False
        dt = t[1:] - t[:-1]
        if not (t[0] > self._last_t and (len(dt) == 0 or (dt.min() > 0 and dt.max() <= self._gap_ns))):
            return False
        if self._last_slack:
            return bool((flags == SLACK).all())
        return not flags.any()

    def _fast(
        self, t: np.ndarray, theta: np.ndarray, length: np.ndarray, f: np.ndarray, flags: np.ndarray
    ) -> EjaemResult:
        # Same arithmetic as the general path (full windows), so batching never changes a result.
        k = len(t)
        h = len(self._hist_t)
        all_t = np.concatenate((self._hist_t, t))
        all_th = np.concatenate((self._hist_theta, theta))
        key = (h, k)
        cached = self._fast_idx.get(key)
        if cached is None:
            pos = np.arange(h, h + k)
            cached = (pos, pos[:, None] + self._offsets[None, :])
            if k <= _FAST_IDX_MAX_BATCH:
                self._fast_idx[key] = cached
        pos, idx = cached
        d = endpoint_on_grid(all_t, all_th, slice(h, h + k), idx, self._offsets)
        if d is None:
            omega, alpha, _ = local_quadratic(
                all_t, all_th, pos, np.zeros(k, np.int64), pos, self._offsets, self._scale_s
            )
        else:
            omega, alpha = d
        self._advance(k, int(t[-1]), all_t[-(self.n_window - 1) :], all_th[-(self.n_window - 1) :])
        return self.assemble(theta, omega, alpha, length, f, flags)

    def _advance(self, k: int, last_t_ns: int, hist_t: np.ndarray, hist_theta: np.ndarray) -> None:
        """The state after a full-window batch of ``k`` samples (:meth:`_fast`, and the stacked pass of
        :mod:`musclemon.ejaem.stacked`): its last time (ns) and the last N − 1 times (ns) and angles (rad)."""
        self._seg_count += k
        self._time_fault_run = 0
        self._last_t = last_t_ns
        self._last_seq += k
        self._hist_t = hist_t
        self._hist_theta = hist_theta

    def assemble(
        self,
        theta: np.ndarray,
        omega: np.ndarray,
        alpha: np.ndarray,
        length: np.ndarray,
        f: np.ndarray,
        flags: np.ndarray,
    ) -> EjaemResult:
        """The result from θ, ω, α (rad…), L (m), measured force (N) and flags: adds dL/dt and power."""
        g = self.setup.geometry
        rate = g.l1_m * (g.s1_m * np.sin(theta) - g.h_m * np.cos(theta)) / length * omega  # dL/dθ · ω
        force = np.maximum(f, 0.0)
        if not flags.any():
            return EjaemResult(theta, omega, alpha, length, rate, force, -force * rate, flags)
        force[(flags & INVALID_INPUT) != 0] = np.nan
        return EjaemResult(theta, omega, alpha, length, rate, force, -force * rate, flags)
