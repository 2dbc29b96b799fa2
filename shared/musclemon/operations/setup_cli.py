"""``musclemon setup new|show|check|push|pull``: a bed's setup file, typed in, inspected, validated, sent.

* ``new FILE`` asks for the ruler measurements (Fig. 3), the band's calibration points (Fig. 4, typed
  or from a file), the load cell (optional) and the patient, one prompt at a time with the unit, a
  default and validation, and writes the file (the paper's GUI, Fig. 13). It reads standard input
  line by line, so it works in a pipe too.
* ``show FILE`` prints the setup in the file's units with what follows from it (the taut angle θ0).
* ``check FILE...`` validates and explains every problem (exit 1 if any file is bad).
* ``pull --ward W --bed B [--out FILE]`` fetches the setup the running acquisition serves.
* ``push FILE --ward W --bed B`` sends the file to the running acquisition of that bed (a query on
  ``command_key(ward, bed, "setup")``), which checks it, keeps it on disk and announces it; a
  rejected setup changes nothing and the reason is printed (exit 1); no answer is exit 3.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

from musclemon.bedsetup import (
    BedSetup,
    geometry_problem,
    load_setup,
    save_setup,
    setup_from_dict,
    setup_to_dict,
)
from musclemon.errors import InvalidIdError, MusclemonError, SetupError

PAPER_GEOMETRY_MM = {"S1_mm": 1080.0, "S2_mm": 1384.0, "L1_mm": 270.0, "L2_mm": 304.0, "L0_mm": 870.0, "H_mm": 230.0}
"""The paper's setup (section 3.1), offered as defaults."""
_GEOMETRY_PROMPTS = {
    "S1_mm": "S1: elbow, distance from the band's anchor D along the bed",
    "S2_mm": "S2: shoulder, distance from the anchor D along the bed",
    "L1_mm": "L1: forearm, elbow to the hand (band attachment)",
    "L2_mm": "L2: upper arm, shoulder to elbow",
    "L0_mm": "L0: band length when just taut (slack length)",
    "H_mm": "H: height of the anchor D above the arm's plane",
}
MAX_TRIES = 5


class _InputEndedError(MusclemonError):
    """Standard input ended before every answer was given."""


class _Prompter:
    """Asks one question at a time on ``out`` and reads the answer from ``inp`` (a pipe works)."""

    def __init__(self, inp: TextIO, out: TextIO) -> None:
        self.inp = inp
        self.out = out

    def ask(self, label: str, parse: Callable[[str], Any], *, unit: str = "", default: Any = None) -> Any:
        unit_txt = f" [{unit}]" if unit else ""
        default_txt = f" (default {_fmt(default)})" if default is not None else ""
        for _ in range(MAX_TRIES):
            self.out.write(f"{label}{unit_txt}{default_txt}: ")
            self.out.flush()
            line = self.inp.readline()
            if line == "":
                self.out.write("\n")
                raise _InputEndedError(f"input ended before an answer to {label!r}")
            text = line.strip()
            if not _isatty(self.inp):
                self.out.write(text + "\n")  # piped answers: show them, so the transcript reads well
            if text == "":
                if default is not None:
                    return parse(_fmt(default))
                return None
            try:
                return parse(text)
            except ValueError as exc:
                self.out.write(f"  {exc}; try again\n")
        raise _InputEndedError(f"no valid answer to {label!r} after {MAX_TRIES} tries")


def _isatty(f: TextIO) -> bool:
    try:
        return f.isatty()
    except (AttributeError, ValueError):
        return False


def _fmt(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _number(lo: float, hi: float, what: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise ValueError(f"{text!r} is not a number") from None
        if not math.isfinite(v) or not lo <= v <= hi:
            raise ValueError(f"{what} must be between {lo:g} and {hi:g}, got {text}")
        return v

    return parse


def _length_mm(key: str) -> Callable[[str], float]:
    """A geometry answer, checked against the same plausible range as the file (a metre value is refused)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise ValueError(f"{text!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"{key} must be a finite length in mm, got {text}")
        why = geometry_problem(key, v)
        if why is not None:
            raise ValueError(why)
        return v

    return parse


def _side(text: str) -> str:
    t = text.lower()
    if t in ("r", "right"):
        return "right"
    if t in ("l", "left"):
        return "left"
    raise ValueError(f"{text!r} is neither right nor left")


def _point(text: str) -> tuple[float, float]:
    parts = text.replace(";", ",").replace(" ", ",").split(",")
    parts = [p for p in parts if p]
    if len(parts) != 2:
        raise ValueError(f"{text!r}: give two numbers, length change in mm and force in N, e.g. 50, 7.3")
    try:
        dl, f = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"{text!r}: not two numbers") from None
    if not (math.isfinite(dl) and math.isfinite(f)) or dl < 0 or f < 0:
        raise ValueError(f"{text!r}: length change and force must be finite and not negative")
    return dl, f


def read_calibration_file(path: Path) -> list[list[float]]:
    """Calibration points from a CSV of ``length change mm, force N`` rows (a header row is allowed)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SetupError(f"calibration file {str(path)!r} cannot be read: {exc}") from None
    pts: list[list[float]] = []
    for i, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or row[0].strip().startswith("#"):
            continue
        try:
            dl, f = _point(",".join(row))
        except ValueError as exc:
            if i == 1 and not pts:
                continue  # header
            raise SetupError(f"calibration file {str(path)!r} line {i}: {exc}") from None
        pts.append([dl, f])
    return pts


def _existing_path(text: str) -> Path:
    p = Path(text).expanduser()
    if not p.is_file():
        raise ValueError(f"no file {text!r}")
    return p


def interview(inp: TextIO, out: TextIO, defaults: dict[str, Any] | None = None) -> dict[str, Any]:
    """Ask for every field of a setup; return the document in the file's units (not yet validated)."""
    d = defaults or {}
    ask = _Prompter(inp, out).ask
    out.write("Bed geometry (Fig. 3), measured with a ruler:\n")
    geo_d = d.get("geometry", PAPER_GEOMETRY_MM)
    geometry = {
        k: ask(label, _length_mm(k), unit="mm", default=float(geo_d.get(k, PAPER_GEOMETRY_MM[k])))
        for k, label in _GEOMETRY_PROMPTS.items()
    }
    out.write("Band calibration (Fig. 4): points of [length change in mm, force in N], at least 4.\n")
    cal_file = ask("File of calibration points, CSV of mm, N (Enter to type them)", _existing_path)
    if cal_file is not None:
        points = read_calibration_file(cal_file)
        out.write(f"  {len(points)} points read from {cal_file}\n")
    else:
        old = d.get("band", {}).get("calibration")
        points = []
        if old:
            keep = ask(f"Keep the {len(old)} points typed before? (y/n)", _yes_no, default="y")
            if keep:
                points = [list(p) for p in old]
        for _ in range(1000):
            enough = len(points) >= 4
            label = f"Point {len(points) + 1}: length change, force" + (" (Enter when done)" if enough else "")
            pt = ask(label, _point, unit="mm, N")
            if pt is None:
                if enough:
                    break
                out.write("  at least 4 points are needed to fit eq. 1\n")
                continue
            points.append(list(pt))
    out.write("Load cell (Enter to skip: `musclemon calibrate loadcell` can add it later):\n")
    lc_d = d.get("loadcell", {})
    offset = ask(
        "Offset, ADC counts with the band slack",
        _number(-(2**31), 2**31, "offset"),
        unit="counts",
        default=lc_d.get("offset_counts"),
    )
    loadcell = None
    if offset is not None:
        scale = ask("Scale, ADC counts per newton", _nonzero, unit="counts/N", default=lc_d.get("scale_counts_per_N"))
        if scale is not None:
            loadcell = {"offset_counts": offset, "scale_counts_per_N": scale}
    out.write("Patient:\n")
    p_d = d.get("patient", {})
    patient = {
        "body_mass_kg": ask(
            "Body mass", _number(20.0, 350.0, "body mass"), unit="kg", default=float(p_d.get("body_mass_kg", 70.0))
        ),
        "side": ask("Side trained (right/left)", _side, default=p_d.get("side", "right")),
        "forearm_rotation_deg": ask(
            "Forearm rotation (0 neutral, + supination)",
            _number(-90.0, 90.0, "rotation"),
            unit="deg",
            default=float(p_d.get("forearm_rotation_deg", 0.0)),
        ),
    }
    doc: dict[str, Any] = {
        "format_version": 1,
        "geometry": geometry,
        "band": {"calibration": points},
        "patient": patient,
    }
    if loadcell is not None:
        doc["loadcell"] = loadcell
    return doc


def _yes_no(text: str) -> bool:
    t = text.lower()
    if t in ("y", "yes"):
        return True
    if t in ("n", "no"):
        return False
    raise ValueError(f"{text!r}: answer y or n")


def _nonzero(text: str) -> float:
    v = _number(-1e12, 1e12, "scale")(text)
    if v == 0:
        raise ValueError("the scale must not be zero")
    return v


# ---- subcommands ---------------------------------------------------------------------------------


def cmd_new(args: argparse.Namespace, inp: TextIO = sys.stdin, out: TextIO = sys.stdout) -> int:
    path: Path = args.file
    if path.exists() and not args.force:
        print(f"musclemon setup new: {path} exists (use --force to replace it)", file=sys.stderr)
        return 2
    defaults = setup_to_dict(load_setup(args.defaults)) if args.defaults else None
    for round_ in range(3):
        try:
            doc = interview(inp, out, defaults)
        except _InputEndedError as exc:
            print(f"musclemon setup new: {exc}; nothing written", file=sys.stderr)
            return 1
        except SetupError as exc:
            print(f"musclemon setup new: {exc}; nothing written", file=sys.stderr)
            return 1
        try:
            setup = setup_from_dict(doc, source=str(path))
        except SetupError as exc:
            out.write(f"The setup is not valid ({len(exc.problems)} problems):\n")
            for p in exc.problems:
                out.write(f"  - {p}\n")
            if round_ < 2:
                out.write("Answer again (your answers are the defaults):\n")
            defaults = doc
            continue
        save_setup(setup, path)
        out.write(f"wrote {path}\n")
        for w in setup.warnings:
            out.write(f"  warning: {w}\n")
        return 0
    print("musclemon setup new: still not valid after 3 rounds; nothing written", file=sys.stderr)
    return 1


def describe(s: BedSetup) -> str:
    """The setup as a person reads it, in the file's units."""
    g = s.geometry
    pts = s.band.points
    lines = [
        "geometry (mm): "
        + ", ".join(
            f"{k} {v * 1e3:g}"
            for k, v in (("S1", g.s1_m), ("S2", g.s2_m), ("L1", g.l1_m), ("L2", g.l2_m), ("L0", g.l0_m), ("H", g.h_m))
        ),
        f"band taut from θ0 = {math.degrees(s.taut_angle_rad):.1f} deg",
        f"band calibration: {len(pts)} points, {pts[0][0] * 1e3:g}-{pts[-1][0] * 1e3:g} mm,"
        f" {pts[0][1]:g}-{pts[-1][1]:g} N"
        + (f"; fit of degree {s.band.fit.degree}" if s.band.fit else "; not fitted yet"),
    ]
    if s.loadcell is None:
        lines.append("load cell: not calibrated (forces will be NaN until `musclemon calibrate loadcell`)")
    else:
        lc = s.loadcell
        lines.append(
            f"load cell: offset {lc.offset_counts:g} counts, scale {lc.scale_counts_per_n:g} counts/N"
            + (f", tared {lc.tare_utc}" if lc.tare_utc else "")
        )
    p = s.patient
    lines.append(
        f"patient: {p.body_mass_kg:g} kg, {p.side} arm, forearm rotation {math.degrees(p.forearm_rotation_rad):g} deg"
    )
    if s.prescription is not None:
        from musclemon.model.cues import describe_prescription

        lines.append(describe_prescription(s.prescription))
    lines += [f"warning: {w}" for w in s.warnings]
    lines.append(f"sha256 {s.digest()}")
    return "\n".join(lines)


def cmd_show(args: argparse.Namespace) -> int:
    try:
        s = load_setup(args.file)
    except SetupError as exc:
        _print_problems(args.file, exc)
        return 1
    print(f"{args.file}:")
    print(describe(s))
    return 0


def _print_problems(path: Path, exc: SetupError) -> None:
    n = len(exc.problems)
    print(f"{path}: {n} problem{'s' if n != 1 else ''}:")
    for p in exc.problems:
        print(f"  - {p}")


def cmd_check(args: argparse.Namespace) -> int:
    bad = 0
    for path in args.files:
        try:
            s = load_setup(path)
        except SetupError as exc:
            bad += 1
            _print_problems(path, exc)
            continue
        print(f"{path}: ok" + (" (no load-cell calibration yet)" if s.loadcell is None else ""))
        for w in s.warnings:
            print(f"  warning: {w}")
    return 1 if bad else 0


def cmd_push(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import zenoh

    from musclemon import keys
    from musclemon.bus.config import config_from_parsed
    from musclemon.bus.service import default_instance
    from musclemon.messages import codec
    from musclemon.messages import musclemon_pb2 as pb

    try:
        key = keys.command_key(args.ward, args.bed, keys.Verb.SETUP)
    except InvalidIdError as exc:
        parser.error(str(exc))
    try:
        text = args.file.read_text(encoding="utf-8")
    except OSError as exc:
        print(f"musclemon setup push: cannot read {args.file}: {exc}", file=sys.stderr)
        return 2
    if not args.no_local_check:
        try:
            load_setup(args.file)
        except SetupError as exc:
            _print_problems(args.file, exc)
            print("not sent: fix the file first (musclemon setup check)")
            return 1
    conf = config_from_parsed(parser, args)
    req = pb.CommandRequest(
        header=codec.make_header(
            pb.CommandRequest, ward=args.ward, bed=args.bed, source=f"setup-push/{default_instance()}"
        ),
        verb=keys.Verb.SETUP.value,
        setup_toml=text,
    )
    import time

    deadline = time.monotonic() + args.timeout_s
    with zenoh.open(conf) as session:
        # A new session learns the bus's queryables asynchronously: a query sent before that reaches
        # nobody and ends at once with no reply, so ask again (only then) until the deadline.
        while True:
            left = max(0.1, deadline - time.monotonic())
            replies = list(session.get(key, payload=codec.encode(req), timeout=left))
            if replies or time.monotonic() >= deadline:
                break
            time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))
    for r in replies:
        if r.ok is None:
            print(f"musclemon setup push: error reply: {r.err.payload.to_string() if r.err else '?'}", file=sys.stderr)
            continue
        try:
            rep = codec.decode(r.ok.payload.to_bytes(), pb.CommandReply, key=str(r.ok.key_expr))
        except MusclemonError as exc:
            print(f"musclemon setup push: unreadable reply: {exc}", file=sys.stderr)
            continue
        if rep.ok:
            print(f"accepted by {rep.header.source}: {rep.detail}")
            return 0
        print(f"rejected by {rep.header.source}: {rep.error}")
        print("nothing changed")
        return 1
    print(
        f"musclemon setup push: no acquisition answered for ward {args.ward} bed {args.bed}"
        f" within {args.timeout_s:g} s (is it running and on this bus?)",
        file=sys.stderr,
    )
    return 3


def cmd_pull(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """Fetch the setup a running acquisition serves (its queryable) and print or write it."""
    import time

    import zenoh

    from musclemon import keys
    from musclemon.bus.config import config_from_parsed
    from musclemon.messages import codec
    from musclemon.messages import musclemon_pb2 as pb

    try:
        key = keys.setup_key(args.ward, args.bed)
    except InvalidIdError as exc:
        parser.error(str(exc))
    conf = config_from_parsed(parser, args)
    deadline = time.monotonic() + args.timeout_s
    with zenoh.open(conf) as session:
        while True:
            replies = [r.ok for r in session.get(key, timeout=max(0.1, deadline - time.monotonic())) if r.ok]
            if replies or time.monotonic() >= deadline:
                break
            time.sleep(0.2)
    for sample in replies:
        try:
            msg = codec.decode(sample.payload.to_bytes(), pb.Setup, key=str(sample.key_expr))
        except MusclemonError as exc:
            print(f"musclemon setup pull: unreadable reply: {exc}", file=sys.stderr)
            continue
        if args.out is None:
            sys.stdout.write(msg.toml)
        else:
            args.out.write_text(msg.toml, encoding="utf-8")
            print(f"wrote {args.out} (revision {msg.revision}, from {msg.origin}, sha256 {msg.sha256[:12]}…)")
        return 0
    print(f"musclemon setup pull: no acquisition answered for ward {args.ward} bed {args.bed}", file=sys.stderr)
    return 3


def build_parser() -> argparse.ArgumentParser:
    from musclemon.bus.config import add_bus_args

    p = argparse.ArgumentParser(prog="musclemon setup", description="Create, show, check and push a bed's setup file.")
    sub = p.add_subparsers(dest="command", required=True)
    n = sub.add_parser("new", help="type in a new setup, one prompt at a time")
    n.add_argument("file", type=Path, help="setup file to write")
    n.add_argument("--force", action="store_true", help="replace an existing file")
    n.add_argument("--defaults", type=Path, default=None, help="take the defaults from this setup file")
    s = sub.add_parser("show", help="print a setup in the file's units")
    s.add_argument("file", type=Path)
    c = sub.add_parser("check", help="validate setup files and explain every problem")
    c.add_argument("files", type=Path, nargs="+")
    u = sub.add_parser("push", help="send a setup to the running acquisition of a bed")
    u.add_argument("file", type=Path)
    u.add_argument("--ward", required=True)
    u.add_argument("--bed", required=True)
    u.add_argument("--timeout-s", type=float, default=10.0, help="how long to wait for the answer, s (default 10)")
    u.add_argument("--no-local-check", action="store_true", help="send without validating here first (tests)")
    add_bus_args(u)
    g = sub.add_parser("pull", help="fetch the setup a running acquisition serves")
    g.add_argument("--ward", required=True)
    g.add_argument("--bed", required=True)
    g.add_argument("--out", type=Path, default=None, help="write it here (default: print it)")
    g.add_argument("--timeout-s", type=float, default=10.0, help="how long to wait for the answer, s (default 10)")
    add_bus_args(g)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "new":
        try:
            return cmd_new(args)
        except SetupError as exc:
            print(f"musclemon setup new: {exc}", file=sys.stderr)
            return 2
    if args.command == "show":
        return cmd_show(args)
    if args.command == "check":
        return cmd_check(args)
    if args.command == "pull":
        return cmd_pull(args, parser)
    return cmd_push(args, parser)


if __name__ == "__main__":
    raise SystemExit(main())
