"""Technical and limit alarms of each bed, as a central station raises them (ADR 0062).

The monitor is pure logic: events (liveliness, batches, status messages) update per-bed facts, and
:meth:`AlarmMonitor.evaluate` turns the facts into alarm conditions at a given time, returning only the
changes (raised or cleared). Times are injected (``now_ns`` from a monotonic clock; ``wall_ns`` for the
``since_ns`` that goes on the bus), so tests drive it without waiting.

Conditions (``condition`` id, kind, priority):

==========================  =========  ========  ==============================================================
``bed_offline``             technical  high      the acquisition's liveliness token went away (or never came for
                                                 a bed named with ``--beds``, after ``offline_grace_s``)
``estimator_not_serving``   technical  medium    the acquisition is alive, no fresh estimator status lists the
                                                 bed and no data came for ``no_data_s``, for ``estimator_grace_s``
``no_data``                 technical  medium    no kinematics or muscle batch for ``no_data_s`` (and neither of
                                                 the two above explains it)
``serial_faults``           technical  low       a serial fault counter of the acquisition's bed status grew in
                                                 the last ``serial_fault_window_s``
``force_out_of_range``      limit      medium    samples flagged ESTIMATE_FLAG_FORCE_OUT_OF_RANGE (band force
                                                 beyond its calibrated range) in the last ``limit_hold_s``
``muscle_near_max``         limit      high      a muscle force at ≥ ``near_max_fraction`` of its F0 (Table 1),
                                                 or the optimization hit the muscles' capacity, in the last
                                                 ``limit_hold_s``
==========================  =========  ========  ==============================================================

An event older than its hold time when first evaluated (a loaded station) is still raised once: a
limit crossing is never lost, it is only shown for less long.

Replayed beds (header.mode == GENERATION_MODE_REPLAY) have no live acquisition: their liveliness, serial
and estimator alarms are not raised; limit alarms and ``no_data`` are, with "replayed" in the text.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from musclemon.bus.service import is_stopping
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb


class Priority(IntEnum):
    """Alarm priority, IEC 60601-1-8 style; values equal ``pb.AlarmPriority``."""

    LOW = pb.ALARM_PRIORITY_LOW
    MEDIUM = pb.ALARM_PRIORITY_MEDIUM
    HIGH = pb.ALARM_PRIORITY_HIGH


class Kind(IntEnum):
    TECHNICAL = pb.ALARM_KIND_TECHNICAL
    LIMIT = pb.ALARM_KIND_LIMIT


@dataclass(frozen=True)
class ConditionSpec:
    condition: str
    kind: Kind
    priority: Priority
    title: str


CONDITIONS: dict[str, ConditionSpec] = {
    c.condition: c
    for c in (
        ConditionSpec("bed_offline", Kind.TECHNICAL, Priority.HIGH, "bed offline"),
        ConditionSpec("estimator_not_serving", Kind.TECHNICAL, Priority.MEDIUM, "estimator not serving the bed"),
        ConditionSpec("no_data", Kind.TECHNICAL, Priority.MEDIUM, "no data"),
        ConditionSpec("serial_faults", Kind.TECHNICAL, Priority.LOW, "serial faults"),
        ConditionSpec("force_out_of_range", Kind.LIMIT, Priority.MEDIUM, "band force beyond calibrated range"),
        ConditionSpec("muscle_near_max", Kind.LIMIT, Priority.HIGH, "muscle near its maximum force"),
    )
}

# Rerun TextLog levels: the priorities by their own names (a nurse reads HIGH, not ERROR), and CLEARED.
TEXT_LOG_LEVEL = {Priority.HIGH: "HIGH", Priority.MEDIUM: "MEDIUM", Priority.LOW: "LOW"}
CLEARED_LEVEL = "CLEARED"

SERIAL_FAULT_COUNTERS = frozenset(
    {
        "checksum_errors",
        "malformed_lines",
        "non_ascii_lines",
        "overlong_lines",
        "out_of_range",
        "gaps",
        "missing_samples",
        "seq_errors",
        "time_errors",
        "resets",
        "device_errors",
        "reconnects",
        "disconnects",
        "open_failures",
        "write_failures",
        "stalls",
        "protocol_mismatches",
        "wrong_baud_suspected",
    }
)
"""Counters of the acquisition's bed status that count serial faults. A counter also counts when its
name (or the part after the last '.') starts with ``serial_`` (docs: services/viewer/README.md)."""


def is_serial_fault_counter(name: str) -> bool:
    leaf = name.rsplit(".", 1)[-1]
    return leaf in SERIAL_FAULT_COUNTERS or leaf.startswith("serial_")


@dataclass(frozen=True)
class AlarmSettings:
    """Thresholds, all in seconds except ``near_max_fraction`` (of F0)."""

    no_data_s: float = 5.0
    offline_grace_s: float = 10.0
    estimator_grace_s: float = 5.0
    estimator_status_timeout_s: float = 10.0
    serial_fault_window_s: float = 60.0
    limit_hold_s: float = 3.0
    near_max_fraction: float = 0.9
    offline_confirm_s: float = 1.0
    """A lost token raises bed_offline only after this, so a planned-stop notice racing it is heard."""

    def __post_init__(self) -> None:
        for name in (
            "no_data_s",
            "offline_grace_s",
            "estimator_grace_s",
            "estimator_status_timeout_s",
            "serial_fault_window_s",
            "limit_hold_s",
            "offline_confirm_s",
        ):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"alarm setting {name} = {v!r} s must be a positive number of seconds")
        if not (0 < self.near_max_fraction <= 1):
            raise ValueError(f"alarm setting near_max_fraction = {self.near_max_fraction!r} must be in (0, 1]")


@dataclass(frozen=True)
class AlarmChange:
    """An alarm raised (``active``) or cleared, for the Rerun log and the bus."""

    bed: str
    condition: str
    active: bool
    text: str
    since_ns: int
    mode: int = pb.GENERATION_MODE_LIVE

    @property
    def spec(self) -> ConditionSpec:
        return CONDITIONS[self.condition]

    @property
    def priority(self) -> Priority:
        return self.spec.priority

    @property
    def level(self) -> str:
        """Rerun TextLog level: HIGH / MEDIUM / LOW by priority when raised, CLEARED when cleared."""
        return TEXT_LOG_LEVEL[self.priority] if self.active else CLEARED_LEVEL

    def log_line(self) -> str:
        state = self.priority.name if self.active else "cleared"
        return f"[{state}] {self.spec.title}: {self.text}"

    def to_message(self, *, ward: str, source: str, batch_seq: int = 0) -> pb.Alarm:
        return pb.Alarm(
            header=codec.make_header(
                pb.Alarm, ward=ward, bed=self.bed, source=source, mode=self.mode, batch_seq=batch_seq
            ),
            condition=self.condition,
            kind=int(self.spec.kind),
            priority=int(self.priority),
            active=self.active,
            text=self.text,
            since_ns=self.since_ns,
        )


@dataclass
class _Bed:
    added_ns: int
    expected: bool = False  # named with --beds: missing liveliness is an alarm
    mode: int = pb.GENERATION_MODE_UNSPECIFIED
    alive: bool | None = None
    alive_changed_ns: int = 0
    stop_announced: bool = False  # its acquisition said it stops on purpose (bus.service.mark_stopping)
    last_data_ns: int | None = None
    serial_total: int | None = None
    serial_increase_ns: int | None = None
    serial_detail: str = ""
    oor_ns: int | None = None
    oor_count: int = 0
    near_max_ns: int | None = None
    near_max_text: str = ""
    unserved_since_ns: int | None = None
    active: dict[str, tuple[str, int]] = field(default_factory=dict)  # condition -> (text, since wall ns)
    latched: set[str] = field(default_factory=set)  # limit events not yet raised (shown at least once)


class AlarmMonitor:
    """Alarm conditions of every bed of a ward.

    Parameters
    ----------
    settings : thresholds.
    max_force_n : muscle name → maximum isometric force F0 (N), the paper's Table 1.
    wall_ns : wall clock (UTC ns) for ``since_ns``; injectable for tests.
    """

    def __init__(
        self,
        settings: AlarmSettings,
        max_force_n: Mapping[str, float],
        *,
        wall_ns=time.time_ns,
    ) -> None:
        self.settings = settings
        self.max_force_n = dict(max_force_n)
        self._wall_ns = wall_ns
        self._beds: dict[str, _Bed] = {}
        self._estimators: dict[str, tuple[int, frozenset[str]]] = {}
        self._f0_cache: dict[tuple[str, ...], np.ndarray] = {}

    def _f0_for(self, names: tuple[str, ...]) -> np.ndarray:
        """F0 (N) per name; a muscle without F0 gets inf (never near its maximum)."""
        f0 = self._f0_cache.get(names)
        if f0 is None:
            f0 = self._f0_cache[names] = np.array([self.max_force_n.get(n) or np.inf for n in names], dtype=float)
        return f0

    # ---- beds ------------------------------------------------------------------------------------

    @property
    def beds(self) -> list[str]:
        return list(self._beds)

    def add_bed(self, bed: str, now_ns: int, *, expected: bool = False) -> None:
        b = self._beds.get(bed)
        if b is None:
            self._beds[bed] = _Bed(added_ns=now_ns, expected=expected)
        elif expected:
            b.expected = True

    def remove_bed(self, bed: str) -> list[AlarmChange]:
        """Forget a bed; its active alarms are returned as cleared."""
        b = self._beds.pop(bed, None)
        if b is None:
            return []
        return [
            AlarmChange(bed, c, False, "bed removed from the station", since, b.mode)
            for c, (_, since) in b.active.items()
        ]

    def active(self, bed: str) -> list[tuple[ConditionSpec, str, int]]:
        """Active alarms of ``bed``, highest priority first: (spec, text, since_ns)."""
        b = self._beds.get(bed)
        if b is None:
            return []
        items = [(CONDITIONS[c], text, since) for c, (text, since) in b.active.items()]
        return sorted(items, key=lambda it: (-int(it[0].priority), it[2]))

    def online(self, bed: str) -> bool | None:
        """The acquisition's liveliness of ``bed``: True, False (lost) or None (never seen)."""
        b = self._beds.get(bed)
        return None if b is None else b.alive

    def added_ns(self, bed: str, default: int) -> int:
        b = self._beds.get(bed)
        return default if b is None else b.added_ns

    def mode(self, bed: str) -> int:
        b = self._beds.get(bed)
        return pb.GENERATION_MODE_UNSPECIFIED if b is None else b.mode

    # ---- events ----------------------------------------------------------------------------------

    def on_alive(self, bed: str, present: bool, now_ns: int) -> None:
        """The acquisition's liveliness token of ``bed`` appeared (``present``) or went away."""
        b = self._bed(bed, now_ns)
        if b.alive != present:
            b.alive = present
            b.alive_changed_ns = now_ns
        if present:
            b.stop_announced = False

    def stopped(self, bed: str) -> bool:
        """True if ``bed``'s acquisition announced a planned stop and its token is gone: not an alarm."""
        b = self._beds.get(bed)
        return b is not None and b.stop_announced and b.alive is not True

    def on_mode(self, bed: str, mode: int, now_ns: int) -> None:
        self._bed(bed, now_ns).mode = int(mode)

    def on_data(self, bed: str, now_ns: int) -> None:
        """A kinematics or muscle batch arrived for ``bed``."""
        self._bed(bed, now_ns).last_data_ns = now_ns

    def on_kinematics(self, bed: str, flags: np.ndarray, now_ns: int) -> None:
        """A kinematics batch: its per-sample EstimateFlag bits, shape (n,)."""
        b = self._bed(bed, now_ns)
        b.last_data_ns = now_ns
        f = np.asarray(flags, dtype=np.uint32)
        n = int(np.count_nonzero(f & pb.ESTIMATE_FLAG_FORCE_OUT_OF_RANGE))
        if n:
            b.oor_ns = now_ns
            b.oor_count = n
            b.latched.add("force_out_of_range")

    def on_muscles(
        self,
        bed: str,
        names: Iterable[str],
        force_n: np.ndarray,
        solver_status: np.ndarray,
        now_ns: int,
    ) -> None:
        """A muscle batch: ``force_n`` (n_muscles, n) in the order of ``names``; SolverStatus (n,)."""
        b = self._bed(bed, now_ns)
        b.last_data_ns = now_ns
        names = tuple(names)
        f = np.asarray(force_n, dtype=float).reshape(len(names), -1)
        worst_name, worst_frac = "", 0.0
        if f.shape[1]:
            f0 = self._f0_for(names)
            with np.errstate(invalid="ignore", divide="ignore"):
                frac = np.where(np.isfinite(f), f, -np.inf).max(axis=1) / f0  # (n_muscles,)
            i = int(np.argmax(frac))
            if np.isfinite(frac[i]) and frac[i] > 0:
                worst_name, worst_frac = names[i], float(frac[i])
        capacity = int(np.count_nonzero(np.asarray(solver_status) == pb.SOLVER_STATUS_LEAST_VIOLATION))
        if worst_frac >= self.settings.near_max_fraction:
            b.near_max_ns = now_ns
            b.near_max_text = f"{worst_name} at {100 * worst_frac:.0f} % of its maximum force"
            b.latched.add("muscle_near_max")
        elif capacity:
            b.near_max_ns = now_ns
            b.near_max_text = f"load beyond the muscles' capacity in {capacity} samples"
            b.latched.add("muscle_near_max")

    def on_bed_status(self, bed: str, status: pb.Status, now_ns: int) -> None:
        """The acquisition's per-bed status: serial fault counters (monotonic)."""
        b = self._bed(bed, now_ns)
        if is_stopping(status):
            b.stop_announced = True
        faults = {k: int(v) for k, v in status.counters.items() if is_serial_fault_counter(k)}
        total = sum(faults.values())
        if b.serial_total is not None and total > b.serial_total:
            b.serial_increase_ns = now_ns
            b.latched.add("serial_faults")
            grown = [k for k, v in sorted(faults.items()) if v]
            b.serial_detail = f"{total - b.serial_total} new ({', '.join(f'{k}={faults[k]}' for k in grown)})"
            if status.level >= pb.LEVEL_WARNING and status.text:  # the bed host's own words: port and OS reason
                b.serial_detail += f": {status.text}"
        elif b.serial_total is not None and total < b.serial_total:
            pass  # the acquisition restarted its counters: a new baseline
        b.serial_total = total

    def on_estimator_status(self, instance: str, beds: Iterable[str], now_ns: int) -> None:
        """An estimator instance's service status: the beds it serves now."""
        self._estimators[instance] = (now_ns, frozenset(beds))

    def on_estimator_gone(self, instance: str) -> None:
        self._estimators.pop(instance, None)

    # ---- evaluation ------------------------------------------------------------------------------

    def served(self, bed: str, now_ns: int) -> bool:
        timeout = self.settings.estimator_status_timeout_s * 1e9
        return any(now_ns - t <= timeout and bed in beds for t, beds in self._estimators.values())

    def evaluate(self, now_ns: int) -> list[AlarmChange]:
        """Conditions of every bed at ``now_ns``; returns the alarms raised or cleared since last time."""
        changes: list[AlarmChange] = []
        for bed, b in self._beds.items():
            wanted = self._conditions(bed, b, now_ns)
            for cond in list(b.active):
                if cond not in wanted:
                    text, since = b.active.pop(cond)
                    changes.append(AlarmChange(bed, cond, False, f"ended ({text})", since, b.mode))
            b.latched.clear()
            for cond, text in wanted.items():
                if cond not in b.active:
                    since = self._wall_ns()
                    b.active[cond] = (text, since)
                    changes.append(AlarmChange(bed, cond, True, text, since, b.mode))
                else:
                    b.active[cond] = (text, b.active[cond][1])
        return changes

    def _conditions(self, bed: str, b: _Bed, now: int) -> dict[str, str]:
        s = self.settings
        out: dict[str, str] = {}
        replay = b.mode == pb.GENERATION_MODE_REPLAY
        tag = " (replayed data)" if replay else ""
        silent_s = (now - (b.last_data_ns if b.last_data_ns is not None else b.added_ns)) / 1e9
        no_data = silent_s > s.no_data_s
        if b.stop_announced and b.alive is not True:
            return out  # a planned stop: the bed is stopped, not offline, and silent on purpose
        if not replay:
            lost_s = (now - b.alive_changed_ns) / 1e9
            if b.alive is False and lost_s >= s.offline_confirm_s:
                out["bed_offline"] = f"bed {bed}: acquisition liveliness lost {lost_s:.0f} s ago"
            elif b.alive is None and b.expected and (now - b.added_ns) / 1e9 > s.offline_grace_s:
                out["bed_offline"] = f"bed {bed}: no acquisition seen since the station started"
            if b.alive and no_data and not self.served(bed, now):
                b.unserved_since_ns = b.unserved_since_ns if b.unserved_since_ns is not None else now
                if (now - b.unserved_since_ns) / 1e9 >= s.estimator_grace_s:
                    out["estimator_not_serving"] = f"bed {bed}: acquisition alive, no estimator lists the bed"
            else:
                b.unserved_since_ns = None
            recent = b.serial_increase_ns is not None and (now - b.serial_increase_ns) / 1e9 <= s.serial_fault_window_s
            if recent or "serial_faults" in b.latched:
                out["serial_faults"] = f"bed {bed}: {b.serial_detail}"
        # A lost token not yet confirmed as offline is not "no data" either: one root cause, one alarm.
        known = (b.last_data_ns is not None or b.alive is True) and not (b.alive is False and not replay)
        if known and no_data and "bed_offline" not in out and "estimator_not_serving" not in out:
            out["no_data"] = f"bed {bed}: no data for {silent_s:.0f} s{tag}"
        if "force_out_of_range" in b.latched or (b.oor_ns is not None and (now - b.oor_ns) / 1e9 <= s.limit_hold_s):
            out["force_out_of_range"] = f"bed {bed}: {b.oor_count} samples beyond the band's calibration{tag}"
        recent = b.near_max_ns is not None and (now - b.near_max_ns) / 1e9 <= s.limit_hold_s
        if "muscle_near_max" in b.latched or recent:
            out["muscle_near_max"] = f"bed {bed}: {b.near_max_text}{tag}"
        return out

    def _bed(self, bed: str, now_ns: int) -> _Bed:
        b = self._beds.get(bed)
        if b is None:
            b = self._beds[bed] = _Bed(added_ns=now_ns)
        return b
