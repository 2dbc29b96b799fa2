"""The training quantities a physiotherapist reads, from the estimator's summaries: one home for their
definitions (the glossary), the muscle groups, the direction words, incomplete sets and the fatigue index.

Every number here is derived from ``RepetitionSummary`` / ``SetSummary`` as the estimator published them
(docs/adr/0032-repetitions-sets-and-table2.md); nothing is re-estimated. The paper's sign convention
(elongation positive, so forces negative) stays in the researchers' Table 2; here every quantity is a
magnitude with a word for its direction (docs/adr/0092-report-for-a-person.md).

References
----------
Sánchez-Medina & González-Badillo (2011), Velocity loss as an indicator of neuromuscular fatigue during
resistance training, Med Sci Sports Exerc 43:1725-1734, doi:10.1249/MSS.0b013e318213f880.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from musclemon.messages import musclemon_pb2 as pb

FLEXORS = ("BICs", "BICl", "BRA", "BRD")
EXTENSORS = ("TRClg", "TRClt", "TRCm")
GROUPS = {"flexors": FLEXORS, "extensors": EXTENSORS}
"""The muscle groups of the report: the elbow flexors (biceps heads, brachialis, brachioradialis) and
extensors (triceps heads)."""

SET_REST_S = 10.0
"""A set ends after the band has been slack this long (``musclemon.model.summary.SegmenterOptions.rest_s``)."""
COMPLETE_AFTER_S = 5.0
"""A set counts as finished when the bed's data go on for at least this long after its last repetition
without a gap; a set closed sooner was closed by the stop (or the bed going offline), not by a rest."""
BEGAN_WITHIN_S = SET_REST_S
"""A set that begins this soon after the bed's first recorded sample may have begun before the recording:
only a rest of :data:`SET_REST_S` seen in the data says a set is new."""
_DEG = 180.0 / math.pi

GLOSSARY: dict[str, str] = {
    "Patient id": "The pseudonymous id from the bed's setup (patient.id). musclemon never stores a name.",
    "Set": "A run of repetitions without a break: it begins when the band first pulls after a rest and ends "
    f"when the band has been slack for {SET_REST_S:g} s. Sets and repetitions are numbered from 1.",
    "Repetition": "One bend of the elbow against the band and back: from the lowest angle up to the highest "
    "and down again (at least 15 degrees up and down).",
    "Incomplete set": "A set the recording did not see whole: it began when the recording began, or the "
    f"recording stopped (or the bed went offline) less than {COMPLETE_AFTER_S:g} s after its last repetition, "
    "or the recording ended during the set. Its numbers cover only the repetitions recorded; it is left out "
    "of the fatigue index.",
    "Concentric phase (lifting)": "The part of a repetition in which the elbow bends (flexes) against the "
    "band: the elbow flexors shorten while they pull.",
    "Eccentric phase (lowering)": "The part of a repetition in which the elbow straightens again under the "
    "band's pull: the elbow flexors lengthen while they brake the movement.",
    "Range of motion": "Highest minus lowest elbow angle of the repetition, in degrees (0 degrees = arm straight).",
    "Peak concentric velocity": "The fastest bending speed of the elbow during the lifting phase, degrees per second.",
    "Mean concentric velocity": "The average bending speed during the lifting phase, degrees per second.",
    "Velocity loss": "How much slower the repetition's mean concentric velocity is than the fastest "
    "repetition of the set so far, in percent (0 % for the fastest). It grows as the muscles tire "
    "(Sánchez-Medina & González-Badillo 2011).",
    "Time under tension": "How long the band pulled (more than 1 N) during the repetition, seconds.",
    "Band force": "The pull of the exercise band measured by the load cell, newtons (10 N is about the "
    "weight of 1 kg). Peak: the largest; mean: the average while the repetition lasts.",
    "Work of a muscle group": "Energy the group's muscle fibres exchanged, joules, as the estimator computes "
    "it (force times the speed of the fibres, added up over time). 'Shortening' work is done by muscles "
    "pulling while they shorten (lifting for the flexors); 'lengthening' work is absorbed by muscles "
    "pulling while they are stretched (braking). Shown for the lifting and lowering phases separately.",
    "Flexors / extensors": "Flexors bend the elbow: biceps (BICl, BICs), brachialis (BRA), brachioradialis "
    "(BRD). Extensors straighten it: the three heads of the triceps (TRClg, TRClt, TRCm).",
    "Fatigue index": "Per session: the mean over its finished sets of the velocity loss of each set's last "
    "repetition, percent (Sánchez-Medina & González-Badillo 2011). Higher means more tired at the end of "
    "the sets; it falls again when the patient recovers.",
    "Gap": "Data of the bed that did not reach the recording (network or disk trouble); the times around "
    "it may be incomplete.",
    "Alarm": "A condition the nurse station raised for the bed (bed offline, no data, band force beyond its "
    "calibration, a muscle near its maximal force), with when it began and ended.",
    "Replayed / simulated": "Recordings published again (replay) or made by the simulator carry a banner: "
    "they are not a live patient.",
}
"""Every quantity of the report and the progress page, for a person (the report prints all of it)."""


@dataclass(frozen=True)
class PhaseWork:
    """A muscle group's work in the two phases of a repetition or set (J; + shortening, − lengthening)."""

    concentric_j: float
    eccentric_j: float


def group_work(loads: list[pb.LoadStats] | tuple) -> dict[str, PhaseWork]:
    """Sum of the group members' concentric and eccentric fibre work (the summaries' LoadStats)."""
    by_name = {ld.name: ld for ld in loads}
    out = {}
    for group, names in GROUPS.items():
        present = [by_name[n] for n in names if n in by_name]
        if not present:
            out[group] = PhaseWork(math.nan, math.nan)
            continue
        out[group] = PhaseWork(
            float(sum(ld.concentric_work_j for ld in present)), float(sum(ld.eccentric_work_j for ld in present))
        )
    return out


def work_words(j: float, digits: int = 2) -> str:
    """``4.03 J shortening`` / ``3.10 J lengthening`` for a fibre work of ±j joules."""
    if j is None or not math.isfinite(j):
        return "–"
    if abs(j) < 0.5 * 10**-digits:
        return f"{0:.{digits}f} J"
    return f"{abs(j):.{digits}f} J {'shortening' if j > 0 else 'lengthening'}"


@dataclass
class SetView:
    """A set as the report shows it: its repetitions (numbered from 1) and whether it is complete."""

    number: int  # from 1
    summary: pb.SetSummary | None  # None: the recording ended during the set (no summary was published)
    reps: list[pb.RepetitionSummary] = field(default_factory=list)
    incomplete: str = ""  # why, for a person ("" when complete)

    @property
    def t_start_device_ns(self) -> int:
        if self.summary is not None:
            return int(self.summary.t_start_device_ns)
        return int(self.reps[0].t_start_device_ns) if self.reps else 0

    @property
    def t_end_device_ns(self) -> int:
        if self.summary is not None:
            return int(self.summary.t_end_device_ns)
        return int(self.reps[-1].t_end_device_ns) if self.reps else 0

    @property
    def duration_s(self) -> float:
        return (self.t_end_device_ns - self.t_start_device_ns) / 1e9

    @property
    def last_velocity_loss_pct(self) -> float:
        return float(self.reps[-1].velocity_loss_pct) if self.reps else math.nan

    @property
    def peak_velocity_deg_s(self) -> float:
        return max((r.peak_concentric_omega_rad_s * _DEG for r in self.reps), default=math.nan)

    @property
    def mean_velocity_deg_s(self) -> float:
        """Mean over the repetitions of their mean concentric velocity (deg/s)."""
        return float(np.mean([r.mean_concentric_omega_rad_s * _DEG for r in self.reps])) if self.reps else math.nan

    @property
    def time_under_tension_s(self) -> float:
        return float(sum(r.time_under_tension_s for r in self.reps)) if self.reps else math.nan

    @property
    def mean_range_of_motion_deg(self) -> float:
        return float(np.mean([r.range_of_motion_rad * _DEG for r in self.reps])) if self.reps else math.nan

    @property
    def peak_band_force_n(self) -> float:
        return max((r.peak_rope_force_n for r in self.reps), default=math.nan)

    def work(self) -> dict[str, PhaseWork]:
        """The groups' work over the set: the set summary's, else the sum of its repetitions'."""
        if self.summary is not None and len(self.summary.loads):
            return group_work(list(self.summary.loads))
        per = [group_work(list(r.loads)) for r in self.reps]
        return {g: PhaseWork(sum(p[g].concentric_j for p in per), sum(p[g].eccentric_j for p in per)) for g in GROUPS}


def data_continue_after(t_device_ns: np.ndarray, t_end_ns: int, span_s: float, max_gap_s: float = 1.0) -> bool:
    """True if the samples' device times go on without a gap > ``max_gap_s`` for ``span_s`` after ``t_end_ns``."""
    after = np.sort(t_device_ns[(t_device_ns >= t_end_ns) & (t_device_ns <= t_end_ns + int((span_s + 2) * 1e9))])
    if after.size == 0 or after[-1] < t_end_ns + int(span_s * 1e9):
        return False
    steps = np.diff(np.concatenate(([t_end_ns], after)))
    return bool(steps.max(initial=0) <= max_gap_s * 1e9)


def set_views(
    sets: list[pb.SetSummary], reps: list[pb.RepetitionSummary], kin_t_device_ns: np.ndarray
) -> list[SetView]:
    """The bed's sets in order, numbered from 1, each with its repetitions and an incomplete mark.

    A set is incomplete when it begins with the bed's data (:data:`BEGAN_WITHIN_S`), when its data stop
    less than :data:`COMPLETE_AFTER_S` after its last repetition (the
    estimator then closed it because the bed went offline or the session stopped), or when repetitions of
    a set came but no set summary (the recording ended during it).
    """
    # by time, not by set_index: in recordings made before ADR 0098 a new setup restarted the set numbers
    pending = sorted(reps, key=lambda r: r.t_start_device_ns)
    views: list[SetView] = []
    for st in sorted(sets, key=lambda s: s.t_start_device_ns):
        inside = [r for r in pending if st.t_start_device_ns <= r.t_start_device_ns <= st.t_end_device_ns]
        pending = [r for r in pending if r not in inside]
        views.append(SetView(0, st, inside))
    for r in pending:  # repetitions of a set that never got its summary: one set per run of set_index
        last = views[-1] if views and views[-1].summary is None else None
        if (
            last is not None
            and last.reps
            and last.reps[-1].set_index == r.set_index
            and r.t_start_device_ns >= last.reps[-1].t_start_device_ns
        ):
            last.reps.append(r)
        else:
            views.append(SetView(0, None, [r]))
    views.sort(key=lambda v: v.t_start_device_ns)
    out = []
    for k, v in enumerate(views):
        v.number = k + 1
        if len(kin_t_device_ns) and v.t_start_device_ns - int(kin_t_device_ns.min()) < BEGAN_WITHIN_S * 1e9:
            v.incomplete = "it may have begun before the recording (less than a rest's length of data before it)"
        elif v.summary is None:
            v.incomplete = "no set summary: the recording ended (or the setup changed) during this set"
        elif not data_continue_after(kin_t_device_ns, v.t_end_device_ns, COMPLETE_AFTER_S):
            v.incomplete = (
                "closed by the stop: the recording ended or the bed went offline right after its last repetition"
            )
        out.append(v)
    return out


def fatigue_index_pct(views: list[SetView]) -> float:
    """Mean over the complete sets of their last repetition's velocity loss (%); NaN without one."""
    vals = [v.last_velocity_loss_pct for v in views if not v.incomplete and v.reps]
    return float(np.mean(vals)) if vals else math.nan
