"""``musclemon calibrate band|loadcell``: fit eq. 1 from Fig. 4 points; tare and scale the load cell.

    musclemon calibrate band [POINTS.csv] --setup bed.toml [--degree N] [--plot fig4.png] [--dry-run]
    musclemon calibrate loadcell --setup bed.toml --from-csv counts.csv --known-mass-kg 2.0
    musclemon calibrate loadcell --setup bed.toml --ward W --bed B [zenoh flags] --known-mass-kg 2.0
    musclemon calibrate loadcell --setup bed.toml --ward W --bed B --tare-only      # re-tare (drift)

``band`` reads points (header ``length_change_mm,force_N``; without a file, the setup's own
``[band].calibration``), prints the fit, its cross-validation and residuals, and writes the points
and ``[band.fit]`` into the setup. ``loadcell`` reads raw ADC counts from a CSV (column ``counts`` or
``adc_counts``, optional ``phase`` = tare/load) or live from the bed's ``raw`` key, and writes
``[loadcell]``. Exit codes: 0 done, 1 calibration refused (nothing written), 2 bad usage or input.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from musclemon.argtypes import int_in
from musclemon.bedsetup import BandCalibration, BedSetup, load_setup, save_setup, setup_from_dict, setup_to_dict
from musclemon.errors import CalibrationError, MusclemonError

_MM = 1e-3


# ---- band ------------------------------------------------------------------------------------------


def read_band_points_csv(path: Path) -> np.ndarray:
    """(n, 2) [length change m, force N] from a CSV with columns ``length_change_mm`` and ``force_N``."""
    rows = _read_csv(path)
    header = rows[0]
    try:
        i_l, i_f = header.index("length_change_mm"), header.index("force_N")
    except ValueError:
        raise CalibrationError(
            f"{str(path)!r}: the first line must name the columns length_change_mm and force_N, got {header}"
        ) from None
    pts = []
    for k, row in enumerate(rows[1:], start=2):
        try:
            pts.append((float(row[i_l]) * _MM, float(row[i_f])))
        except (ValueError, IndexError):
            raise CalibrationError(f"{str(path)!r} line {k}: expected two numbers, got {row}") from None
    return np.array(pts, dtype=float).reshape(-1, 2)


def _read_csv(path: Path) -> list[list[str]]:
    try:
        with open(path, encoding="utf-8", newline="") as f:
            rows = [[c.strip() for c in r] for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    except OSError as exc:
        raise CalibrationError(f"cannot read {str(path)!r}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise CalibrationError(f"{str(path)!r} is not a UTF-8 text file") from None
    if not rows:
        raise CalibrationError(f"{str(path)!r} is empty")
    return rows


def band_report(setup: BedSetup, points_m_n: np.ndarray, degree: int | None) -> tuple[object, str]:
    """Fit the band and return (BandFit, a printable report)."""
    from musclemon.ejaem.angle import AngleSolver
    from musclemon.ejaem.band import BandModel, cross_validate, fit_band, residuals_m

    fit = fit_band(points_m_n, degree)
    lines = [f"band fit of eq. 1: ΔL(F) = Σ c_k F^k, degree {fit.degree}" + (" (given)" if degree else "")]
    try:
        cv = cross_validate(points_m_n)
        lines.append("  leave-one-out RMS error by degree:")
        for d, r, ok in zip(cv.degrees, cv.rms_m, cv.monotonic, strict=True):
            mark = " <- chosen" if (d == cv.chosen and degree is None) else ""
            lines.append(f"    degree {d}: " + (f"{r / _MM:.3f} mm{mark}" if ok else "not monotonic"))
    except CalibrationError as exc:
        lines.append(f"  cross-validation: {exc}")
    lines.append(
        "  coefficients (mm / N^k): " + ", ".join(f"c{k}={c / _MM:.6g}" for k, c in enumerate(fit.coefficients))
    )
    lines.append(
        f"  calibrated range: {fit.force_min_n:g}-{fit.force_max_n:g} N; RMS residual {fit.rms_residual_m / _MM:.3f} mm"
    )
    lines.append("  point   ΔL (mm)   force (N)   fit - point (mm)")
    res = residuals_m(fit, points_m_n)
    for i, ((dl, f), r) in enumerate(zip(points_m_n, res, strict=True)):
        lines.append(f"  {i:5d} {dl / _MM:9.2f} {f:11.3f} {r / _MM:+14.3f}")
    model = BandModel(fit, setup.geometry.l0_m)
    solver = AngleSolver(setup.geometry)
    th_max, ok = solver.theta_rad(model.length_max_m)
    top = f"{math.degrees(float(th_max)):.1f}" if bool(ok) else "beyond reach"
    lines.append(
        f"  elbow angle covered: θ0 = {math.degrees(solver.theta0_rad):.2f}° (band taut) to {top}° at"
        f" {fit.force_max_n:g} N; below θ0 the band is slack and θ is reported as θ0"
    )
    return fit, "\n".join(lines)


def plot_band(setup: BedSetup, points_m_n: np.ndarray, fit, path: Path) -> None:
    """Fig. 4: the points and the fitted load–length-change curve (with the flagged continuation)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from musclemon.ejaem.band import BandModel

    model = BandModel(fit, setup.geometry.l0_m)
    f_in = np.linspace(0.0, fit.force_max_n, 300)
    f_out = np.linspace(fit.force_max_n, fit.force_max_n * 1.15, 30)
    fig, ax = plt.subplots(figsize=(6.0, 4.2), dpi=120)
    ax.plot(model.length_change_m(f_in)[0] / _MM, f_in, "-", color="C0", label=f"Ψ1 fit, degree {fit.degree}")
    ax.plot(
        model.length_change_m(f_out)[0] / _MM, f_out, "--", color="C0", alpha=0.6, label="beyond calibration (flagged)"
    )
    ax.plot(points_m_n[:, 0] / _MM, points_m_n[:, 1], "o", color="C3", ms=5, label="calibration points")
    ax.set_xlabel("length change L − L0 (mm)")
    ax.set_ylabel("load |F_rope| (N)")
    ax.set_title(f"Band load vs length change (L0 = {setup.geometry.l0_m / _MM:.0f} mm), cf. paper Fig. 4")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def _with_band(setup: BedSetup, points_m_n: np.ndarray, fit, degree: int | None) -> BedSetup:
    order = np.argsort(points_m_n[:, 0])
    pts = tuple((float(a), float(b)) for a, b in points_m_n[order])
    band = BandCalibration(pts, degree if degree is not None else setup.band.fit_degree, fit)
    new = dataclasses.replace(setup, band=band)
    # The file format's own checks (rounding to mm, duplicates): what we write must load again.
    return setup_from_dict(setup_to_dict(new), source="calibrated setup")


def _band_main(args: argparse.Namespace) -> int:
    setup = load_setup(args.setup)
    points = read_band_points_csv(args.points) if args.points else np.array(setup.band.points, dtype=float)
    try:
        # --degree, else the setup's band.fit_degree, else cross-validation.
        degree = args.degree if args.degree is not None else setup.band.fit_degree
        fit, report = band_report(setup, points, degree)
    except CalibrationError as exc:
        print(f"musclemon calibrate band: refused: {exc}", file=sys.stderr)
        return 1
    print(report)
    if args.plot:
        plot_band(setup, points, fit, args.plot)
        print(f"plot written to {args.plot}")
    if args.dry_run:
        print("dry run: setup not changed")
        return 0
    new = _with_band(setup, points, fit, degree)
    save_setup(new, args.setup)
    print(f"[band.fit] written to {args.setup}")
    return 0


# ---- load cell -------------------------------------------------------------------------------------


def read_counts_csv(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(counts, phase or None) from a CSV with a ``counts`` or ``adc_counts`` column (optional ``phase``)."""
    rows = _read_csv(path)
    header = rows[0]
    col = next((header.index(c) for c in ("counts", "adc_counts") if c in header), None)
    if col is None:
        raise CalibrationError(f"{str(path)!r}: the first line must name a counts (or adc_counts) column, got {header}")
    i_ph = header.index("phase") if "phase" in header else None
    counts, phase = [], []
    for k, row in enumerate(rows[1:], start=2):
        try:
            counts.append(float(row[col]))
        except (ValueError, IndexError):
            raise CalibrationError(
                f"{str(path)!r} line {k}: counts {row[col] if col < len(row) else ''!r} is not a number"
            ) from None
        if i_ph is not None:
            phase.append(row[i_ph] if i_ph < len(row) else "")
    return np.array(counts), (np.array(phase) if i_ph is not None else None)


def collect_live_counts(
    args: argparse.Namespace, duration_s: float, *, first_sample_timeout_s: float = 10.0
) -> np.ndarray:
    """ADC counts from the bed's raw key for ``duration_s`` after the first sample arrives."""
    import zenoh

    from musclemon.bus.config import make_zenoh_config
    from musclemon.keys import raw_key
    from musclemon.messages import codec
    from musclemon.messages import musclemon_pb2 as pb

    key = raw_key(args.ward, args.bed)
    counts: list[int] = []
    bad = 0
    with zenoh.open(make_zenoh_config(args)) as session, session.declare_subscriber(key) as sub:
        t_first: float | None = None
        t_start = time.monotonic()
        while True:
            now = time.monotonic()
            if t_first is None and now - t_start > first_sample_timeout_s:
                raise CalibrationError(
                    f"no samples on {key} within {first_sample_timeout_s:g} s: is acquisition running?"
                )
            if t_first is not None and now - t_first >= duration_s:
                break
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.01)
                continue
            try:
                msg = codec.decode(sample.payload.to_bytes(), pb.RawBatch, key=str(sample.key_expr))
            except MusclemonError:
                bad += 1
                continue
            if t_first is None:
                t_first = time.monotonic()
            counts.extend(msg.adc_counts)
    if bad:
        print(f"warning: {bad} messages on {key} could not be decoded and were skipped", file=sys.stderr)
    return np.array(counts, dtype=float)


def _loadcell_main(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from musclemon.ejaem.loadcell import calibrate_loadcell, retare

    if (args.from_csv is None) == (args.ward is None):
        parser.error("give either --from-csv FILE or --ward W --bed B")
    if args.ward is not None and args.bed is None:
        parser.error("--ward needs --bed")
    for name in ("duration_s", "wait_s"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and 0 < v <= 3600):
            parser.error(f"--{name.replace('_', '-')} must be within 0-3600 s, got {v:g}")
    if not args.tare_only and args.known_mass_kg is None:
        parser.error("--known-mass-kg is required (or --tare-only to re-tare)")
    setup = load_setup(args.setup)
    if args.tare_only and setup.loadcell is None:
        print(
            "musclemon calibrate loadcell: refused: --tare-only needs a scale in [loadcell];"
            " calibrate with a known mass first",
            file=sys.stderr,
        )
        return 1
    stamp = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    phase = None
    if args.from_csv is not None:
        counts, phase = read_counts_csv(args.from_csv)
    else:
        duration = args.duration_s if args.duration_s is not None else (3.0 if args.tare_only else 15.0)
        if args.tare_only:
            print(f"keep the band slack and still: collecting {duration:g} s ...", flush=True)
        else:
            print(
                f"keep the band slack and still for the first few seconds, then hang the {args.known_mass_kg:g} kg"
                f" mass from the load cell and keep it still; collecting {duration:g} s ...",
                flush=True,
            )
        try:
            counts = collect_live_counts(args, duration, first_sample_timeout_s=args.wait_s)
        except CalibrationError as exc:
            print(f"musclemon calibrate loadcell: refused: {exc}", file=sys.stderr)
            return 1
    try:
        if args.tare_only:
            assert setup.loadcell is not None
            fit = retare(setup.loadcell, counts, tare_utc=stamp)
        else:
            fit = calibrate_loadcell(
                counts, known_mass_kg=args.known_mass_kg, phase=phase, gravity_m_s2=args.gravity_m_s2, tare_utc=stamp
            )
    except CalibrationError as exc:
        print(f"musclemon calibrate loadcell: refused: {exc}", file=sys.stderr)
        return 1
    cal = fit.calibration
    print(f"samples: {len(counts)}; noise σ {fit.noise_counts:.1f} counts = {fit.noise_n * 1e3:.1f} mN")
    print(f"tare: offset_counts = {cal.offset_counts:.1f} (samples {fit.tare.start}-{fit.tare.stop - 1})")
    if fit.load is not None:
        print(f"load: {fit.load.median_counts:.1f} counts (samples {fit.load.start}-{fit.load.stop - 1})")
    print(f"scale_counts_per_N = {cal.scale_counts_per_n:.4f}" + (" (kept)" if args.tare_only else ""))
    if setup.loadcell is not None:
        drift = cal.offset_counts - setup.loadcell.offset_counts
        print(f"offset changed by {drift:+.1f} counts = {drift / cal.scale_counts_per_n:+.4f} N since the last tare")
    if args.dry_run:
        print("dry run: setup not changed")
        return 0
    save_setup(dataclasses.replace(setup, loadcell=cal), args.setup)
    print(f"[loadcell] written to {args.setup}")
    return 0


# ---- command line ----------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    from musclemon.bus.config import add_bus_args
    from musclemon.ejaem.loadcell import STANDARD_GRAVITY_M_S2

    p = argparse.ArgumentParser(prog="musclemon calibrate", description="Calibrate a bed's band (eq. 1) and load cell.")
    sub = p.add_subparsers(dest="what", required=True)
    b = sub.add_parser("band", help="fit eq. 1 (band length change vs force) from calibration points (Fig. 4)")
    b.add_argument(
        "points", type=Path, nargs="?", default=None, help="CSV: length_change_mm,force_N (default: the setup's)"
    )
    b.add_argument("--setup", type=Path, required=True, help="the bed's setup TOML (updated in place)")
    b.add_argument(
        "--degree", type=int_in(1, 6), default=None, help="polynomial degree 1-6 (default: leave-one-out CV)"
    )
    b.add_argument("--plot", type=Path, default=None, help="write the curve and its points to this PNG")
    b.add_argument("--dry-run", action="store_true", help="print the fit but do not change the setup")
    lc = sub.add_parser("loadcell", help="tare (band slack) and scale (known mass) of the load cell")
    lc.add_argument("--setup", type=Path, required=True, help="the bed's setup TOML (updated in place)")
    lc.add_argument("--from-csv", type=Path, default=None, help="recorded counts: CSV with counts[,phase]")
    lc.add_argument("--ward", default=None, help="read live from this ward's ...")
    lc.add_argument("--bed", default=None, help="... bed's raw stream")
    lc.add_argument("--known-mass-kg", type=float, default=None, help="calibration mass, kg")
    lc.add_argument("--tare-only", action="store_true", help="re-tare: new offset with the band slack, keep the scale")
    lc.add_argument("--duration-s", type=float, default=None, help="live: seconds to collect (default 15, re-tare 3)")
    lc.add_argument(
        "--wait-s", type=float, default=10.0, help="live: give up if no sample comes within this (default 10)"
    )
    lc.add_argument(
        "--gravity-m-s2",
        type=float,
        default=STANDARD_GRAVITY_M_S2,
        help=f"local gravity (default {STANDARD_GRAVITY_M_S2})",
    )
    lc.add_argument("--dry-run", action="store_true", help="print the calibration but do not change the setup")
    add_bus_args(lc)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "print_config", False):
        from musclemon.bus.config import build_config_dict

        print(json.dumps(build_config_dict(args), indent=2))
        return 0
    try:
        if args.what == "band":
            return _band_main(args)
        return _loadcell_main(args, parser)
    except MusclemonError as exc:
        print(f"musclemon calibrate {args.what}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
