"""The whole model chain of one bed: force → EJAEM (θ, ω, α) → muscle states → repetition/set summaries.

:class:`BedChain` is the live, causal, stateful chain the estimator service runs per bed;
:func:`run_offline` is the same chain over a whole recorded trial (zero-phase derivatives when the
EJAEM's offline estimator is available), used by ``musclemon estimate``. Both are vectorized over the
samples of a batch and deterministic: the same input gives the same output, whatever the batching
(tests/shared/model/test_states_chain.py).

Per sample, the muscle part (:func:`musclemon.model.states.muscle_states`) needs θ, ω, α and |F|. Where
the EJAEM gives θ but no derivative (its very first sample, a repeated timestamp) the muscles are
estimated with ω = α = 0 and the EJAEM's flag (WARMUP, TIME_INVALID) stays on the sample; where θ is
unknown (invalid force) the sample is SKIPPED.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numba
import numpy as np

from musclemon.bedsetup import Prescription
from musclemon.ejaem.stream import EjaemResult, EjaemStream
from musclemon.errors import ModelError
from musclemon.messages import musclemon_pb2 as pb
from musclemon.model.cues import CueTracker
from musclemon.model.states import (
    ModelOptions,
    MuscleStates,
    PreparedModel,
    WorkState,
    integrate_work_rows,
    muscle_state_rows,
)
from musclemon.model.summary import Records, Segmenter, SegmenterOptions

DEFAULT_RATE_HZ = 80.0
"""Device sample rate assumed when the caller does not give one (the HX711's 80 SPS, docs/serial-protocol.md)."""

_NO_INCREMENT = int(pb.ESTIMATE_FLAG_GAP_BEFORE | pb.ESTIMATE_FLAG_TIME_INVALID)


@dataclass(frozen=True)
class ChainOptions:
    """Options of the chain: the muscle model's and the segmentation's (see their classes)."""

    model: ModelOptions = field(default_factory=ModelOptions)
    segmenter: SegmenterOptions = field(default_factory=SegmenterOptions)


@dataclass
class ChainResult:
    """What one batch gives.

    Attributes
    ----------
    kinematics : EjaemResult
        (n,) arrays: theta_rad, omega_rad_s, alpha_rad_s2, band_length_m, band_rate_m_s, rope_force_n,
        rope_power_w, flags.
    muscles : MuscleStates
        (n, 7) arrays (mt_length_m, moment_arm_m, force_n, active_n, passive_n, fiber_length_m,
        fiber_velocity_m_s, activation, active_power_w, passive_power_w, work_j, fiber_length_change_m),
        (n,) solver_status, moment_residual_nm and flags (the EJAEM's flags or-ed in).
    summaries : list
        ``pb.RepetitionSummary`` / ``pb.SetSummary`` messages completed in this batch, in order, then
        the ``pb.Cue`` events they raised or cleared (a setup with a ``[prescription]``,
        :mod:`musclemon.model.cues`).
    """

    kinematics: EjaemResult
    muscles: MuscleStates
    summaries: list = field(default_factory=list)


def prepare_model(setup, *, curves=None) -> PreparedModel:
    """The patient model of ``setup`` (``musclemon.model.patient_model.build_patient_model``), prepared once."""
    from musclemon.model.patient_model import build_patient_model

    return PreparedModel.from_model(build_patient_model(setup), setup.geometry, curves)


def kinematics_inputs(kin: EjaemResult) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(θ, ω, α, |F|) for the muscle model: ω = α = 0 where the EJAEM gave θ but no derivative."""
    theta = np.asarray(kin.theta_rad, float)
    omega = np.asarray(kin.omega_rad_s, float)
    alpha = np.asarray(kin.alpha_rad_s2, float)
    if not math.isfinite(float(np.add.reduce(omega + alpha))):  # else nothing to replace
        have_theta = np.isfinite(theta)
        omega = np.where(have_theta & ~np.isfinite(omega), 0.0, omega)
        alpha = np.where(have_theta & ~np.isfinite(alpha), 0.0, alpha)
    return theta, omega, alpha, np.asarray(kin.rope_force_n, float)


class _MuscleState:
    """What a bed's muscle part carries between batches: its segmentation, its set-end cues (when the
    setup has a prescription) and its work integral."""

    def __init__(self, prep: PreparedModel, options: ChainOptions, prescription: Prescription | None = None) -> None:
        self.prep = prep
        self.options = options
        self.segmenter = Segmenter(prep.params.names, options.segmenter)
        self.cues = CueTracker(prescription) if prescription is not None else None
        self.work = WorkState.start(len(prep.params.names))

    def with_cues(self, summaries: list) -> list:
        """The summaries, then the cue events they cause (per repetition, not per sample)."""
        if self.cues is None or not summaries:
            return summaries
        return [*summaries, *self.cues.update(summaries)]

    def flush(self) -> list:
        """Close the open set: its summaries and the cues that clears."""
        return self.with_cues(self.segmenter.flush())

    def segment(
        self, t_device_ns: np.ndarray, kin: EjaemResult, states: MuscleStates, power_w: np.ndarray
    ) -> tuple[np.ndarray, list]:
        """The segmentation of the batch: its set-start mask (n,) and the summaries (and cues) it completes.

        ``power_w`` (n, m): P_A + P_P per sample."""
        rec = Records(
            t_device_ns,
            kin.theta_rad,
            kin.omega_rad_s,
            kin.rope_force_n,
            kin.band_length_m,
            states.force_n,
            states.fiber_length_m,
            states.fiber_velocity_m_s,
            power_w,
        )
        starts, summaries = self.segmenter.feed(rec)
        return starts, self.with_cues(summaries)


@numba.njit(cache=True)
def _work_inputs(t_ns, kin_flags, flags, active_w, passive_w):  # pragma: no cover - compiled
    """The EJAEM's flags or-ed into the states' (in place), and for the work integral: t in s, the
    samples not integrated from the previous one (a gap, a bad time) and P_A + P_P (one compiled call
    for what were five tiny numpy operations per batch)."""
    n = t_ns.shape[0]
    t_s = np.empty(n)
    no_inc = np.empty(n, np.bool_)
    for k in range(n):
        flags[k] |= kin_flags[k]
        t_s[k] = t_ns[k] * 1e-9
        no_inc[k] = (kin_flags[k] & _NO_INCREMENT) != 0
    return t_s, no_inc, active_w + passive_w


def _muscles_of_round(
    muscles: Sequence[_MuscleState], t_device_ns: np.ndarray, rows: EjaemResult, kins: Sequence[EjaemResult]
) -> list[tuple[MuscleStates, list] | Exception]:
    """Muscle states, segmentation and work of one batch per bed (distinct beds sharing their options,
    curves and muscles), over the round's rows: ``rows`` and ``t_device_ns`` (N,) are every bed's EJAEM
    results and device times one after the other, ``kins`` each bed's.

    Eq. (5)-(9) and the work integral run once over all the rows, the segmentation bed by bed on its
    rows. If the muscle pass raises, each bed is computed alone, so that only the bed at fault gets the
    exception; a bed whose segmentation raises gets its exception (its work is not carried on).
    """
    opts = muscles[0].options.model
    counts = np.array([len(k) for k in kins], np.intp)
    first = np.array([0, *itertools.accumulate(counts.tolist())], np.intp)
    try:
        states, every = muscle_state_rows([m.prep for m in muscles], counts, *kinematics_inputs(rows), opts)
    except Exception as exc:
        if len(muscles) == 1:
            return [exc]
        return [
            _muscles_of_round([m], t_device_ns[first[k] : first[k + 1]], kin, [kin])[0]
            for k, (m, kin) in enumerate(zip(muscles, kins, strict=True))
        ]
    t_s, no_inc, power = _work_inputs(
        t_device_ns, np.asarray(rows.flags, np.uint32), every.flags, every.active_power_w, every.passive_power_w
    )
    reset = np.zeros(t_s.shape[0], np.bool_)
    out: list[tuple[MuscleStates, list] | Exception] = []
    for k, (m, kin, st) in enumerate(zip(muscles, kins, states, strict=True)):
        a, b = int(first[k]), int(first[k + 1])
        try:
            starts, summaries = m.segment(t_device_ns[a:b], kin, st, power[a:b])
        except Exception as exc:  # this bed's failure only (its work is not carried on)
            out.append(exc)
            continue
        reset[a:b] = starts
        out.append((st, summaries))
    work, change, carried = integrate_work_rows(
        [m.work for m in muscles], first, t_s, power, every.fiber_length_m, reset, no_inc
    )
    for k, (m, r) in enumerate(zip(muscles, out, strict=True)):
        if isinstance(r, Exception):
            continue
        a, b = int(first[k]), int(first[k + 1])
        st = r[0]
        st.work_j, st.fiber_length_change_m = work[a:b], change[a:b]
        m.work = carried[k]
    return out


class BedChain:
    """The live chain of one bed: causal, stateful, deterministic, vectorized over each batch.

    Parameters
    ----------
    setup : BedSetup
        The bed's validated setup (geometry, band calibration, patient).
    options : ChainOptions, optional
        Model and segmentation options.
    nominal_rate_hz : float
        The device's sample rate (sets the EJAEM's derivative window and gap threshold).

    Raises
    ------
    ModelError
        When the patient's model cannot be built (bad architecture, zero PCSA, unobservable angle).
    """

    def __init__(self, setup, *, options: ChainOptions | None = None, nominal_rate_hz: float = DEFAULT_RATE_HZ) -> None:
        self.setup = setup
        self.options = options or ChainOptions()
        self.prep = prepare_model(setup)
        self.ejaem = EjaemStream(setup, nominal_rate_hz=nominal_rate_hz)
        self.muscles = _MuscleState(self.prep, self.options, setup.prescription)

    @property
    def names(self) -> tuple[str, ...]:
        return self.prep.params.names

    def process(
        self,
        seq: np.ndarray,
        t_device_ns: np.ndarray,
        force_n: np.ndarray,
        gap_before: np.ndarray | None = None,
    ) -> ChainResult:
        """Estimate the next batch (one output element per input sample; problems are flags).

        The chain of one bed is :func:`process_many` with one bed.

        Parameters
        ----------
        seq : (n,) uint64 device sequence numbers.
        t_device_ns : (n,) int64 device times, ns.
        force_n : (n,) band force |F_rope|, N.
        gap_before : (n,) bool, optional: samples were lost before this one.
        """
        r = process_many([self], [(seq, t_device_ns, force_n, gap_before)])[0]
        if isinstance(r, Exception):
            raise r
        return r

    def flush(self) -> list:
        """End of the stream (bed going offline): close the open set and return its summaries (and cues)."""
        return self.muscles.flush()

    def follow(self, previous: BedChain) -> None:
        """Go on from ``previous``, the bed's chain this one replaces (a new setup, a rebuild): its sets are
        numbered after previous's (close previous's open set first: :meth:`flush`)."""
        self.muscles.segmenter.number_after(previous.muscles.segmenter)


def warm_up(*, rate_hz: float = DEFAULT_RATE_HZ) -> None:
    """Run the live chain once on the packaged example bed, so that every compiled loop it uses is
    compiled or loaded from numba's cache now (docs/adr/0096-compiled-per-row-loops.md), not on a
    ward's first batch: a round of two beds and a round of one, through slack, taut, a gap and a
    repetition. A service calls it before it says it is ready."""
    from musclemon.bedsetup import load_setup
    from musclemon.data import default_setup_path

    setup = load_setup(default_setup_path())
    chains = [BedChain(setup, nominal_rate_hz=rate_hz) for _ in range(2)]
    n = round(4 * rate_hz)
    t_ns = np.arange(n, dtype=np.int64) * round(1e9 / rate_hz)
    force = np.clip(30.0 * np.sin(np.linspace(0.0, 2.0 * np.pi, n)), 0.0, None)
    seq = np.arange(n, dtype=np.uint64)
    half = n // 2
    gap = np.zeros(half, bool)
    gap[half // 2] = True
    process_many(chains, [(seq[:half], t_ns[:half], force[:half], None)] * 2)
    process_many(chains[:1], [(seq[half:], t_ns[half:], force[half:], gap[: n - half])])
    chains[0].flush()


BatchIn = tuple[np.ndarray, np.ndarray, np.ndarray, "np.ndarray | None"]
"""(seq, t_device_ns, force_n, gap_before) of one batch, as :meth:`BedChain.process` takes them."""


def process_many(chains: Sequence[BedChain], batches: Sequence[BatchIn]) -> list[ChainResult | Exception]:
    """One batch per chain through the whole chain, each stage over all the beds at once.

    The EJAEM of every bed in one pass (:func:`musclemon.ejaem.stacked.process_round`), then, over the
    rows it gives (every bed's samples one after the other), the muscle model in one pass
    (:func:`musclemon.model.states.muscle_state_rows`), each bed's segmentation on its rows and all the
    work integrals in one pass (:func:`musclemon.model.states.integrate_work_rows`). A bed's results do
    not depend on the others of the round. A chain that raises gets its exception in its place; the
    others are unaffected. A chain given twice gets its batches in turn.
    """
    if len({id(c) for c in chains}) < len(chains):
        return [_one(c, b) for c, b in zip(chains, batches, strict=True)]
    from musclemon.ejaem.stacked import process_round

    out: list[ChainResult | Exception | None] = [None] * len(chains)
    kins, rows = process_round([chain.ejaem for chain in chains], batches)
    groups: dict[tuple[ModelOptions, int, tuple[str, ...]], list[int]] = {}
    for k, kin in enumerate(kins):
        if isinstance(kin, Exception):  # this bed's failure only
            out[k] = kin
        else:
            prep = chains[k].prep
            groups.setdefault((chains[k].options.model, id(prep.curves), prep.params.names), []).append(k)
    for idx in groups.values():
        t_ns = [np.asarray(batches[k][1], np.int64) for k in idx]
        if rows is None or len(idx) != len(chains):  # the group's rows from its beds' results
            group_rows = kins[idx[0]] if len(idx) == 1 else EjaemResult.concatenate([kins[k] for k in idx])
        else:
            group_rows = rows
        done = _muscles_of_round(
            [chains[k].muscles for k in idx],
            t_ns[0] if len(idx) == 1 else np.concatenate(t_ns),
            group_rows,  # type: ignore[arg-type]
            [kins[k] for k in idx],  # type: ignore[misc]
        )
        for k, r in zip(idx, done, strict=True):
            out[k] = r if isinstance(r, Exception) else ChainResult(kins[k], *r)  # type: ignore[arg-type]
    return out  # type: ignore[return-value]


def _one(chain: BedChain, batch: BatchIn) -> ChainResult | Exception:
    try:
        return chain.process(*batch)
    except Exception as exc:
        return exc


@dataclass
class OfflineResult:
    """A whole trial: (n,) time, the EJAEM result, the muscle states and every summary."""

    t_s: np.ndarray
    kinematics: EjaemResult
    muscles: MuscleStates
    summaries: list


def _offline_kinematics(setup, t_s: np.ndarray, force_n: np.ndarray) -> EjaemResult:
    try:
        from musclemon.ejaem.offline import estimate_kinematics
    except ImportError:  # the EJAEM's offline estimator is optional: fall back to the causal stream
        dt = np.diff(t_s)
        dt = dt[np.isfinite(dt) & (dt > 0)]
        rate = 1.0 / float(np.median(dt)) if dt.size else DEFAULT_RATE_HZ
        stream = EjaemStream(setup, nominal_rate_hz=rate)
        return stream.process(np.arange(t_s.size, dtype=np.uint64), np.round(t_s * 1e9).astype(np.int64), force_n)
    return estimate_kinematics(setup, t_s, force_n)


def run_offline(setup, t_s: np.ndarray, force_n: np.ndarray, *, options: ChainOptions | None = None) -> OfflineResult:
    """The chain over a recorded trial at once.

    Parameters
    ----------
    setup : BedSetup
    t_s : (n,) sample times, s (strictly increasing; a time that is not is flagged TIME_INVALID by the EJAEM).
    force_n : (n,) band force, N.
    options : ChainOptions, optional
        Model and segmentation options (default :class:`ChainOptions`).

    Raises
    ------
    ModelError
        For arrays of different lengths or not 1-D.
    """
    t = np.asarray(t_s, dtype=float)
    f = np.asarray(force_n, dtype=float)
    if t.ndim != 1 or f.shape != t.shape:
        raise ModelError(f"t_s and force_n must be 1-D arrays of equal length, got {t.shape} and {f.shape}")
    if not np.isfinite(t).all():
        bad = int(np.flatnonzero(~np.isfinite(t))[0])
        raise ModelError(f"t_s[{bad}] = {float(t[bad]):g} is not a finite time")
    opts = options or ChainOptions()
    kin = _offline_kinematics(setup, t, f)
    muscles = _MuscleState(prepare_model(setup), opts, setup.prescription)
    t_ns = np.round(t * 1e9).astype(np.int64)
    r = _muscles_of_round([muscles], t_ns, kin, [kin])[0]
    if isinstance(r, Exception):
        raise r
    states, summaries = r
    summaries = list(summaries) + muscles.flush()
    return OfflineResult(t, kin, states, summaries)
