"""MSM geometry: analytic wrapping cases, moment arms vs finite differences, and MuJoCo (independent library).

The MuJoCo comparison loads ../shared/reference/mujoco_nomesh/myoarm_nomesh.xml (skipped cleanly when
that copy is missing, as on a machine without the shared reference folder) and compares, angle by angle
and muscle by muscle, wherever the two libraries route the cable over the same side of every obstacle.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from importlib import resources

import numpy as np
import pytest

from musclemon.model.moment_arms import moment_arms
from musclemon.model.msm import MUSCLES, load_model
from musclemon.model.paths import path_geometry, polylines
from musclemon.model.wrapping import wrap

from helpers.paths import SHARED_REFERENCE

MYOARM = SHARED_REFERENCE / "mujoco_nomesh" / "myoarm_nomesh.xml"
MYOARM_NAMES = {
    "TRClg": "TRIlong",
    "TRClt": "TRIlat",
    "TRCm": "TRImed",
    "BRA": "BRA",
    "BRD": "BRD",
    "BICl": "BIClong",
    "BICs": "BICshort",
}


@pytest.fixture(scope="module")
def model():
    return load_model()


# ---- analytic wrapping -----------------------------------------------------------------------------


def test_cylinder_wrap_matches_unrolled_straight_line():
    """Points either side of a cylinder, side point on top: tangents + helix = straight line when unrolled."""
    r, L, y, h = 0.02, 0.1, 0.01, 0.03
    x0 = np.array([[-L, y, -h]])
    x1 = np.array([[L, y, h]])
    w = wrap(x0, x1, kind="cylinder", radius_m=r, side=np.array([0.0, 1.0, 0.0]))
    assert w.wrapped[0]
    d = math.hypot(L, y)
    tangent = math.sqrt(d * d - r * r)
    phi = math.atan2(L, y)  # angle between x0 and +y
    arc = r * 2 * (phi - math.acos(r / d))
    planar = 2 * tangent + arc
    total = np.linalg.norm(w.t0 - x0) + w.arc_m + np.linalg.norm(x1 - w.t1)
    assert total[0] == pytest.approx(math.hypot(planar, 2 * h), abs=1e-12)
    assert np.linalg.norm(w.t0[0, :2]) == pytest.approx(r) and np.linalg.norm(w.t1[0, :2]) == pytest.approx(r)
    assert w.t0[0, 1] > 0 and w.t1[0, 1] > 0, "the cable must go over the side point's side"


def test_sphere_wrap_is_a_great_circle_and_side_point_picks_the_side():
    r = 0.02
    x0 = np.array([[-0.1, 0.005, 0.0]])
    x1 = np.array([[0.1, 0.005, 0.0]])
    up = wrap(x0, x1, kind="sphere", radius_m=r, side=np.array([0.0, 0.05, 0.0]))
    down = wrap(x0, x1, kind="sphere", radius_m=r, side=np.array([0.0, -0.05, 0.0]))
    assert up.wrapped[0] and down.wrapped[0]
    assert up.t0[0, 1] > 0 and down.t0[0, 1] < 0
    # the long way round (under the sphere, against the offset) is longer
    len_up = np.linalg.norm(up.t0 - x0) + up.arc_m + np.linalg.norm(x1 - up.t1)
    len_down = np.linalg.norm(down.t0 - x0) + down.arc_m + np.linalg.norm(x1 - down.t1)
    assert len_down[0] > len_up[0]
    assert abs(up.t0[0, 2]) < 1e-15 and np.linalg.norm(up.t0[0]) == pytest.approx(r)


def test_no_wrap_when_the_line_misses_the_obstacle_on_the_free_side():
    x0 = np.array([[-0.1, 0.05, 0.0]])
    x1 = np.array([[0.1, 0.05, 0.0]])
    w = wrap(x0, x1, kind="cylinder", radius_m=0.02, side=np.array([0.0, 1.0, 0.0]))
    assert not w.wrapped[0] and w.arc_m[0] == 0.0
    # the same line with the side point below: the obstacle presses the cable up, it wraps underneath
    w2 = wrap(x0, x1, kind="cylinder", radius_m=0.02, side=np.array([0.0, -1.0, 0.0]))
    assert w2.wrapped[0] and w2.t0[0, 1] < 0


# ---- paths and moment arms -------------------------------------------------------------------------


def _as_myoarm(model):
    """The packaged model with MyoArm's own obstacle types (the converter writes two spheres as cylinders)."""
    doc = json.loads(resources.files("musclemon.model").joinpath("data/elbow_model.json").read_text("utf-8"))
    kinds = {n: ob["myoarm_type"] for n, ob in doc["obstacles"].items() if "myoarm_type" in ob}
    assert set(kinds) == {"Elbow_BIC_BRD_ellipsoid_BIClong", "Elbow_BIC_BRD_ellipsoid_BICshort"}
    obstacles = {n: replace(ob, kind=kinds.get(n, ob.kind)) for n, ob in model.obstacles.items()}
    return replace(model, obstacles=obstacles)


def test_packaged_model_reproduces_the_converter_check_lengths(model):
    deg = np.array(model.check["elbow_deg"], dtype=float)
    myoarm = path_geometry(_as_myoarm(model), np.radians(deg)).mt_length_m
    got = path_geometry(model, np.radians(deg)).mt_length_m
    for k, name in enumerate(MUSCLES):
        want = np.array(model.check["mt_length_m"][name])
        # with MyoArm's spheres: BICs at 0 deg, MuJoCo 4 routes it over the other side (docs/validation.md)
        ok = slice(1, None) if name == "BICs" else slice(None)
        np.testing.assert_allclose(myoarm[ok, k], want[ok], atol=1e-8, err_msg=name)
        # the biceps cylinders (docs/adr/0023) touch the cable below 31.75 deg in neutral rotation only
        same = deg >= 60.0 if name.startswith("BIC") else deg >= 0.0
        np.testing.assert_allclose(got[same, k], want[same], atol=1e-8, err_msg=name)
    bic = [MUSCLES.index("BICl"), MUSCLES.index("BICs")]
    assert np.all(np.abs(got[0, bic] - myoarm[0, bic]) > 1e-3), "the biceps must wrap the cylinders at extension"


def test_excursion_moment_arm_equals_minus_dl_dtheta(model):
    th = np.radians(np.arange(12.0, 150.0, 2.5))
    h = 1e-6
    g = path_geometry(model, th)
    ma = moment_arms(g.a_m, g.b_m, model.elbow_centre_humerus_m, model.elbow_axis_humerus)
    fd = -(path_geometry(model, th + h).mt_length_m - path_geometry(model, th - h).mt_length_m) / (2 * h)
    np.testing.assert_allclose(ma.excursion_m, fd, atol=1e-7)
    # paper's definition >= excursion in magnitude, equal when the line of action is sagittal
    assert np.all(np.abs(ma.paper_m) >= np.abs(ma.excursion_m) - 1e-15)
    np.testing.assert_allclose(ma.paper_m * np.sqrt(1 - ma.axial_fraction**2), ma.excursion_m, atol=1e-12)


def test_signs_flexors_positive_extensors_negative(model):
    th = np.radians(np.arange(20.0, 150.0, 5.0))
    g = path_geometry(model, th)
    ma = moment_arms(g.a_m, g.b_m, model.elbow_centre_humerus_m, model.elbow_axis_humerus)
    for k, name in enumerate(MUSCLES):
        sign = -1 if name.startswith("TRC") else 1
        assert np.all(sign * ma.paper_m[:, k] > 0.005), name
    # lengthening with flexion for extensors, shortening for flexors
    dl = np.diff(g.mt_length_m, axis=0)
    assert np.all(dl[:, :3] > 0) and np.all(dl[:, 3:] < 0)


def test_polylines_contain_the_via_points_and_touch_the_obstacles(model):
    p = polylines(model, math.radians(100.0), arc_samples=5)
    assert set(p) == {"humerus", "ulna", "radius", *MUSCLES}
    ob = model.obstacles["TRI_cylinder"]
    local = (p["TRClt"] - ob.pos_m) @ ob.rot
    on_surface = np.abs(np.linalg.norm(local[:, :2], axis=1) - ob.radius_m) < 1e-9
    assert on_surface.sum() >= 5, "the wrapped arc must lie on the cylinder"
    np.testing.assert_allclose(p["humerus"][1], model.elbow_centre_humerus_m)


# ---- against MuJoCo ------------------------------------------------------------------------------


def _mujoco_paths(theta_deg: np.ndarray, pro_sup: float):
    mujoco = pytest.importorskip("mujoco")
    m = mujoco.MjModel.from_xml_path(str(MYOARM))
    d = mujoco.MjData(m)
    je = m.jnt_qposadr[m.joint("elbow_flexion").id]
    jr = m.jnt_qposadr[m.joint("pro_sup").id]
    tids = [m.tendon(f"{MYOARM_NAMES[n]}_tendon").id for n in MUSCLES]
    hum = m.body("humerus").id

    def forward(q: float):
        d.qpos[:] = 0.0
        d.qpos[je] = q
        d.qpos[jr] = pro_sup
        mujoco.mj_forward(m, d)

    lengths, arms, points, paper = [], [], [], []
    h = 1e-6
    model = load_model()
    first_forearm_site = [
        m.site(next(e.label for e in mp.elements if getattr(e, "body", "humerus") != "humerus")).id
        for mp in model.muscles
    ]
    jnt = m.joint("elbow_flexion").id
    for deg in theta_deg:
        q = math.radians(deg)
        forward(q + h)
        lp = d.ten_length[tids].copy()
        forward(q - h)
        lm = d.ten_length[tids].copy()
        forward(q)
        lengths.append(d.ten_length[tids].copy())
        arms.append(-(lp - lm) / (2 * h))
        pos, rot = d.xpos[hum], d.xmat[hum].reshape(3, 3)
        wx = d.wrap_xpos.reshape(-1, 3)
        points.append([(wx[d.ten_wrapadr[t] : d.ten_wrapadr[t] + d.ten_wrapnum[t]] - pos) @ rot for t in tids])
        # the paper's moment arm from MuJoCo's own path points, elbow axis and anchor (world frame)
        k_ax, c = d.xaxis[jnt], d.xanchor[jnt]
        row = []
        for t, sid in zip(tids, first_forearm_site, strict=True):
            pts = wx[d.ten_wrapadr[t] : d.ten_wrapadr[t] + d.ten_wrapnum[t]]
            j = int(np.argmin(np.linalg.norm(pts - d.site_xpos[sid], axis=1)))
            b, a = pts[j], pts[j - 1]
            u = (a - b) / np.linalg.norm(a - b)
            row.append(np.cross(b - c, u) @ k_ax / math.sqrt(1 - (u @ k_ax) ** 2))
        paper.append(row)
    return np.array(lengths), np.array(arms), points, np.array(paper)


@pytest.mark.skipif(not MYOARM.exists(), reason=f"shared reference model not found at {MYOARM}")
@pytest.mark.parametrize("rotation_rad", [0.0, -0.6, 0.6])
def test_lengths_and_moment_arms_match_mujoco_within_1mm(model, rotation_rad):
    deg = np.arange(0.0, 150.0 + 1e-9, 1.0)
    mj_len, mj_arm, mj_pts, mj_paper = _mujoco_paths(deg, rotation_rad)
    g = path_geometry(model, np.radians(deg), rotation_rad)
    ma = moment_arms(g.a_m, g.b_m, model.elbow_centre_humerus_m, model.elbow_axis_humerus)
    same = np.zeros((deg.size, 7), dtype=bool)
    for i, a in enumerate(deg):
        ours = polylines(model, math.radians(a), rotation_rad, arc_samples=2)
        for k, name in enumerate(MUSCLES):
            theirs = mj_pts[i][k]
            same[i, k] = ours[name].shape == theirs.shape and np.abs(ours[name] - theirs).max() < 1e-6
    # "the same geometry": MuJoCo and we route the cable over the same tangent points
    assert same.mean() > 0.9, f"only {same.mean():.1%} of (angle, muscle) samples share their route"
    for k, name in enumerate(MUSCLES):
        s = same[:, k]
        assert s.sum() >= 100, f"{name}: too few comparable angles ({s.sum()})"
        assert np.abs(g.mt_length_m[s, k] - mj_len[s, k]).max() < 1e-3, name
        # moment arms: skip the angles next to a route change (the finite difference straddles it)
        s2 = s & np.roll(s, 1) & np.roll(s, -1)
        assert np.abs(ma.excursion_m[s2, k] - mj_arm[s2, k]).max() < 1e-3, name
        assert np.abs(ma.paper_m[s, k] - mj_paper[s, k]).max() < 1e-3, name
    # the cylinder muscles (TRI heads, BRA, BRD) agree everywhere and to far better than 1 mm
    cyl = [MUSCLES.index(n) for n in ("TRClg", "TRClt", "TRCm", "BRA", "BRD")]
    if rotation_rad == 0.0:
        assert same[:, cyl].all()
        assert np.abs(g.mt_length_m[:, cyl] - mj_len[:, cyl]).max() < 1e-9
