"""The per-bed setup: the paper's initial configuration, as a validated TOML file.

The file is what a physiotherapist measures with a ruler (millimetres, degrees, kilograms); this
module converts it once to SI and checks it, naming every field that is wrong. Format (all sections
documented in docs/setup-format.md; ``examples/bed.toml`` is a complete example)::

    format_version = 1            # optional, this module reads version 1

    [geometry]                    # millimetres, as measured (Fig. 3)
    S1_mm = 1080
    S2_mm = 1384
    L1_mm = 270
    L2_mm = 304
    L0_mm = 870
    H_mm = 230

    [band]                        # Fig. 4 calibration points: [length change in mm, force in N]
    calibration = [[0.0, 0.0], [40.0, 5.1], [80.0, 9.8]]
    fit_degree = 3                # optional; chosen by cross-validation when absent
    # [band.fit] is written by `musclemon calibrate band` (coefficients of eq. 1)

    [loadcell]                    # optional until `musclemon calibrate loadcell` has run
    offset_counts = 83000.0       # ADC counts with the band slack (tare)
    scale_counts_per_N = 2280.0   # ADC counts per newton

    [patient]
    body_mass_kg = 70.0
    side = "right"                # "right" | "left"
    forearm_rotation_deg = 0.0    # optional; 0 = neutral, + supination, − pronation
    id = "P-0042"                 # optional; a pseudonymous patient id, never a name (reports show it)

    [prescription]                # optional: the exercise prescription, for the set-end cues
    repetitions_per_set = 8       # optional; a whole number 1-50
    velocity_loss_stop_pct = 20   # optional; % (5-75): end the set at this velocity loss
    target_rom_deg = 80           # optional; degrees (15-150): the range of motion each repetition should reach
    velocity_loss_measure = "body"  # optional; "body" (elbow ω, the default) | "muscle" (brachialis)
"""

from __future__ import annotations

import hashlib
import itertools
import math
import re
import tomllib
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import tomli_w

from musclemon.ejaem.geometry import (
    MAX_ANGLE_RAD,
    BedGeometry,
    band_length_m,
    min_length_angle_rad,
    taut_angle_rad,
)
from musclemon.errors import SetupError

FORMAT_VERSION = 1
MIN_CALIBRATION_POINTS = 4
_MM = 1e-3

_TOP_KEYS = {"format_version", "geometry", "band", "loadcell", "patient", "notes", "prescription"}
_GEOMETRY_KEYS = ("S1_mm", "S2_mm", "L1_mm", "L2_mm", "L0_mm", "H_mm")
_BAND_KEYS = {"calibration", "fit_degree", "fit"}
_FIT_KEYS = {"degree", "coefficients", "force_min_N", "force_max_N", "rms_residual_mm"}
_LOADCELL_KEYS = {"offset_counts", "scale_counts_per_N", "tare_utc", "known_mass_kg"}
_PATIENT_KEYS = {"body_mass_kg", "side", "forearm_rotation_deg", "height_m", "id"}

GEOMETRY_RANGES_MM: dict[str, tuple[float, float, str]] = {
    "S1_mm": (200.0, 3000.0, "S1 (elbow to anchor along the bed"),
    "S2_mm": (300.0, 3500.0, "S2 (shoulder to anchor along the bed"),
    "L1_mm": (150.0, 500.0, "L1 (forearm, elbow to the hand holding the band"),
    "L2_mm": (180.0, 450.0, "L2 (upper arm, shoulder to elbow"),
    "L0_mm": (100.0, 3000.0, "L0 (band slack length"),
    "H_mm": (10.0, 1000.0, "H (height of the anchor above the elbow"),
}
"""Plausible value of each geometry field, mm: (low, high, what it is). The paper's setup (S1 1080,
S2 1384, L1 270, L2 304, L0 870, H 230 mm) sits well inside; the arm ranges cover adult
anthropometry with margin; the bed ranges cover a bed's length. Derivation: docs/setup-format.md."""
CALIBRATION_MAX_MM = 3000.0
"""Largest plausible band length change of a calibration point, mm (a band stretched ~3x its length)."""
CALIBRATION_MIN_SPAN_MM = 5.0
"""The calibration points must span at least this much length change, mm."""
BAND_MAX_FORCE_N = 500.0
"""Largest plausible force of an exercise band, N (a 20 kg load cell reads up to 196 N)."""
LOADCELL_COUNTS_RANGE = (-(1 << 23), (1 << 23) - 1)
"""offset_counts must be a 24-bit ADC reading (HX711, ADS1220, ADS1256)."""
LOADCELL_SCALE_RANGE = (0.5, 1.0e6)
"""Plausible |scale_counts_per_N|: a 16-bit ADS1115 on a 200 kg cell to an HX711 (gain 128) on a 1 kg cell."""
KNOWN_MASS_RANGE_KG = (0.05, 100.0)
"""Plausible calibration mass, kg."""
BODY_MASS_RANGE_KG = (20.0, 350.0)
PATIENT_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,39}$")
"""A pseudonymous patient id: 1-40 letters, digits, '.', '_' or '-', beginning with a letter or digit. No
spaces, so a name ("Jane Doe") is refused; the id is the key of a patient in reports and progress."""
HEIGHT_RANGE_M = (0.5, 2.5)


def _unit_hint(v: float, lo: float, hi: float, factors: tuple[tuple[float, str], ...]) -> str:
    """': was it given in X?' when ``v`` times a factor lands in [lo, hi], else ''."""
    for factor, unit in factors:
        if lo <= v * factor <= hi:
            return f": was it given in {unit}?"
    return ""


def geometry_problem(key: str, v: float) -> str | None:
    """Why the geometry value ``v`` (mm) of ``key`` is implausible, or None if it is plausible.

    ``geometry_problem("S1_mm", 1.08)`` is "geometry.S1_mm = 1.08 mm is implausible for S1 (elbow to
    anchor along the bed, expected 200-3000 mm): was it given in metres?" (the hint when the value
    times 1000, or 10 for centimetres, would be plausible). Ranges: :data:`GEOMETRY_RANGES_MM`.
    """
    if v <= 0:
        return f"geometry.{key} must be a positive length in millimetres, got {v:g}"
    lo, hi, what = GEOMETRY_RANGES_MM[key]
    if lo <= v <= hi:
        return None
    hint = _unit_hint(v, lo, hi, ((1000.0, "metres"), (10.0, "centimetres")))
    return f"geometry.{key} = {v:g} mm is implausible for {what}, expected {lo:g}-{hi:g} mm){hint}"


@dataclass(frozen=True)
class BandFit:
    """Ψ1 of eq. (1) as fitted: band length change ``ΔL(F) = Σ_k c_k F^k`` (metres, newtons).

    ``coefficients`` are ascending powers in SI (c_k in m / N^k). ``force_min_n``/``force_max_n`` is
    the calibrated range; forces outside it are flagged, never silently extrapolated.
    """

    degree: int
    coefficients: tuple[float, ...]
    force_min_n: float
    force_max_n: float
    rms_residual_m: float = float("nan")


@dataclass(frozen=True)
class BandCalibration:
    """Calibration points of Fig. 4, sorted by length: (length change in m, force in N)."""

    points: tuple[tuple[float, float], ...]
    fit_degree: int | None = None
    fit: BandFit | None = None


@dataclass(frozen=True)
class LoadCellCalibration:
    """Raw ADC counts → newtons: ``force_n = (counts − offset_counts) / scale_counts_per_n``."""

    offset_counts: float
    scale_counts_per_n: float
    tare_utc: str | None = None
    known_mass_kg: float | None = None

    def counts_to_newton(self, counts: Any) -> Any:
        return (counts - self.offset_counts) / self.scale_counts_per_n


@dataclass(frozen=True)
class Patient:
    body_mass_kg: float
    side: str
    forearm_rotation_rad: float = 0.0
    height_m: float | None = None
    id: str = ""
    """Pseudonymous patient id (:data:`PATIENT_ID_RE`); "" when the setup names none."""


@dataclass(frozen=True)
class Prescription:
    """The exercise prescription the set-end cues follow (docs/prescription.md, docs/adr/0094-set-end-cues.md).

    Each part is optional (None: no cue of that kind). ``velocity_loss_measure`` is ``"body"`` (the
    loss of mean concentric elbow angular velocity) or ``"muscle"`` (the loss of mean concentric
    brachialis fibre shortening velocity).
    """

    repetitions_per_set: int | None = None
    velocity_loss_stop_pct: float | None = None
    target_rom_rad: float | None = None
    velocity_loss_measure: str = "body"


@dataclass(frozen=True)
class BedSetup:
    """One bed's validated setup in SI. ``text`` is the TOML it was read from (carried on the bus)."""

    geometry: BedGeometry
    band: BandCalibration
    patient: Patient
    loadcell: LoadCellCalibration | None = None
    notes: str = ""
    warnings: tuple[str, ...] = field(default=(), compare=False)
    prescription: Prescription | None = None

    @property
    def taut_angle_rad(self) -> float:
        """θ0, where the band becomes taut (validated to exist)."""
        theta0 = taut_angle_rad(self.geometry)
        assert theta0 is not None  # guaranteed by validation
        return theta0

    def to_toml(self) -> str:
        return setup_to_toml(self)

    def digest(self) -> str:
        """SHA-256 of the canonical TOML: equal setups have equal digests."""
        return hashlib.sha256(self.to_toml().encode()).hexdigest()


# ---- reading -------------------------------------------------------------------------------------


def load_setup(path: str | Path) -> BedSetup:
    """Read and validate a setup file; raise :class:`SetupError` naming the file and every problem."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SetupError(f"setup file {str(p)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SetupError(f"setup file {str(p)!r} cannot be read: {exc}") from None
    return parse_setup(text, source=str(p))


def parse_setup(text: str, *, source: str = "<setup>") -> BedSetup:
    """Parse and validate setup TOML text (see the module docstring for the format)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SetupError(f"not valid TOML: {exc}", source=source) from None
    return setup_from_dict(doc, source=source)


def _num(section: dict, key: str, where: str, problems: list[str], *, required: bool = True) -> float | None:
    if key not in section:
        if required:
            problems.append(f"{where}.{key} is missing")
        return None
    v = section[key]
    if isinstance(v, bool) or not isinstance(v, int | float):
        problems.append(f"{where}.{key} must be a number, got {v!r}")
        return None
    if not math.isfinite(v):
        problems.append(f"{where}.{key} must be finite, got {v!r}")
        return None
    return float(v)


def _pair(p: list) -> str:
    """A calibration point as typed, ``[75, 10200]`` (numbers with :g, never a repr)."""
    return "[" + ", ".join(f"{x:g}" if isinstance(x, int | float) else str(x) for x in p) + "]"


def _unknown(section: dict, allowed: set[str] | tuple[str, ...], where: str, problems: list[str]) -> None:
    for k in section:
        if k not in allowed:
            problems.append(f"unknown key {where}.{k} (allowed: {', '.join(sorted(allowed))})")


def _table(doc: dict, key: str, problems: list[str], *, required: bool) -> dict | None:
    if key not in doc:
        if required:
            problems.append(f"section [{key}] is missing")
        return None
    if not isinstance(doc[key], dict):
        problems.append(f"{key} must be a table [{key}], got {doc[key]!r}")
        return None
    return doc[key]


def setup_from_dict(doc: dict, *, source: str = "<setup>") -> BedSetup:
    problems: list[str] = []
    warnings: list[str] = []
    _unknown(doc, _TOP_KEYS, "", problems)
    problems[:] = [p.replace("unknown key .", "unknown top-level key ") for p in problems]
    version = doc.get("format_version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        problems.append(f"format_version is {version!r}; this musclemon reads version {FORMAT_VERSION}")

    geometry = _parse_geometry(_table(doc, "geometry", problems, required=True), problems, warnings)
    band = _parse_band(_table(doc, "band", problems, required=True), problems)
    patient = _parse_patient(_table(doc, "patient", problems, required=True), problems)
    lc_doc = _table(doc, "loadcell", problems, required=False)
    loadcell = _parse_loadcell(lc_doc, problems) if lc_doc is not None else None
    notes = doc.get("notes", "")
    if not isinstance(notes, str):
        problems.append(f"notes must be a string, got {notes!r}")
    rx_doc = _table(doc, "prescription", problems, required=False)
    prescription = _parse_prescription(rx_doc, problems) if rx_doc is not None else None
    if problems:
        raise SetupError(problems, source=source)
    assert geometry is not None and band is not None and patient is not None
    return BedSetup(geometry, band, patient, loadcell, str(notes), tuple(warnings), prescription)


def _parse_geometry(sec: dict | None, problems: list[str], warnings: list[str]) -> BedGeometry | None:
    if sec is None:
        return None
    _unknown(sec, _GEOMETRY_KEYS, "geometry", problems)
    vals: dict[str, float] = {}
    for key in _GEOMETRY_KEYS:
        v = _num(sec, key, "geometry", problems)
        if v is None:
            continue
        why = geometry_problem(key, v)
        if why is not None:
            problems.append(why)
            continue
        vals[key] = v
    if len(vals) < len(_GEOMETRY_KEYS):
        return None
    g = BedGeometry(
        s1_m=vals["S1_mm"] * _MM,
        s2_m=vals["S2_mm"] * _MM,
        l1_m=vals["L1_mm"] * _MM,
        l2_m=vals["L2_mm"] * _MM,
        l0_m=vals["L0_mm"] * _MM,
        h_m=vals["H_mm"] * _MM,
    )
    mismatch_mm = (vals["S2_mm"] - vals["S1_mm"]) - vals["L2_mm"]
    if abs(mismatch_mm) > 30.0:
        warnings.append(
            f"geometry: S2_mm − S1_mm = {vals['S2_mm'] - vals['S1_mm']:g} mm but L2_mm = {vals['L2_mm']:g} mm;"
            " with the upper arm along the bed they should agree"
        )
    theta_star = min_length_angle_rad(g)
    theta0 = taut_angle_rad(g)
    l_max = float(band_length_m(MAX_ANGLE_RAD, g))
    if theta0 is None:
        problems.append(
            f"geometry: the band never becomes taut over 0-150 degrees (L0_mm = {vals['L0_mm']:g} but the"
            f" band reaches only {l_max * 1e3:.1f} mm at 150 degrees)"
        )
    elif float(band_length_m(theta_star, g)) >= g.l0_m:
        problems.append(
            f"geometry: the band is taut at every angle (L0_mm = {vals['L0_mm']:g} is shorter than the"
            f" shortest hand-to-anchor distance {float(band_length_m(theta_star, g)) * 1e3:.1f} mm at"
            f" {math.degrees(theta_star):.1f} degrees), so the angle below"
            f" {math.degrees(theta_star):.1f} degrees is ambiguous"
        )
    return g


def _parse_band(sec: dict | None, problems: list[str]) -> BandCalibration | None:
    if sec is None:
        return None
    _unknown(sec, _BAND_KEYS, "band", problems)
    pts = sec.get("calibration")
    if pts is None:
        problems.append("band.calibration is missing (a list of [length change in mm, force in N])")
        return None
    if not isinstance(pts, list):
        problems.append(f"band.calibration must be a list of [mm, N] pairs, got {pts!r}")
        return None
    parsed: list[tuple[float, float]] = []
    for i, p in enumerate(pts):
        ok = (
            isinstance(p, list)
            and len(p) == 2
            and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in p)
        )
        if not ok:
            problems.append(f"band.calibration[{i}] must be [length change in mm, force in N], got {p!r}")
            continue
        if p[0] < 0 or p[1] < 0:
            problems.append(f"band.calibration[{i}] = {_pair(p)} has a negative length change or force")
            continue
        if p[0] > CALIBRATION_MAX_MM:
            problems.append(
                f"band.calibration[{i}] = {_pair(p)}: a length change of {p[0]:g} mm is implausible"
                f" (expected 0-{CALIBRATION_MAX_MM:g} mm)"
            )
            continue
        if p[1] > BAND_MAX_FORCE_N:
            hint = _unit_hint(p[1], 0.0, BAND_MAX_FORCE_N, ((1e-3, "mN"),))
            problems.append(
                f"band.calibration[{i}] = {_pair(p)}: a force of {p[1]:g} N is implausible for an exercise band"
                f" (expected 0-{BAND_MAX_FORCE_N:g} N){hint}"
            )
            continue
        parsed.append((float(p[0]) * _MM, float(p[1])))
    if len(parsed) < len(pts):
        return None
    span_mm = (max(x for x, _ in parsed) - min(x for x, _ in parsed)) / _MM
    if parsed and span_mm < CALIBRATION_MIN_SPAN_MM:
        hint = _unit_hint(
            span_mm, CALIBRATION_MIN_SPAN_MM, CALIBRATION_MAX_MM, ((1000.0, "metres"), (10.0, "centimetres"))
        )
        problems.append(
            f"band.calibration spans only {span_mm:g} mm of length change"
            f" (expected at least {CALIBRATION_MIN_SPAN_MM:g} mm){hint.replace('was it', 'were the lengths')}"
        )
        return None
    if len(parsed) < MIN_CALIBRATION_POINTS:
        problems.append(
            f"band.calibration has {len(parsed)} points; at least {MIN_CALIBRATION_POINTS} are needed to fit eq. 1"
        )
        return None
    parsed.sort()
    for (l_a, f_a), (l_b, f_b) in itertools.pairwise(parsed):
        if l_a == l_b:
            problems.append(f"band.calibration has two points at length change {l_a / _MM:g} mm")
        elif f_b <= f_a:
            problems.append(
                "band.calibration is not monotonic: force falls from"
                f" {f_a:g} N at {l_a / _MM:g} mm to {f_b:g} N at {l_b / _MM:g} mm"
            )
    degree = sec.get("fit_degree")
    if degree is not None and (isinstance(degree, bool) or not isinstance(degree, int) or not 1 <= degree <= 6):
        problems.append(f"band.fit_degree must be a whole number from 1 to 6, got {degree!r}")
        degree = None
    fit = None
    if "fit" in sec:
        fit = _parse_fit(sec["fit"], problems)
    return BandCalibration(tuple(parsed), degree, fit)


def _parse_fit(sec: Any, problems: list[str]) -> BandFit | None:
    if not isinstance(sec, dict):
        problems.append(f"band.fit must be a table, got {sec!r}")
        return None
    _unknown(sec, _FIT_KEYS, "band.fit", problems)
    coeffs = sec.get("coefficients")
    if not (
        isinstance(coeffs, list)
        and coeffs
        and all(isinstance(c, int | float) and not isinstance(c, bool) and math.isfinite(c) for c in coeffs)
    ):
        problems.append(f"band.fit.coefficients must be a non-empty list of numbers, got {coeffs!r}")
        return None
    degree = sec.get("degree", len(coeffs) - 1)
    if degree != len(coeffs) - 1:
        problems.append(f"band.fit.degree is {degree!r} but there are {len(coeffs)} coefficients")
    fmin = _num(sec, "force_min_N", "band.fit", problems)
    fmax = _num(sec, "force_max_N", "band.fit", problems)
    rms = _num(sec, "rms_residual_mm", "band.fit", problems, required=False)
    if fmin is None or fmax is None:
        return None
    if not fmin < fmax:
        problems.append(f"band.fit force range [{fmin:g}, {fmax:g}] N is empty")
    for key, f in (("force_min_N", fmin), ("force_max_N", fmax)):
        if not 0.0 <= f <= BAND_MAX_FORCE_N:
            problems.append(f"band.fit.{key} = {f:g} N is outside 0-{BAND_MAX_FORCE_N:g} N")
    if rms is not None and not 0.0 <= rms <= CALIBRATION_MAX_MM:
        problems.append(f"band.fit.rms_residual_mm = {rms:g} is outside 0-{CALIBRATION_MAX_MM:g} mm")
    return BandFit(
        int(degree),
        tuple(float(c) for c in coeffs),
        fmin,
        fmax,
        float("nan") if rms is None else rms * _MM,
    )


def _parse_loadcell(sec: dict, problems: list[str]) -> LoadCellCalibration | None:
    _unknown(sec, _LOADCELL_KEYS, "loadcell", problems)
    off = _num(sec, "offset_counts", "loadcell", problems)
    scale = _num(sec, "scale_counts_per_N", "loadcell", problems)
    mass = _num(sec, "known_mass_kg", "loadcell", problems, required=False)
    tare = sec.get("tare_utc")
    if tare is not None and not isinstance(tare, str):
        problems.append(f"loadcell.tare_utc must be a string (ISO 8601 UTC), got {tare!r}")
    elif isinstance(tare, str):
        try:
            datetime.fromisoformat(tare)
        except ValueError:
            problems.append(f"loadcell.tare_utc = {tare!r} is not an ISO 8601 time (e.g. 2026-03-01T09:30:00Z)")
    if scale is not None and scale == 0:
        problems.append("loadcell.scale_counts_per_N must not be zero")
        return None
    lo, hi = LOADCELL_COUNTS_RANGE
    if off is not None and not lo <= off <= hi:
        problems.append(f"loadcell.offset_counts = {off:g} is outside what a 24-bit ADC reads ({lo} to {hi} counts)")
        off = None
    slo, shi = LOADCELL_SCALE_RANGE
    if scale is not None and not slo <= abs(scale) <= shi:
        problems.append(
            f"loadcell.scale_counts_per_N = {scale:g} is implausible (expected a magnitude of {slo:g}-{shi:g}"
            " counts/N; `musclemon calibrate loadcell` measures it)"
        )
        scale = None
    klo, khi = KNOWN_MASS_RANGE_KG
    if mass is not None and not klo <= mass <= khi:
        hint = _unit_hint(mass, klo, khi, ((1e-3, "grams"),))
        problems.append(f"loadcell.known_mass_kg = {mass:g} is outside {klo:g}-{khi:g} kg{hint}")
    if off is None or scale is None:
        return None
    return LoadCellCalibration(off, scale, tare if isinstance(tare, str) else None, mass)


def _parse_patient(sec: dict | None, problems: list[str]) -> Patient | None:
    if sec is None:
        return None
    _unknown(sec, _PATIENT_KEYS, "patient", problems)
    mass = _num(sec, "body_mass_kg", "patient", problems)
    blo, bhi = BODY_MASS_RANGE_KG
    if mass is not None and not blo <= mass <= bhi:
        hint = _unit_hint(mass, blo, bhi, ((1e-3, "grams"),))
        problems.append(f"patient.body_mass_kg = {mass:g} is outside {blo:g}-{bhi:g} kg{hint}")
        mass = None
    side = sec.get("side")
    if side not in ("right", "left"):
        problems.append(f'patient.side must be "right" or "left", got {side!r}')
        side = None
    rot = _num(sec, "forearm_rotation_deg", "patient", problems, required=False)
    if rot is not None and not -90.0 <= rot <= 90.0:
        problems.append(f"patient.forearm_rotation_deg = {rot:g} is outside -90..90 (0 = neutral)")
        rot = None
    height = _num(sec, "height_m", "patient", problems, required=False)
    hlo, hhi = HEIGHT_RANGE_M
    if height is not None and not hlo <= height <= hhi:
        hint = _unit_hint(height, hlo, hhi, ((1e-2, "centimetres"), (1e-3, "millimetres")))
        problems.append(f"patient.height_m = {height:g} is outside {hlo:g}-{hhi:g} m{hint}")
    pid = sec.get("id", "")
    if not isinstance(pid, str) or (pid and not PATIENT_ID_RE.match(pid)):
        problems.append(
            f"patient.id = {pid!r} is not a pseudonymous id (1-40 letters, digits, '.', '_' or '-', no spaces,"
            ' e.g. "P-0042"; never the patient\'s name)'
        )
        pid = ""
    if mass is None or side is None:
        return None
    return Patient(mass, str(side), math.radians(rot or 0.0), height, pid)


_PRESCRIPTION_KEYS = ("repetitions_per_set", "velocity_loss_stop_pct", "target_rom_deg", "velocity_loss_measure")
VELOCITY_LOSS_MEASURES = ("body", "muscle")
REPETITIONS_RANGE = (1, 50)
"""Repetitions per set a prescription may ask for."""
VELOCITY_LOSS_STOP_RANGE_PCT = (5.0, 75.0)
"""Plausible velocity-loss stop thresholds, %: velocity-based training prescribes 10-50 %
(Sánchez-Medina & González-Badillo 2011, doi:10.1249/MSS.0b013e318213f880; Pareja-Blanco et al. 2017,
doi:10.1111/sms.12678)."""
TARGET_ROM_RANGE_DEG = (15.0, 150.0)
"""Plausible target range of motion, degrees: from the segmentation's least repetition
(``SegmenterOptions.min_rom_rad``, 15°) to the model's largest angle (150°)."""


def _parse_prescription(sec: dict, problems: list[str]) -> Prescription | None:
    _unknown(sec, _PRESCRIPTION_KEYS, "prescription", problems)
    before = len(problems)
    reps = sec.get("repetitions_per_set")
    rlo, rhi = REPETITIONS_RANGE
    if reps is not None and (isinstance(reps, bool) or not isinstance(reps, int) or not rlo <= reps <= rhi):
        problems.append(f"prescription.repetitions_per_set must be a whole number from {rlo} to {rhi}, got {reps!r}")
    loss = _num(sec, "velocity_loss_stop_pct", "prescription", problems, required=False)
    vlo, vhi = VELOCITY_LOSS_STOP_RANGE_PCT
    if loss is not None and not vlo <= loss <= vhi:
        hint = (
            f": was it given as a fraction? Write {loss * 100:g} for {loss * 100:g} %"
            if vlo <= loss * 100 <= vhi
            else ""
        )
        problems.append(f"prescription.velocity_loss_stop_pct = {loss:g} % is outside {vlo:g}-{vhi:g} %{hint}")
    rom = _num(sec, "target_rom_deg", "prescription", problems, required=False)
    tlo, thi = TARGET_ROM_RANGE_DEG
    if rom is not None and not tlo <= rom <= thi:
        hint = _unit_hint(rom, tlo, thi, ((180.0 / math.pi, "radians"),))
        problems.append(f"prescription.target_rom_deg = {rom:g} degrees is outside {tlo:g}-{thi:g} degrees{hint}")
    measure = sec.get("velocity_loss_measure", "body")
    if measure not in VELOCITY_LOSS_MEASURES:
        problems.append(f'prescription.velocity_loss_measure must be "body" or "muscle", got {measure!r}')
    if "velocity_loss_measure" in sec and "velocity_loss_stop_pct" not in sec:
        problems.append("prescription.velocity_loss_measure is given without prescription.velocity_loss_stop_pct")
    if not any(k in sec for k in ("repetitions_per_set", "velocity_loss_stop_pct", "target_rom_deg")):
        problems.append(
            "prescription has none of repetitions_per_set, velocity_loss_stop_pct, target_rom_deg"
            " (remove the [prescription] table for no cues)"
        )
    if len(problems) > before:
        return None
    return Prescription(
        repetitions_per_set=reps,
        velocity_loss_stop_pct=loss,
        target_rom_rad=None if rom is None else math.radians(rom),
        velocity_loss_measure=str(measure),
    )


def _prescription_to_dict(rx: Prescription) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if rx.repetitions_per_set is not None:
        out["repetitions_per_set"] = rx.repetitions_per_set
    if rx.velocity_loss_stop_pct is not None:
        out["velocity_loss_stop_pct"] = rx.velocity_loss_stop_pct
    if rx.target_rom_rad is not None:
        out["target_rom_deg"] = round(math.degrees(rx.target_rom_rad), 9)
    if rx.velocity_loss_stop_pct is not None:
        out["velocity_loss_measure"] = rx.velocity_loss_measure
    return out


# ---- writing -------------------------------------------------------------------------------------


def setup_to_dict(s: BedSetup) -> dict[str, Any]:
    """The setup in the file's units (mm, degrees), the inverse of :func:`setup_from_dict`."""
    g = s.geometry
    doc: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "geometry": {
            "S1_mm": _round_mm(g.s1_m),
            "S2_mm": _round_mm(g.s2_m),
            "L1_mm": _round_mm(g.l1_m),
            "L2_mm": _round_mm(g.l2_m),
            "L0_mm": _round_mm(g.l0_m),
            "H_mm": _round_mm(g.h_m),
        },
        "band": {"calibration": [[_round_mm(dl), f] for dl, f in s.band.points]},
        "patient": {
            "body_mass_kg": s.patient.body_mass_kg,
            "side": s.patient.side,
            "forearm_rotation_deg": round(math.degrees(s.patient.forearm_rotation_rad), 9),
        },
    }
    if s.patient.height_m is not None:
        doc["patient"]["height_m"] = s.patient.height_m
    if s.patient.id:
        doc["patient"]["id"] = s.patient.id
    if s.band.fit_degree is not None:
        doc["band"]["fit_degree"] = s.band.fit_degree
    if s.band.fit is not None:
        f = s.band.fit
        fit: dict[str, Any] = {
            "degree": f.degree,
            "coefficients": list(f.coefficients),
            "force_min_N": f.force_min_n,
            "force_max_N": f.force_max_n,
        }
        if math.isfinite(f.rms_residual_m):
            fit["rms_residual_mm"] = f.rms_residual_m / _MM
        doc["band"]["fit"] = fit
    if s.loadcell is not None:
        lc: dict[str, Any] = {
            "offset_counts": s.loadcell.offset_counts,
            "scale_counts_per_N": s.loadcell.scale_counts_per_n,
        }
        if s.loadcell.tare_utc:
            lc["tare_utc"] = s.loadcell.tare_utc
        if s.loadcell.known_mass_kg is not None:
            lc["known_mass_kg"] = s.loadcell.known_mass_kg
        doc["loadcell"] = lc
    if s.notes:
        doc["notes"] = s.notes
    if s.prescription is not None:
        doc["prescription"] = _prescription_to_dict(s.prescription)
    return doc


def _round_mm(x_m: float) -> float:
    # Values were typed in mm: undo the float noise of the m conversion.
    return round(x_m / _MM, 9)


def setup_to_toml(s: BedSetup) -> str:
    return tomli_w.dumps(setup_to_dict(s))


def save_setup(s: BedSetup, path: str | Path) -> None:
    """Write atomically (temp file + rename), so a crash never leaves half a setup on disk."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(setup_to_toml(s), encoding="utf-8")
    tmp.replace(p)
