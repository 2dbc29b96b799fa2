"""Derivatives of a sampled angle on its own timestamps: local quadratic least squares.

Eq. (4) of the paper is a one-step difference, ``ω = (θ(t+dt) − θ(t)) / dt``. It is not causal (it
needs the next sample) and its noise gain is √2/dt (141 s⁻¹ at 100 Hz). We fit, for every sample i,
the quadratic ``θ(t_j) ≈ p0 + p1 τ + p2 τ²`` (τ = t_j − t_i) to the samples of a window by least
squares *on their actual device timestamps*, and take ω = p1 and α = 2 p2 (docs/adr/0011-differentiator.md).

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

import numpy as np

GRID_TOL = 2e-3
"""Timestamps within 0.2 % of a step of a uniform grid count as uniform (20 µs at 100 Hz, above the
4 µs resolution of an Arduino's ``micros()``); the resulting ω error is of that relative order."""

_CHUNK = 20_000  # outputs per vectorized pass: ≤ 20 MB of work arrays for a 21-sample window

_GRIDS: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, int, float, np.ndarray]] = {}


def _grid(offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, float, np.ndarray]:
    """Unit-step weights (h1, h2), the column and offset used to measure the step, offsets as float."""
    key = (int(offsets[0]), len(offsets))  # offsets are always a contiguous range
    if key not in _GRIDS:
        col = 0 if offsets[0] != 0 else len(offsets) - 1
        h1, h2 = filter_weights(offsets, 1.0)
        _GRIDS[key] = (h1, h2, col, float(offsets[col]), offsets.astype(float))
    return _GRIDS[key]


def _own_column(offsets: np.ndarray) -> slice | None:
    """The column of offset 0 in a window (as a one-column slice), or None when the window lacks it."""
    at = int(-offsets[0])
    return slice(at, at + 1) if 0 <= at < len(offsets) and offsets[at] == 0 else None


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
    if len(out_idx) > _CHUNK:  # bound the (5, k, n) work arrays; rows are independent
        parts = [
            local_quadratic(
                t_ns,
                y,
                out_idx[a : a + _CHUNK],
                None if lo is None else lo[a : a + _CHUNK],
                hi[a : a + _CHUNK],
                offsets,
                scale_s,
                grid_tol=grid_tol,
                min_quadratic=min_quadratic,
            )
            for a in range(0, len(out_idx), _CHUNK)
        ]
        return tuple(np.concatenate([p[i] for p in parts]) for i in range(3))  # type: ignore[return-value]
    idx = out_idx[:, None] + offsets
    # (ufunc reductions rather than ndarray.all/max/sum: the same arithmetic without the wrappers, which
    # cost as much as the arithmetic on a live batch of 10 samples)
    full = lo is None or (
        bool(np.logical_and.reduce(out_idx + offsets[0] >= lo))
        and ((hi is out_idx and offsets[-1] <= 0) or bool(np.logical_and.reduce(out_idx + offsets[-1] <= hi)))
    )
    if not full:
        inside = (idx >= lo[:, None]) & (idx <= hi[:, None])
        idx = np.clip(idx, 0, len(y) - 1)
    t_win, y_win = t_ns[idx], y[idx]
    own = _own_column(offsets)  # the output sample's column of its window, if it has one
    if own is None:
        tau_ns = t_win - t_ns[out_idx][:, None]
        dy = y_win - y[out_idx][:, None]
    else:
        tau_ns = t_win - t_win[:, own]
        dy = y_win - y_win[:, own]
    # Windows on a uniform grid: Savitzky-Golay weights (exactly the least-squares fit on that grid).
    h1, h2, col, o_ref, off_f = _grid(offsets)
    step_ns = tau_ns[:, col] / o_ref
    dev = np.maximum.reduce(np.abs(tau_ns - off_f * step_ns[:, None]), axis=1)
    grid = dev <= grid_tol * step_ns
    if not full:
        grid &= np.logical_and.reduce(inside, axis=1)
    if np.logical_and.reduce(grid):
        step_s = step_ns * 1e-9
        d1 = np.add.reduce(dy * h1, axis=1) / step_s
        d2 = np.add.reduce(dy * h2, axis=1) / (step_s * step_s)
        return d1, d2, np.full(len(out_idx), len(offsets))
    d1 = np.empty(len(out_idx))
    d2 = np.empty(len(out_idx))
    count = np.full(len(out_idx), len(offsets))
    if np.logical_or.reduce(grid):
        step_s = step_ns[grid] * 1e-9
        d1[grid] = np.add.reduce(dy[grid] * h1, axis=1) / step_s
        d2[grid] = np.add.reduce(dy[grid] * h2, axis=1) / (step_s * step_s)
        # the other windows alone below: every operation is per window, so the same values
        rest = np.flatnonzero(~grid)
        tau_ns, dy = tau_ns[rest], dy[rest]
        if not full:
            inside = inside[rest]
    else:
        rest = slice(None)
    u = tau_ns * (1e-9 / scale_s)
    v = np.empty((5, *u.shape))  # w τ^k, k = 0..4, contiguous per power
    if full:
        v[0] = 1.0
        v[1] = u
    else:
        v[0] = inside
        np.multiply(u, inside, out=v[1])
    np.multiply(v[1], u, out=v[2])
    np.multiply(v[2], u, out=v[3])
    np.multiply(v[3], u, out=v[4])
    s = v.sum(axis=2)  # moments Σ w τ^k, k = 0..4
    r = (v[:3] * dy).sum(axis=2)  # Σ w Δy τ^k, k = 0..2
    s0, s1, s2, s3, s4 = s
    y0, y1, y2 = r
    # Cramer's rule for [[s0 s1 s2] [s1 s2 s3] [s2 s3 s4]] p = [y0 y1 y2].
    m00 = s2 * s4 - s3 * s3
    m01 = s1 * s4 - s3 * s2
    m02 = s1 * s3 - s2 * s2
    c12 = s1 * y2 - y1 * s2
    det = s0 * m00 - s1 * m01 + s2 * m02
    with np.errstate(invalid="ignore", divide="ignore"):  # det = 0 for windows of < 3 samples
        p1 = (s0 * (y1 * s4 - s3 * y2) - y0 * m01 + s2 * c12) / det
        p2 = (s0 * (s2 * y2 - y1 * s3) - s1 * c12 + y0 * m02) / det
    n_used = s0.astype(np.int64)
    if not full and np.any(n_used < max(3, min_quadratic)):
        with np.errstate(invalid="ignore", divide="ignore"):
            lin = (s0 * y1 - s1 * y0) / (s0 * s2 - s1 * s1)
        p1 = np.where(n_used >= max(3, min_quadratic), p1, np.where(n_used >= 2, lin, np.nan))
        p2 = np.where(n_used >= 3, p2, np.nan)
    d1[rest] = p1 / scale_s
    d2[rest] = 2.0 * p2 / (scale_s * scale_s)
    count[rest] = n_used
    return d1, d2, count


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
