"""Load-cell calibration: raw ADC counts → newtons (tare and scale from a stream of counts).

``force_n = (counts − offset_counts) / scale_counts_per_n`` (:class:`musclemon.bedsetup.LoadCellCalibration`).

- **Tare** (offset): the median of the counts while the band is *slack* and still (zero tension).
- **Scale**: hang a known mass m from the load cell (band unhooked or slack); the counts rise by
  ``scale · m · g`` with g = 9.80665 m/s² (standard gravity; local g differs by < 0.3 %).

A recorded or live stream holds both: a steady level with the band slack, a transition, a steady level
with the mass. :func:`find_plateaus` finds the steady levels without any timing from the user: the
stream is cut into blocks, blocks whose spread exceeds the noise (the hand hanging the mass) are
dropped, neighbouring blocks at the same level are merged. The first plateau is the tare; the one
furthest from it is the load.

Drift: an HX711's zero drifts with temperature (tens of counts per °C), so a session starts with a
re-tare and repeats it whenever the band is slack for a few seconds: :func:`retare` keeps the scale
and replaces only the offset (docs/ejaem.md, "Drift").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from musclemon.bedsetup import LoadCellCalibration
from musclemon.errors import CalibrationError

STANDARD_GRAVITY_M_S2 = 9.80665
MIN_PLATEAU_SAMPLES = 20
"""A steady level needs at least this many samples (0.25 s at 80 Hz)."""

LOAD_MIN_SIGMA = 20.0
"""The known mass must move the counts by at least 20 noise σ, or it was not detected."""

_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class Plateau:
    """A steady level of the counts: samples ``[start, stop)``, their median and robust σ (counts)."""

    start: int
    stop: int
    median_counts: float
    sigma_counts: float

    @property
    def n(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True)
class LoadCellFit:
    """Result of a calibration: the calibration and what it was computed from."""

    calibration: LoadCellCalibration
    tare: Plateau
    load: Plateau | None
    noise_counts: float

    @property
    def noise_n(self) -> float:
        """Noise σ in newtons."""
        return self.noise_counts / abs(self.calibration.scale_counts_per_n)


def _counts(counts: object) -> np.ndarray:
    try:
        c = np.asarray(counts, dtype=float)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"ADC counts must be numbers: {exc}") from None
    if c.ndim != 1:
        raise CalibrationError(f"ADC counts must be a 1-D series, got shape {c.shape}")
    if not np.isfinite(c).all():
        i = int(np.flatnonzero(~np.isfinite(c))[0])
        raise CalibrationError(f"ADC count {i} is {float(c[i])!r}, not a finite number")
    return c


def noise_sigma_counts(counts: object) -> float:
    """Robust white-noise σ (counts) from first differences: 1.4826 · MAD(Δc) / √2 (≥ 0.5 count)."""
    c = _counts(counts)
    if len(c) < 3:
        raise CalibrationError(f"{len(c)} samples are too few to estimate the load cell's noise")
    d = np.diff(c)
    mad = float(np.median(np.abs(d - np.median(d))))
    return max(0.5, _MAD_TO_SIGMA * mad / math.sqrt(2.0))


def find_plateaus(counts: object, *, min_samples: int = MIN_PLATEAU_SAMPLES) -> list[Plateau]:
    """Steady levels of a series of counts, in time order.

    Parameters
    ----------
    counts : (n,) array_like
        Raw ADC counts.
    min_samples : int
        Shortest plateau kept.

    Notes
    -----
    Blocks of ``B = max(5, min_samples // 4)`` samples; a block is steady if its robust spread is at
    most 3 σ (σ from :func:`noise_sigma_counts`); consecutive steady blocks whose medians differ by at
    most ``5 σ / √B + 1`` count are one plateau.
    """
    c = _counts(counts)
    sigma = noise_sigma_counts(c)
    b = max(5, min_samples // 4)
    nb = len(c) // b
    if nb == 0:
        return []
    blocks = c[: nb * b].reshape(nb, b)
    med = np.median(blocks, axis=1)
    spread = _MAD_TO_SIGMA * np.median(np.abs(blocks - med[:, None]), axis=1)
    steady = spread <= 3.0 * max(sigma, 0.5)
    step_tol = 5.0 * sigma / math.sqrt(b) + 1.0
    out: list[Plateau] = []
    run_start: int | None = None
    for i in range(nb + 1):
        cont = i < nb and steady[i] and run_start is not None and abs(med[i] - med[i - 1]) <= step_tol
        if run_start is not None and not cont:
            seg = c[run_start * b : i * b]
            if len(seg) >= min_samples:
                m = float(np.median(seg))
                s = _MAD_TO_SIGMA * float(np.median(np.abs(seg - m)))
                out.append(Plateau(run_start * b, i * b, m, s))
            run_start = None
        if i < nb and steady[i] and run_start is None:
            run_start = i
    return out


def tare(counts: object, *, min_samples: int = MIN_PLATEAU_SAMPLES) -> Plateau:
    """The zero level from counts taken with the band slack and still.

    Parameters
    ----------
    counts : (n,) array_like
        Raw ADC counts.
    min_samples : int
        Fewest samples accepted.

    Raises
    ------
    CalibrationError
        Too few samples, or the counts are not steady (the band moved or was taut and moving).
    """
    c = _counts(counts)
    if len(c) < min_samples:
        raise CalibrationError(f"tare needs at least {min_samples} samples with the band slack, got {len(c)}")
    plateaus = find_plateaus(c, min_samples=min_samples)
    longest = max(plateaus, key=lambda p: p.n, default=None)
    if longest is None or longest.n < 0.8 * len(c):
        sigma = noise_sigma_counts(c)
        raise CalibrationError(
            f"the counts were not steady during the tare (range {c.min():.0f}-{c.max():.0f} counts,"
            f" noise σ {sigma:.1f} counts): keep the band slack and still"
        )
    return longest


def scale_counts_per_n(
    offset_counts: float, loaded_counts: float, known_mass_kg: float, *, gravity_m_s2: float
) -> float:
    """``(loaded − offset) / (m g)``: counts per newton (negative if the cell is mounted reversed)."""
    if not (math.isfinite(known_mass_kg) and known_mass_kg > 0):
        raise CalibrationError(f"known mass must be a positive number of kilograms, got {known_mass_kg!r}")
    return (loaded_counts - offset_counts) / (known_mass_kg * gravity_m_s2)


def calibrate_loadcell(
    counts: object,
    *,
    known_mass_kg: float,
    phase: object | None = None,
    gravity_m_s2: float = STANDARD_GRAVITY_M_S2,
    min_samples: int = MIN_PLATEAU_SAMPLES,
    tare_utc: str | None = None,
) -> LoadCellFit:
    """Offset and scale from a stream: band slack first, then the known mass hanging.

    Parameters
    ----------
    counts : (n,) array_like
        Raw ADC counts in time order.
    known_mass_kg : float
        The calibration mass (kg).
    phase : (n,) array_like of str, optional
        ``"tare"`` / ``"load"`` (anything else ignored) per sample; found automatically when None.
    gravity_m_s2 : float
        Local gravity (m/s²).
    min_samples : int
        Shortest steady level accepted (samples).
    tare_utc : str, optional
        ISO 8601 UTC time stamp stored with the calibration.

    Raises
    ------
    CalibrationError
        No steady tare, no steady level with the mass, or the mass moved the counts by less than
        ``LOAD_MIN_SIGMA`` noise σ.
    """
    c = _counts(counts)
    sigma = noise_sigma_counts(c)
    if phase is not None:
        ph = np.asarray(phase).astype(str)
        if ph.shape != c.shape:
            raise CalibrationError(f"phase has shape {ph.shape} but counts have {c.shape}")
        parts = {}
        for name in ("tare", "load"):
            idx = np.flatnonzero(np.char.lower(np.char.strip(ph)) == name)
            if idx.size < min_samples:
                raise CalibrationError(f"{idx.size} samples marked {name!r}; at least {min_samples} are needed")
            seg = c[idx]
            m = float(np.median(seg))
            parts[name] = Plateau(int(idx[0]), int(idx[-1]) + 1, m, _MAD_TO_SIGMA * float(np.median(np.abs(seg - m))))
        t_pl, l_pl = parts["tare"], parts["load"]
    else:
        plateaus = find_plateaus(c, min_samples=min_samples)
        if not plateaus:
            raise CalibrationError(
                f"no steady level in {len(c)} samples (noise σ {sigma:.1f} counts): keep the band slack and still,"
                " then hang the mass and keep it still"
            )
        t_pl = plateaus[0]
        rest = plateaus[1:]
        if not rest:
            raise CalibrationError(
                f"only one steady level ({t_pl.median_counts:.0f} counts) was found: after the tare, hang the"
                f" {known_mass_kg:g} kg mass and keep it still for a few seconds"
            )
        l_pl = max(rest, key=lambda p: abs(p.median_counts - t_pl.median_counts))
    delta = l_pl.median_counts - t_pl.median_counts
    if abs(delta) < LOAD_MIN_SIGMA * sigma:
        raise CalibrationError(
            f"the {known_mass_kg:g} kg mass moved the counts by only {delta:.1f} (noise σ {sigma:.1f}):"
            " was it hanging from the load cell?"
        )
    scale = scale_counts_per_n(t_pl.median_counts, l_pl.median_counts, known_mass_kg, gravity_m_s2=gravity_m_s2)
    cal = LoadCellCalibration(t_pl.median_counts, scale, tare_utc, float(known_mass_kg))
    return LoadCellFit(cal, t_pl, l_pl, sigma)


def retare(
    old: LoadCellCalibration,
    counts: object,
    *,
    min_samples: int = MIN_PLATEAU_SAMPLES,
    tare_utc: str | None = None,
) -> LoadCellFit:
    """A new offset from counts with the band slack; the scale of ``old`` is kept (drift handling).

    Parameters
    ----------
    old : LoadCellCalibration
        The current calibration (its scale and known mass are kept).
    counts : (n,) array_like
        Raw ADC counts taken with the band slack and still.
    min_samples : int
        Fewest samples accepted.
    tare_utc : str, optional
        ISO 8601 UTC time stamp of the new tare.
    """
    pl = tare(counts, min_samples=min_samples)
    cal = LoadCellCalibration(pl.median_counts, old.scale_counts_per_n, tare_utc, old.known_mass_kg)
    return LoadCellFit(cal, pl, None, noise_sigma_counts(counts))
