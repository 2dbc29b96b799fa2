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


def _signed_extreme(x: np.ndarray) -> float:
    """The value of largest magnitude, with its sign (0 for an empty or all-NaN array)."""
    if x.size == 0 or not np.isfinite(x).any():
        return 0.0
    xi = np.where(np.isfinite(x), x, 0.0)
    return float(xi[int(np.argmax(np.abs(xi)))]) + 0.0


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
    out = []
    f = rec.rope_force_n
    inc = _increments(f, rec.band_length_m, rope=True)
    out.append(_stats("rope", inc, rec.band_length_m, f, conc))
    inc_m = _increments(rec.power_w, t_s, rope=False)
    for j, name in enumerate(names):
        out.append(_stats(name, inc_m[:, j], rec.fiber_length_m[:, j], rec.force_n[:, j], conc))
    return out


def _stats(name: str, inc: np.ndarray, length: np.ndarray, force: np.ndarray, conc: np.ndarray) -> pb.LoadStats:
    running = np.cumsum(inc)
    finite = length[np.isfinite(length)]
    change = length - (finite[0] if finite.size else np.nan)
    fin_f = force[np.isfinite(force)]
    return pb.LoadStats(
        name=name,
        work_j=_signed_extreme(running),
        max_length_change_m=_signed_extreme(change),
        mean_force_n=-float(fin_f.mean()) + 0.0 if fin_f.size else 0.0,
        max_force_n=-float(fin_f.max()) + 0.0 if fin_f.size else 0.0,
        concentric_work_j=float(inc[conc].sum()) + 0.0,
        eccentric_work_j=float(inc[~conc].sum()) + 0.0,
        net_work_j=float(inc.sum()) + 0.0,
    )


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


@dataclass
class _Pending:
    start: int  # index (in the set buffer) of the previous valley: the repetition starts at or after it
    peak: int = -1
    peak_theta: float = -math.inf
    valley: int = -1
    valley_theta: float = math.inf


_BUFFER_FIELDS = (*RECORD_FIELDS, *MUSCLE_FIELDS)
# _SetState.append and .records rely on this order being Records' own
assert tuple(f.name for f in fields(Records)) == _BUFFER_FIELDS


@dataclass
class _SetState:
    """One open set. Its samples live in growable buffers (capacity doubles), so appending a batch costs
    the batch and reading the set so far costs nothing: a repetition closing late in a long set does not
    copy the whole set again (it did: milliseconds per repetition, growing with the set)."""

    index: int
    start_ns: int
    # one buffer per field of _BUFFER_FIELDS, in that order (a list: fewer lookups per append than a dict)
    _buf: list[np.ndarray] = field(default_factory=list)
    length: int = 0
    reps: list[pb.RepetitionSummary] = field(default_factory=list)
    rep_spans: list[tuple[int, int]] = field(default_factory=list)
    best_mean_omega: float = 0.0
    best_mean_bra_velocity: float = 0.0
    mode: str = "peak"  # looking for a peak, or for a valley
    pending: _Pending | None = None
    last_tense_ns: int = 0

    def append(self, part: Records) -> None:
        a = self.length
        end = a + part.t_device_ns.shape[0]
        buf = self._buf
        if not buf or end > buf[0].shape[0]:
            cap = max(1024, 2 * end)
            grown = []
            for j, k in enumerate(_BUFFER_FIELDS):
                src = getattr(part, k)
                new = np.empty((cap, *src.shape[1:]), dtype=src.dtype)
                if buf:
                    new[:a] = buf[j][:a]
                grown.append(new)
            self._buf = buf = grown
        # unrolled over _BUFFER_FIELDS: this runs for every batch of every bed in a set
        buf[0][a:end] = part.t_device_ns
        buf[1][a:end] = part.theta_rad
        buf[2][a:end] = part.omega_rad_s
        buf[3][a:end] = part.rope_force_n
        buf[4][a:end] = part.band_length_m
        buf[5][a:end] = part.force_n
        buf[6][a:end] = part.fiber_length_m
        buf[7][a:end] = part.fiber_velocity_m_s
        buf[8][a:end] = part.power_w
        self.length = end

    def records(self) -> Records:
        """The set so far, as views of the buffers (valid after later appends: those write beyond them)."""
        n = self.length
        return Records(*[b[:n] for b in self._buf])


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
        self._last_theta = math.nan
        # the last PREROLL_S of samples outside a set: its parts (the first one from sample _idle_skip on),
        # with their times and forward-filled angles concatenated (materialized only when a set opens)
        self._idle: list[Records] | None = None
        self._idle_skip = 0
        self._idle_t = np.empty(0, np.int64)
        self._idle_theta = np.empty(0)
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
        theta = self._ffill(rec.theta_rad)
        with np.errstate(invalid="ignore"):  # a NaN force is not tension
            tense = np.asarray(rec.rope_force_n, float) > self.opt.tension_threshold_n
        if n == 0:
            return starts, out
        i = 0
        rest_ns = int(self.opt.rest_s * 1e9)
        while i < n:
            if self._set is None:
                nxt = np.flatnonzero(tense[i:])
                j = i + (int(nxt[0]) if nxt.size else n - i)
                self._remember_idle(rec.slice(i, j), theta[i:j])
                if nxt.size == 0:
                    break
                i = j
                self._open_set(int(rec.t_device_ns[i]))
                starts[i] = True
                pre = self._take_preroll()
                if pre is not None:
                    self._append(pre[0], pre[1], np.zeros(len(pre[0]), bool), out)
            s = self._set
            assert s is not None
            # where does this set end inside the batch? first sample slack for rest_s after the last tense one
            stop, last_tense = _set_end(
                rec.t_device_ns, tense, i, s.last_tense_ns, rest_ns, s.start_ns + int(self.opt.max_set_s * 1e9)
            )
            ends = stop < n
            if stop > i:
                self._append(rec.slice(i, stop), theta[i:stop], tense[i:stop], out)
                s.last_tense_ns = last_tense
            if ends:
                self._close_set(out, int(rec.t_device_ns[stop]))
                i = stop
            else:
                i = n
        return starts, out

    def flush(self) -> list:
        """End of stream: close the open set (and its pending repetition)."""
        out: list = []
        s = self._set
        if s is not None:
            self._close_set(out, int(s.records().t_device_ns[-1]) if s.length else s.start_ns)
        return out

    # ---- internals ----

    def _remember_idle(self, part: Records, theta: np.ndarray) -> None:
        if len(part) == 0:
            return
        if self._idle is not None:
            t = np.concatenate([self._idle_t, part.t_device_ns])
            theta = np.concatenate([self._idle_theta, theta])
            self._idle.append(part)
        else:
            t = part.t_device_ns
            self._idle = [part]
            self._idle_skip = 0
        keep = t >= t[-1] - int(PREROLL_S * 1e9)
        k = int(np.argmax(keep))
        self._idle_t = t[k:]
        self._idle_theta = theta[k:]
        skip = self._idle_skip + k
        while skip >= len(self._idle[0]):  # parts entirely before the window go
            skip -= len(self._idle.pop(0))
        self._idle_skip = skip

    def _take_preroll(self) -> tuple[Records, np.ndarray] | None:
        """The idle samples since the arm left the bottom plateau: they start the set's first repetition."""
        if self._idle is None:
            return None
        rec = Records.concat(self._idle)
        part, theta = rec.slice(self._idle_skip, len(rec)), self._idle_theta
        self._idle = None
        if not np.isfinite(theta).any():
            return None
        low = float(np.nanmin(theta))
        k = int(np.flatnonzero(theta <= low + self.opt.plateau_tol_rad)[-1])
        return part.slice(k, len(part)), theta[k:]

    def _ffill(self, theta: np.ndarray) -> np.ndarray:
        """θ forward-filled with the last finite angle (NaN before the first one of the stream)."""
        th = np.asarray(theta, float).copy()
        if not math.isfinite(float(np.add.reduce(th))):  # a finite sum: every angle finite
            bad = ~np.isfinite(th)
            idx = np.where(~bad, np.arange(th.size), -1)
            idx = np.maximum.accumulate(idx)
            th = np.where(idx >= 0, th[np.maximum(idx, 0)], self._last_theta)
        if th.size and np.isfinite(th[-1]):
            self._last_theta = float(th[-1])
        return th

    def _open_set(self, t_ns: int) -> None:
        self._set = _SetState(index=self._next_set_index, start_ns=t_ns, last_tense_ns=t_ns)
        self._next_set_index += 1

    def _append(self, part: Records, theta: np.ndarray, tense: np.ndarray, out: list) -> None:
        """Append a part to the open set and find its peaks and valleys (closing repetitions on the way)."""
        s = self._set
        assert s is not None
        base = s.length
        s.append(part)
        if s.pending is None:
            th0 = float(theta[0]) if np.isfinite(theta[0]) else -math.inf
            s.pending = _Pending(start=base, peak=base, peak_theta=th0)
            s.mode = "peak"
        self._scan(s, base, np.ascontiguousarray(theta, float), np.ascontiguousarray(tense, np.bool_), out)

    def _scan(self, s: _SetState, base: int, theta: np.ndarray, tense: np.ndarray, out: list) -> None:
        """Peaks and valleys of an appended part (``base``: its first index in the set's buffer).

        A peak is confirmed when θ falls ``hysteresis_rad`` below the running maximum, a valley when it
        rises as much above the running minimum or the band goes slack (:func:`_next_peak`,
        :func:`_next_valley`). An angle that is not finite (only before the first finite one of the
        stream: :meth:`_ffill` fills the others) fails every comparison and so is passed over.
        """
        h = self.opt.hysteresis_rad
        j = 0
        n = theta.shape[0]
        while j < n:
            p = s.pending
            assert p is not None
            if s.mode == "peak":
                hit, k_best, best = _next_peak(theta, j, p.peak_theta, h)
                if k_best >= 0:
                    p.peak_theta, p.peak = best, base + k_best
                if hit < 0:
                    break
                j = hit
                s.mode = "valley"
                p.valley_theta, p.valley = math.inf, -1
            else:
                hit, upto, k_best, best = _next_valley(theta, tense, j, p.valley_theta, h)
                if k_best >= 0:
                    p.valley_theta, p.valley = best, base + k_best
                if hit < 0:
                    break
                j = max(upto, j + 1)
                self._close_rep(out)

    def _close_rep(self, out: list) -> None:
        """A valley is confirmed: close the pending repetition if it qualifies, and start the next one.

        Decided on the set's buffer, so batch boundaries never move a repetition's start.
        """
        s = self._set
        assert s is not None and s.pending is not None
        p = s.pending
        th = s.records().theta_rad
        down = p.peak_theta - p.valley_theta
        before = th[p.start : p.peak + 1]
        low = float(np.nanmin(before)) if np.isfinite(before).any() else p.peak_theta
        if down < self.opt.min_rom_rad and p.valley_theta >= low:
            s.mode = "peak"  # a small dip on the way up: the same repetition goes on
            return
        if p.peak > p.start and p.valley > p.peak and p.peak_theta - low >= self.opt.min_rom_rad:
            # it starts at the last sample of the bottom plateau (pauses at the bottom are not part of it)
            tol = self.opt.plateau_tol_rad
            start = p.start + int(np.flatnonzero(before <= low + tol)[-1])
            # the phases turn where θ first comes within the plateau tolerance of the peak / the valley
            # (a hold with tremor at the top must not move the turn around)
            peak = start + int(np.flatnonzero(th[start : p.peak + 1] >= p.peak_theta - tol)[0])
            after = th[p.peak : p.valley + 1]
            end = p.peak + int(np.flatnonzero(after <= p.valley_theta + tol)[0])
            rep = self._rep_summary(s.records(), start, peak, end)
            s.reps.append(rep)
            s.rep_spans.append((start, end))
            out.append(rep)
        s.pending = _Pending(start=p.valley, peak=p.valley, peak_theta=p.valley_theta)
        s.mode = "peak"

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
        return pb.RepetitionSummary(
            set_index=s.index,
            rep_index=len(s.reps),
            t_start_device_ns=int(span.t_device_ns[0]),
            t_end_device_ns=int(span.t_device_ns[-1]),
            range_of_motion_rad=float(np.nanmax(th) - np.nanmin(th)),
            peak_concentric_omega_rad_s=float(conc.max()) if conc.size else 0.0,
            mean_concentric_omega_rad_s=mean_conc,
            velocity_loss_pct=velocity_loss_pct(mean_conc, s.best_mean_omega),
            time_under_tension_s=float(dt[tense].sum()),
            peak_rope_force_n=float(fin_f.max()) if fin_f.size else 0.0,
            concentric_duration_s=float(t_s[k_peak] - t_s[0]),
            eccentric_duration_s=float(t_s[-1] - t_s[k_peak]),
            loads=load_stats(span, self.names, k_peak),
            theta_min_rad=float(np.nanmin(th)),
            theta_max_rad=float(np.nanmax(th)),
            mean_rope_force_n=float(fin_f.mean()) if fin_f.size else 0.0,
            mean_concentric_bra_velocity_m_s=mean_bra,
            bra_velocity_loss_pct=velocity_loss_pct(mean_bra, s.best_mean_bra_velocity),
        )

    def _close_set(self, out: list, t_closed_ns: int) -> None:
        """Close the open set at device time ``t_closed_ns`` (the sample that ended it)."""
        s = self._set
        assert s is not None
        self._set = None
        if s.pending is not None and s.mode == "valley" and s.pending.valley >= 0:
            self._set = s  # close the pending repetition at its lowest point so far
            self._close_rep(out)
            self._set = None
        if not s.reps:
            self.dropped_sets += 1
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


@numba.njit(cache=True)
def _set_end(t_ns, tense, i, last_tense_ns, rest_ns, max_end_ns):  # pragma: no cover - compiled
    """From sample ``i`` of an open set: the first sample that ends it (``rest_ns`` or more after the last
    tense sample, or at ``max_end_ns`` or later; len(t_ns): none in the batch), and the time of the last
    tense sample before that one (from ``last_tense_ns`` on)."""
    last = last_tense_ns
    for k in range(i, t_ns.shape[0]):
        before = last
        if tense[k] and t_ns[k] > last:
            last = t_ns[k]
        if t_ns[k] - last >= rest_ns or t_ns[k] >= max_end_ns:
            return k, before
    return t_ns.shape[0], last


@numba.njit(cache=True)
def _next_peak(theta, j, start_theta, h):  # pragma: no cover - compiled
    """From sample ``j``, the first sample ``h`` below the running maximum (−1: none in the part), the
    index of the highest sample before it (−1: none above ``start_theta``) and that angle."""
    run = best = start_theta
    k_best = -1
    for i in range(j, theta.shape[0]):
        x = theta[i]
        if x > run:
            run = x
        if x < run - h:
            return i, k_best, best
        if x > best:
            best = x
            k_best = i
    return -1, k_best, best


@numba.njit(cache=True)
def _next_valley(theta, tense, j, start_theta, h):  # pragma: no cover - compiled
    """From sample ``j``, where the valley is confirmed (−1: not in the part), the sample to go on from,
    the index of the lowest sample up to it (−1: none below ``start_theta``) and that angle.

    A slack band confirms the valley at that sample at the latest (the sample itself counts); a rise of
    ``h`` above the running minimum confirms it before the rising sample."""
    run = best = start_theta
    k_best = -1
    for i in range(j, theta.shape[0]):
        x = theta[i]
        if x < run:
            run = x
        if not tense[i]:
            if x < best:
                best = x
                k_best = i
            return i, i + 1, k_best, best
        if x > run + h:
            return i, i, k_best, best
        if x < best:
            best = x
            k_best = i
    return -1, theta.shape[0], k_best, best
