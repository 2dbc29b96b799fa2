"""``musclemon estimate``: offline estimation of a recorded trial (CSV in, CSV out).

Usage::

    musclemon estimate --setup bed.toml --input trial.csv --out states.csv [--summary summary.json] [--cues cues.csv]

The input needs the columns ``t_s`` (time, s, increasing) and ``force_N`` (band force |F_rope|, N); any
other column is ignored. The output has one row per input sample::

    t_s, theta_deg, omega_deg_s, rope_length_m,
    <M>_mt_length_m, <M>_moment_arm_m, <M>_force_N, <M>_active_N, <M>_passive_N,
    <M>_fiber_length_m, <M>_fiber_velocity_m_s, <M>_activation        (for each muscle M)
    solver_status, moment_residual_Nm, flags

(moment arm: the paper's definition, + flexion; ``<M>_force_N`` is the muscle-tendon force; fibre
velocity + shortening, eq. 9; ``solver_status`` is ``musclemon.v2.SolverStatus`` by name; ``flags`` the
sample's ``musclemon.v2.EstimateFlag`` names without the ``ESTIMATE_FLAG_`` prefix, joined by ``|``
in increasing bit order, e.g. ``SLACK|WARMUP``, empty when none). With ``--summary`` the repetitions
and sets (Table 2, Fig. 13, repetition statistics) go to a JSON file, with a ``cues`` list: the set-end
cues the setup's ``[prescription]`` raised (docs/prescription.md), each once with when it was raised and
cleared. ``--cues cues.csv`` writes the same cues as CSV, one row per cue (:data:`CUE_COLUMNS`: times in
s of the input's ``t_s``, ``cleared_t_s`` empty for a cue standing at the end). A progress bar is drawn
on stderr when it is a terminal.

**Bad rows.** A force cell that is not a number (or empty), a force outside the band's calibrated
range (the setup's ``[band]`` calibration points, or its ``[band.fit]`` range), and a force the
model cannot use (negative beyond the load cell's noise, infinite) make the run fail with exit
status 2 and nothing written: the message gives the count of each kind and the first rows as
``FILE:LINE`` with the column and the value (and "were the forces given in mN?" when they are a
thousand times the range). With ``--allow-bad-rows`` the same report is a warning on stderr and the
trial is estimated: those rows are flagged (``FORCE_OUT_OF_RANGE``, ``INVALID_INPUT``) and unreadable
ones skipped. Exit status 0, or 2 for unusable input (the message names the file, line and value).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from musclemon.errors import MusclemonError

MUSCLE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("mt_length_m", "mt_length_m"),
    ("moment_arm_m", "moment_arm_m"),
    ("force_N", "force_n"),
    ("active_N", "active_n"),
    ("passive_N", "passive_n"),
    ("fiber_length_m", "fiber_length_m"),
    ("fiber_velocity_m_s", "fiber_velocity_m_s"),
    ("activation", "activation"),
)
"""(column suffix, MuscleStates field) in output order."""


FIRST_BAD_ROWS = 5
"""How many bad rows the report names (then only the count)."""


class InputError(MusclemonError, ValueError):
    """A trial CSV that cannot be read (names the file, line and value)."""


@dataclass(frozen=True)
class Trial:
    """A trial CSV as read: one element per sample, and where each sample is in the file.

    Attributes
    ----------
    path : Path
        The file.
    t_s : (n,) float64 ndarray
        Times, s (strictly increasing).
    force_n : (n,) float64 ndarray
        Band force, N; NaN where the cell is not a number.
    line : (n,) int64 ndarray
        The file's line of each sample (1 is the header).
    unreadable : tuple of (int, str)
        (line, cell text) of every force cell that is not a number, in file order.
    """

    path: Path
    t_s: np.ndarray
    force_n: np.ndarray
    line: np.ndarray
    unreadable: tuple[tuple[int, str], ...] = ()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="musclemon estimate", description=__doc__.split("\n")[0])
    p.add_argument("--setup", type=Path, required=True, help="bed setup TOML")
    p.add_argument("--input", type=Path, required=True, help="trial CSV with columns t_s,force_N")
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="states CSV to write, one row per sample; its last column, flags, holds the sample's EstimateFlag"
        " names joined by | (e.g. SLACK|WARMUP; empty when none)",
    )
    p.add_argument(
        "--summary",
        type=Path,
        help='JSON file for the repetition and set summaries and the set-end cues (its "cues" list)',
    )
    p.add_argument(
        "--cues",
        type=Path,
        help="CSV file of the set-end cues the setup's [prescription] raised, one row per cue: "
        + ",".join(CUE_COLUMNS)
        + " (times in s of the input's t_s; cleared_t_s empty if the cue stood at the trial's end)",
    )
    p.add_argument("--solver", choices=("waterfill", "piqp"), default="waterfill", help="static optimization solver")
    p.add_argument("--bounds", choices=("paper", "physiological"), default="paper", help="upper force bound (ADR 0030)")
    p.add_argument("--cost", choices=("total", "active"), default="total", help="stress of F_mt or of its active part")
    p.add_argument("--no-inertia", action="store_true", help="the paper's α = 0 in eq. 5")
    p.add_argument("--progress", choices=("auto", "always", "never"), default="auto", help="progress bar on stderr")
    p.add_argument(
        "--allow-bad-rows",
        action="store_true",
        help="estimate even when force cells are unreadable or outside the band's calibrated range"
        " (default: refuse, exit 2); the count and the first lines are still printed, the rows flagged",
    )
    return p


def read_trial(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, force_n) from a CSV with at least the columns ``t_s`` and ``force_N`` (see :func:`read_trial_rows`)."""
    trial = read_trial_rows(path)
    return trial.t_s, trial.force_n


def read_trial_rows(path: Path) -> Trial:
    """The trial with each sample's line and every unreadable force cell.

    Raises
    ------
    InputError
        For a file that is not a CSV, a missing column, no samples, and a time that is not a number,
        not finite or not increasing (each naming ``FILE:LINE`` and the value). An unreadable force
        cell is not an error here: it is NaN, listed in :attr:`Trial.unreadable`.
    """
    try:
        fh = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot open ({exc.strerror})") from exc
    with fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise InputError(f"{path}: the file is empty") from None
        except (UnicodeDecodeError, csv.Error) as exc:
            raise InputError(f"{path}: not a text CSV file ({exc})") from exc
        names = [h.strip() for h in header]
        missing = [c for c in ("t_s", "force_N") if c not in names]
        if missing:
            raise InputError(f"{path}: column {missing[0]!r} is missing (have: {', '.join(names) or 'none'})")
        it, jf = names.index("t_s"), names.index("force_N")
        t_list: list[float] = []
        f_list: list[float] = []
        lines: list[int] = []
        unreadable: list[tuple[int, str]] = []
        try:
            for lineno, row in enumerate(reader, start=2):
                if not row or all(not c.strip() for c in row):
                    continue
                t_list.append(_time(row, it, path, lineno))
                f = _force(row, jf)
                if math.isnan(f) and (jf >= len(row) or row[jf].strip().lower() != "nan"):
                    unreadable.append((lineno, row[jf] if jf < len(row) else ""))
                f_list.append(f)
                lines.append(lineno)
        except (UnicodeDecodeError, csv.Error) as exc:
            raise InputError(f"{path}: not a text CSV file ({exc})") from exc
    if not t_list:
        raise InputError(f"{path}: no samples after the header")
    t = np.array(t_list)
    line = np.array(lines, dtype=np.int64)
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"{path}:{line[i + 1]}: t_s must increase, but t_s = {t[i + 1]:g} comes after"
            f" t_s = {t[i]:g} (line {line[i]})"
        )
    return Trial(path, t, np.array(f_list), line, tuple(unreadable))


def _time(row: list[str], i: int, path: Path, lineno: int) -> float:
    try:
        v = float(row[i])
    except (IndexError, ValueError):
        cell = row[i] if i < len(row) else ""
        raise InputError(f"{path}:{lineno}: t_s {cell!r} is not a number") from None
    if not math.isfinite(v):
        raise InputError(f"{path}:{lineno}: t_s {row[i]!r} is not a finite time")
    return v


def _force(row: list[str], j: int) -> float:
    try:
        return float(row[j])
    except (IndexError, ValueError):
        return math.nan  # listed as unreadable, flagged INVALID_INPUT downstream and skipped


# ---- bad rows --------------------------------------------------------------------------------------


def calibrated_range_n(setup) -> tuple[float, float]:
    """The band's calibrated force range, N: its ``[band.fit]`` range, else that of its calibration points."""
    fit = setup.band.fit
    if fit is not None:
        return float(fit.force_min_n), float(fit.force_max_n)
    forces = [f for _, f in setup.band.points]
    return float(min(forces)), float(max(forces))


@dataclass(frozen=True)
class BadRows:
    """The trial's rows the model cannot be trusted on, by kind: each a (count, first rows) pair."""

    total: int
    kinds: tuple[tuple[str, int], ...]  # (what, count), for the kinds that occur
    first: tuple[str, ...]  # "FILE:LINE: column force_N: ..." of the first rows, in file order
    hint: str = ""

    def __bool__(self) -> bool:
        return self.total > 0

    def report(self, n_samples: int) -> str:
        kinds = ", ".join(f"{n} {what}" for what, n in self.kinds)
        lines = [f"{self.total} of {n_samples} samples have unusable forces ({kinds}); first:"]
        lines += [f"  {row}" for row in self.first]
        if self.total > len(self.first):
            lines.append(f"  ... and {self.total - len(self.first)} more")
        if self.hint:
            lines.append(self.hint)
        return "\n".join(lines)


def find_bad_rows(trial: Trial, flags: np.ndarray, force_range_n: tuple[float, float]) -> BadRows:
    """The unreadable, out-of-range and unusable force rows of ``trial``.

    Parameters
    ----------
    trial : Trial
        The trial as read (lines and unreadable cells).
    flags : (n,) uint32 ndarray
        The chain's per-sample ``EstimateFlag`` bits (``res.muscles.flags``): FORCE_OUT_OF_RANGE and
        INVALID_INPUT are the model's own verdict, not recomputed here.
    force_range_n : (float, float)
        The band's calibrated range, N (for the message).
    """
    from musclemon.messages import musclemon_pb2 as pb

    flags = np.asarray(flags, dtype=np.uint32)
    lo, hi = force_range_n
    unreadable_lines = {ln for ln, _ in trial.unreadable}
    readable = ~np.isin(trial.line, list(unreadable_lines)) if unreadable_lines else np.ones(flags.shape, bool)
    out = ((flags & pb.ESTIMATE_FLAG_FORCE_OUT_OF_RANGE) != 0) & readable
    invalid = ((flags & pb.ESTIMATE_FLAG_INVALID_INPUT) != 0) & readable & ~out
    rows: list[tuple[int, str]] = [
        (ln, f"{trial.path}:{ln}: column force_N: " + (f"{cell!r} is not a number" if cell.strip() else "empty"))
        for ln, cell in trial.unreadable
    ]
    for i in np.flatnonzero(out)[:FIRST_BAD_ROWS]:
        rows.append(
            (
                int(trial.line[i]),
                f"{trial.path}:{trial.line[i]}: column force_N: {trial.force_n[i]:g} N"
                f" is outside the band's calibrated range {lo:g}-{hi:g} N",
            )
        )
    for i in np.flatnonzero(invalid)[:FIRST_BAD_ROWS]:
        rows.append(
            (
                int(trial.line[i]),
                f"{trial.path}:{trial.line[i]}: column force_N: {trial.force_n[i]:g} N"
                " is not a usable force (negative beyond the load cell's noise, or not finite)",
            )
        )
    rows.sort()
    kinds = tuple(
        (what, n)
        for what, n in (
            ("unreadable cells", len(trial.unreadable)),
            (f"outside the band's calibrated range {lo:g}-{hi:g} N", int(out.sum())),
            ("not usable", int(invalid.sum())),
        )
        if n
    )
    hint = ""
    if out.any():
        big = float(np.nanmax(np.where(out, trial.force_n, np.nan)))
        # a thousand times the range, give or take what a strong pull past the last point adds
        if hi > 0 and 100.0 * hi <= big <= 3000.0 * hi:
            hint = f"the largest force is {big:g} N, {big / hi:.0f} times the range: were the forces given in mN?"
    total = len(trial.unreadable) + int(out.sum()) + int(invalid.sum())
    return BadRows(total, kinds, tuple(r for _, r in rows[:FIRST_BAD_ROWS]), hint)


def flag_names(flags: np.ndarray) -> np.ndarray:
    """Each sample's ``EstimateFlag`` names without the prefix, joined by ``|`` ("" for none).

    Parameters
    ----------
    flags : (n,) integer ndarray
        EstimateFlag bits per sample (``res.muscles.flags``).

    Returns
    -------
    (n,) str ndarray
        e.g. ``"SLACK|WARMUP"``; a bit without a name in the enum is written as its value.
    """
    from musclemon.messages import musclemon_pb2 as pb

    flags = np.asarray(flags, dtype=np.int64)
    bits = sorted(v for v in pb.EstimateFlag.values() if v)
    names = {v: pb.EstimateFlag.Name(v).removeprefix("ESTIMATE_FLAG_") for v in bits}
    values, inverse = np.unique(flags, return_inverse=True)
    text = []
    for v in values.tolist():
        parts = [names[b] for b in bits if v & b]
        rest = v & ~sum(bits)
        parts += [str(1 << k) for k in range(63) if rest >> k & 1]
        text.append("|".join(parts))
    return np.array(text, dtype=object)[inverse.reshape(-1)] if text else np.array([], dtype=object)


def output_columns(names: tuple[str, ...]) -> list[str]:
    cols = ["t_s", "theta_deg", "omega_deg_s", "rope_length_m"]
    for m in names:
        cols += [f"{m}_{suffix}" for suffix, _ in MUSCLE_COLUMNS]
    return [*cols, "solver_status", "moment_residual_Nm", "flags"]


def _table(res) -> tuple[list[str], np.ndarray]:
    kin, mus = res.kinematics, res.muscles
    parts = [
        res.t_s[:, None],
        np.degrees(kin.theta_rad)[:, None],
        np.degrees(kin.omega_rad_s)[:, None],
        np.asarray(kin.band_length_m, float)[:, None],
    ]
    n, m = mus.force_n.shape
    per_muscle = np.stack([getattr(mus, field) for _, field in MUSCLE_COLUMNS], axis=2)  # (n, m, k)
    parts.append(per_muscle.reshape(n, m * len(MUSCLE_COLUMNS)))
    return output_columns(mus.names), np.hstack(parts)


class _Progress:
    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled, self._last = max(total, 1), enabled, -1

    def update(self, done: int) -> None:
        if not self.enabled:
            return
        pct = int(100 * done / self.total)
        if pct != self._last:
            bar = "#" * (pct // 4)
            sys.stderr.write(f"\rwriting states [{bar:<25}] {pct:3d}% ({done}/{self.total} samples)")
            sys.stderr.flush()
            self._last = pct

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def write_states(path: Path, res, *, progress: bool = False, chunk: int = 20_000) -> None:
    """Write the states CSV atomically (temp file + rename)."""
    from musclemon.messages import musclemon_pb2 as pb

    cols, table = _table(res)
    status = np.asarray(res.muscles.solver_status)
    status_names = {v: pb.SolverStatus.Name(v).removeprefix("SOLVER_STATUS_") for v in pb.SolverStatus.values()}
    resid = np.asarray(res.muscles.moment_residual_nm, float)
    names = flag_names(res.muscles.flags)  # the chain's own flags, never recomputed here
    tmp = path.with_name(path.name + ".tmp")
    bar = _Progress(table.shape[0], progress)
    with tmp.open("w", encoding="utf-8", newline="") as f:
        f.write(",".join(cols) + "\n")
        for a in range(0, table.shape[0], chunk):
            b = min(table.shape[0], a + chunk)
            body = np.char.mod("%.9g", table[a:b])
            st = np.array([status_names.get(int(s), str(int(s))) for s in status[a:b]])
            rs = np.char.mod("%.6g", resid[a:b])
            rows = np.hstack([body, st[:, None], rs[:, None], names[a:b, None].astype(str)])
            f.write("\n".join(",".join(r) for r in rows) + "\n")
            bar.update(b)
    bar.close()
    tmp.replace(path)


CUE_COLUMNS = (
    "kind",
    "set_number",
    "repetition_number",
    "raised_t_s",
    "cleared_t_s",
    "measure",
    "velocity_loss_pct",
    "velocity_loss_stop_pct",
    "range_of_motion_deg",
    "target_range_of_motion_deg",
    "repetitions",
    "prescribed_repetitions",
    "text",
)
"""The columns of ``--cues`` and the keys of each entry of the summary's ``cues`` list."""


def cue_rows(summaries: list) -> list[dict]:
    """One row per set-end cue (docs/prescription.md) of the chain's summaries: raised and cleared paired."""
    from musclemon.messages import musclemon_pb2 as pb
    from musclemon.recording.cues import pair_cues

    rows = []
    for rc in pair_cues(("", "", c, None) for c in summaries if isinstance(c, pb.Cue)):
        c = rc.raised
        cleared = rc.cleared.cleared_t_device_ns if rc.cleared is not None else 0
        rows.append(
            {
                "kind": pb.CueKind.Name(c.kind).removeprefix("CUE_KIND_"),
                "set_number": int(c.set_number),
                "repetition_number": int(c.repetition_number),
                "raised_t_s": c.raised_t_device_ns * 1e-9,
                "cleared_t_s": cleared * 1e-9 if cleared else None,
                "measure": pb.VelocityLossMeasure.Name(c.measure).removeprefix("VELOCITY_LOSS_MEASURE_").lower(),
                "velocity_loss_pct": float(c.velocity_loss_pct),
                "velocity_loss_stop_pct": float(c.velocity_loss_stop_pct),
                "range_of_motion_deg": math.degrees(c.range_of_motion_rad),
                "target_range_of_motion_deg": math.degrees(c.target_range_of_motion_rad),
                "repetitions": int(c.repetitions),
                "prescribed_repetitions": int(c.prescribed_repetitions),
                "text": c.text,
            }
        )
    return rows


def write_cues(path: Path, rows: list[dict]) -> None:
    """The cues as CSV (:data:`CUE_COLUMNS`), written whole or not at all."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=CUE_COLUMNS, lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    tmp.replace(path)


def summary_dict(res, setup_path: Path, input_path: Path) -> dict:
    from google.protobuf.json_format import MessageToDict

    from musclemon.messages import musclemon_pb2 as pb

    status = np.asarray(res.muscles.solver_status)
    counts = {pb.SolverStatus.Name(int(v)): int((status == v).sum()) for v in np.unique(status)}

    def _d(msg) -> dict:
        return MessageToDict(
            msg,
            always_print_fields_with_no_presence=True,
            preserving_proto_field_name=True,
            unquote_int64_if_possible=True,
        )

    reps = [_d(s) for s in res.summaries if isinstance(s, pb.RepetitionSummary)]
    sets = [_d(s) for s in res.summaries if isinstance(s, pb.SetSummary)]
    return {
        "setup": str(setup_path),
        "input": str(input_path),
        "samples": int(status.size),
        "solver_status": counts,
        "sets": sets,
        "repetitions": reps,
        "cues": cue_rows(res.summaries),
    }


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from musclemon.bedsetup import load_setup
    from musclemon.model.chain import ChainOptions, run_offline
    from musclemon.model.states import ModelOptions
    from musclemon.model.static_opt import SKIPPED

    try:
        setup = load_setup(args.setup)
        trial = read_trial_rows(args.input)
        t, force = trial.t_s, trial.force_n
        options = ChainOptions(
            model=ModelOptions(
                solver=args.solver,
                bounds=args.bounds,
                cost=args.cost,
                inertia=not args.no_inertia,
            )
        )
        res = run_offline(setup, t, force, options=options)
    except MusclemonError as exc:
        print(f"musclemon estimate: {exc}", file=sys.stderr)
        return 2
    bad = find_bad_rows(trial, res.muscles.flags, calibrated_range_n(setup))
    if bad and not args.allow_bad_rows:
        print(
            f"musclemon estimate: {args.input}: {bad.report(t.size)}\n"
            "nothing written; --allow-bad-rows estimates anyway (those rows flagged in the flags column)",
            file=sys.stderr,
        )
        return 2
    if bad:
        print(
            f"musclemon estimate: warning: {args.input}: {bad.report(t.size)}\n"
            "estimating anyway (--allow-bad-rows): those rows are flagged in the flags column",
            file=sys.stderr,
        )
    progress = args.progress == "always" or (args.progress == "auto" and sys.stderr.isatty())
    try:
        write_states(args.out, res, progress=progress)
        if args.summary is not None:
            tmp = args.summary.with_name(args.summary.name + ".tmp")
            tmp.write_text(json.dumps(summary_dict(res, args.setup, args.input), indent=2) + "\n", encoding="utf-8")
            tmp.replace(args.summary)
        if args.cues is not None:
            write_cues(args.cues, cue_rows(res.summaries))
    except OSError as exc:
        print(f"musclemon estimate: cannot write {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2
    n_skipped = int((np.asarray(res.muscles.solver_status) == SKIPPED).sum())
    n_sets = sum(1 for s in res.summaries if type(s).__name__ == "SetSummary")
    print(
        f"musclemon estimate: {t.size} samples → {args.out} ({n_skipped} skipped"
        f"{f', {bad.total} bad rows allowed' if bad else ''}); "
        f"{n_sets} sets, {sum(1 for s in res.summaries if type(s).__name__ == 'RepetitionSummary')} repetitions",
        file=sys.stderr,
    )
    if args.cues is not None and setup.prescription is None:
        print(f"musclemon estimate: {args.setup} has no [prescription]: {args.cues} lists no cue", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
