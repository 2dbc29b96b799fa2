"""Convert MyoArm (MoBL-ARMS in MuJoCo) into musclemon's own elbow model file.

Run by hand; its output, ``shared/musclemon/model/data/elbow_model.json``, is committed::

    .venv/bin/python scripts/convert_myoarm.py \
        --xml ../shared/reference/mujoco_nomesh/myoarm_nomesh.xml \
        --out shared/musclemon/model/data/elbow_model.json

What it does
------------
* Loads the mesh-free MyoArm file with MuJoCo (a test-only dependency of musclemon; the product reads
  only the JSON) and puts every joint at 0, which MyoArm defines as the consistent "arm at the side"
  posture: shoulder neutral, humerus along the thorax's −y axis (within 2.7°), elbow extended,
  forearm rotation 0.
* Keeps three bodies: ``humerus`` (its frame in the thorax frame at that posture; the scapula's path
  points are carried into the humerus frame, since the shoulder does not move in the exercise),
  ``ulna`` (child of the humerus through the ``elbow`` hinge, MyoArm's ``elbow_flexion``) and
  ``radius`` (child of the ulna through the ``radioulnar`` hinge, MyoArm's ``pro_sup``).
* Copies the path of the 7 elbow muscle parts (MyoArm tendons ``TRIlong``, ``TRIlat``, ``TRImed``,
  ``BRA``, ``BRD``, ``BIClong``, ``BICshort``, renamed to the paper's TRClg, TRClt, TRCm, BRA, BRD,
  BICl, BICs): via points in their body's frame, and each wrapping obstacle (type, radius, pose,
  side point) in its body's frame. MyoArm's wrap geoms are only spheres and (infinite) cylinders:
  MuJoCo has no ellipsoid wrapping, so the MoBL ellipsoids were turned into spheres by the MyoArm
  converters; the geom names still say "ellipsoid".
* Writes the two biceps elbow obstacles (``Elbow_BIC_BRD_ellipsoid_BIClong`` and ``…_BICshort``) as
  cylinders about their own frame's z axis, with MyoArm's centre, radius, orientation and side point
  (``AS_CYLINDER``): MoBL's single elbow ellipsoid for BIC and BRD, which MyoArm itself already wraps
  as such a cylinder for BRD (``ElbowBICBRD_ellipsoid_wrap``, same frame). On MyoArm's spheres the
  side point cannot keep a biceps cable on one side continuously (docs/adr/0023).
* Records MyoArm's tendon lengths at a few elbow angles as a self-check for the loader (MuJoCo's, on
  MyoArm's spheres: the test compares them where the biceps cylinders do not touch).

Numbers are written with 9 significant digits (sub-nanometre), so the JSON reproduces MuJoCo's
geometry to far better than the 1 mm validation tolerance.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import mujoco
import numpy as np

MUSCLE_MAP = {
    "TRClg": "TRIlong",
    "TRClt": "TRIlat",
    "TRCm": "TRImed",
    "BRA": "BRA",
    "BRD": "BRD",
    "BICl": "BIClong",
    "BICs": "BICshort",
}
KEEP_BODIES = {"humerus": "humerus", "scapula": "humerus", "ulna": "ulna", "radius": "radius"}
CHECK_ANGLES_DEG = (0.0, 30.0, 60.0, 90.0, 120.0, 150.0)
SOURCE_COMMIT = "2cef885481677742e4d19adb934b1b7be438cf6a"
AS_CYLINDER = frozenset({"Elbow_BIC_BRD_ellipsoid_BIClong", "Elbow_BIC_BRD_ellipsoid_BICshort"})
"""MyoArm wrap spheres written as cylinders (axis = the geom frame's z), see docs/adr/0023."""


def _r(x: np.ndarray | float) -> list[float] | float:
    a = np.asarray(x, dtype=float)
    if a.ndim == 0:
        return float(f"{float(a):.9g}")
    return [float(f"{v:.9g}") for v in a.reshape(-1)]


def _frame(m: mujoco.MjModel, d: mujoco.MjData, body: str) -> tuple[np.ndarray, np.ndarray]:
    i = m.body(body).id
    return d.xpos[i].copy(), d.xmat[i].reshape(3, 3).copy()


def _to_body(d_point: np.ndarray, frame: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    pos, rot = frame
    return rot.T @ (d_point - pos)


def convert(xml: Path) -> dict:
    m = mujoco.MjModel.from_xml_path(str(xml))
    d = mujoco.MjData(m)
    d.qpos[:] = 0.0
    mujoco.mj_forward(m, d)
    frames = {b: _frame(m, d, b) for b in ("thorax", "humerus", "ulna", "radius")}

    def rel(child: str, parent: str) -> dict:
        pc, rc = frames[child]
        pp, rp = frames[parent]
        return {"parent": parent, "pos_m": _r(rp.T @ (pc - pp)), "rot": _r(rp.T @ rc)}

    bodies = {"humerus": rel("humerus", "thorax"), "ulna": rel("ulna", "humerus"), "radius": rel("radius", "ulna")}
    j_elbow = m.joint("elbow_flexion")
    j_rot = m.joint("pro_sup")
    joints = {
        "shoulder": {
            "type": "fixed",
            "body": "humerus",
            "note": "exercise posture: every MyoArm shoulder coordinate at 0 (neutral, humerus along thorax -y)",
        },
        "elbow": {
            "type": "hinge",
            "body": "ulna",
            "myoarm_joint": "elbow_flexion",
            "centre_m": _r(m.jnt_pos[j_elbow.id]),
            "axis": _r(m.jnt_axis[j_elbow.id]),
            "range_rad": _r(m.jnt_range[j_elbow.id]),
            "note": "angle = EJAEM theta: 0 = full extension, positive = flexion; axis in the ulna frame",
        },
        "radioulnar": {
            "type": "hinge",
            "body": "radius",
            "myoarm_joint": "pro_sup",
            "centre_m": _r(m.jnt_pos[j_rot.id]),
            "axis": _r(m.jnt_axis[j_rot.id]),
            "range_rad": _r(m.jnt_range[j_rot.id]),
            "note": "forearm rotation; axis in the radius frame",
        },
    }

    obstacles: dict[str, dict] = {}
    muscles: dict[str, dict] = {}
    check: dict[str, list[float]] = {}
    for name, tendon in MUSCLE_MAP.items():
        t = m.tendon(f"{tendon}_tendon")
        adr, num = m.tendon_adr[t.id], m.tendon_num[t.id]
        path: list[dict] = []
        for k in range(adr, adr + num):
            wtype, obj, prm = int(m.wrap_type[k]), int(m.wrap_objid[k]), m.wrap_prm[k]
            if wtype == int(mujoco.mjtWrap.mjWRAP_SITE):
                body_src = m.body(m.site_bodyid[obj]).name
                body = KEEP_BODIES[body_src]
                path.append(
                    {
                        "type": "point",
                        "body": body,
                        "pos_m": _r(_to_body(d.site_xpos[obj], frames[body])),
                        "myoarm_site": m.site(obj).name,
                        "myoarm_body": body_src,
                    }
                )
            elif wtype in (int(mujoco.mjtWrap.mjWRAP_SPHERE), int(mujoco.mjtWrap.mjWRAP_CYLINDER)):
                gname = m.geom(obj).name
                body_src = m.body(m.geom_bodyid[obj]).name
                body = KEEP_BODIES[body_src]
                gtype = "sphere" if wtype == int(mujoco.mjtWrap.mjWRAP_SPHERE) else "cylinder"
                ob = {
                    "type": "cylinder" if gname in AS_CYLINDER else gtype,
                    "body": body,
                    "radius_m": _r(m.geom_size[obj][0]),
                    "pos_m": _r(_to_body(d.geom_xpos[obj], frames[body])),
                    "rot": _r(frames[body][1].T @ d.geom_xmat[obj].reshape(3, 3)),
                    "myoarm_geom": gname,
                }
                if gname in AS_CYLINDER:
                    ob["myoarm_type"] = gtype
                    ob["note"] = "MyoArm sphere wrapped as a cylinder about its z axis (docs/adr/0023)"
                obstacles.setdefault(gname, ob)
                entry: dict = {"type": "wrap", "obstacle": gname, "side_m": None}
                side = int(prm)
                if side >= 0:
                    sbody = KEEP_BODIES[m.body(m.site_bodyid[side]).name]
                    if sbody != body:
                        raise SystemExit(f"side site {m.site(side).name} is not on {body}")
                    entry["side_m"] = _r(_to_body(d.site_xpos[side], frames[body]))
                    entry["myoarm_side_site"] = m.site(side).name
                path.append(entry)
            else:
                raise SystemExit(f"{tendon}: unsupported wrap type {wtype}")
        muscles[name] = {"myoarm_tendon": f"{tendon}_tendon", "myoarm_actuator": tendon, "path": path}
        lengths = []
        for deg in CHECK_ANGLES_DEG:
            d.qpos[:] = 0.0
            d.qpos[m.jnt_qposadr[j_elbow.id]] = math.radians(deg)
            mujoco.mj_forward(m, d)
            lengths.append(_r(d.ten_length[t.id]))
        check[name] = lengths
        d.qpos[:] = 0.0
        mujoco.mj_forward(m, d)

    wrist = _to_body(d.xpos[m.body("lunate").id], frames["ulna"])
    return {
        "format": "musclemon-elbow-model",
        "format_version": 1,
        "units": "metres, radians; rot = 3x3 row-major rotation from the body frame to its parent frame",
        "source": {
            "model": "MyoArm (MoBL-ARMS upper-limb model ported to MuJoCo)",
            "repository": "https://github.com/MyoHub/myo_sim",
            "commit": SOURCE_COMMIT,
            "files": ["arm/myoarm.xml", "arm/assets/myoarm_body.xml"],
            "converted_from": "mujoco_nomesh/myoarm_nomesh.xml (same bodies, sites, wraps and tendons)",
            "converter": "scripts/convert_myoarm.py",
            "licence": "Apache-2.0 (Copyright 2020 Vikash Kumar, Vittorio Caggiano, Guillaume Durandau); modified",
            "citations": [
                "Saul KR, Hu X, Goehler CM, et al. Benchmarking of dynamic simulation predictions in two software"
                " platforms using an upper limb musculoskeletal model. Comput Methods Biomech Biomed Engin."
                " 2015;18(13):1445-1458. doi:10.1080/10255842.2014.916698",
                "Holzbaur KRS, Murray WM, Delp SL. A model of the upper extremity for simulating musculoskeletal"
                " surgery and analyzing neuromuscular control. Ann Biomed Eng. 2005;33(6):829-840."
                " doi:10.1007/s10439-005-3320-7",
                "Caggiano V, Wang H, Durandau G, Sartori M, Kumar V. MyoSuite: a contact-rich simulation suite for"
                " musculoskeletal motor control. L4DC 2022. arXiv:2205.13600",
            ],
        },
        "bodies": bodies,
        "joints": joints,
        "landmarks": {"wrist_centre_m": {"body": "ulna", "pos_m": _r(wrist), "myoarm_body": "lunate"}},
        "obstacles": obstacles,
        "muscles": muscles,
        "check": {"elbow_deg": list(CHECK_ANGLES_DEG), "mt_length_m": check},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    here = Path(__file__).resolve().parent.parent
    p.add_argument("--xml", type=Path, default=here.parent / "shared/reference/mujoco_nomesh/myoarm_nomesh.xml")
    p.add_argument("--out", type=Path, default=here / "shared/musclemon/model/data/elbow_model.json")
    a = p.parse_args(argv)
    doc = convert(a.xml)
    a.out.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    print(f"wrote {a.out} ({len(doc['muscles'])} muscles, {len(doc['obstacles'])} obstacles)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
