"""Muscle paths by the obstacle-set method: kinematics of the arm and the cable length l_mt(θ).

Each muscle is a chain of via points on the humerus, ulna and radius with wrapping obstacles (spheres,
cylinders, all fixed to the humerus) between consecutive points. For every elbow angle θ (and a fixed
forearm rotation ψ) the points are moved into the humerus frame, every point-obstacle-point triple is
wrapped analytically (:mod:`musclemon.model.wrapping`) and the muscle-tendon length is the sum of the
straight and the wrapped parts (Garner & Pandy 2000; the paper §2.3.1).

The path also yields the muscle's *line of action* at the elbow: the one segment that runs from the
last point on the humerus side (a via point or the exit tangent point of an obstacle), ``a``, to the
first point on the forearm, ``b``. Its unit vector ``(a − b)/|a − b|`` is the direction of the pull on
the forearm (:mod:`musclemon.model.moment_arms`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from musclemon.model.msm import MUSCLES, ElbowModel, MusclePath, PathPoint, PathWrap
from musclemon.model.wrapping import wrap


def rotation_matrices(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Rodrigues rotation matrices about the unit ``axis`` (3,) by ``angle_rad`` (n,) → (n, 3, 3)."""
    a = np.asarray(angle_rad, dtype=float).reshape(-1)
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    s = np.sin(a)[:, None, None]
    c = np.cos(a)[:, None, None]
    return np.eye(3)[None] + s * k[None] + (1.0 - c) * (k @ k)[None]


@dataclass(frozen=True)
class Pose:
    """Rotation (n, 3, 3) and origin (n, 3) of each body's frame in the humerus frame, for n angles."""

    rot: dict[str, np.ndarray]
    origin: dict[str, np.ndarray]

    def point(self, body: str, p: np.ndarray) -> np.ndarray:
        """A body-fixed point p (3,) in the humerus frame → (n, 3)."""
        return np.einsum("nij,j->ni", self.rot[body], p) + self.origin[body]


def pose(model: ElbowModel, theta_rad: np.ndarray, psi_rad: float = 0.0) -> Pose:
    """Poses of humerus, ulna and radius in the humerus frame for elbow angles θ (n,) and forearm rotation ψ."""
    th = np.asarray(theta_rad, dtype=float).reshape(-1)
    n = th.shape[0]
    ub, rb = model.bodies["ulna"], model.bodies["radius"]
    e, r = model.elbow, model.radioulnar
    # child frame in parent: x_parent = pos + rot0 (c + R(q) (x_child - c))
    r_e = rotation_matrices(e.axis, th)
    rot_u = ub.rot[None] @ r_e
    org_u = ub.pos_m + ub.rot @ e.centre_m - np.einsum("nij,j->ni", rot_u, e.centre_m)
    r_r = rotation_matrices(r.axis, np.array([psi_rad]))[0]
    rot_r_in_u = rb.rot @ r_r
    org_r_in_u = rb.pos_m + rb.rot @ r.centre_m - rot_r_in_u @ r.centre_m
    rot_r = rot_u @ rot_r_in_u
    org_r = np.einsum("nij,j->ni", rot_u, org_r_in_u) + org_u
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    return Pose(
        {"humerus": eye, "ulna": rot_u, "radius": rot_r},
        {"humerus": np.zeros((n, 3)), "ulna": org_u, "radius": org_r},
    )


@dataclass(frozen=True)
class PathGeometry:
    """Exact path quantities for n angles, muscles in MUSCLES order.

    Attributes
    ----------
    mt_length_m : (n, 7) ndarray
        Muscle-tendon length l_mt (m): straight plus wrapped segments.
    a_m, b_m : (n, 7, 3) ndarrays
        Ends of the elbow-crossing segment in the humerus frame (m): ``a`` on the humerus side,
        ``b`` the first forearm point.
    """

    mt_length_m: np.ndarray
    a_m: np.ndarray
    b_m: np.ndarray


def _muscle_path(model: ElbowModel, mp: MusclePath, ps: Pose, *, arc_samples: int = 0):
    """Length (n,), crossing segment (a, b) and, if arc_samples > 0, the polyline of the first angle."""
    el = mp.elements
    n = ps.origin["humerus"].shape[0]
    length = np.zeros(n)
    poly: list[np.ndarray] = []
    a = b = None
    k = 0
    prev = ps.point(el[0].body, el[0].pos_m)
    prev_is_forearm = el[0].body != "humerus"
    if arc_samples:
        poly.append(prev[0])
    while k + 1 < len(el):
        nxt = el[k + 1]
        seg_a = prev
        if isinstance(nxt, PathWrap):
            end = el[k + 2]
            assert isinstance(end, PathPoint)
            x1 = ps.point(end.body, end.pos_m)
            ob = model.obstacles[nxt.obstacle]
            side = None if nxt.side_m is None else ob.rot.T @ (nxt.side_m - ob.pos_m)
            w = wrap(
                (prev - ob.pos_m) @ ob.rot, (x1 - ob.pos_m) @ ob.rot, kind=ob.kind, radius_m=ob.radius_m, side=side
            )
            t0 = w.t0 @ ob.rot.T + ob.pos_m
            t1 = w.t1 @ ob.rot.T + ob.pos_m
            wrapped_len = np.linalg.norm(t0 - prev, axis=1) + w.arc_m + np.linalg.norm(x1 - t1, axis=1)
            length += np.where(w.wrapped, wrapped_len, np.linalg.norm(x1 - prev, axis=1))
            seg_a = np.where(w.wrapped[:, None], t1, prev)
            if arc_samples and w.wrapped[0]:
                poly.extend(_arc_points(w.t0[0], w.t1[0], ob.kind, ob.radius_m, arc_samples) @ ob.rot.T + ob.pos_m)
            target, k = end, k + 2
        else:
            assert isinstance(nxt, PathPoint)
            x1 = ps.point(nxt.body, nxt.pos_m)
            length += np.linalg.norm(x1 - prev, axis=1)
            target, k = nxt, k + 1
        is_forearm = target.body != "humerus"
        if is_forearm and not prev_is_forearm:
            a, b = seg_a, x1
        prev, prev_is_forearm = x1, is_forearm
        if arc_samples:
            poly.append(x1[0])
    assert a is not None and b is not None  # guaranteed by msm._check_path
    return length, a, b, (np.array(poly) if arc_samples else None)


def _arc_points(t0: np.ndarray, t1: np.ndarray, kind: str, radius: float, k: int) -> np.ndarray:
    """Display points (k, 3) along a wrapped arc, in the obstacle frame (for drawing only)."""
    s = np.linspace(0.0, 1.0, k)[:, None]
    if kind == "sphere":
        p = (1 - s) * t0 + s * t1
        return p / np.maximum(np.linalg.norm(p, axis=1), 1e-12)[:, None] * radius
    a0, a1 = np.arctan2(t0[1], t0[0]), np.arctan2(t1[1], t1[0])
    da = (a1 - a0 + np.pi) % (2 * np.pi) - np.pi
    ang = a0 + s[:, 0] * da
    return np.stack([radius * np.cos(ang), radius * np.sin(ang), t0[2] + s[:, 0] * (t1[2] - t0[2])], 1)


def path_geometry(model: ElbowModel, theta_rad: np.ndarray, psi_rad: float = 0.0) -> PathGeometry:
    """Exact l_mt and crossing segments of the 7 muscles for elbow angles θ (n,) (rad), forearm rotation ψ."""
    ps = pose(model, theta_rad, psi_rad)
    out = [_muscle_path(model, mp, ps) for mp in model.muscles]
    return PathGeometry(
        np.stack([o[0] for o in out], 1), np.stack([o[1] for o in out], 1), np.stack([o[2] for o in out], 1)
    )


def polylines(
    model: ElbowModel, theta_rad: float, psi_rad: float = 0.0, *, arc_samples: int = 8
) -> dict[str, np.ndarray]:
    """Bones and muscle paths at one angle, name → (k, 3) points (m) in the humerus frame.

    Bones are drawn as the line shoulder → elbow centre (``humerus``), elbow centre → wrist (``ulna``)
    and the radius's origin → wrist (``radius``). Muscles are their via points, tangent points and
    ``arc_samples`` points along each wrapped arc.
    """
    ps = pose(model, np.array([theta_rad]), psi_rad)
    elbow = model.elbow_centre_humerus_m
    wrist = ps.point("ulna", model.wrist_m)[0]
    out = {
        "humerus": np.array([np.zeros(3), elbow]),
        "ulna": np.array([elbow, wrist]),
        "radius": np.array([ps.origin["radius"][0], wrist]),
    }
    for name, mp in zip(MUSCLES, model.muscles, strict=True):
        out[name] = _muscle_path(model, mp, ps, arc_samples=arc_samples)[3]
    return out
