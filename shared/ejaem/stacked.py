"""The live EJAEM of several beds' batches in one vectorized pass (the estimator's round).

:meth:`EjaemStream.process <musclemon.ejaem.stream.EjaemStream.process>` of a steady 10-sample batch
(warm-up over, in order, no gap, every sample taut and in range, or every sample slack after a slack
one: ``EjaemStream._steady``) is about thirty numpy calls on 10-element arrays, so a ward of beds spends
its EJAEM time on call overhead. :func:`process_many` stacks the rows of every bed of a round whose batch
takes that path into one problem, each row carrying its own bed's constants (thresholds, band
polynomial, L0, the angle solver's k, R and θ*, the geometry's L1, S1, H), and runs the operations of
``_steady``, ``_fast``, :func:`~musclemon.ejaem.derivative.endpoint_on_grid` and
:meth:`~musclemon.ejaem.stream.EjaemStream.assemble` in the same order. A bed is stacked with the
beds of its derivative window length (the beds of one rate); any other bed, and any bed whose batch
fails one of the checks, is processed alone by its own ``process``, as before.

Why the bits are the same as alone (tests/test_ejaem_stacked.py checks them byte for byte):

- every float operation is element-wise (IEEE +, −, ×, ÷ of the same two operands, correctly rounded;
  ``a × b`` and ``b × a`` are the same number) or a reduction along one row of a C-ordered
  (sample, window) array laid out exactly as the bed's own ``(k, N)`` array, so numpy sums each row in
  the same order; per-row constants are ``np.repeat`` of the bed's Python floats (the same values);
- ``np.arccos``, ``np.sin`` and ``np.cos`` get contiguous float64 arrays, as alone; their value for an
  element does not depend on its position in the array;
- band polynomials of lower degree are zero-padded to the round's highest degree. Forces there are
  positive and finite (> slack threshold ≥ 0, ≤ the calibrated maximum), so each leading step
  ``0 × F + 0`` is +0 and the first real one gives ``+0 × F + c_d = c_d``, then ``c_d × F + c_{d−1}``,
  … exactly as the unpadded Horner. Only the sign of a zero can differ (a coefficient −0.0, which
  makes ``−0 × F = −0``) and it vanishes in ``L0 + ΔL`` (L0 > 0);
- the checks that decide the path (per-sample min/max of ``_steady`` and ``endpoint_on_grid``) are
  the same comparisons made row by row and reduced per bed (``np.logical_and.reduceat``); NaN fails
  them as it fails ``min``/``max`` comparisons;
- no state is touched until the whole pass has succeeded; a refused bed (or every bed, if the pass
  raises) is then processed alone from the state it had, so it does exactly what it did before.

Per-round work that does not depend on the samples is cached: each stream's row of constants (weakly
keyed by the stream; a stream's setup, band, solver and thresholds are fixed at its construction) and
the index arrays of a round's composition (window length and batch sizes). Batches that are not steady
(warm-up, a slack↔taut change, any fault) still cost their own ``process``; in a simulated ward about
one batch in ten.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence

import numpy as np

from musclemon.ejaem.derivative import GRID_TOL, _grid
from musclemon.ejaem.geometry import MAX_ANGLE_RAD
from musclemon.ejaem.stream import SLACK, EjaemResult, EjaemStream

BatchIn = tuple[np.ndarray, np.ndarray, np.ndarray, "np.ndarray | None"]
"""(seq, t_device_ns, force_n, gap_before) of one batch, as :meth:`EjaemStream.process` takes them."""

_MIN_STACK = 2  # a bed alone is cheaper through its own process

_Ready = tuple[np.ndarray, np.ndarray, np.ndarray]  # (seq uint64, t int64 ns, force float N) of a steady batch


def process_many(streams: Sequence[EjaemStream], batches: Sequence[BatchIn]) -> list[EjaemResult | Exception]:
    """``[stream.process(*batch) for each bed]``, bit for bit and with the same stream states, in one pass
    for the beds whose batch takes the steady path.

    Parameters
    ----------
    streams : the beds' EJAEM streams. A stream listed more than once has each of its batches processed
        alone, in order.
    batches : per stream, (seq, t_device_ns, force_n, gap_before) of its batch.

    Returns
    -------
    list
        Per stream its :class:`EjaemResult`, or the exception its ``process`` raised (the others are
        unaffected).

    Raises
    ------
    ValueError
        When there are not as many batches as streams (before any stream is touched).
    """
    if len(streams) != len(batches):
        raise ValueError(f"{len(streams)} streams for {len(batches)} batches")
    out: list[EjaemResult | Exception | None] = [None] * len(streams)
    ids = [id(s) for s in streams]
    repeated = set() if len(set(ids)) == len(ids) else {i for i in ids if ids.count(i) > 1}
    by_window: dict[int, list[tuple[int, _Ready]]] = {}
    for k, (stream, batch) in enumerate(zip(streams, batches, strict=True)):
        if ids[k] in repeated:
            continue
        try:
            ready = _ready(stream, batch)
        except Exception:  # a malformed batch: its own process raises the error it always did
            ready = None
        if ready is not None:
            by_window.setdefault(stream.n_window, []).append((k, ready))
    for members in by_window.values():
        if len(members) < _MIN_STACK:
            continue
        try:
            results = _stacked([streams[k] for k, _ in members], [r for _, r in members])
        except Exception:  # nothing was committed: each bed alone below, where its error belongs
            continue
        for (k, _), res in zip(members, results, strict=True):
            out[k] = res
    for k, (stream, batch) in enumerate(zip(streams, batches, strict=True)):
        if out[k] is None:
            seq, t_ns, force, gap = batch
            try:
                out[k] = stream.process(seq, t_ns, force, gap)
            except Exception as exc:  # this bed's failure only
                out[k] = exc
    return out  # type: ignore[return-value]


def _ready(stream: EjaemStream, batch: BatchIn) -> _Ready | None:
    """The batch as ``process`` converts it, when ``process`` would try ``_steady`` on it and the stacked
    pass can do what ``_steady`` does; None otherwise (the bed goes alone)."""
    if stream._pending_restart or stream._seg_count < stream.n_window or stream._last_t is None:
        return None
    seq_in, t_in, f_in, gap = batch
    seq = np.asarray(seq_in, dtype=np.uint64)
    t = np.asarray(t_in, dtype=np.int64)
    f = np.asarray(f_in, dtype=float)
    n = f.shape[0] if f.ndim == 1 else 0
    if n == 0 or seq.shape != f.shape or t.shape != f.shape:
        return None
    if gap is not None:
        gb = np.asarray(gap, dtype=bool)
        if gb.shape != f.shape or gb.any():
            return None
    if not stream._steady_follows(seq, t):
        return None
    if len(stream._hist_t) != stream.n_window - 1:  # _fast's windows start in the history
        return None
    n_coef = len(stream.band._c)
    if not stream._last_slack and not (2 <= n_coef <= _MAX_COEFS):  # _steady refuses a constant band
        return None
    return seq, t, f


_MAX_COEFS = 7  # band polynomials up to degree 6 (bedsetup's fit_degree range) are stacked
# columns of a constants row, after the three force limits (see _constants)
_L1, _S1, _H, _L0, _K, _R, _THETA_STAR, _THETA0, _COEF = range(3, 12)
_CONSTANTS: weakref.WeakKeyDictionary[EjaemStream, tuple[np.ndarray, np.ndarray, int, int]] = (
    weakref.WeakKeyDictionary()
)


def _constants(s: EjaemStream) -> tuple[np.ndarray, np.ndarray, int, int]:
    """A stream's per-row constants (fixed at its construction): its row when taut and when slack, the
    degree of its band polynomial and its gap threshold (ns).

    A row: force limits (low, strict low, high; N), L1, S1, H (m), L0 (m), the solver's k (m²), R (m²)
    and θ* (rad), θ0 (rad), then the band's coefficients (ascending, SI), zero-padded to ``_MAX_COEFS``.
    """
    got = _CONSTANTS.get(s)
    if got is None:
        g, band, solver = s.setup.geometry, s.band, s.solver
        coef = [float(c) for c in band._c] + [0.0] * (_MAX_COEFS - len(band._c))
        rest = (g.l1_m, g.s1_m, g.h_m, band.l0_m, solver._k, solver._r, solver.theta_star_rad, s.theta0_rad, *coef)
        taut = (band.force_min_n, s.slack_force_n, band.force_max_n, *rest)  # slack < F, min ≤ F ≤ max
        slack = (-s.negative_tolerance_n, -math.inf, s.slack_force_n, *rest)  # −tolerance ≤ F ≤ slack
        got = (np.array(taut), np.array(slack), len(band._c) - 1, s._gap_ns)
        _CONSTANTS[s] = got
    return got


_LAYOUTS: dict[tuple[int, tuple[int, ...]], tuple] = {}  # (N − 1, batch sizes) → index arrays


def _layout(hw: int, counts: tuple[int, ...]) -> tuple:
    """Index arrays of a round's composition: row starts (array and list with the end), pair boundaries,
    output positions in the flat history+batch arrays and their (row, window) indices."""
    key = (hw, counts)
    got = _LAYOUTS.get(key)
    if got is None:
        nb = len(counts)
        starts = np.zeros(nb, np.intp)
        np.cumsum(counts[:-1], out=starts[1:])
        n_rows = sum(counts)
        out_pos = np.arange(n_rows) + np.repeat(np.arange(1, nb + 1) * hw, counts)
        offsets = np.arange(-hw, 1)
        bed_of_row = np.repeat(np.arange(nb), counts)
        got = (
            starts,
            [*starts.tolist(), n_rows],
            starts[1:] - 1,
            bed_of_row,
            out_pos,
            out_pos[:, None] + offsets[None, :],
        )
        for a in got:
            if isinstance(a, np.ndarray):
                a.flags.writeable = False  # shared by every round of that composition
        if len(_LAYOUTS) >= 256:  # compositions seen lately; a ward has few
            _LAYOUTS.clear()
        _LAYOUTS[key] = got
    return got


def _stacked(streams: list[EjaemStream], batches: list[_Ready]) -> list[EjaemResult | None]:
    """``_steady`` of each bed (same ``n_window``) over the stacked rows; None for a bed that fails a check."""
    # taut beds first: their angle rows are one slice
    order = sorted(range(len(streams)), key=lambda i: streams[i]._last_slack)  # stable
    if order != list(range(len(streams))):
        got = _stacked_ordered([streams[i] for i in order], [batches[i] for i in order])
        out: list[EjaemResult | None] = [None] * len(streams)
        for i, r in zip(order, got, strict=True):
            out[i] = r
        return out
    return _stacked_ordered(streams, batches)


def _stacked_ordered(streams: list[EjaemStream], batches: list[_Ready]) -> list[EjaemResult | None]:
    """:func:`_stacked` once the taut beds come first."""
    nb = len(streams)
    hw = streams[0].n_window - 1
    counts = tuple(b[2].shape[0] for b in batches)
    starts, bounds, pair_bounds, bed_of_row, out_pos, idx = _layout(hw, counts)
    consts = [_constants(s) for s in streams]
    nt = sum(not s._last_slack for s in streams)
    n_rows = bounds[-1]
    n_taut = bounds[nt]
    # each row its bed's constants (a take of the beds' rows: the same values as np.repeat)
    rows = np.concatenate([c[s._last_slack] for c, s in zip(consts, streams, strict=True)]).reshape(nb, -1)[bed_of_row]
    gap_ns = np.array([c[3] for c in consts], np.int64)[bed_of_row]

    # _steady's checks within each batch, row by row: consecutive seq, time steps in (0, gap], forces
    # taut or slack as the last sample (the limits of the bed's row)
    seq = np.concatenate([b[0] for b in batches])
    t = np.concatenate([b[1] for b in batches])
    f = np.concatenate([b[2] for b in batches])
    row_ok = (f >= rows[:, 0]) & (f > rows[:, 1]) & (f <= rows[:, 2])
    dt = t[1:] - t[:-1]
    pair_ok = (seq[1:] - seq[:-1] == 1) & (dt > 0) & (dt <= gap_ns[1:])
    pair_ok[pair_bounds] = True  # a bed's last row and the next bed's first are no pair
    row_ok[:-1] &= pair_ok
    bed_ok = np.logical_and.reduceat(row_ok, starts)
    if not bed_ok.all():  # rare: stack the others again, without the refused rows (no float work on them)
        keep = np.flatnonzero(bed_ok).tolist()
        out: list[EjaemResult | None] = [None] * nb
        if keep:
            again = _stacked_ordered([streams[i] for i in keep], [batches[i] for i in keep])
            for i, r in zip(keep, again, strict=True):
                out[i] = r
        return out

    # angle(): θ, L of the taut rows (BandModel.length_m's Horner steps, AngleSolver.theta_rad)
    angle_ok = np.ones(nb, bool)
    if nt:
        ft = f[:n_taut]
        top = _COEF + max(c[2] for c in consts[:nt])  # the round's highest power: lower ones padded with 0
        taut = rows[:n_taut]
        length_t = ft * taut[:, top]
        length_t += taut[:, top - 1]
        for j in range(top - 2, _COEF - 1, -1):
            length_t *= ft
            length_t += taut[:, j]
        length_t = taut[:, _L0] + length_t
        ratio = (taut[:, _K] - length_t * length_t) / taut[:, _R]
        t_starts = starts[:nt]
        angle_ok[:nt] = np.logical_and.reduceat((ratio >= -1.0) & (ratio <= 1.0), t_starts)
        if angle_ok.all():
            theta_t = taut[:, _THETA_STAR] + np.arccos(ratio)
        else:
            with np.errstate(invalid="ignore"):  # a refused bed's lengths no angle reaches
                theta_t = taut[:, _THETA_STAR] + np.arccos(ratio)
        angle_ok[:nt] &= ~np.logical_or.reduceat(theta_t > MAX_ANGLE_RAD, t_starts)
        theta, length = theta_t, length_t
    if nt < nb:  # slack rows: θ = θ0, L = L0 (contiguous, as np.full makes them)
        slack = rows[n_taut:]
        theta = np.concatenate((theta_t, slack[:, _THETA0])) if nt else np.ascontiguousarray(slack[:, _THETA0])
        length = np.concatenate((length_t, slack[:, _L0])) if nt else np.ascontiguousarray(slack[:, _L0])
    flags = np.zeros(n_rows, np.uint32)
    flags[n_taut:] = SLACK

    # _fast / endpoint_on_grid: bed k's history and batch are one block of the flat arrays, its output
    # row r at r + (k + 1)(N − 1), its window at that position + offsets (the bed's own (k, N) layout)
    t_all = np.concatenate([a for s, b in zip(streams, batches, strict=True) for a in (s._hist_t, b[1])])
    th_all = np.concatenate(
        [a for k, s in enumerate(streams) for a in (s._hist_theta, theta[bounds[k] : bounds[k + 1]])]
    )
    tau_ns = t_all[idx] - t_all[out_pos][:, None]
    h1, h2, col, o_ref, off_f = _grid(streams[0]._offsets)
    step_ns = tau_ns[:, col] / o_ref
    dev = np.maximum.reduce(np.abs(tau_ns - off_f * step_ns[:, None]), axis=1)
    grid_ok = np.logical_and.reduceat(dev <= GRID_TOL * step_ns, starts)
    dy = th_all[idx] - th_all[out_pos][:, None]
    step_s = step_ns * 1e-9
    omega = np.add.reduce(dy * h1, axis=1) / step_s
    alpha = np.add.reduce(dy * h2, axis=1) / (step_s * step_s)

    # assemble(): dL/dθ · ω and the power, per row with its bed's geometry
    rate = rows[:, _L1] * (rows[:, _S1] * np.sin(theta) - rows[:, _H] * np.cos(theta)) / length * omega
    force = np.maximum(f, 0.0)  # slack rows are never INVALID_INPUT: nothing to set to NaN
    power = -force * rate

    ok = (angle_ok & grid_ok).tolist()
    results: list[EjaemResult | None] = [None] * nb
    advance = []
    for k, s in enumerate(streams):
        if not ok[k]:
            continue  # alone: _fast's local_quadratic fallback, or the general path
        a, b = bounds[k], bounds[k + 1]
        end = b + (k + 1) * hw  # end of the bed's block in t_all / th_all
        r = slice(a, b)
        results[k] = EjaemResult(theta[r], omega[r], alpha[r], length[r], rate[r], force[r], power[r], flags[r])
        advance.append((s, b - a, int(batches[k][1][-1]), t_all[end - hw : end], th_all[end - hw : end]))
    for s, n, last_t, hist_t, hist_theta in advance:  # only now: nothing above changed a stream
        s._advance(n, last_t, hist_t, hist_theta)
    return results
