"""Derivatives of a sampled angle on its own timestamps: local quadratic least squares.

Eq. (4) of the paper is a one-step difference, ``ω = (θ(t+dt) − θ(t)) / dt``. It is not causal (it
needs the next sample) and its noise gain is √2/dt (141 s⁻¹ at 100 Hz). We fit, for every sample i,
the quadratic ``θ(t_j) ≈ p0 + p1 τ + p2 τ²`` (τ = t_j − t_i) to the samples of a window by least
squares *on their actual device timestamps*, and take ω = p1 and α = 2 p2 (docs/adr/0011-live-differentiator.md).

- **Live (causal)**: the window is the current sample and the N − 1 before it ("endpoint" fit). A
  quadratic is reproduced exactly, so the lag is zero for signals up to constant acceleration; the
  price is noise gain and overshoot at higher frequency (see :func:`frequency_response`).
- **Offline (zero-phase)**: the window is centred on the sample (a Savitzky-Golay filter when the
  sampling is uniform); no lag, lower noise.

Windows never reach across a segment boundary (a gap or a restart): the caller passes, for each
output sample, the index range it may use. Fewer than N samples in the window still give a fit
(linear for 2 samples, nothing for 1); the caller flags those as warm-up.

References
----------
Savitzky & Golay (1964), Anal. Chem. 36:1627, doi:10.1021/ac60214a047.
"""

from __future__ import annotations

import numba
import numpy as np

GRID_TOL = 2e-3
"""Timestamps within 0.2 % of a step of a uniform grid count as uniform (20 µs at 100 Hz, above the
4 µs resolution of an Arduino's ``micros()``); the resulting ω error is of that relative order."""

_GRIDS: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, int, float, np.ndarray]] = {}


def _grid(offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, float, np.ndarray]:
    """Unit-step weights (h1, h2), the column and offset used to measure the step, offsets as float."""
    key = (int(offsets[0]), len(offsets))  # offsets are always a contiguous range
    if key not in _GRIDS:
        col = 0 if offsets[0] != 0 else len(offsets) - 1
        h1, h2 = filter_weights(offsets, 1.0)
        _GRIDS[key] = (h1, h2, col, float(offsets[col]), offsets.astype(float))
    return _GRIDS[key]


def window_samples(window_s: float, rate_hz: float) -> int:
    """Number of samples N of a window of ``window_s`` seconds at ``rate_hz`` (at least 3)."""
    return max(3, round(window_s * rate_hz) + 1)


def local_quadratic(
    t_ns: np.ndarray,
    y: np.ndarray,
    out_idx: np.ndarray,
    lo: np.ndarray | None,
    hi: np.ndarray,
    offsets: np.ndarray,
    scale_s: float,
    *,
    grid_tol: float = GRID_TOL,
    min_quadratic: int = 3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First and second derivatives of ``y`` at samples ``out_idx`` from local quadratic fits.

    Parameters
    ----------
    t_ns : (m,) int64 ndarray
        Strictly increasing sample times (ns) within each segment.
    y : (m,) float ndarray
        Values (e.g. θ in rad); must be finite at every index a window may use.
    out_idx : (k,) int ndarray
        Samples to evaluate at.
    lo, hi : (k,) int ndarray
        Inclusive index range each output's window may use (its segment). ``lo=None``: every window
        ``out_idx + offsets`` lies inside its segment (the caller knows; nothing is checked).
    offsets : (n,) int ndarray
        Window offsets relative to the output sample, e.g. ``arange(-N + 1, 1)`` (endpoint) or
        ``arange(-h, h + 1)`` (centred).
    scale_s : float
        Time scale (s) the fit is computed in, for conditioning (the window length).
    grid_tol : float
        A full window whose times lie on a uniform grid to within ``grid_tol`` of its step uses the
        precomputed Savitzky-Golay weights for that grid (the same least-squares answer, fewer
        operations); 0 demands an exact grid.
    min_quadratic : int
        Windows holding fewer samples take ω from a straight-line fit instead (far less noise on a
        short window, at a lag of half the window); α still comes from the quadratic (≥ 3 samples).

    Returns
    -------
    d1 : (k,) ndarray
        dy/dt (units of y per s); NaN where the window holds one sample; from a line below
        ``min_quadratic`` samples.
    d2 : (k,) ndarray
        d²y/dt² (per s²); NaN where it holds fewer than three.
    count : (k,) int ndarray
        Samples used by each fit.
    """
    k = len(out_idx)
    d1 = np.empty(k)
    d2 = np.empty(k)
    count = np.empty(k, np.int64)
    h1, h2, col, o_ref, off_f = _grid(offsets)
    bounded = lo is not None
    _fits(
        np.asarray(t_ns, np.int64),
        np.asarray(y, float),
        np.asarray(out_idx, np.intp),
        np.asarray(lo if bounded else _NO_BOUNDS, np.intp),
        np.asarray(hi if bounded else _NO_BOUNDS, np.intp),
        bounded,
        np.array(offsets, np.intp),  # a writable copy: one compiled signature whatever the caller's flags
        h1,
        h2,
        col,
        o_ref,
        off_f,
        float(scale_s),
        float(grid_tol),
        int(min_quadratic),
        d1,
        d2,
        count,
    )
    return d1, d2, count


_NO_BOUNDS = np.empty(0, np.intp)


@numba.njit(cache=True)
def _fits(
    t, y, out_idx, lo, hi, bounded, offsets, h1, h2, col, o_ref, off_f, scale_s, grid_tol, min_quadratic, d1, d2, count
) -> None:  # pragma: no cover - compiled
    """Every output of :func:`local_quadratic`: a Savitzky-Golay window on a uniform grid, else the
    weighted least-squares quadratic in τ / ``scale_s`` (weights 1 inside the segment, 0 outside)
    solved by Cramer's rule, or a straight line when a bounded window holds fewer than
    ``max(3, min_quadratic)`` samples."""
    n_win = offsets.shape[0]
    n_y = y.shape[0]
    tau = np.empty(n_win)
    dy = np.empty(n_win)
    inside = np.empty(n_win, np.bool_)
    for i in range(out_idx.shape[0]):
        o = out_idx[i]
        all_in = True
        for q in range(n_win):
            j = o + offsets[q]
            ok = True
            if bounded:
                ok = lo[i] <= j <= hi[i]
            inside[q] = ok
            if ok:
                tau[q] = t[j] - t[o]
                dy[q] = y[j] - y[o]
            else:
                all_in = False
                jc = min(max(j, 0), n_y - 1)
                tau[q] = t[jc] - t[o]
                dy[q] = y[jc] - y[o]
        # a window on a uniform grid: the Savitzky-Golay weights (exactly the least-squares fit there)
        grid = all_in
        if grid:
            step = tau[col] / o_ref
            dev = 0.0
            for q in range(n_win):
                dev = max(dev, abs(tau[q] - off_f[q] * step))
            grid = dev <= grid_tol * step
        if grid:
            step_s = step * 1e-9
            a1 = 0.0
            a2 = 0.0
            for q in range(n_win):
                a1 += dy[q] * h1[q]
                a2 += dy[q] * h2[q]
            d1[i] = a1 / step_s
            d2[i] = a2 / (step_s * step_s)
            count[i] = n_win
            continue
        s0 = s1 = s2 = s3 = s4 = 0.0
        y0 = y1 = y2 = 0.0
        for q in range(n_win):
            if not inside[q]:
                continue
            u = tau[q] * (1e-9 / scale_s)
            u2 = u * u
            s0 += 1.0
            s1 += u
            s2 += u2
            u3 = u2 * u
            s3 += u3
            s4 += u3 * u
            y0 += dy[q]
            y1 += dy[q] * u
            y2 += dy[q] * u2
        # Cramer's rule for [[s0 s1 s2] [s1 s2 s3] [s2 s3 s4]] p = [y0 y1 y2]
        m00 = s2 * s4 - s3 * s3
        m01 = s1 * s4 - s3 * s2
        m02 = s1 * s3 - s2 * s2
        c12 = s1 * y2 - y1 * s2
        det = s0 * m00 - s1 * m01 + s2 * m02
        if det != 0.0:
            p1 = (s0 * (y1 * s4 - s3 * y2) - y0 * m01 + s2 * c12) / det
            p2 = (s0 * (s2 * y2 - y1 * s3) - s1 * c12 + y0 * m02) / det
        else:  # fewer than three samples
            p1 = np.nan
            p2 = np.nan
        n_used = int(s0)
        if bounded and n_used < max(3, min_quadratic):
            if n_used >= 2:
                den = s0 * s2 - s1 * s1
                p1 = (s0 * y1 - s1 * y0) / den if den != 0.0 else np.nan
            else:
                p1 = np.nan
            if n_used < 3:
                p2 = np.nan
        d1[i] = p1 / scale_s
        d2[i] = 2.0 * p2 / (scale_s * scale_s)
        count[i] = n_used


def filter_weights(offsets: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """FIR weights (h1, h2) such that ω_i = Σ h1_k θ_{i+offsets_k}, α_i = Σ h2_k θ_{i+offsets_k}.

    For uniform sampling at ``rate_hz``; the weights of :func:`local_quadratic` in that case.
    """
    tau = np.asarray(offsets, dtype=float) / rate_hz
    v = np.vander(tau, 3, increasing=True)
    p = np.linalg.pinv(v)
    return p[1], 2.0 * p[2]


def noise_gain(offsets: np.ndarray, rate_hz: float) -> tuple[float, float]:
    """White-noise gains: σ_ω/σ_θ (1/s) and σ_α/σ_θ (1/s²) for uniform sampling."""
    h1, h2 = filter_weights(offsets, rate_hz)
    return float(np.sqrt(np.sum(h1**2))), float(np.sqrt(np.sum(h2**2)))


def frequency_response(offsets: np.ndarray, rate_hz: float, freq_hz: float) -> tuple[float, float]:
    """Gain of the ω estimate relative to the true derivative, and its delay (s), at ``freq_hz``.

    A gain of 1 and delay 0 is perfect; the endpoint fit has delay 0 at low frequency and
    overshoots (gain > 1) as the frequency approaches the window's bandwidth.
    """
    h1, _ = filter_weights(offsets, rate_hz)
    w = 2.0 * np.pi * freq_hz
    tau = np.asarray(offsets, dtype=float) / rate_hz
    resp = np.sum(h1 * np.exp(1j * w * tau)) / (1j * w)
    return float(abs(resp)), float(-np.angle(resp) / w)
