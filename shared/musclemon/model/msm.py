"""The musculoskeletal model (MSM) file: bodies, joints, path points and obstacles, loaded and checked.

The model is ``data/elbow_model.json`` (made by ``scripts/convert_myoarm.py`` from MyoArm; source and
licence inside the file; format in docs/model.md). Three bodies, three joints (paper §2.3):

* ``humerus``: fixed to the thorax (the ``shoulder`` is held at MyoArm's neutral posture, humerus
  along the thorax's −y axis);
* ``ulna``: child of the humerus through the ``elbow`` hinge (angle θ, 0 = full extension, + flexion);
* ``radius``: child of the ulna through the ``radioulnar`` hinge (forearm rotation ψ).

Coordinates are metres in each body's own frame; a body's ``rot`` maps its frame to its parent's.
Everything is computed in the humerus frame, where all wrapping obstacles of the elbow muscles live.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from musclemon.errors import ModelError

MUSCLES: tuple[str, ...] = ("TRClg", "TRClt", "TRCm", "BRA", "BRD", "BICl", "BICs")
"""The 7 muscle parts of the paper's Table 1, in the order used by every array."""

BODIES: tuple[str, ...] = ("humerus", "ulna", "radius")
THETA_MAX_RAD = math.radians(150.0)
"""Upper end of the model's elbow range (the paper's Figs. 9-10 span 0-150°; MyoArm's joint limit is 130°,
the geometry itself is defined beyond it)."""


@dataclass(frozen=True)
class Body:
    name: str
    parent: str
    pos_m: np.ndarray  # (3,) origin in the parent frame
    rot: np.ndarray  # (3, 3) body frame -> parent frame


@dataclass(frozen=True)
class Hinge:
    name: str
    body: str
    centre_m: np.ndarray  # (3,) in the child body's frame
    axis: np.ndarray  # (3,) unit, in the child body's frame
    range_rad: tuple[float, float]


@dataclass(frozen=True)
class Obstacle:
    name: str
    kind: str  # "sphere" | "cylinder" (cylinder axis = local z, infinite)
    body: str
    radius_m: float
    pos_m: np.ndarray  # (3,) centre in the body frame
    rot: np.ndarray  # (3, 3) obstacle frame -> body frame


@dataclass(frozen=True)
class PathPoint:
    body: str
    pos_m: np.ndarray  # (3,) in the body frame
    label: str = ""


@dataclass(frozen=True)
class PathWrap:
    obstacle: str
    side_m: np.ndarray | None  # (3,) side point in the obstacle's body frame, or None (shorter way)


@dataclass(frozen=True)
class MusclePath:
    name: str
    source_name: str
    elements: tuple[PathPoint | PathWrap, ...]


@dataclass(frozen=True)
class ElbowModel:
    """A loaded (and possibly scaled) elbow model. Arrays are read-only."""

    bodies: dict[str, Body]
    elbow: Hinge
    radioulnar: Hinge
    obstacles: dict[str, Obstacle]
    muscles: tuple[MusclePath, ...]
    wrist_m: np.ndarray  # (3,) wrist centre in the ulna frame
    source: dict[str, Any] = field(default_factory=dict)
    check: dict[str, Any] = field(default_factory=dict)
    scale: tuple[float, float] = (1.0, 1.0)  # (humerus, forearm) scale factors applied

    @property
    def humerus_length_m(self) -> float:
        """Shoulder (glenohumeral centre = humerus origin) to elbow centre, m (the setup's L2)."""
        return float(np.linalg.norm(self.elbow_centre_humerus_m))

    @property
    def forearm_length_m(self) -> float:
        """Elbow centre to wrist centre, m (the setup's L1, see docs/adr/0021)."""
        return float(np.linalg.norm(self.wrist_m - self.elbow.centre_m))

    @property
    def elbow_centre_humerus_m(self) -> np.ndarray:
        u = self.bodies["ulna"]
        return u.pos_m + u.rot @ self.elbow.centre_m

    @property
    def elbow_axis_humerus(self) -> np.ndarray:
        return self.bodies["ulna"].rot @ self.elbow.axis


def default_model_path() -> Path:
    return Path(str(resources.files("musclemon.model") / "data" / "elbow_model.json"))


def _vec(x: Any, n: int, where: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise ModelError(f"{where} must be {n} numbers, got {x!r}") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ModelError(f"{where} must be {n} finite numbers, got {x!r}")
    a.setflags(write=False)
    return a


def _rot(x: Any, where: str) -> np.ndarray:
    r = _vec(x, 9, where).reshape(3, 3)
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise ModelError(f"{where} is not a rotation matrix: {x!r}")
    return r


def load_model(path: str | Path | None = None) -> ElbowModel:
    """Read and check a model file (default: the packaged ``elbow_model.json``).

    Raises
    ------
    ModelError
        When the file is missing, unreadable, not JSON, or any field is missing or malformed; the
        message names the file and the field.
    """
    p = default_model_path() if path is None else Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ModelError(f"model file {str(p)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelError(f"model file {str(p)!r} cannot be read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ModelError(f"model file {str(p)!r} is not valid JSON: {exc}") from None
    try:
        return model_from_dict(doc)
    except ModelError as exc:
        raise ModelError(f"model file {str(p)!r}: {exc}") from None


def model_from_dict(doc: Any) -> ElbowModel:
    """Build and check an :class:`ElbowModel` from the parsed JSON (format in docs/model.md).

    Raises
    ------
    ModelError
        Naming the first missing or malformed field.
    """
    if not isinstance(doc, dict) or doc.get("format") != "musclemon-elbow-model":
        raise ModelError("not a musclemon elbow model (format must be 'musclemon-elbow-model')")
    if doc.get("format_version") != 1:
        raise ModelError(f"format_version {doc.get('format_version')!r} is not supported (this musclemon reads 1)")
    try:
        bodies = {}
        for name in BODIES:
            b = doc["bodies"][name]
            bodies[name] = Body(
                name,
                str(b["parent"]),
                _vec(b["pos_m"], 3, f"bodies.{name}.pos_m"),
                _rot(b["rot"], f"bodies.{name}.rot"),
            )
        hinges = {}
        for jn, child in (("elbow", "ulna"), ("radioulnar", "radius")):
            j = doc["joints"][jn]
            if j.get("body") != child:
                raise ModelError(f"joints.{jn}.body must be {child!r}, got {j.get('body')!r}")
            axis = _vec(j["axis"], 3, f"joints.{jn}.axis")
            na = float(np.linalg.norm(axis))
            if not 0.99 < na < 1.01:
                raise ModelError(f"joints.{jn}.axis must be a unit vector, got {list(axis)!r} (norm {na:.4g})")
            rng = _vec(j["range_rad"], 2, f"joints.{jn}.range_rad")
            hinges[jn] = Hinge(
                jn, child, _vec(j["centre_m"], 3, f"joints.{jn}.centre_m"), axis / na, (float(rng[0]), float(rng[1]))
            )
        obstacles = {}
        for on, o in doc["obstacles"].items():
            kind = o.get("type")
            if kind not in ("sphere", "cylinder"):
                raise ModelError(f"obstacles.{on}.type must be 'sphere' or 'cylinder', got {kind!r}")
            if o.get("body") not in BODIES:
                raise ModelError(f"obstacles.{on}.body must be one of {BODIES}, got {o.get('body')!r}")
            r = o["radius_m"]
            if isinstance(r, bool) or not isinstance(r, int | float) or not (0 < r < 0.2):
                raise ModelError(f"obstacles.{on}.radius_m must be a positive length below 0.2 m, got {r!r}")
            obstacles[on] = Obstacle(
                on,
                kind,
                o["body"],
                float(r),
                _vec(o["pos_m"], 3, f"obstacles.{on}.pos_m"),
                _rot(o["rot"], f"obstacles.{on}.rot"),
            )
        muscles = []
        for mn in MUSCLES:
            if mn not in doc["muscles"]:
                raise ModelError(f"muscles.{mn} is missing (the model needs all of {', '.join(MUSCLES)})")
            mdoc = doc["muscles"][mn]
            elements: list[PathPoint | PathWrap] = []
            for k, e in enumerate(mdoc["path"]):
                where = f"muscles.{mn}.path[{k}]"
                if e.get("type") == "point":
                    if e.get("body") not in BODIES:
                        raise ModelError(f"{where}.body must be one of {BODIES}, got {e.get('body')!r}")
                    elements.append(
                        PathPoint(e["body"], _vec(e["pos_m"], 3, f"{where}.pos_m"), str(e.get("myoarm_site", "")))
                    )
                elif e.get("type") == "wrap":
                    on = e.get("obstacle")
                    if on not in obstacles:
                        raise ModelError(f"{where}.obstacle {on!r} is not among the obstacles")
                    side = None if e.get("side_m") is None else _vec(e["side_m"], 3, f"{where}.side_m")
                    elements.append(PathWrap(on, side))
                else:
                    raise ModelError(f"{where}.type must be 'point' or 'wrap', got {e.get('type')!r}")
            _check_path(mn, elements, obstacles)
            muscles.append(MusclePath(mn, str(mdoc.get("myoarm_actuator", mn)), tuple(elements)))
        wrist = _vec(doc["landmarks"]["wrist_centre_m"]["pos_m"], 3, "landmarks.wrist_centre_m.pos_m")
    except KeyError as exc:
        raise ModelError(f"field {exc.args[0]!r} is missing") from None
    except (TypeError, AttributeError) as exc:
        raise ModelError(f"malformed model: {exc}") from None
    return ElbowModel(
        bodies,
        hinges["elbow"],
        hinges["radioulnar"],
        obstacles,
        tuple(muscles),
        wrist,
        dict(doc.get("source", {})),
        dict(doc.get("check", {})),
    )


def _check_path(name: str, elements: list[PathPoint | PathWrap], obstacles: dict[str, Obstacle]) -> None:
    """A path starts and ends at points, has a point on each side of every wrap, and crosses the elbow once."""
    if len(elements) < 2 or not isinstance(elements[0], PathPoint) or not isinstance(elements[-1], PathPoint):
        raise ModelError(f"muscles.{name}.path must start and end with a point")
    for k, e in enumerate(elements):
        if isinstance(e, PathWrap):
            if not (isinstance(elements[k - 1], PathPoint) and isinstance(elements[k + 1], PathPoint)):
                raise ModelError(f"muscles.{name}.path[{k}]: a wrap needs a point before and after it")
            if obstacles[e.obstacle].body != "humerus":
                raise ModelError(f"muscles.{name}.path[{k}]: obstacle {e.obstacle!r} must be on the humerus")
            if e.side_m is not None:
                ob = obstacles[e.obstacle]
                s = ob.rot.T @ (e.side_m - ob.pos_m)
                dist = float(np.linalg.norm(s if ob.kind == "sphere" else s[:2]))
                if dist < ob.radius_m:
                    raise ModelError(
                        f"muscles.{name}.path[{k}]: side point inside obstacle {e.obstacle!r}"
                        " (inside wrapping is not supported)"
                    )
    sides = [e.body != "humerus" for e in elements if isinstance(e, PathPoint)]
    crossings = sum(1 for a, b in itertools.pairwise(sides) if a != b)
    if sides[0] or crossings != 1:
        raise ModelError(f"muscles.{name}.path must run from the humerus to the forearm, crossing the elbow once")
