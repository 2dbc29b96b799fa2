"""``musclemon model``: muscle lengths and moment arms of the musculoskeletal model (the paper's Figs. 9-10).

Commands::

    musclemon model curves [--setup bed.toml] --out curves.csv [--plot DIR_OR_PNG]
    musclemon model passive [--setup bed.toml] --out passive.csv [--plot PNG]
    musclemon model info [--setup bed.toml]

``curves`` writes ``angle_deg,muscle,mt_length_m,moment_arm_m`` for 0..150 degrees in 1-degree steps
(moment arm: the paper's definition, + flexion; add ``--excursion`` for an extra
``excursion_moment_arm_m`` column), computed from the exact obstacle-set geometry of the generic model
or, with ``--setup``, of the patient's scaled model. ``--plot`` draws Fig. 9 (lengths) and Fig. 10
(moment arms): into ``DIR/fig9_lengths.png`` and ``DIR/fig10_moment_arms.png`` for a directory, or
both side by side into one file ending in ``.png``. ``passive`` writes the relaxed arm's passive state
over 0..150 degrees (static, no band): ``angle_deg, passive_moment_Nm`` (+ flexion), then per muscle M
``M_fiber_length_norm`` (l_m / l0) and ``M_passive_N`` (passive fibre force); ``--plot`` draws it with
the normal stiffness range of Wiegner & Watts (1986). ``info`` prints the architecture (Table 1 and the
l0 and slack lengths actually used), the segment and the Ψ4 table errors.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

from musclemon.errors import MusclemonError

PANELS = (("BRA", ("BRA",)), ("BRD", ("BRD",)), ("BIC", ("BICl", "BICs")), ("TRI", ("TRClg", "TRClt", "TRCm")))
"""The four panels of the paper's Figs. 9-10: (a) BRA (b) BRD (c) BIC (d) TRI."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="musclemon model", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser("curves", help="lengths and moment arms over 0-150 degrees (CSV, optional plots)")
    c.add_argument("--setup", type=Path, help="bed setup TOML (scales the model); generic model when absent")
    c.add_argument("--out", type=Path, required=True, help="CSV file to write")
    c.add_argument("--plot", type=Path, help="directory for fig9/fig10 PNGs, or one .png file")
    c.add_argument("--excursion", action="store_true", help="add the excursion_moment_arm_m column (-dl/dθ)")
    q = sub.add_parser("passive", help="the relaxed arm's passive moment and fibre lengths over 0-150 degrees")
    q.add_argument("--setup", type=Path, help="bed setup TOML (patient, rotation); generic model when absent")
    q.add_argument("--out", type=Path, required=True, help="CSV file to write")
    q.add_argument("--plot", type=Path, help="PNG file for the figure")
    i = sub.add_parser("info", help="architecture, slack lengths, forearm segment, table errors")
    i.add_argument("--setup", type=Path, help="bed setup TOML; generic model when absent")
    return p


def _model(setup_path: Path | None):
    from musclemon.bedsetup import load_setup
    from musclemon.model.patient_model import build_patient_model

    return build_patient_model(None if setup_path is None else load_setup(setup_path))


NORMAL_STIFFNESS_NM_PER_RAD = (0.4, 1.8)
"""Passive elbow stiffness of 19 normal subjects (Wiegner & Watts 1986, J Neurol Neurosurg Psychiatry 49:1171)."""


def passive(setup_path: Path | None, *, step_deg: float = 1.0):
    """The relaxed arm over 0..150 degrees: (angles deg, :class:`musclemon.model.states.RelaxedArm`)."""
    from musclemon.bedsetup import load_setup
    from musclemon.ejaem.geometry import BedGeometry
    from musclemon.model.chain import prepare_model
    from musclemon.model.patient_model import build_patient_model
    from musclemon.model.states import PreparedModel, relaxed_arm

    if setup_path is None:  # the band plays no part in a relaxed arm: any bed geometry will do
        prep = PreparedModel.from_model(build_patient_model(), BedGeometry(1.08, 1.384, 0.27, 0.304, 0.87, 0.23))
    else:
        prep = prepare_model(load_setup(setup_path))
    deg = np.arange(0.0, 150.0 + 1e-9, step_deg)
    return deg, relaxed_arm(prep, np.radians(deg))


def passive_stiffness_nm_per_rad(deg: np.ndarray, moment_nm: np.ndarray, lo_deg=30.0, hi_deg=120.0) -> float:
    """−(least-squares slope of the passive moment over lo..hi degrees), N·m/rad."""
    sel = (deg >= lo_deg) & (deg <= hi_deg)
    return float(-np.polyfit(np.radians(deg[sel]), moment_nm[sel], 1)[0])


def write_passive_csv(path: Path, deg: np.ndarray, arm) -> None:
    from musclemon.model.patient_model import MUSCLES

    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(
            ["angle_deg", "passive_moment_Nm"]
            + [c for m in MUSCLES for c in (f"{m}_fiber_length_norm", f"{m}_passive_N")]
        )
        for i, a in enumerate(deg):
            row = [f"{a:g}", f"{arm.passive_moment_nm[i]:.6f}"]
            for k in range(len(MUSCLES)):
                row += [f"{arm.fiber_length_norm[i, k]:.6f}", f"{arm.passive_n[i, k]:.6f}"]
            w.writerow(row)
    tmp.replace(path)


def plot_passive(target: Path, deg: np.ndarray, arm) -> Path:
    """The relaxed arm's passive moment (with the normal stiffness band) and each fibre's l_m / l0."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from musclemon.model.architecture import L_LONG, L_SHORT
    from musclemon.model.patient_model import MUSCLES

    m = arm.passive_moment_nm
    k = passive_stiffness_nm_per_rad(deg, m)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 4.6), constrained_layout=True)
    rest = float(deg[np.argmin(np.abs(np.where((deg >= 30) & (deg <= 120), m, np.inf)))])
    lo, hi = NORMAL_STIFFNESS_NM_PER_RAD
    x = np.radians(deg - rest)
    ax.fill_between(
        deg,
        -lo * x,
        -hi * x,
        color="tab:green",
        alpha=0.15,
        label=f"normal stiffness {lo}-{hi} N·m/rad (Wiegner & Watts 1986), through {rest:.0f}°",
    )
    ax.axhspan(-2, 2, xmin=30 / 150, xmax=120 / 150, color="tab:blue", alpha=0.07, label="±2 N·m over 30-120°")
    ax.plot(deg, m, color="black", lw=2, label=f"musclemon: relaxed arm (stiffness {k:.2f} N·m/rad over 30-120°)")
    ax.axhline(0, color="grey", lw=0.8)
    ax.set_xlim(0, 150)
    ax.set_ylim(min(-8.0, float(m.min()) - 1), max(4.0, float(m.max()) + 1))
    ax.set_xlabel("elbow angle (deg, 0 = fully extended)")
    ax.set_ylabel("passive elbow moment (N·m, + flexion)")
    ax.set_title("Relaxed arm: passive moment of the seven muscles")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    for j, name in enumerate(MUSCLES):
        bx.plot(deg, arm.fiber_length_norm[:, j], label=name, ls="--" if name.startswith("TRC") else "-")
    bx.axhspan(1.0, L_LONG, color="tab:red", alpha=0.08, label="passive force (l > l0)")
    bx.axhline(L_SHORT, color="grey", lw=0.8, ls=":")
    bx.axhline(L_LONG, color="grey", lw=0.8, ls=":")
    bx.set_xlim(0, 150)
    bx.set_xlabel("elbow angle (deg, 0 = fully extended)")
    bx.set_ylabel("fibre length / optimal fibre length")
    bx.set_title(f"Fibre operating ranges (ADR 0024: {L_SHORT}-{L_LONG} l0)")
    bx.grid(alpha=0.3)
    bx.legend(fontsize=8, ncol=2, loc="upper center")
    target.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(target, dpi=110)
    plt.close(fig)
    return target


def curves(pm, *, step_deg: float = 1.0) -> tuple[np.ndarray, object]:
    """Angles (deg) 0..150 and the exact geometry there."""
    deg = np.arange(0.0, 150.0 + 1e-9, step_deg)
    return deg, pm.exact_geometry(np.radians(deg))


def write_csv(path: Path, deg: np.ndarray, geo, *, excursion: bool = False) -> None:
    from musclemon.model.patient_model import MUSCLES

    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(
            ["angle_deg", "muscle", "mt_length_m", "moment_arm_m"] + (["excursion_moment_arm_m"] if excursion else [])
        )
        for i, a in enumerate(deg):
            for k, name in enumerate(MUSCLES):
                row = [f"{a:g}", name, f"{geo.mt_length_m[i, k]:.9f}", f"{geo.moment_arm_m[i, k]:.9f}"]
                if excursion:
                    row.append(f"{geo.excursion_moment_arm_m[i, k]:.9f}")
                w.writerow(row)
    tmp.replace(path)


def plot(target: Path, deg: np.ndarray, geo) -> list[Path]:
    """Draw Figs. 9 and 10; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from musclemon.model.patient_model import MUSCLES

    def panels(axes, quantity: str) -> None:
        for ax, (title, names), letter in zip(axes, PANELS, "abcd", strict=True):
            for name in names:
                k = MUSCLES.index(name)
                if quantity == "length":
                    ax.plot(deg, geo.mt_length_m[:, k] * 100, label=name)
                else:
                    (ln,) = ax.plot(deg, geo.moment_arm_m[:, k] * 100, label=f"{name} (paper, Fig. 6b)")
                    ax.plot(
                        deg,
                        geo.excursion_moment_arm_m[:, k] * 100,
                        "--",
                        color=ln.get_color(),
                        lw=1,
                        label=f"{name} (−dl/dθ)",
                    )
            ax.set_title(f"({letter}) {title}")
            ax.set_xlabel("elbow angle (deg, 0 = extended)")
            ax.set_ylabel("muscle-tendon length (cm)" if quantity == "length" else "moment arm (cm, + flexion)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
            ax.set_xlim(0, 150)

    out: list[Path] = []
    if target.suffix.lower() == ".png":
        fig, axes = plt.subplots(2, 4, figsize=(16, 7.5), constrained_layout=True)
        panels(axes[0], "length")
        panels(axes[1], "moment")
        fig.suptitle("Figs. 9-10: muscle-tendon length and moment arm vs elbow angle (musclemon MSM)")
        target.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(target, dpi=110)
        plt.close(fig)
        return [target]
    target.mkdir(parents=True, exist_ok=True)
    for name, quantity, title in (
        ("fig9_lengths.png", "length", "Fig. 9: muscle-tendon length vs elbow angle"),
        ("fig10_moment_arms.png", "moment", "Fig. 10: moment arm vs elbow angle (+ flexion)"),
    ):
        fig, axes = plt.subplots(1, 4, figsize=(16, 4), constrained_layout=True)
        panels(axes, quantity)
        fig.suptitle(title + " (musclemon MSM: MyoArm geometry, obstacle-set paths)")
        fig.savefig(target / name, dpi=110)
        plt.close(fig)
        out.append(target / name)
    return out


def info_text(pm) -> str:
    from musclemon.model.architecture import table1_si

    t1 = {a.name: a for a in table1_si()}
    lines = [
        repr(pm),
        "",
        "muscle  PCSA_cm2  F0_N     l0_table1_cm  l0_used_cm  v0_cm_s  pennation_deg  slack_table1_cm  slack_used_cm",
    ]
    for a in pm.muscles:
        lines.append(
            f"{a.name:<7} {a.pcsa_m2 * 1e4:8.2f}  {a.f0_n:7.2f}  {t1[a.name].l0_m * 100:12.2f}  {a.l0_m * 100:10.2f}"
            f"  {a.v0_m_s * 100:7.1f}  {math.degrees(a.pennation_rad):13.1f}  {t1[a.name].tendon_slack_m * 100:15.2f}"
            f"  {a.tendon_slack_m * 100:13.2f}"
        )
    lines.append("(l0 and tendon slack fitted to the model's paths: docs/adr/0024-passive-operating-range.md)")
    f = pm.forearm
    lines += [
        "",
        f"forearm+hand: mass {f.mass_kg:.3f} kg, COM {f.com_from_elbow_m * 100:.2f} cm from the elbow,"
        f" inertia about the elbow {f.inertia_about_elbow_kg_m2:.5f} kg m^2",
        "Ψ4 table max error (interval midpoints): length {length_m:.2e} m, moment arm {moment_arm_m:.2e} m,"
        " excursion moment arm {excursion_moment_arm_m:.2e} m".format(**pm.table_error),
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        pm = _model(args.setup) if args.command != "passive" else None
        if args.command == "info":
            print(info_text(pm))
            return 0
        if args.command == "passive":
            deg, arm = passive(args.setup)
            write_passive_csv(args.out, deg, arm)
            mid = (deg >= 30) & (deg <= 120)
            print(
                f"wrote {args.out}: passive moment {arm.passive_moment_nm[0]:+.2f} N·m at 0°,"
                f" within ±{np.abs(arm.passive_moment_nm[mid]).max():.2f} N·m over 30-120°,"
                f" {arm.passive_moment_nm[-1]:+.2f} N·m at 150°;"
                f" stiffness {passive_stiffness_nm_per_rad(deg, arm.passive_moment_nm):.2f} N·m/rad over 30-120°",
                file=sys.stderr,
            )
            if args.plot is not None:
                print(f"wrote {plot_passive(args.plot, deg, arm)}", file=sys.stderr)
            return 0
        deg, geo = curves(pm)
        write_csv(args.out, deg, geo, excursion=args.excursion)
        print(f"wrote {args.out} ({len(deg)} angles x 7 muscles)", file=sys.stderr)
        if args.plot is not None:
            for p in plot(args.plot, deg, geo):
                print(f"wrote {p}", file=sys.stderr)
    except MusclemonError as exc:
        print(f"musclemon model: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"musclemon model: cannot write output: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
