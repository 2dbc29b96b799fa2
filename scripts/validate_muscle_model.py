"""Reproduce the paper's Table 2 and Figs. 11-12 on a simulated trial (docs/validation.md, muscle-model section).

Run from the repository root::

    .venv/bin/python scripts/validate_muscle_model.py [--figures docs/figures] [--json out.json]

The trial is ``musclemon.simulate.patient`` with the paper's plan reduced to one set of one repetition
(the paper's "one set of concentric and eccentric contraction", §3.3) on ``examples/bed.toml``; it is
estimated with :func:`musclemon.model.chain.run_offline` exactly as ``musclemon estimate`` does. Prints a
Markdown table in Table 2's layout next to the paper's numbers, and writes
``fig11_body_level.png`` and ``fig12_muscle_level.png``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from musclemon.bedsetup import load_setup
from musclemon.messages import musclemon_pb2 as pb
from musclemon.model.chain import ChainOptions, run_offline
from musclemon.model.states import ModelOptions
from musclemon.simulate.patient import ExercisePlan, simulate_trial

REPO = Path(__file__).resolve().parent.parent
ORDER = ("rope", "TRClg", "TRCm", "TRClt", "BICs", "BICl", "BRA", "BRD")  # Table 2's column order
PAPER = {  # Table 2 of Li et al. (2019): work N·m, maximal change mm, average force N, maximal force N
    "rope": (-6.24, 316.04, -17.34, -31.27),
    "TRClg": (0.0, 31.61, 0.0, 0.0),
    "TRCm": (-0.105, 30.13, -4.98, -26.21),
    "TRClt": (-0.502, 31.34, -20.19, -82.76),
    "BICs": (3.06, -55.08, -49.58, -74.13),
    "BICl": (2.02, -52.99, -36.62, -52.42),
    "BRA": (4.03, -34.89, -109.12, -171.93),
    "BRD": (0.308, -78.10, -3.43, -5.94),
}
FLEXORS = ("BRA", "BRD", "BICl", "BICs")
EXTENSORS = ("TRClg", "TRClt", "TRCm")


def trial(seed: int = 1):
    setup = load_setup(REPO / "examples" / "bed.toml")
    plan = ExercisePlan(sets=1, reps_per_set=1, rest_between_sets_s=12.0)
    return setup, simulate_trial(setup, plan, rate_hz=80.0, seed=seed)


def table(set_summary: pb.SetSummary) -> dict[str, tuple[float, float, float, float]]:
    loads = {x.name: x for x in set_summary.loads}
    return {
        name: (
            loads[name].work_j,
            loads[name].max_length_change_m * 1e3,
            loads[name].mean_force_n,
            loads[name].max_force_n,
        )
        for name in ORDER
    }


def _ratio(ours: float, paper: float) -> str:
    if paper == 0.0:
        return "—" if abs(ours) < 1e-9 else "(paper 0)"
    return f"{ours / paper:.2f}×"


def markdown(ours: dict, title: str) -> str:
    """Table 2's layout: ours, the paper's, and their ratio for every cell (Table 2's signs)."""
    rows = [f"| {title} | " + " | ".join(ORDER) + " |", "|---|" + "---:|" * len(ORDER)]
    labels = ("Work (J)", "Maximal change (mm)", "Average force (N)", "Maximal force (N)")
    fmt = ("{:.3g}", "{:.1f}", "{:.1f}", "{:.1f}")
    for k, label in enumerate(labels):
        rows.append(f"| {label}, ours | " + " | ".join(fmt[k].format(ours[n][k] + 0.0) for n in ORDER) + " |")
        rows.append(f"| {label}, paper | " + " | ".join(fmt[k].format(PAPER[n][k]) for n in ORDER) + " |")
        rows.append(f"| {label}, ratio | " + " | ".join(_ratio(ours[n][k], PAPER[n][k]) for n in ORDER) + " |")
    return "\n".join(rows)


def figures(out_dir: Path, res, names: tuple[str, ...]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    t = res.t_s
    kin, mus = res.kinematics, res.muscles
    idx = {n: names.index(n) for n in names}
    power = mus.active_power_w + mus.passive_power_w
    flex_p = np.nansum(power[:, [idx[n] for n in FLEXORS]], axis=1)
    ext_p = np.nansum(power[:, [idx[n] for n in EXTENSORS]], axis=1)
    fig, ax = plt.subplots(4, 2, figsize=(11, 10), sharex=True)
    panels = [
        (np.degrees(kin.theta_rad), "EJA θ (deg)"),
        (np.degrees(kin.omega_rad_s), "ω (deg/s)"),
        (kin.rope_force_n, "|F_rope| (N)"),
        (kin.band_rate_m_s * 1e3, "dL_rope/dt (mm/s)"),
        (kin.rope_power_w, "rope power (W)"),
        (flex_p, "flexor fibre power (W)"),
        (ext_p, "extensor fibre power (W)"),
        (np.nansum(mus.work_j, axis=1), "Σ fibre work (J)"),
    ]
    for a, (y, label) in zip(ax.flat, panels, strict=True):
        a.plot(t, y, lw=1.2)
        a.set_ylabel(label)
        a.grid(alpha=0.3)
    for a in ax[-1]:
        a.set_xlabel("t (s)")
    fig.suptitle("Fig. 11 (reproduced): body-level stimuli, simulated paper trial (one set, one repetition)")
    fig.tight_layout()
    p11 = out_dir / "fig11_body_level.png"
    fig.savefig(p11, dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(3, 2, figsize=(11, 9), sharex=True)
    panels = [
        (mus.active_n, "F_A^m (N)"),
        (mus.passive_n, "F_P^m (N)"),
        (mus.fiber_velocity_m_s * 1e3, "v^m (mm/s, + shortening)"),
        (mus.active_power_w, "P_A^m (W)"),
        (mus.passive_power_w, "P_P^m (W)"),
        (mus.fiber_length_change_m * 1e3, "fibre length change (mm)"),
    ]
    for a, (y, label) in zip(ax.flat, panels, strict=True):
        for j, n in enumerate(names):
            a.plot(t, y[:, j], lw=1.1, label=n)
        a.set_ylabel(label)
        a.grid(alpha=0.3)
    ax[0, 0].legend(ncol=4, fontsize=8)
    for a in ax[-1]:
        a.set_xlabel("t (s)")
    fig.suptitle("Fig. 12 (reproduced): muscle-level states, simulated paper trial")
    fig.tight_layout()
    p12 = out_dir / "fig12_muscle_level.png"
    fig.savefig(p12, dpi=110)
    plt.close(fig)
    return [p11, p12]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--figures", type=Path, default=None, help="directory for fig11/fig12 PNGs")
    ap.add_argument("--json", type=Path, default=None, help="write the numbers as JSON")
    args = ap.parse_args(argv)
    setup, tr = trial()
    out = {}
    variants = {
        "default (paper bounds, total-stress cost, [I]·α)": ModelOptions(),
        "paper's α = 0": ModelOptions(inertia=False),
        "physiological bounds": ModelOptions(bounds="physiological"),
        "active-stress cost": ModelOptions(cost="active"),
    }
    for title, opts in variants.items():
        res = run_offline(setup, tr.t_s, tr.force_n, options=ChainOptions(model=opts))
        sets = [s for s in res.summaries if isinstance(s, pb.SetSummary)]
        reps = [s for s in res.summaries if isinstance(s, pb.RepetitionSummary)]
        ours = table(sets[0])
        out[title] = ours
        print(f"### {title}\n")
        print(markdown(ours, "Table 2"))
        st = np.asarray(res.muscles.solver_status)
        print(
            f"\nsamples {st.size}, solved {np.mean(st == 1):.4f}, least violation {np.sum(st == 2)};"
            f" peak ω {math.degrees(np.nanmax(res.kinematics.omega_rad_s)):.1f} deg/s;"
            f" repetitions {len(reps)}; ROM {math.degrees(reps[0].range_of_motion_rad):.1f} deg;"
            f" groups (mean / peak shortening fibre velocity, mm/s): "
            + ", ".join(
                f"{g.group}: {g.mean_fiber_velocity_m_s * 1e3:.2f} / {g.peak_shortening_velocity_m_s * 1e3:.1f}"
                for g in sets[0].groups
            )
            + "\n"
        )
        if args.figures is not None and opts == ModelOptions():
            for p in figures(args.figures, res, res.muscles.names):
                print(f"wrote {p}")
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
