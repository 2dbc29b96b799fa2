"""``musclemon model``: muscle lengths and moment arms of the musculoskeletal model (the paper's Figs. 9-10).

Commands::

    musclemon model curves [--setup bed.toml] --out curves.csv [--plot DIR_OR_PNG]
    musclemon model info [--setup bed.toml]

``curves`` writes ``angle_deg,muscle,mt_length_m,moment_arm_m`` for 0..150 degrees in 1-degree steps
(moment arm: the paper's definition, + flexion; add ``--excursion`` for an extra
``excursion_moment_arm_m`` column), computed from the exact obstacle-set geometry of the generic model
or, with ``--setup``, of the patient's scaled model. ``--plot`` draws Fig. 9 (lengths) and Fig. 10
(moment arms): into ``DIR/fig9_lengths.png`` and ``DIR/fig10_moment_arms.png`` for a directory, or
both side by side into one file ending in ``.png``. ``info`` prints the architecture (Table 1 and the
slack lengths actually used), the segment and the Ψ4 table errors.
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
    i = sub.add_parser("info", help="architecture, slack lengths, forearm segment, table errors")
    i.add_argument("--setup", type=Path, help="bed setup TOML; generic model when absent")
    return p


def _model(setup_path: Path | None):
    from musclemon.bedsetup import load_setup
    from musclemon.model.patient_model import build_patient_model

    return build_patient_model(None if setup_path is None else load_setup(setup_path))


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
    lines = [repr(pm), "", "muscle  PCSA_cm2  F0_N     l0_cm   v0_cm_s  pennation_deg  slack_table1_cm  slack_used_cm"]
    for a in pm.muscles:
        mark = "  (re-derived)" if a.name in pm.slack_rederived else ""
        lines.append(
            f"{a.name:<7} {a.pcsa_m2 * 1e4:8.2f}  {a.f0_n:7.2f}  {a.l0_m * 100:6.2f}  {a.v0_m_s * 100:7.1f}"
            f"  {math.degrees(a.pennation_rad):13.1f}  {t1[a.name].tendon_slack_m * 100:15.2f}"
            f"  {a.tendon_slack_m * 100:13.2f}{mark}"
        )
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
        pm = _model(args.setup)
        if args.command == "info":
            print(info_text(pm))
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
