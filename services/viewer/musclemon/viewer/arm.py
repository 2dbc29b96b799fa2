"""The 3-D arm of a bed (the paper's Figs. 5b and 13): bones, muscle paths coloured by activation, band.

The bones and muscle paths come from the musculoskeletal model in its sagittal frame,
``musclemon.model.patient_model.build_patient_model(setup).arm_polylines(theta_rad, frame="sagittal")``;
names in ``MUSCLES`` are muscle paths, every other name a bone. When the model cannot give them (module
missing, or an angle outside its range) a plain 2-link arm is drawn from the setup's ruler geometry instead,
and :attr:`ArmDrawer.source` says which one is shown. The band runs from the hand to the anchor D of
Fig. 3 at (S1, H). Frames are in one display frame whatever the source (the model's sagittal frame, eq. 2's
frame): elbow at the origin, extended forearm along +x, flexed (90°) forearm along +y, elbow axis along z,
metres. Muscle names stand in a fixed column with leader lines, so they never overlap, and a colour
scale of activation is drawn beside the arm (:func:`activation_scale`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from musclemon.bedsetup import BedSetup
from musclemon.viewer import paths

log = logging.getLogger(__name__)

REST_COLOR = np.array([90, 90, 160], dtype=float)
"""Muscle colour at activation 0 (a muted blue); activation 1 is full red, as the paper's red muscles."""
FULL_COLOR = np.array([235, 20, 20], dtype=float)
ANGLE_STEP_RAD = math.radians(0.5)
"""Resolution of the drawn arm: half a degree, below what a screen shows."""


def activation_colors(activation: np.ndarray) -> np.ndarray:
    """RGB (n, 3) uint8 colours for activations (n,) in [0, 1] (NaN → grey, others clipped)."""
    a = np.asarray(activation, dtype=float).reshape(-1)
    nan = ~np.isfinite(a)
    a = np.clip(np.where(nan, 0.0, a), 0.0, 1.0)
    rgb = REST_COLOR[None, :] + a[:, None] * (FULL_COLOR - REST_COLOR)[None, :]
    rgb[nan] = 128.0
    return np.rint(rgb).astype(np.uint8)


@dataclass(frozen=True)
class ArmFrame:
    """Bones, muscle paths (MUSCLES order, missing ones absent) and band at one elbow angle, metres."""

    bones: list[np.ndarray]
    bone_names: list[str]
    muscles: list[np.ndarray]
    muscle_names: list[str]
    band: np.ndarray  # (2, 3): hand, anchor D
    label_at: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (n_muscles, 3) label anchors
    leaders: list[np.ndarray] = field(default_factory=list)  # label anchor → the muscle's mid point


LABEL_X_M = -0.50
"""Muscle labels stand in a column behind the shoulder, one per LABEL_STEP_M: names never overlap."""
LABEL_TOP_M = 0.16
LABEL_STEP_M = 0.045


def _labels(muscles: list[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Fixed label anchors in a column (MUSCLES order) and a leader line from each to its muscle."""
    at = np.array([[LABEL_X_M, LABEL_TOP_M - i * LABEL_STEP_M, 0.0] for i in range(len(muscles))])
    leaders = [np.stack([a, m[len(m) // 2]]) for a, m in zip(at, muscles, strict=True)]
    return at, leaders


def activation_scale(n: int = 11) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The colour scale drawn beside the arm: ``n`` points for a = 0 … 1, their colours and labels.

    Returns positions (n, 3) m in the display frame (a row below the upper arm), colours (n, 3) uint8,
    and labels (only a = 0, 0.5 and 1 named, so they do not overlap).
    """
    a = np.linspace(0.0, 1.0, n)
    pos = np.stack([-0.45 + 0.035 * np.arange(n), np.full(n, -0.20), np.zeros(n)], axis=1)
    labels = [f"a={v:g}" if v in (0.0, 0.5, 1.0) else "" for v in a]
    return pos, activation_colors(a), labels


class ArmDrawer:
    """Arm polylines of one bed at any elbow angle.

    Parameters
    ----------
    setup : the bed's validated setup (ruler geometry, patient), or None for the generic arm.
    """

    def __init__(self, setup: BedSetup | None) -> None:
        self.setup = setup
        self._cache: dict[int, ArmFrame] = {}
        self._model = None
        self.source = "2-link arm from the setup geometry (no musculoskeletal model available)"
        try:
            from musclemon.model.patient_model import build_patient_model

            self._model = build_patient_model(setup)
            self._model.arm_polylines(0.5, frame="sagittal")
            self.source = "musculoskeletal model (musclemon.model.patient_model)"
        except Exception as exc:  # any failure of the model falls back to the plain arm, once, said in logs
            log.warning("3-D arm: model unavailable (%s); drawing a 2-link arm", exc)
            self._model = None
        g = setup.geometry if setup is not None else None
        self._l1 = g.l1_m if g else 0.27
        self._l2 = g.l2_m if g else 0.304
        self._s1 = g.s1_m if g else 1.08
        self._h = g.h_m if g else 0.23
        # The model's sagittal frame is the display frame (eq. 2's frame): elbow at the origin, the
        # extended forearm along +x, the forearm at 90° along +y, the elbow axis along z.
        self._elbow = np.zeros(3)
        self._u0, self._u90 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])

    @staticmethod
    def _forearm(polys: dict[str, np.ndarray]) -> np.ndarray | None:
        for name in ("ulna", "radius", "forearm"):
            if name in polys and len(polys[name]) >= 2:
                return np.asarray(polys[name], dtype=float)
        return None

    def frame(self, theta_rad: float) -> ArmFrame:
        """The arm at elbow angle ``theta_rad`` (0 = full extension), to :data:`ANGLE_STEP_RAD`.

        Frames are cached per step: the model's obstacle-set wrapping is slow for one angle, and a
        40-bed ward draws 200 frames a second.
        """
        if not math.isfinite(theta_rad):
            theta_rad = 0.0
        key = round(float(theta_rad) / ANGLE_STEP_RAD)
        hit = self._cache.get(key)
        if hit is None:
            hit = self._frame_at(key * ANGLE_STEP_RAD)
            if len(self._cache) < 4096:
                self._cache[key] = hit
        return hit

    def _frame_at(self, theta_rad: float) -> ArmFrame:
        return self._model_frame(theta_rad)

    def _model_frame(self, theta_rad: float) -> ArmFrame:
        th = float(theta_rad)
        hand = self._elbow + self._l1 * (math.cos(th) * self._u0 + math.sin(th) * self._u90)
        anchor = self._elbow + self._s1 * self._u0 + self._h * self._u90
        band = np.stack([hand, anchor])
        if self._model is not None:
            try:
                polys = self._model.arm_polylines(th, frame="sagittal")
                bones = [(n, np.asarray(p, dtype=float)) for n, p in polys.items() if n not in paths.MUSCLES]
                muscles = [(n, np.asarray(polys[n], dtype=float)) for n in paths.MUSCLES if n in polys]
                fore = self._forearm(polys)
                if fore is not None:
                    band = np.stack([fore[-1], anchor])
                mus = [p for _, p in muscles]
                return ArmFrame(
                    [p for _, p in bones], [n for n, _ in bones], mus, [n for n, _ in muscles], band, *_labels(mus)
                )
            except Exception:  # an angle outside the model's range: the plain arm for this frame
                pass
        return self._simple(th, hand, band)

    def _simple(self, th: float, hand: np.ndarray, band: np.ndarray) -> ArmFrame:
        e, u0, u90 = self._elbow, self._u0, self._u90
        shoulder = e - self._l2 * u0
        fore_dir = math.cos(th) * u0 + math.sin(th) * u90
        fore_n = -math.sin(th) * u0 + math.cos(th) * u90  # flexion side of the forearm
        bones = [np.stack([shoulder, e]), np.stack([e, hand])]
        # Schematic paths: flexors in front of the humerus to the forearm, extensors behind the elbow.
        up = u90
        muscles = []
        for name in paths.MUSCLES:
            if name in paths.FLEXORS:
                along = {"BRA": 0.12, "BRD": 0.8, "BICl": 0.15, "BICs": 0.15}[name]
                start = e - {"BRA": 0.5, "BRD": 0.3, "BICl": 0.95, "BICs": 0.9}[name] * self._l2 * u0 + 0.03 * up
                end = e + along * self._l1 * fore_dir + 0.015 * fore_n
                muscles.append(np.stack([start, end]))
            else:
                start = e - {"TRClg": 0.95, "TRClt": 0.6, "TRCm": 0.4}[name] * self._l2 * u0 - 0.03 * up
                olecranon = e - 0.03 * fore_dir - 0.01 * fore_n
                muscles.append(np.stack([start, e - 0.03 * up, olecranon]))
        return ArmFrame(bones, ["humerus", "forearm"], muscles, list(paths.MUSCLES), band, *_labels(muscles))
