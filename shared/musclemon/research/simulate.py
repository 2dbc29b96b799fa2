"""``musclemon simulate trial|roundtrip|arduino|uno``: the simulated patient and its checks.

    musclemon simulate trial --setup bed.toml --out trial.csv [--seed 0] [--rate-hz 100] [plan flags]
    musclemon simulate roundtrip --setup bed.toml [--seed 0] [--plot fig8.png]
    musclemon simulate arduino --setup bed.toml ...        (the virtual Arduino, musclemon.simulate.arduino)
    musclemon simulate uno --setup bed.toml --link PATH    (the firmware on an emulated Uno, musclemon.simulate.uno)

``trial`` writes ``t_s,force_N,theta_deg,omega_deg_s`` and the extra columns ``alpha_deg_s2,
force_true_N,adc_counts,set_index,rep_index,phase``; ``force_N`` is what the load cell measures
(noise included), the other kinematic columns are the truth. ``roundtrip`` runs θ(t) → force → EJAEM →
θ̂(t), noise-free and with the plan's sensor noise, and prints the errors (docs/validation.md);
``--plot`` draws the Fig. 8-like comparison. Plan flags mirror :class:`ExercisePlan`'s fields.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import math
import sys
from pathlib import Path

import numpy as np

from musclemon.argtypes import float_in
from musclemon.errors import MusclemonError

TRIAL_COLUMNS = (
    "t_s",
    "force_N",
    "theta_deg",
    "omega_deg_s",
    "alpha_deg_s2",
    "force_true_N",
    "adc_counts",
    "set_index",
    "rep_index",
    "phase",
)


def write_trial_csv(trial, path: Path) -> None:
    """The trial as CSV with :data:`TRIAL_COLUMNS`."""
    cols = [
        trial.t_s,
        trial.force_n,
        np.degrees(trial.theta_rad),
        np.degrees(trial.omega_rad_s),
        np.degrees(trial.alpha_rad_s2),
        trial.force_true_n,
        trial.adc_counts,
        trial.set_index,
        trial.rep_index,
        trial.phase,
    ]
    fmt = ["%.6f", "%.6f", "%.9f", "%.9f", "%.9f", "%.9f", "%d", "%d", "%d", "%d"]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    np.savetxt(tmp, np.column_stack(cols), fmt=fmt, delimiter=",", header=",".join(TRIAL_COLUMNS), comments="")
    tmp.replace(path)


def _add_plan_args(p: argparse.ArgumentParser) -> None:
    from musclemon.simulate.patient import ExercisePlan

    g = p.add_argument_group("exercise plan (defaults: the paper's trial)")
    default = ExercisePlan()
    for f in dataclasses.fields(ExercisePlan):
        v = getattr(default, f.name)
        g.add_argument(
            "--" + f.name.replace("_", "-"),
            type=type(v),
            default=v,
            metavar=type(v).__name__.upper(),
            help=f"default {v}",
        )


def _plan(args: argparse.Namespace):
    from musclemon.simulate.patient import ExercisePlan

    return ExercisePlan(**{f.name: getattr(args, f.name) for f in dataclasses.fields(ExercisePlan)})


# ---- round trip (docs/validation.md) ---------------------------------------------------------------


def roundtrip(setup, plan, *, rate_hz: float = 100.0, seed: int = 0) -> dict[str, dict[str, float]]:
    """θ(t) → force → EJAEM → θ̂(t) errors, noise-free and with the plan's noise.

    "Taut part": samples where the true band force exceeds the EJAEM's slack threshold and the EJAEM
    did not report SLACK (below it the angle is, by definition, not observable). ω errors leave out
    WARMUP samples. θ in degrees, ω in deg/s; ``omega_lag_ms`` is the delay that best aligns the
    estimated ω with the truth (positive = estimate late).
    """
    from musclemon.ejaem.offline import estimate_kinematics
    from musclemon.ejaem.stream import DEFAULT_SLACK_FORCE_N, SLACK, WARMUP, EjaemStream
    from musclemon.simulate.patient import simulate_trial

    out: dict[str, dict[str, float]] = {}
    for label, noisy in (("noise-free", False), ("realistic noise", True)):
        p = plan if noisy else dataclasses.replace(plan, force_noise_n=0.0)
        tr = simulate_trial(setup, p, rate_hz=rate_hz, seed=seed)
        force = tr.force_n if noisy else tr.force_true_n
        n = len(tr)
        stream = EjaemStream(setup, nominal_rate_hz=rate_hz)
        t_ns = np.round(tr.t_s * 1e9).astype(np.int64)
        seq = np.arange(n, dtype=np.uint64)
        live = EjaemResultBatches.run(stream, seq, t_ns, force, batch=10)
        off = estimate_kinematics(setup, tr.t_s, force)
        taut = (tr.force_true_n > DEFAULT_SLACK_FORCE_N) & ~live.has(SLACK)
        e_th = np.degrees(live.theta_rad - tr.theta_rad)[taut]
        ok_live = taut & ~live.has(WARMUP)
        ok_off = taut & ~off.has(WARMUP)
        e_om = np.degrees(live.omega_rad_s - tr.omega_rad_s)[ok_live]
        e_om_off = np.degrees(off.omega_rad_s - tr.omega_rad_s)[ok_off]
        out[label] = {
            "samples": float(n),
            "taut_fraction": float(taut.mean()),
            "theta_rms_deg": float(np.sqrt(np.mean(e_th**2))),
            "theta_max_deg": float(np.max(np.abs(e_th))),
            "omega_rms_deg_s": float(np.sqrt(np.mean(e_om**2))),
            "omega_max_deg_s": float(np.max(np.abs(e_om))),
            "omega_offline_rms_deg_s": float(np.sqrt(np.mean(e_om_off**2))),
            "omega_offline_max_deg_s": float(np.max(np.abs(e_om_off))),
            "omega_lag_ms": _lag_ms(tr.t_s, tr.omega_rad_s, live.omega_rad_s, ok_live),
            "alpha_rms_deg_s2": _rms_deg(live.alpha_rad_s2 - tr.alpha_rad_s2, ok_live),
            "alpha_offline_rms_deg_s2": _rms_deg(off.alpha_rad_s2 - tr.alpha_rad_s2, ok_off),
            "peak_force_n": float(np.max(tr.force_true_n)),
            "peak_omega_deg_s": float(np.degrees(np.max(tr.omega_rad_s))),
            "slack_misclassified": float(np.sum((tr.force_true_n > 0.5) & live.has(SLACK))),
        }
    return out


class EjaemResultBatches:
    """Run a stream in fixed-size batches, as the estimator does."""

    @staticmethod
    def run(stream, seq: np.ndarray, t_ns: np.ndarray, force: np.ndarray, *, batch: int):
        from musclemon.ejaem.stream import EjaemResult

        parts = [
            stream.process(seq[i : i + batch], t_ns[i : i + batch], force[i : i + batch])
            for i in range(0, len(seq), batch)
        ]
        return EjaemResult.concatenate(parts)


def _rms_deg(err_rad: np.ndarray, mask: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.mean(err_rad[mask] ** 2))))


def _lag_ms(t_s: np.ndarray, truth: np.ndarray, est: np.ndarray, mask: np.ndarray) -> float:
    """Delay (ms, 1 ms steps within ±150 ms) minimizing the squared error of est(t) vs truth(t − d)."""
    best, best_d = math.inf, 0.0
    for d_ms in range(-150, 151):
        shifted = np.interp(t_s - d_ms * 1e-3, t_s, truth)
        err = float(np.mean((est[mask] - shifted[mask]) ** 2))
        if err < best:
            best, best_d = err, float(d_ms)
    return best_d


def plot_fig8(setup, plan, path: Path, *, rate_hz: float = 100.0, seed: int = 0, seconds: float = 40.0) -> None:
    """Fig. 8-like: true ("video") vs EJAEM elbow angle, and ω, over the first ``seconds`` of a trial."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from musclemon.ejaem.stream import WARMUP, EjaemStream
    from musclemon.simulate.patient import simulate_trial

    tr = simulate_trial(setup, plan, rate_hz=rate_hz, seed=seed, duration_s=seconds)
    n = len(tr)
    stream = EjaemStream(setup, nominal_rate_hz=rate_hz)
    res = EjaemResultBatches.run(
        stream, np.arange(n, dtype=np.uint64), np.round(tr.t_s * 1e9).astype(np.int64), tr.force_n, batch=10
    )
    theta0 = math.degrees(stream.theta0_rad)
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(8.0, 7.0), dpi=110, sharex=True, height_ratios=[3, 2, 1.4])
    a1.plot(tr.t_s, np.degrees(tr.theta_rad), color="0.3", lw=2.2, label="true angle (the paper's video)")
    a1.plot(tr.t_s, np.degrees(res.theta_rad), color="C3", lw=1.0, label="EJAEM (live, from the load cell)")
    a1.axhline(theta0, color="C0", ls=":", lw=1, label=f"θ0 = {theta0:.1f}° (band slack below)")
    a1.set_ylabel("elbow angle θ (deg)")
    a1.legend(loc="upper right", fontsize=8)
    a1.set_title("Elbow angle: simulated truth vs EJAEM, paper's setup, realistic noise (cf. Fig. 8)")
    a2.plot(tr.t_s, np.degrees(tr.omega_rad_s), color="0.3", lw=2.0, label="true ω")
    om = np.where(res.has(WARMUP), np.nan, np.degrees(res.omega_rad_s))  # warm-up samples are flagged: not drawn
    a2.plot(tr.t_s, om, color="C3", lw=0.9, label="EJAEM ω (causal; warm-up after slack not drawn)")
    a2.set_ylabel("ω (deg/s)")
    a2.legend(loc="upper right", fontsize=8)
    a3.plot(tr.t_s, tr.force_n, color="C2", lw=0.8)
    a3.set_ylabel("|F_rope| (N)")
    a3.set_xlabel("time (s)")
    for a in (a1, a2, a3):
        a.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def format_roundtrip(metrics: dict[str, dict[str, float]]) -> str:
    """The round-trip metrics as a Markdown table."""
    rows = [
        ("θ RMS error, taut part (deg)", "theta_rms_deg", "{:.2e}"),
        ("θ max error, taut part (deg)", "theta_max_deg", "{:.2e}"),
        ("ω RMS error, live causal (deg/s)", "omega_rms_deg_s", "{:.2f}"),
        ("ω max error, live causal (deg/s)", "omega_max_deg_s", "{:.2f}"),
        ("ω RMS error, offline zero-phase (deg/s)", "omega_offline_rms_deg_s", "{:.2f}"),
        ("ω max error, offline zero-phase (deg/s)", "omega_offline_max_deg_s", "{:.2f}"),
        ("ω lag, live, best alignment (ms)", "omega_lag_ms", "{:.0f}"),
        ("α RMS error, live causal (deg/s²)", "alpha_rms_deg_s2", "{:.1f}"),
        ("α RMS error, offline zero-phase (deg/s²)", "alpha_offline_rms_deg_s2", "{:.1f}"),
        ("taut fraction of samples", "taut_fraction", "{:.3f}"),
        ("peak rope force (N)", "peak_force_n", "{:.2f}"),
        ("peak true ω (deg/s)", "peak_omega_deg_s", "{:.1f}"),
        ("samples > 0.5 N reported SLACK", "slack_misclassified", "{:.0f}"),
    ]
    labels = list(metrics)
    lines = ["| quantity | " + " | ".join(labels) + " |", "|---|" + "---:|" * len(labels)]
    for text, key, fmt in rows:
        lines.append(f"| {text} | " + " | ".join(fmt.format(metrics[k][key]) for k in labels) + " |")
    return "\n".join(lines)


# ---- command line ----------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="musclemon simulate", description="Simulated patient trials and their checks.")
    sub = p.add_subparsers(dest="what", required=True)
    for name, text in (("trial", "write a simulated trial as CSV"), ("roundtrip", "θ → force → EJAEM → θ̂ errors")):
        s = sub.add_parser(name, help=text)
        s.add_argument("--setup", type=Path, required=True, help="the bed's setup TOML")
        s.add_argument("--seed", type=int, default=0, help="seed of tremor phase and noise (default 0)")
        s.add_argument(
            "--rate-hz", type=float_in(1.0, 10_000.0, unit="Hz"), default=100.0, help="sample rate, Hz (default 100)"
        )
        if name == "trial":
            s.add_argument("--out", type=Path, required=True, help="CSV to write")
            s.add_argument("--duration-s", type=float, default=None, help="length, s (default: one pass of the plan)")
        else:
            s.add_argument("--plot", type=Path, default=None, help="write the Fig. 8-like plot to this PNG")
        _add_plan_args(s)
    sub.add_parser(
        "arduino", help="virtual Arduino on a pseudo-terminal (musclemon simulate arduino --help)", add_help=False
    )
    sub.add_parser(
        "uno", help="the real firmware on an emulated Uno with an HX711 (musclemon simulate uno --help)", add_help=False
    )
    return p


_DEVICES = {"arduino": "the virtual Arduino", "uno": "the emulated Uno"}


def _device(what: str, argv: list[str]) -> int:
    name = f"musclemon.simulate.{what}"
    try:
        mod = importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name and name.startswith(exc.name):
            print(f"musclemon simulate {what}: {_DEVICES[what]} ({name}) is not in this build", file=sys.stderr)
            return 2
        raise
    return int(mod.main(argv) or 0)


def main(argv: list[str] | None = None) -> int:
    args_in = sys.argv[1:] if argv is None else list(argv)
    if args_in and args_in[0] in _DEVICES:
        return _device(args_in[0], args_in[1:])
    parser = build_parser()
    args = parser.parse_args(args_in)
    from musclemon.bedsetup import load_setup
    from musclemon.simulate.patient import simulate_trial

    try:
        setup = load_setup(args.setup)
        plan = _plan(args)
        if args.what == "trial":
            trial = simulate_trial(setup, plan, rate_hz=args.rate_hz, seed=args.seed, duration_s=args.duration_s)
            write_trial_csv(trial, args.out)
            print(
                f"{len(trial)} samples ({len(trial) / args.rate_hz:.1f} s) written to {args.out};"
                f" peak force {trial.force_true_n.max():.2f} N,"
                f" peak ω {math.degrees(trial.omega_rad_s.max()):.1f} deg/s"
            )
            return 0
        metrics = roundtrip(setup, plan, rate_hz=args.rate_hz, seed=args.seed)
        print(format_roundtrip(metrics))
        if args.plot:
            plot_fig8(setup, plan, args.plot, rate_hz=args.rate_hz, seed=args.seed)
            print(f"\nplot written to {args.plot}")
        return 0
    except MusclemonError as exc:
        print(f"musclemon simulate {args.what}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
