"""Set-end cues (autoregulation): a bed's repetition and set summaries against its prescription.

A causal, stateful :class:`CueTracker` per bed reads the summaries the segmenter completes
(:mod:`musclemon.model.summary`) and returns ``musclemon.v2.Cue`` events: one when a cue is raised,
one when it is cleared. The rules (docs/adr/0094-set-end-cues.md):

- **velocity loss**: raised by the first repetition of a set whose velocity loss (the prescription's
  measure: body, the elbow's mean concentric ω; muscle, the brachialis' mean concentric shortening
  velocity) is at or above ``velocity_loss_stop_pct``; it stands until the set ends.
- **short range**: raised by a repetition whose range of motion is below ``target_rom_rad``; cleared by
  the next repetition of the set that reaches the target again, or when the set ends.
- **set complete**: raised by the repetition that reaches ``repetitions_per_set``; it stands until the
  set ends.

A set ends when the segmenter closes it (the band slack for ``rest_s``, or the stream's end): its
``SetSummary`` clears every cue of the set at ``t_closed_device_ns``. Times are the device clock of
the summaries, so a replay of the same raw stream gives the same cues. Sets and repetitions are
numbered from 1 here (the summaries' indexes are from 0). The cues carry no header: the estimator
fills it when it publishes them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from musclemon.bedsetup import Prescription
from musclemon.messages import musclemon_pb2 as pb

MEASURES: dict[str, int] = {
    "body": pb.VELOCITY_LOSS_MEASURE_BODY,
    "muscle": pb.VELOCITY_LOSS_MEASURE_MUSCLE,
}
"""``Prescription.velocity_loss_measure`` → the message's ``VelocityLossMeasure``."""

KIND_NAMES: dict[int, str] = {
    pb.CUE_KIND_VELOCITY_LOSS: "velocity loss",
    pb.CUE_KIND_SHORT_RANGE: "short range",
    pb.CUE_KIND_SET_COMPLETE: "set complete",
}
"""The words of each kind of cue (the viewer's tile, the report)."""


def repetition_velocity_loss_pct(rep: pb.RepetitionSummary, measure: str) -> float:
    """The repetition's velocity loss in the prescription's measure ("body" or "muscle"), %."""
    return rep.bra_velocity_loss_pct if measure == "muscle" else rep.velocity_loss_pct


def cue_text(cue: pb.Cue) -> str:
    """One line for a person: what the cue says, with the measured value and the threshold."""
    where = f"set {cue.set_number}, repetition {cue.repetition_number}"
    if cue.kind == pb.CUE_KIND_VELOCITY_LOSS:
        what = "brachialis velocity loss" if cue.measure == pb.VELOCITY_LOSS_MEASURE_MUSCLE else "velocity loss"
        text = f"END THE SET: {what} {cue.velocity_loss_pct:.1f} % reached the stop at {cue.velocity_loss_stop_pct:g} %"
    elif cue.kind == pb.CUE_KIND_SHORT_RANGE:
        text = (
            f"SHORT RANGE: {math.degrees(cue.range_of_motion_rad):.0f}° of motion, target"
            f" {math.degrees(cue.target_range_of_motion_rad):.0f}°"
        )
    elif cue.kind == pb.CUE_KIND_SET_COMPLETE:
        text = f"SET COMPLETE: {cue.repetitions} of {cue.prescribed_repetitions} repetitions done"
    else:
        text = "cue"
    if cue.active:
        return f"{text} ({where})"
    by = cue.cleared_by_repetition_number
    return f"{text} ({where}), cleared " + (f"by repetition {by}" if by else "when the set ended")


def describe_prescription(rx: Prescription) -> str:
    """The prescription in the file's units, for ``musclemon setup show``."""
    parts = []
    if rx.repetitions_per_set is not None:
        parts.append(f"{rx.repetitions_per_set} repetitions per set")
    if rx.velocity_loss_stop_pct is not None:
        measure = "brachialis shortening velocity" if rx.velocity_loss_measure == "muscle" else "elbow velocity"
        parts.append(f"stop at {rx.velocity_loss_stop_pct:g} % velocity loss ({measure})")
    if rx.target_rom_rad is not None:
        parts.append(f"target range of motion {math.degrees(rx.target_rom_rad):g} deg")
    return "prescription: " + ", ".join(parts)


class CueTracker:
    """The set-end cues of one bed (see the module docstring for the rules).

    Parameters
    ----------
    prescription : Prescription
        The setup's ``[prescription]``; a part that is None raises no cue of its kind.
    """

    def __init__(self, prescription: Prescription) -> None:
        self.rx = prescription
        self._measure = MEASURES[prescription.velocity_loss_measure]
        self._set_index: int | None = None
        self._standing: dict[int, pb.Cue] = {}  # kind -> the raised cue
        self._done: set[int] = set()  # kinds raised once in this set that stand until its end

    @property
    def standing(self) -> list[pb.Cue]:
        """The cues standing now, in the order they were raised."""
        return list(self._standing.values())

    def update(self, summaries: Iterable[object]) -> list[pb.Cue]:
        """Feed the summaries of a batch (in their order); return the cue events they cause, in order."""
        out: list[pb.Cue] = []
        for s in summaries:
            if isinstance(s, pb.RepetitionSummary):
                self._repetition(s, out)
            elif isinstance(s, pb.SetSummary) and s.set_index == self._set_index:
                self._end_set(s.t_closed_device_ns or s.t_end_device_ns, out)
        return out

    def _repetition(self, rep: pb.RepetitionSummary, out: list[pb.Cue]) -> None:
        if rep.set_index != self._set_index:
            if self._set_index is not None:  # the previous set's summary never came: its cues end here
                self._end_set(rep.t_start_device_ns, out)
            self._set_index = rep.set_index
        rx = self.rx
        loss = repetition_velocity_loss_pct(rep, rx.velocity_loss_measure)
        n = rep.rep_index + 1
        if rx.velocity_loss_stop_pct is not None and loss >= rx.velocity_loss_stop_pct:
            self._raise(pb.CUE_KIND_VELOCITY_LOSS, rep, loss, out)
        if rx.target_rom_rad is not None:
            if rep.range_of_motion_rad < rx.target_rom_rad:
                self._raise(pb.CUE_KIND_SHORT_RANGE, rep, loss, out, again=True)
            else:
                self._clear(pb.CUE_KIND_SHORT_RANGE, rep.t_end_device_ns, out, by_repetition=rep.rep_index + 1)
        if rx.repetitions_per_set is not None and n >= rx.repetitions_per_set:
            self._raise(pb.CUE_KIND_SET_COMPLETE, rep, loss, out)

    def _raise(
        self, kind: int, rep: pb.RepetitionSummary, loss: float, out: list[pb.Cue], *, again: bool = False
    ) -> None:
        """Raise a cue of ``kind`` unless one stands (or, ``again`` False, was raised in this set)."""
        if kind in self._standing or (not again and kind in self._done):
            return
        rx = self.rx
        cue = pb.Cue(
            kind=kind,
            active=True,
            set_number=rep.set_index + 1,
            repetition_number=rep.rep_index + 1,
            measure=self._measure,
            velocity_loss_pct=loss,
            velocity_loss_stop_pct=rx.velocity_loss_stop_pct or 0.0,
            range_of_motion_rad=rep.range_of_motion_rad,
            target_range_of_motion_rad=rx.target_rom_rad or 0.0,
            repetitions=rep.rep_index + 1,
            prescribed_repetitions=rx.repetitions_per_set or 0,
            raised_t_device_ns=rep.t_end_device_ns,
        )
        cue.text = cue_text(cue)
        self._standing[kind] = cue
        self._done.add(kind)
        out.append(cue)

    def _clear(self, kind: int, t_ns: int, out: list[pb.Cue], *, by_repetition: int = 0) -> None:
        """Clear the standing cue of ``kind`` at device time ``t_ns`` (by a repetition, or the set's end: 0)."""
        raised = self._standing.pop(kind, None)
        if raised is None:
            return
        cue = pb.Cue()
        cue.CopyFrom(raised)
        cue.active = False
        cue.cleared_t_device_ns = t_ns
        cue.cleared_by_repetition_number = by_repetition
        cue.text = cue_text(cue)
        out.append(cue)

    def _end_set(self, t_ns: int, out: list[pb.Cue]) -> None:
        for kind in list(self._standing):
            self._clear(kind, t_ns, out)
        self._done.clear()
        self._set_index = None
