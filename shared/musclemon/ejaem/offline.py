"""The EJAEM over a whole recorded trial (offline tools: ``musclemon estimate``, reports, validation).

Same per-sample map (:func:`~musclemon.ejaem.kernel.sample_map`, eq. 1-2), flags and outputs
(:func:`~musclemon.ejaem.kernel.assemble`) as the live :class:`~musclemon.ejaem.stream.EjaemStream`,
the same code; the only difference is the differentiator. With ``zero_phase=True`` (default) ω and α come from a local
quadratic fit over a window *centred* on each sample (Savitzky-Golay on the actual timestamps): no
lag and a quarter of the live filter's noise gain (3.6 against 13.8 s⁻¹ at 100 Hz). Windows stop at
gaps and at slack/taut changes, exactly where the live stream restarts (samples with a time fault
or an invalid force are left out of them); a sample whose centred window is cut short by such a
boundary is ``WARMUP`` (its fit is one-sided, noisier). ``zero_phase=False`` runs the live stream.
"""

from __future__ import annotations

import numpy as np

from musclemon.bedsetup import BedSetup
from musclemon.ejaem.derivative import local_quadratic, window_samples
from musclemon.ejaem.kernel import (
    DEFAULT_GAP_FACTOR,
    DEFAULT_WINDOW_S,
    GAP_BEFORE,
    SLACK,
    TIME_INVALID,
    WARMUP,
    EjaemResult,
    assemble,
    run_lengths,
    sample_map,
)
from musclemon.ejaem.stream import EjaemStream
from musclemon.errors import ModelError

_CHUNK = 50_000  # outputs per vectorized fit (bounds memory to a few tens of MB)


def _nominal_rate_hz(t_s: np.ndarray) -> float:
    dt = np.diff(t_s)
    dt = dt[np.isfinite(dt) & (dt > 0)]
    if dt.size == 0:
        return 100.0
    return 1.0 / float(np.median(dt))


def estimate_kinematics(
    setup: BedSetup,
    t_s: np.ndarray,
    force_n: np.ndarray,
    *,
    zero_phase: bool = True,
    nominal_rate_hz: float | None = None,
    window_s: float = DEFAULT_WINDOW_S,
    gap_factor: float = DEFAULT_GAP_FACTOR,
    **stream_options: float,
) -> EjaemResult:
    """θ, ω, α, band length and rope power of a recorded trial.

    Parameters
    ----------
    setup : BedSetup
        The bed.
    t_s : (n,) array_like
        Sample times (s); should increase. A time that is not after all earlier ones (or NaN) is
        ``TIME_INVALID`` and left out of the derivatives.
    force_n : (n,) array_like
        Band force |F_rope| (N).
    zero_phase : bool
        Centred (zero-lag) differentiator if True, else the live causal one.
    nominal_rate_hz : float, optional
        Sample rate (Hz); the median of the time steps when None.
    window_s, gap_factor : float
        Derivative window (s) and gap threshold (nominal periods), as in the live stream.
    **stream_options : float
        ``slack_force_n``, ``negative_tolerance_n`` of :class:`EjaemStream`.

    Returns
    -------
    EjaemResult
        One element per sample.

    Raises
    ------
    ModelError
        Arrays not 1-D or of different lengths.
    """
    t = np.asarray(t_s, dtype=float)
    f = np.asarray(force_n, dtype=float)
    if t.ndim != 1 or f.shape != t.shape:
        raise ModelError(f"t_s and force_n must be 1-D of equal length, got {t.shape} and {f.shape}")
    rate = _nominal_rate_hz(t) if nominal_rate_hz is None else float(nominal_rate_hz)
    stream = EjaemStream(setup, nominal_rate_hz=rate, window_s=window_s, gap_factor=gap_factor, **stream_options)
    finite_t = np.isfinite(t)
    t_ns = np.where(finite_t, np.round(np.where(finite_t, t, 0.0) * 1e9), 0).astype(np.int64)
    n = len(t)
    if not zero_phase:
        seq = np.arange(n, dtype=np.uint64)
        if finite_t.all():
            return stream.process(seq, t_ns, f)
        # NaN times: flag them and stream the rest.
        out = _empty(n)
        ok = np.flatnonzero(finite_t)
        part = stream.process(seq[ok], t_ns[ok], f[ok])
        for name in ("theta_rad", "omega_rad_s", "alpha_rad_s2", "band_length_m", "band_rate_m_s"):
            getattr(out, name)[ok] = getattr(part, name)
        out.rope_force_n[ok] = part.rope_force_n
        out.rope_power_w[ok] = part.rope_power_w
        out.flags[ok] = part.flags
        bad = ~finite_t
        th, length, fl = sample_map(stream.constants.column, f[bad])
        out.theta_rad[bad], out.band_length_m[bad] = th, length
        out.flags[bad] = fl | TIME_INVALID
        return _finish(stream, out, f)

    theta, length, flags = sample_map(stream.constants.column, f)
    # Time order, as in the live stream: usable only if after every earlier (finite) time, until a run
    # of window-length time faults says the clock stepped back (then a new reference, a boundary).
    time_ok, clock_step = _time_order(t_ns, finite_t, stream.n_window)
    flags[~time_ok] |= TIME_INVALID
    flags[clock_step] |= GAP_BEFORE
    acc = np.flatnonzero(time_ok & np.isfinite(theta))
    omega = np.full(n, np.nan)
    alpha = np.full(n, np.nan)
    if acc.size:
        gap_ns = round(gap_factor * 1e9 / rate)
        ta = t_ns[acc]
        slack = (flags[acc] & SLACK) != 0
        step_gap = np.concatenate(([False], np.diff(ta) > gap_ns)) | clock_step[acc]
        flags[acc[step_gap]] |= GAP_BEFORE
        boundary = step_gap | np.concatenate(([True], slack[1:] != slack[:-1]))
        pos = np.arange(acc.size)
        lo = np.maximum.accumulate(np.where(boundary, pos, 0))
        ends = np.concatenate((np.flatnonzero(boundary)[1:] - 1, [acc.size - 1]))
        hi = ends[np.cumsum(boundary) - 1]
        half = window_samples(window_s, rate) // 2
        offsets = np.arange(-half, half + 1)
        scale_s = 2 * half / rate
        th_a = theta[acc]
        for a in range(0, acc.size, _CHUNK):
            sl = slice(a, a + _CHUNK)
            om, al, count = local_quadratic(ta, th_a, pos[sl], lo[sl], hi[sl], offsets, scale_s)
            omega[acc[sl]] = om
            alpha[acc[sl]] = al
            flags[acc[sl][count < len(offsets)]] |= WARMUP
    out = EjaemResult(theta, omega, alpha, length, np.empty(n), np.empty(n), np.empty(n), flags)
    return _finish(stream, out, f)


def _time_order(t_ns: np.ndarray, finite: np.ndarray, run_limit: int) -> tuple[np.ndarray, np.ndarray]:
    """(time_ok, clock_step) per sample: after every earlier time, with the live stream's clock-step rule."""
    n = len(t_ns)
    tt = np.where(finite, t_ns, np.iinfo(np.int64).min)
    time_ok = np.zeros(n, bool)
    clock_step = np.zeros(n, bool)
    ref = np.iinfo(np.int64).min
    start = 0
    while start < n:
        seg = tt[start:]
        prev_max = np.maximum.accumulate(np.concatenate(([ref], seg)))[:-1]
        ok = finite[start:] & (seg > prev_max)
        hit = np.flatnonzero(run_lengths(~ok & finite[start:], 0) >= run_limit)
        if not hit.size:
            time_ok[start:] = ok
            break
        j = start + int(hit[0])
        time_ok[start:j] = ok[: j - start]
        time_ok[j] = clock_step[j] = True
        ref = int(tt[j])
        start = j + 1
    return time_ok, clock_step


def _empty(n: int) -> EjaemResult:
    return EjaemResult(*(np.full(n, np.nan) for _ in range(7)), np.zeros(n, np.uint32))


def _finish(stream: EjaemStream, out: EjaemResult, f: np.ndarray) -> EjaemResult:
    return assemble(
        stream.constants.column, out.theta_rad, out.omega_rad_s, out.alpha_rad_s2, out.band_length_m, f, out.flags
    )
