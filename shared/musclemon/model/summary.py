"""Sets, repetitions and concentric/eccentric phases; Table-2 statistics per set and per repetition.

A causal, stateful :class:`Segmenter` per bed consumes batches of per-sample records and returns the
``musclemon.v2.RepetitionSummary`` / ``SetSummary`` messages that completed in the batch.

Definitions (docs/muscle-model.md, "Summaries"):

- **Set**: starts at the first sample with the band under tension (|F| > ``tension_threshold_n``) after
  a rest, and its summary begins at the last sample of the bottom plateau before that (up to
  ``PREROLL_S`` earlier, so the first repetition starts like every later one); it ends when the band has
  been slack for ``rest_s``. Its end time is the end of its last
  repetition; a set without a complete repetition is dropped (counted in ``Segmenter.dropped_sets``).
- **Repetition**: from a valley of θ over a peak to the next valley, valleys and peaks confirmed by a
  hysteresis of ``hysteresis_rad`` (or, for a valley, by the band going slack: |F| ≤
  ``tension_threshold_n``), with at least ``min_rom_rad`` up and down. It starts at the last sample
  within ``plateau_tol_rad`` of the bottom before the peak (pauses at the bottom are not part of it) and
  ends at the first sample within ``plateau_tol_rad`` of the valley — or where the band went slack.
- **Phases**: concentric from the repetition's start to the first sample within ``plateau_tol_rad`` of
  its peak (θ rising, flexors shortening; a hold at the top with tremor does not move it), eccentric
  from there to the repetition's end.
- **Velocity loss**: ``100 (1 − ω̄ / ω̄_best)`` with ω̄ the mean concentric angular velocity and
  ω̄_best the highest of the set so far (González-Badillo & Sánchez-Medina 2011, the paper's ref. 36).
- **Muscle-level velocity loss**: the same rule (:func:`velocity_loss_pct`) over v̄_BRA, the mean
  brachialis fibre shortening velocity of the concentric phase (eq. 9, + shortening), against the
  highest of the set so far (docs/adr/0094-set-end-cues.md).

Table 2's sign convention: elongation along the rope or the path is positive, so forces (which pull
towards shortening) are negative, a length change is the signed extreme of ``l − l(start)``, and work is
the signed extreme of the running sum of ``F·dl`` (rope) or ``∫ (F_A + F_P) v_m dt`` (fibres); the
concentric and eccentric parts of the sum and the net sum are reported as well.

References
----------
González-Badillo & Sánchez-Medina (2011), Int J Sports Med 32:340, doi:10.1055/s-0031-1271788.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numba
import numpy as np

from musclemon.messages import musclemon_pb2 as pb

GROUPS: dict[int, tuple[str, ...]] = {1: ("BICs", "BICl"), 2: ("TRClg", "TRClt", "TRCm"), 3: ("BRD",), 4: ("BRA",)}
"""Fig. 13's muscle groups (1 BIC, 2 TRC, 3 BRD, 4 BRA)."""

RECORD_FIELDS = ("t_device_ns", "theta_rad", "omega_rad_s", "rope_force_n", "band_length_m")
MUSCLE_FIELDS = ("force_n", "fiber_length_m", "fiber_velocity_m_s", "power_w")
PREROLL_S = 2.0
"""Idle samples kept before a set opens: the set (and its first repetition) begins on the bottom plateau
they contain, not at the first sample above the tension threshold."""


@dataclass(frozen=True)
class SegmenterOptions:
    """Thresholds of the segmentation (SI)."""

    tension_threshold_n: float = 1.0
    min_rom_rad: float = math.radians(15.0)
    hysteresis_rad: float = math.radians(3.0)
    rest_s: float = 10.0
    plateau_tol_rad: float = math.radians(0.5)
    max_set_s: float = 900.0


@dataclass
class Records:
    """Per-sample inputs of the segmenter; (n,) arrays and (n, m) muscle arrays (NaN where unknown)."""

    t_device_ns: np.ndarray
    theta_rad: np.ndarray
    omega_rad_s: np.ndarray
    rope_force_n: np.ndarray
    band_length_m: np.ndarray
    force_n: np.ndarray
    fiber_length_m: np.ndarray
    fiber_velocity_m_s: np.ndarray
    power_w: np.ndarray

    def __len__(self) -> int:
        return int(self.t_device_ns.shape[0])

    def slice(self, a: int, b: int) -> Records:
        if a == 0 and b >= len(self):
            return self  # the same arrays a full slice would view
        return Records(**{k: getattr(self, k)[a:b] for k in (*RECORD_FIELDS, *MUSCLE_FIELDS)})

    @staticmethod
    def concat(parts: list[Records]) -> Records:
        if len(parts) == 1:
            return parts[0]
        return Records(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in (*RECORD_FIELDS, *MUSCLE_FIELDS)})


# ---- statistics of a span ------------------------------------------------------------------------------


def velocity_loss_pct(mean: float, best: float) -> float:
    """Velocity loss ``100 (1 − mean / best)``, %, never negative; 0 when ``best`` is not positive.

    The one rule for both measures of a repetition: mean concentric elbow ω against the set's best
    (body level), and mean concentric brachialis shortening velocity against the set's best (muscle
    level); the module's References.
    """
    if not best > 0 or not math.isfinite(mean):
        return 0.0
    return max(100.0 * (1.0 - mean / best), 0.0)


def _signed_extremes(x: np.ndarray) -> np.ndarray:
    """Per column of (n, m) ``x``: the value of largest magnitude, with its sign (0 for an empty or
    all-NaN column)."""
    if x.shape[0] == 0:
        return np.zeros(x.shape[1])
    xi = np.where(np.isfinite(x), x, 0.0)
    return xi[np.argmax(np.abs(xi), axis=0), np.arange(x.shape[1])] + 0.0


def _increments(values: np.ndarray, length_or_time: np.ndarray, *, rope: bool) -> np.ndarray:
    """Per-sample increments of Table 2's work, sample k from k−1 to k (first = 0); NaNs give 0."""
    if rope:
        # −F·dL: force (magnitude) pulls towards shortening; elongation positive
        inc = -0.5 * (values[1:] + values[:-1]) * np.diff(length_or_time, axis=0)
    else:
        # ∫ P dt with P = (F_A + F_P) v_m ; length_or_time is t in s
        dt = np.diff(length_or_time)
        inc = 0.5 * (values[1:] + values[:-1]) * (dt[:, None] if values.ndim == 2 else dt)
    inc = np.where(np.isfinite(inc), inc, 0.0)
    pad = np.zeros((1, *inc.shape[1:]))
    return np.concatenate([pad, inc])


def load_stats(rec: Records, names: tuple[str, ...], peak_index: int | None) -> list[pb.LoadStats]:
    """Table-2 statistics of a span: the rope first, then each muscle (signs as Table 2).

    ``peak_index`` splits the span into concentric (samples ≤ peak) and eccentric parts; None (a whole set)
    attributes each increment by the sign of ω instead.
    """
    n = len(rec)
    t_s = rec.t_device_ns.astype(float) * 1e-9
    conc = np.nan_to_num(rec.omega_rad_s) > 0 if peak_index is None else np.arange(n) <= peak_index
    f = rec.rope_force_n
    # the rope is the first column, each muscle one more
    inc = np.column_stack([_increments(f, rec.band_length_m, rope=True), _increments(rec.power_w, t_s, rope=False)])
    length = np.column_stack([rec.band_length_m, rec.fiber_length_m])
    force = np.column_stack([f, rec.force_n])
    return _stats(("rope", *names), inc, length, force, conc)


def _stats(
    names: tuple[str, ...], inc: np.ndarray, length: np.ndarray, force: np.ndarray, conc: np.ndarray
) -> list[pb.LoadStats]:
    """Table-2 statistics of each column of (n, m) work increments, lengths and forces (one per name)."""
    n, m = inc.shape
    work = _signed_extremes(np.cumsum(inc, axis=0))
    have = np.isfinite(length)
    ref = np.where(have.any(axis=0), length[np.argmax(have, axis=0), np.arange(m)] if n else np.nan, np.nan)
    change = _signed_extremes(length - ref)  # from the first finite length on
    # sums along the rows of contiguous (m, ·) arrays: numpy's pairwise sum, as over each column alone
    inc_t = np.ascontiguousarray(inc.T)
    net = inc_t.sum(axis=1)
    concentric = np.ascontiguousarray(inc_t[:, conc]).sum(axis=1)
    eccentric = np.ascontiguousarray(inc_t[:, ~conc]).sum(axis=1)
    fin = np.isfinite(force)
    if n and fin.all():
        force_t = np.ascontiguousarray(force.T)
        mean_f, max_f = (-force_t.mean(axis=1) + 0.0).tolist(), (-force_t.max(axis=1) + 0.0).tolist()
    else:  # the finite forces of each column
        cols = [force[fin[:, j], j] for j in range(m)]
        mean_f = [-float(x.mean()) + 0.0 if x.size else 0.0 for x in cols]
        max_f = [-float(x.max()) + 0.0 if x.size else 0.0 for x in cols]
    return [
        pb.LoadStats(
            name=name,
            work_j=w,
            max_length_change_m=dl,
            mean_force_n=mf,
            max_force_n=xf,
            concentric_work_j=c,
            eccentric_work_j=e,
            net_work_j=t,
        )
        for name, w, dl, mf, xf, c, e, t in zip(
            names,
            work.tolist(),
            change.tolist(),
            mean_f,
            max_f,
            (concentric + 0.0).tolist(),
            (eccentric + 0.0).tolist(),
            (net + 0.0).tolist(),
            strict=True,
        )
    ]


def group_velocities(rec: Records, names: tuple[str, ...]) -> list[pb.GroupVelocity]:
    """Fig. 13: per group, the mean over the span of the group-mean fibre velocity and its peak (+ shortening)."""
    out = []
    for g, members in GROUPS.items():
        cols = [names.index(m) for m in members if m in names]
        if not cols:
            continue
        v = rec.fiber_velocity_m_s[:, cols]
        gm = v.mean(axis=1)
        gm = gm[np.isfinite(gm)]
        out.append(
            pb.GroupVelocity(
                group=g,
                mean_fiber_velocity_m_s=float(gm.mean()) if gm.size else 0.0,
                peak_shortening_velocity_m_s=float(max(gm.max(), 0.0)) if gm.size else 0.0,
            )
        )
    return out


# ---- the segmenter ---------------------------------------------------------------------------------------


_BUFFER_FIELDS = (*RECORD_FIELDS, *MUSCLE_FIELDS)
# _Columns.append and .records rely on this order being Records' own
assert tuple(f.name for f in fields(Records)) == _BUFFER_FIELDS


class _Columns:
    """Samples in growable buffers (capacity doubles), one per field of _BUFFER_FIELDS in that order (a
    list: fewer lookups per append than a dict), plus ``extra`` float columns; the samples kept are
    ``start:length``. Appending a batch costs the batch and reading the samples so far costs nothing: a
    repetition closing late in a long set does not copy the whole set again (it did: milliseconds per
    repetition, growing with the set)."""

    __slots__ = ("_buf", "extra", "length", "start")

    def __init__(self, extra: int = 0) -> None:
        self._buf: list[np.ndarray] = []
        self.extra = extra
        self.start = 0
        self.length = 0

    def append(self, part: Records, a: int, b: int, *extra: np.ndarray) -> None:
        """Append samples ``a:b`` of ``part`` (and of the ``extra`` (n,) arrays)."""
        buf = self._buf
        if not buf or self.length + b - a > buf[0].shape[0]:
            self._grow(part, b - a)
            buf = self._buf
        lo = self.length
        end = lo + b - a
        if a != 0 or b != part.t_device_ns.shape[0]:
            part = part.slice(a, b)
            extra = tuple(x[a:b] for x in extra)
        # one compiled call for the nine fields (unrolled: this runs for every batch of every bed in a set)
        _copy_fields(
            *buf[:9],
            part.t_device_ns,
            part.theta_rad,
            part.omega_rad_s,
            part.rope_force_n,
            part.band_length_m,
            part.force_n,
            part.fiber_length_m,
            part.fiber_velocity_m_s,
            part.power_w,
            lo,
        )
        for j, x in enumerate(extra):
            buf[9 + j][lo:end] = x
        self.length = end

    def _grow(self, part: Records, more: int) -> None:
        """Room for ``more`` samples; the kept ones move to the front (so a window that drops its old
        samples does not grow without end), within the buffers while they have room (their memory is
        touched already: new buffers cost a page fault every few batches)."""
        lo, n = self.start, self.length - self.start
        old = self._buf
        if old and n + more <= old[0].shape[0]:
            for b in old:
                b[:n] = b[lo : lo + n]
            self.start, self.length = 0, n
            return
        cap = max(1024, 2 * (n + more))
        srcs = [getattr(part, k) for k in _BUFFER_FIELDS] + [part.theta_rad] * self.extra
        grown = []
        for j, src in enumerate(srcs):
            new = np.empty((cap, *src.shape[1:]), dtype=np.float64 if j >= 9 else src.dtype)
            if old:
                new[:n] = old[j][lo : lo + n]
            grown.append(new)
        self._buf = grown
        self.start, self.length = 0, n

    def clear(self) -> None:
        """No samples (the buffers stay, for the next set)."""
        self.start = self.length = 0

    @property
    def capacity(self) -> int:
        return self._buf[0].shape[0] if self._buf else 0

    def column(self, j: int) -> np.ndarray:
        return self._buf[j][self.start : self.length]

    def records(self) -> Records:
        """The samples kept, as views of the buffers: later appends write beyond them, but a clear (the
        next set) or a move to the front (a window) writes over them."""
        a, n = self.start, self.length
        return Records(*[b[a:n] for b in self._buf[:9]])


@dataclass
class _SetState:
    """One open set: its samples and its repetitions. Where its scan stands (looking for a peak or a
    valley, the pending repetition) is in the segmenter's state arrays (:func:`_advance`)."""

    index: int
    start_ns: int
    samples: _Columns = field(default_factory=_Columns)
    reps: list[pb.RepetitionSummary] = field(default_factory=list)
    rep_spans: list[tuple[int, int]] = field(default_factory=list)
    best_mean_omega: float = 0.0
    best_mean_bra_velocity: float = 0.0

    @property
    def length(self) -> int:
        return self.samples.length

    def records(self) -> Records:
        return self.samples.records()


_SPARE_SAMPLES = 1 << 12
"""A closed set's buffers are kept for the next one up to this capacity (samples; at 100 Hz, 41 s, about 1 MB):
a short set's buffers are reused, a long set's memory goes back (a ward of beds would otherwise each hold their
longest set's)."""

# the segmenter's scan state, shared with _advance: integers (indices are in the open set's buffer) ...
_MODE, _LAST_TENSE, _MAX_END, _REST, _START, _PEAK, _VALLEY, _OFF = range(8)
# ... and floats
_LAST_THETA, _PEAK_THETA, _VALLEY_THETA, _THRESHOLD, _HYSTERESIS = range(5)
_IDLE, _FIND_PEAK, _FIND_VALLEY = 0, 1, 2  # modes
_NONE, _OPEN, _CLOSE, _VALLEY_FOUND = 0, 1, 2, 3  # events where _advance stops


class Segmenter:
    """Causal set/repetition segmentation and summaries for one bed.

    Parameters
    ----------
    names : muscle names (columns of the muscle arrays).
    options : thresholds.
    """

    def __init__(self, names: tuple[str, ...], options: SegmenterOptions | None = None) -> None:
        self.names = tuple(names)
        self.opt = options or SegmenterOptions()
        self._bra_column = self.names.index("BRA") if "BRA" in self.names else None
        self._set: _SetState | None = None
        self._next_set_index = 0
        self._ist = np.zeros(8, np.int64)
        self._ist[_REST] = int(self.opt.rest_s * 1e9)
        self._fst = np.zeros(5)
        self._fst[_LAST_THETA] = math.nan
        self._fst[_THRESHOLD] = self.opt.tension_threshold_n
        self._fst[_HYSTERESIS] = self.opt.hysteresis_rad
        # the last PREROLL_S of samples outside a set, with their forward-filled angles (column 9)
        self._idle = _Columns(extra=1)
        self._spare: _Columns | None = None  # the last set's buffers
        self.dropped_sets = 0

    @property
    def in_set(self) -> bool:
        return self._set is not None

    def number_after(self, previous: Segmenter) -> None:
        """Number the sets from after ``previous``'s (the bed's segmenter this one replaces), so that a
        session's sets are numbered on across a new setup."""
        self._next_set_index = max(self._next_set_index, previous._next_set_index)

    def feed(self, rec: Records) -> tuple[np.ndarray, list]:
        """Consume a batch; return (set-start mask (n,), completed summaries in order).

        Summaries are ``pb.RepetitionSummary`` and ``pb.SetSummary`` messages.
        """
        n = len(rec)
        starts = np.zeros(n, dtype=bool)
        out: list = []
        if n == 0:
            return starts, out
        t_ns = np.ascontiguousarray(rec.t_device_ns, np.int64)
        theta = np.ascontiguousarray(rec.theta_rad, np.float64)
        force = np.ascontiguousarray(rec.rope_force_n, np.float64)
        filled = np.empty(n)  # θ forward-filled with the last finite angle (NaN before the first one)
        ist = self._ist
        s = self._set
        if s is not None:
            ist[_OFF] = s.length
            s.samples.append(rec, 0, n)
        i = 0
        while True:
            event, k, nxt = _advance(t_ns, theta, force, i, filled, ist, self._fst, False)
            if event == _VALLEY_FOUND:
                self._close_rep(out)
                i = nxt
            elif event == _CLOSE:
                s = self._set
                assert s is not None
                s.samples.length = int(ist[_OFF]) + k  # the rest of the batch is not the set's
                self._close_set(out, int(t_ns[k]))
                i = k
            elif event == _OPEN:
                self._remember_idle(rec, filled, i, k)
                self._open_set(int(t_ns[k]))
                starts[k] = True
                self._preroll(out)
                s = self._set
                assert s is not None
                ist[_OFF] = s.length - k
                s.samples.append(rec, k, n)
                i = k
            else:
                if self._set is None:
                    self._remember_idle(rec, filled, i, n)
                return starts, out

    def flush(self) -> list:
        """End of stream: close the open set (and its pending repetition)."""
        out: list = []
        s = self._set
        if s is not None:
            self._close_set(out, int(s.records().t_device_ns[-1]) if s.length else s.start_ns)
        return out

    # ---- internals ----

    def _remember_idle(self, rec: Records, filled: np.ndarray, a: int, b: int) -> None:
        """Samples ``a:b`` of the batch are outside a set: keep the last PREROLL_S of them."""
        if b <= a:
            return
        idle = self._idle
        idle.append(rec, a, b, filled)
        t = idle.column(0)
        idle.start += int(np.argmax(t >= t[-1] - int(PREROLL_S * 1e9)))

    def _preroll(self, out: list) -> None:
        """Open the set with the idle samples since the arm left the bottom plateau (they start its first
        repetition; the band is slack over them and the set cannot end there)."""
        idle = self._idle
        if idle.length == idle.start:
            return
        rec, theta = idle.records(), idle.column(9)
        idle.start = idle.length = 0
        if not np.isfinite(theta).any():
            return
        low = float(np.nanmin(theta))
        k = int(np.flatnonzero(theta <= low + self.opt.plateau_tol_rad)[-1])
        s = self._set
        assert s is not None
        theta = np.ascontiguousarray(theta[k:])
        s.samples.append(rec, k, len(rec))
        ist = self._ist
        ist[_OFF] = -k
        i = 0
        while True:
            event, _, i = _advance(rec.t_device_ns[k:], theta, theta, i, theta, ist, self._fst, True)
            if event != _VALLEY_FOUND:
                return
            self._close_rep(out)

    def _open_set(self, t_ns: int) -> None:
        samples, self._spare = self._spare or _Columns(), None
        self._set = _SetState(index=self._next_set_index, start_ns=t_ns, samples=samples)
        self._next_set_index += 1
        ist, fst = self._ist, self._fst
        ist[_MODE] = _FIND_PEAK
        ist[_LAST_TENSE] = t_ns
        ist[_MAX_END] = t_ns + int(self.opt.max_set_s * 1e9)
        ist[_START] = ist[_PEAK] = 0
        fst[_PEAK_THETA] = -math.inf

    def _close_rep(self, out: list) -> None:
        """A valley is confirmed: close the pending repetition if it qualifies, and start the next one.

        Decided on the set's buffer, so batch boundaries never move a repetition's start.
        """
        s = self._set
        assert s is not None
        ist, fst = self._ist, self._fst
        p_start, p_peak, p_valley = int(ist[_START]), int(ist[_PEAK]), int(ist[_VALLEY])
        peak_theta, valley_theta = float(fst[_PEAK_THETA]), float(fst[_VALLEY_THETA])
        th = s.samples.column(1)
        down = peak_theta - valley_theta
        before = th[p_start : p_peak + 1]
        low = float(np.nanmin(before)) if np.isfinite(before).any() else peak_theta
        ist[_MODE] = _FIND_PEAK
        if down < self.opt.min_rom_rad and valley_theta >= low:
            return  # a small dip on the way up: the same repetition goes on
        if p_peak > p_start and p_valley > p_peak and peak_theta - low >= self.opt.min_rom_rad:
            # it starts at the last sample of the bottom plateau (pauses at the bottom are not part of it)
            tol = self.opt.plateau_tol_rad
            start = p_start + int(np.flatnonzero(before <= low + tol)[-1])
            # the phases turn where θ first comes within the plateau tolerance of the peak / the valley
            # (a hold with tremor at the top must not move the turn around)
            peak = start + int(np.flatnonzero(th[start : p_peak + 1] >= peak_theta - tol)[0])
            after = th[p_peak : p_valley + 1]
            end = p_peak + int(np.flatnonzero(after <= valley_theta + tol)[0])
            rep = self._rep_summary(s.records(), start, peak, end)
            s.reps.append(rep)
            s.rep_spans.append((start, end))
            out.append(rep)
        ist[_START] = ist[_PEAK] = p_valley
        fst[_PEAK_THETA] = valley_theta

    def _rep_summary(self, rec: Records, a: int, peak: int, b: int) -> pb.RepetitionSummary:
        s = self._set
        assert s is not None
        span = rec.slice(a, b + 1)
        t_s = span.t_device_ns.astype(float) * 1e-9
        th, om, f = span.theta_rad, span.omega_rad_s, span.rope_force_n
        k_peak = peak - a
        conc = om[: k_peak + 1]
        conc = conc[np.isfinite(conc)]
        mean_conc = float(conc.mean()) if conc.size else 0.0
        s.best_mean_omega = max(s.best_mean_omega, mean_conc)
        bra = self._bra_column
        v_bra = span.fiber_velocity_m_s[: k_peak + 1, bra] if bra is not None else np.zeros(0)
        v_bra = v_bra[np.isfinite(v_bra)]
        mean_bra = float(v_bra.mean()) if v_bra.size else 0.0
        s.best_mean_bra_velocity = max(s.best_mean_bra_velocity, mean_bra)
        dt = np.diff(t_s)
        taut = np.nan_to_num(f) > self.opt.tension_threshold_n
        tense = taut[1:] | taut[:-1]
        fin_f = f[np.isfinite(f)]
        lo, hi = float(np.nanmin(th)), float(np.nanmax(th))
        return pb.RepetitionSummary(
            set_index=s.index,
            rep_index=len(s.reps),
            t_start_device_ns=int(span.t_device_ns[0]),
            t_end_device_ns=int(span.t_device_ns[-1]),
            range_of_motion_rad=hi - lo,
            peak_concentric_omega_rad_s=float(conc.max()) if conc.size else 0.0,
            mean_concentric_omega_rad_s=mean_conc,
            velocity_loss_pct=velocity_loss_pct(mean_conc, s.best_mean_omega),
            time_under_tension_s=float(dt[tense].sum()),
            peak_rope_force_n=float(fin_f.max()) if fin_f.size else 0.0,
            concentric_duration_s=float(t_s[k_peak] - t_s[0]),
            eccentric_duration_s=float(t_s[-1] - t_s[k_peak]),
            loads=load_stats(span, self.names, k_peak),
            theta_min_rad=lo,
            theta_max_rad=hi,
            mean_rope_force_n=float(fin_f.mean()) if fin_f.size else 0.0,
            mean_concentric_bra_velocity_m_s=mean_bra,
            bra_velocity_loss_pct=velocity_loss_pct(mean_bra, s.best_mean_bra_velocity),
        )

    def _close_set(self, out: list, t_closed_ns: int) -> None:
        """Close the open set at device time ``t_closed_ns`` (the sample that ended it)."""
        s = self._set
        assert s is not None
        self._set = None
        if self._ist[_MODE] == _FIND_VALLEY and self._ist[_VALLEY] >= 0:
            self._set = s  # close the pending repetition at its lowest point so far
            self._close_rep(out)
            self._set = None
        self._ist[_MODE] = _IDLE
        if not s.reps:
            self.dropped_sets += 1
            self._keep_buffers(s)
            return
        rec = s.records()
        end = s.rep_spans[-1][1]
        span = rec.slice(0, end + 1)
        om = span.omega_rad_s[np.isfinite(span.omega_rad_s)]
        out.append(
            pb.SetSummary(
                set_index=s.index,
                t_start_device_ns=int(span.t_device_ns[0]),
                t_end_device_ns=int(span.t_device_ns[-1]),
                repetitions=len(s.reps),
                loads=load_stats(span, self.names, None),
                groups=group_velocities(span, self.names),
                peak_omega_rad_s=float(om.max()) if om.size else 0.0,
                max_velocity_loss_pct=max(r.velocity_loss_pct for r in s.reps),
                t_closed_device_ns=t_closed_ns,
            )
        )
        self._keep_buffers(s)

    def _keep_buffers(self, s: _SetState) -> None:
        """The closed set's buffers serve the next set, unless they grew beyond _SPARE_SAMPLES."""
        if s.samples.capacity <= _SPARE_SAMPLES:
            s.samples.clear()
            self._spare = s.samples


@numba.njit(cache=True)
def _copy_fields(b0, b1, b2, b3, b4, b5, b6, b7, b8, s0, s1, s2, s3, s4, s5, s6, s7, s8, lo):  # pragma: no cover
    """``b*[lo:lo + n] = s*`` for the nine fields of a Records (one call instead of nine copies)."""
    end = lo + s0.shape[0]
    b0[lo:end] = s0
    b1[lo:end] = s1
    b2[lo:end] = s2
    b3[lo:end] = s3
    b4[lo:end] = s4
    b5[lo:end] = s5
    b6[lo:end] = s6
    b7[lo:end] = s7
    b8[lo:end] = s8


@numba.njit(cache=True)
def _advance(t_ns, theta, force, i, filled, ist, fst, preroll):  # pragma: no cover - compiled
    """Scan a batch from sample ``i`` until something needs the segmenter; return (event, k, next).

    Per sample ``k``: θ forward-filled (into ``filled``), the band tense if |F| > the threshold (a NaN
    force is not tension); outside a set, the first tense sample opens one (``_OPEN`` at k); in a set,
    the first sample ``rest_ns`` or more after the last tense one, or at the set's longest end, closes
    it (``_CLOSE`` at k, not part of the set); else the scan for the pending repetition's peak and valley
    goes on. A peak is confirmed when θ falls ``hysteresis_rad`` below the highest angle so far, a valley
    when θ rises as much above the lowest since the peak (before the rising sample) or the band goes
    slack (at that sample): ``_VALLEY_FOUND`` at k, the scan to go on from ``next``. A valley confirmed
    by a rise at the very sample the valley scan began with is gone on from past that sample. An angle
    that is not finite (only before the first finite one of the stream) fails every comparison and so is
    passed over. ``preroll``: ``theta`` is already filled, the band slack and the set cannot end.
    The state (``ist``, ``fst``: the segmenter's) is updated up to the sample of the event."""
    n = theta.shape[0]
    mode = ist[_MODE]
    last_tense = ist[_LAST_TENSE]
    max_end, rest, off = ist[_MAX_END], ist[_REST], ist[_OFF]
    peak, valley = ist[_PEAK], ist[_VALLEY]
    last = fst[_LAST_THETA]
    peak_theta, valley_theta = fst[_PEAK_THETA], fst[_VALLEY_THETA]
    thr, h = fst[_THRESHOLD], fst[_HYSTERESIS]
    v_from = i  # where the valley scan began
    event, k, nxt = _NONE, n, n
    for k in range(i, n):
        x = theta[k]
        tense = False
        if not preroll:
            if math.isfinite(x):
                last = x
            else:
                x = last
            filled[k] = x
            tense = force[k] > thr
        if mode == _IDLE:
            if tense:
                event = _OPEN
                break
            continue
        if not preroll:
            t = t_ns[k]
            if tense and t > last_tense:
                last_tense = t
            if t - last_tense >= rest or t >= max_end:
                event = _CLOSE
                break
        if mode == _FIND_PEAK:
            if x > peak_theta:
                peak_theta = x
                peak = k + off
            elif x < peak_theta - h:
                mode = _FIND_VALLEY
                valley_theta = math.inf
                valley = -1
                v_from = k
        if mode == _FIND_VALLEY:
            if not tense:
                if x < valley_theta:
                    valley_theta = x
                    valley = k + off
                event, nxt = _VALLEY_FOUND, k + 1
                break
            if x > valley_theta + h:
                event, nxt = _VALLEY_FOUND, max(k, v_from + 1)
                break
            if x < valley_theta:
                valley_theta = x
                valley = k + off
    else:
        k = n
    ist[_MODE] = mode
    ist[_LAST_TENSE] = last_tense
    ist[_PEAK], ist[_VALLEY] = peak, valley
    fst[_LAST_THETA] = last
    fst[_PEAK_THETA], fst[_VALLEY_THETA] = peak_theta, valley_theta
    return event, k, nxt
