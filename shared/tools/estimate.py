"""``musclemon estimate``: offline estimation of a recorded trial (CSV in, CSV out).

Usage::

    musclemon estimate --setup bed.toml --input trial.csv --out states.csv [--summary summary.json]

The input needs the columns ``t_s`` (time, s, increasing) and ``force_N`` (band force |F_rope|, N); any
other column is ignored. An empty or non-numeric force cell is read as NaN: that sample is flagged and
skipped, the others are estimated. The output has one row per input sample::

    t_s, theta_deg, omega_deg_s, rope_length_m,
    <M>_mt_length_m, <M>_moment_arm_m, <M>_force_N, <M>_active_N, <M>_passive_N,
    <M>_fiber_length_m, <M>_fiber_velocity_m_s, <M>_activation        (for each muscle M)
    solver_status, moment_residual_Nm

(moment arm: the paper's definition, + flexion; ``<M>_force_N`` is the muscle-tendon force; fibre
velocity + shortening, eq. 9; ``solver_status`` is ``musclemon.v1.SolverStatus`` by name). With
``--summary`` the repetitions and sets (Table 2, Fig. 13, repetition statistics) go to a JSON file.
A progress bar is drawn on stderr when it is a terminal. Exit status 0, or 2 for unusable input
(the message names the file, line and value).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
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


class InputError(MusclemonError, ValueError):
    """A trial CSV that cannot be read (names the file, line and value)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="musclemon estimate", description=__doc__.split("\n")[0])
    p.add_argument("--setup", type=Path, required=True, help="bed setup TOML")
    p.add_argument("--input", type=Path, required=True, help="trial CSV with columns t_s,force_N")
    p.add_argument("--out", type=Path, required=True, help="states CSV to write")
    p.add_argument("--summary", type=Path, help="JSON file for the repetition and set summaries")
    p.add_argument("--solver", choices=("waterfill", "piqp"), default="waterfill", help="static optimization solver")
    p.add_argument("--bounds", choices=("paper", "physiological"), default="paper", help="upper force bound (ADR 0030)")
    p.add_argument("--cost", choices=("total", "active"), default="total", help="stress of F_mt or of its active part")
    p.add_argument("--no-inertia", action="store_true", help="the paper's α = 0 in eq. 5")
    p.add_argument("--progress", choices=("auto", "always", "never"), default="auto", help="progress bar on stderr")
    return p


def read_trial(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, force_n) from a CSV with at least the columns ``t_s`` and ``force_N``."""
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
        try:
            for lineno, row in enumerate(reader, start=2):
                if not row or all(not c.strip() for c in row):
                    continue
                t_list.append(_time(row, it, path, lineno))
                f_list.append(_force(row, jf))
        except (UnicodeDecodeError, csv.Error) as exc:
            raise InputError(f"{path}: not a text CSV file ({exc})") from exc
    if not t_list:
        raise InputError(f"{path}: no samples after the header")
    t = np.array(t_list)
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0])
        raise InputError(f"{path}: t_s must increase, but sample {i + 2} has t_s={t[i + 1]!r} after {t[i]!r}")
    return t, np.array(f_list)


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
        return math.nan  # flagged INVALID_INPUT downstream and skipped


def output_columns(names: tuple[str, ...]) -> list[str]:
    cols = ["t_s", "theta_deg", "omega_deg_s", "rope_length_m"]
    for m in names:
        cols += [f"{m}_{suffix}" for suffix, _ in MUSCLE_COLUMNS]
    return [*cols, "solver_status", "moment_residual_Nm"]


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
    tmp = path.with_name(path.name + ".tmp")
    bar = _Progress(table.shape[0], progress)
    with tmp.open("w", encoding="utf-8", newline="") as f:
        f.write(",".join(cols) + "\n")
        for a in range(0, table.shape[0], chunk):
            b = min(table.shape[0], a + chunk)
            body = np.char.mod("%.9g", table[a:b])
            st = np.array([status_names.get(int(s), str(int(s))) for s in status[a:b]])
            rs = np.char.mod("%.6g", resid[a:b])
            rows = np.hstack([body, st[:, None], rs[:, None]])
            f.write("\n".join(",".join(r) for r in rows) + "\n")
            bar.update(b)
    bar.close()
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
    }


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from musclemon.bedsetup import load_setup
    from musclemon.model.chain import ChainOptions, run_offline
    from musclemon.model.states import ModelOptions
    from musclemon.model.static_opt import SKIPPED

    try:
        setup = load_setup(args.setup)
        t, force = read_trial(args.input)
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
    progress = args.progress == "always" or (args.progress == "auto" and sys.stderr.isatty())
    try:
        write_states(args.out, res, progress=progress)
        if args.summary is not None:
            tmp = args.summary.with_name(args.summary.name + ".tmp")
            tmp.write_text(json.dumps(summary_dict(res, args.setup, args.input), indent=2) + "\n", encoding="utf-8")
            tmp.replace(args.summary)
    except OSError as exc:
        print(f"musclemon estimate: cannot write {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2
    n_skipped = int((np.asarray(res.muscles.solver_status) == SKIPPED).sum())
    n_sets = sum(1 for s in res.summaries if type(s).__name__ == "SetSummary")
    print(
        f"musclemon estimate: {t.size} samples → {args.out} ({n_skipped} skipped); "
        f"{n_sets} sets, {sum(1 for s in res.summaries if type(s).__name__ == 'RepetitionSummary')} repetitions",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
