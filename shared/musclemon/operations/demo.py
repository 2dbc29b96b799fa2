"""``musclemon demo``: a simulated ward on loopback, in one command.

Starts, each as its own process talking over zenoh: one virtual Arduino and one acquisition per
simulated bed, the estimator, the logger and the viewer (whichever of them this build has). The demo
process itself is the ward's rendezvous peer on ``tcp/127.0.0.1:<port>``; the services find each other
through it and then talk directly (gossip). It prints where to look, counts what flows on the bus, and
on Ctrl-C (or after ``--duration``) stops everything in order — producers first so that the logger
records all they sent — leaving no process behind: each child also gets SIGTERM if the demo dies.

The beds look like a ward, not like copies of one patient (:data:`ROLES`, in turn): one training early in
a set, one finishing a set, one resting between sets, one whose cable is pulled now and then. Each plays
its own simulated trial (its own seed, its own number of repetitions and fatigue) from its own moment of
the exercise plan, and each bed's setup carries its own exercise prescription (docs/prescription.md), so
the station shows set-end cues within the first minutes. "ready" is printed once the
viewer's web page answers, so the printed address opens at once.
"""

from __future__ import annotations

import argparse
import ctypes
import importlib.util
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

from musclemon.argtypes import identifier, int_in, positive_float
from musclemon.bus.service import install_stop_handlers

_PR_SET_PDEATHSIG = 1


@dataclass(frozen=True)
class Role:
    """What a simulated bed is doing when the demo starts, the patient it simulates and its prescription."""

    name: str
    start_s: float  # where in the exercise plan's cycle its trial begins (s)
    rest_between_sets_s: float = 30.0
    unplug_every_s: float | None = None
    reps_per_set: int = 8
    fatigue_velocity_loss_pct: float = 30.0  # the simulated patient's slowing over a set, last rep against first
    prescription: tuple[tuple[str, int | float | str], ...] = ()  # the setup's [prescription] (docs/prescription.md)

    def plan(self):
        """The exercise plan its simulated patient follows (a ``musclemon.simulate.patient.ExercisePlan``)."""
        from musclemon.simulate.patient import ExercisePlan

        return ExercisePlan(
            reps_per_set=self.reps_per_set,
            fatigue_velocity_loss_pct=self.fatigue_velocity_loss_pct,
            rest_between_sets_s=self.rest_between_sets_s,
        )


# Each bed is prescribed what its patient can almost do, so that the station shows the cues in the first
# minutes: the velocity-loss stop is reached a repetition or two before the set's last (the simulated
# patient, like a real one, goes on until the set's end), and a full set ends with "set complete".
ROLES = (
    Role(
        "training, early in a set",
        start_s=10.5,
        prescription=(("repetitions_per_set", 8), ("velocity_loss_stop_pct", 20)),
    ),
    Role(
        "finishing a set",
        start_s=80.0,
        reps_per_set=10,
        fatigue_velocity_loss_pct=32.0,
        prescription=(("repetitions_per_set", 10), ("velocity_loss_stop_pct", 25), ("target_rom_deg", 70)),
    ),
    Role(
        "resting between sets",
        start_s=100.0,
        rest_between_sets_s=90.0,
        fatigue_velocity_loss_pct=25.0,
        prescription=(("repetitions_per_set", 8), ("velocity_loss_stop_pct", 30)),
    ),
    Role(
        "cable pulled now and then",
        start_s=1.0,
        unplug_every_s=25.0,
        reps_per_set=10,
        fatigue_velocity_loss_pct=35.0,
        prescription=(("repetitions_per_set", 10), ("velocity_loss_stop_pct", 20), ("velocity_loss_measure", "muscle")),
    ),
)
"""Roles of beds 1, 2, 3, 4, then again from bed 5 on (a later round starts 13 s further into the plan)."""


def role_of(index: int) -> Role:
    """The role of the ``index``-th bed (0-based)."""
    base = ROLES[index % len(ROLES)]
    return replace(base, start_s=base.start_s + 13.0 * (index // len(ROLES)))


def write_setup(path: Path, role: Role) -> None:
    """The example bed's setup with the role's ``[prescription]`` (none if the role has none)."""
    import tomli_w

    from musclemon.data import default_setup_path

    text = default_setup_path().read_text(encoding="utf-8")
    if role.prescription:
        text = text.rstrip("\n") + "\n\n" + tomli_w.dumps({"prescription": dict(role.prescription)})
    path.write_text(text, encoding="utf-8")


def write_trial(path: Path, setup_path: Path, role: Role, *, seed: int, rate_hz: float) -> None:
    """One cycle of the default exercise plan as ``t_s,force_N`` (the virtual Arduino's ``--trial``), begun at
    ``role.start_s``: the cycle ends at rest where it began, so the Arduino's loop is seamless."""
    import numpy as np

    from musclemon.bedsetup import load_setup
    from musclemon.simulate.patient import simulate_trial

    trial = simulate_trial(load_setup(setup_path), role.plan(), rate_hz=rate_hz, seed=seed)
    force = np.roll(trial.force_n, -round(role.start_s * rate_hz) % len(trial.force_n))
    t = np.arange(len(force)) / rate_hz
    np.savetxt(path, np.column_stack([t, force]), delimiter=",", header="t_s,force_N", comments="", fmt="%.5f")


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen | None = None
    lines: list[str] = field(default_factory=list)
    ready: threading.Event = field(default_factory=threading.Event)
    role: str = ""


_TCP_PORT = int_in(1, 65535)  # a fixed port: 0 (any free port) cannot be told to the other services


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="musclemon demo",
        description="Run simulated beds, the estimator, the logger and the viewer over zenoh on loopback. "
        "Ctrl-C stops everything cleanly.",
    )
    p.add_argument("--beds", type=int_in(1, 200), default=3, help="number of simulated beds (default 3)")
    p.add_argument("--ward", type=identifier("ward"), default="demo", help="ward id (default demo)")
    p.add_argument(
        "--out", default="musclemon-demo", help="folder for the logger's MCAP files (default ./musclemon-demo)"
    )
    p.add_argument("--duration", type=positive_float, default=None, metavar="S", help="stop cleanly after S seconds")
    p.add_argument("--port", type=_TCP_PORT, default=7447, help="loopback port of the rendezvous peer (default 7447)")
    p.add_argument("--web-port", type=_TCP_PORT, default=9090, help="port of the Rerun web viewer (default 9090)")
    p.add_argument("--grpc-port", type=_TCP_PORT, default=9876, help="port of the Rerun gRPC server (default 9876)")
    p.add_argument("--rate-hz", type=float, default=80.0, help="sample rate of the simulated load cells (default 80)")
    p.add_argument("--no-viewer", action="store_true", help="do not start the viewer")
    p.add_argument("--no-logger", action="store_true", help="do not start the logger")
    p.add_argument("--no-estimator", action="store_true", help="do not start the estimator")
    p.add_argument("--report-every-s", type=float, default=5.0, help="seconds between traffic summaries")
    p.add_argument("--quiet", action="store_true", help="do not echo the services' output")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    stop = threading.Event()
    install_stop_handlers(stop, watchdog_s=None)  # its orderly stop of the services may take a minute
    return run(args, stop)


def _available(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "musclemon.cli", *args]


def plan_children(args: argparse.Namespace, run_dir: Path, out_dir: Path) -> tuple[list[Child], list[str]]:
    """The processes to start, in start order, and the parts this build does not have yet."""
    bus = ["--connect", f"tcp/127.0.0.1:{args.port}", "--listen", "tcp/127.0.0.1:0"]
    children: list[Child] = []
    missing: list[str] = []
    have_arduino = _available("musclemon.simulate.arduino")
    have_acq = _available("musclemon.acquisition.main")
    for i in range(1, args.beds + 1):
        bed = str(i)
        setup = run_dir / f"bed-{bed}.toml"
        role = role_of(i - 1)
        write_setup(setup, role)
        tty = run_dir / f"bed-{bed}.tty"
        if have_arduino and have_acq:
            trial = setup.with_suffix(".csv")
            write_trial(trial, setup, role, seed=i, rate_hz=args.rate_hz)
            faults = ["--unplug-every-s", f"{role.unplug_every_s:g}"] if role.unplug_every_s else []
            children.append(
                Child(
                    f"arduino-{bed}",
                    _cmd(
                        "simulate",
                        "arduino",
                        "--setup",
                        str(setup),
                        "--link",
                        str(tty),
                        "--seed",
                        bed,
                        "--rate-hz",
                        f"{args.rate_hz:g}",
                        "--trial",
                        str(trial),
                        *faults,
                    ),
                    role=role.name,
                )
            )
            children.append(
                Child(
                    f"acquisition-{bed}",
                    _cmd(
                        "acquisition",
                        "--ward",
                        args.ward,
                        "--bed",
                        bed,
                        "--port",
                        str(tty),
                        "--setup",
                        str(setup),
                        *bus,
                    ),
                )
            )
    if not (have_arduino and have_acq):
        missing.append("simulated beds (virtual Arduino + acquisition)")
    if not args.no_estimator:
        if _available("musclemon.estimator.main"):
            children.append(Child("estimator", _cmd("estimator", "--ward", args.ward, *bus)))
        else:
            missing.append("estimator")
    if not args.no_logger:
        if _available("musclemon.logger.main"):
            children.append(Child("logger", _cmd("logger", "--ward", args.ward, "--out", str(out_dir), *bus)))
        else:
            missing.append("logger")
    if not args.no_viewer:
        if _available("musclemon.viewer.main"):
            children.append(
                Child(
                    "viewer",
                    _cmd(
                        "viewer",
                        "--ward",
                        args.ward,
                        "--serve-web",
                        "--bind",
                        "127.0.0.1",
                        "--web-port",
                        str(args.web_port),
                        "--grpc-port",
                        str(args.grpc_port),
                        *bus,
                    ),
                )
            )
        else:
            missing.append("viewer")
    return children, missing


def _set_pdeathsig() -> None:  # runs in the child between fork and exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


def _start(child: Child, quiet: bool) -> None:
    child.proc = subprocess.Popen(
        child.argv,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,  # the demo, not the terminal, decides when each one stops
        preexec_fn=_set_pdeathsig,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )

    def pump() -> None:
        assert child.proc is not None and child.proc.stdout is not None
        for line in child.proc.stdout:
            line = line.rstrip("\n")
            child.lines.append(line)
            del child.lines[:-200]
            if "ready" in line:
                child.ready.set()
            if not quiet:
                print(f"[{child.name}] {line}", flush=True)

    threading.Thread(target=pump, daemon=True, name=f"pump-{child.name}").start()


def _stop_all(children: list[Child], timeout_s: float = 15.0) -> dict[str, int | None]:
    """SIGTERM in stages: acquisitions (they flush their last batch), their virtual Arduinos, the estimator,
    then logger and viewer, so that the logger records everything the others sent; SIGKILL stragglers."""
    stages = [
        [c for c in children if c.name.startswith("acquisition-")],
        [c for c in children if c.name.startswith("arduino-")],
        [c for c in children if c.name == "estimator"],
        [c for c in children if c.name in ("logger", "viewer")],
    ]
    codes: dict[str, int | None] = {}
    for stage in stages:
        for c in stage:
            if c.proc is not None and c.proc.poll() is None:
                try:
                    os.killpg(c.proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout_s
        for c in stage:
            if c.proc is None:
                continue
            try:
                codes[c.name] = c.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                print(f"musclemon demo: {c.name} did not stop in {timeout_s:g} s; killing it", flush=True)
                for line in c.lines[-60:]:  # its last words (a hung shutdown leaves every thread's stack)
                    print(f"musclemon demo: [{c.name}] {line}", flush=True)
                codes[c.name] = None
            finally:
                try:
                    os.killpg(c.proc.pid, signal.SIGKILL)  # anything it left in its group
                except ProcessLookupError:
                    pass
                c.proc.wait(5)
    return codes


def _wait_viewer(viewer: Child, web_port: int, stop: threading.Event, timeout_s: float = 90.0) -> bool:
    """True once the viewer said ready and its web page answers over HTTP (the address then opens at once)."""
    import urllib.error
    import urllib.request

    deadline = time.monotonic() + timeout_s
    while not stop.is_set() and time.monotonic() < deadline:
        if viewer.proc is not None and viewer.proc.poll() is not None:
            return False
        if viewer.ready.is_set():
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=2) as r:
                    if r.status == 200:
                        return True
            except (urllib.error.URLError, OSError):
                pass
        stop.wait(0.2)
    return False


def run(args: argparse.Namespace, stop: threading.Event) -> int:
    import zenoh

    from musclemon import keys
    from musclemon.keys import ParsedKey, parse_key

    out_dir = Path(args.out).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    run_dir = Path(tempfile.mkdtemp(prefix="musclemon-demo-"))
    conf = zenoh.Config()
    for k, v in (
        ("mode", '"peer"'),
        ("listen/endpoints", f'["tcp/127.0.0.1:{args.port}"]'),
        ("connect/endpoints", "[]"),
        ("scouting/multicast/enabled", "false"),
    ):
        conf.insert_json5(k, v)
    try:
        session = zenoh.open(conf)
    except Exception as exc:
        print(
            f"musclemon demo: cannot listen on tcp/127.0.0.1:{args.port} ({exc}); is another demo or router"
            " running? Choose another port with --port.",
            file=sys.stderr,
        )
        return 1
    traffic: Counter[str] = Counter()
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:  # counts only; never blocks
        try:
            p: ParsedKey = parse_key(str(sample.key_expr))
            name = p.stream.value if p.stream else p.kind
        except Exception:
            name = "foreign"
        with lock:
            traffic[name] += 1

    children, missing = plan_children(args, run_dir, out_dir)
    rc = 0
    with session, session.declare_subscriber(keys.ward_expr(args.ward), on_sample):
        for c in children:
            _start(c, args.quiet)
        beds = f"{args.beds} simulated bed{'s' if args.beds != 1 else ''}"
        print(f"musclemon demo: ward {args.ward!r}, {beds}, rendezvous tcp/127.0.0.1:{args.port}")
        for c in children:
            if c.role:
                print(f"musclemon demo: bed {c.name.split('-', 1)[1]}: {c.role}")
        viewer = next((c for c in children if c.name == "viewer"), None)
        if viewer is not None:
            if not _wait_viewer(viewer, args.web_port, stop):
                print("musclemon demo: the viewer did not answer; see its output above", flush=True)
                rc = 1
            print(
                f"musclemon demo: Rerun web viewer at http://127.0.0.1:{args.web_port}/?url=rerun%2Bhttp%3A%2F%2F"
                f"127.0.0.1%3A{args.grpc_port}%2Fproxy"
            )
        if any(c.name == "logger" for c in children):
            print(f"musclemon demo: MCAP files in {out_dir}")
        if missing:
            print(f"musclemon demo: not in this build yet: {', '.join(missing)}")
        print("musclemon demo: ready; Ctrl-C stops everything", flush=True)
        t_end = None if args.duration is None else time.monotonic() + args.duration
        next_report = time.monotonic() + args.report_every_s
        exited: set[str] = set()
        while not stop.is_set():
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                print(f"musclemon demo: {args.duration:g} s elapsed, stopping", flush=True)
                break
            for c in children:
                if c.proc is not None and c.proc.poll() is not None and c.name not in exited:
                    exited.add(c.name)
                    rc = 1
                    tail = "\n".join(c.lines[-5:])
                    print(f"musclemon demo: {c.name} exited with code {c.proc.returncode}:\n{tail}", flush=True)
            if now >= next_report:
                with lock:
                    snap = dict(traffic)
                print(
                    "musclemon demo: messages so far: "
                    + (", ".join(f"{k} {v}" for k, v in sorted(snap.items())) or "none"),
                    flush=True,
                )
                next_report = now + args.report_every_s
            stop.wait(0.2)
        codes = _stop_all(children)
    with lock:
        snap = dict(traffic)
    print("musclemon demo: messages in all: " + (", ".join(f"{k} {v}" for k, v in sorted(snap.items())) or "none"))
    # A service stopped while still starting (before its handlers were installed) dies of the SIGTERM
    # itself: that is a clean stop of a service that never ran, not a failure.
    early = {c.name for c in children if codes.get(c.name) == -signal.SIGTERM and not c.ready.is_set()}
    if early:
        print(f"musclemon demo: stopped while still starting: {', '.join(sorted(early))}", flush=True)
    bad = {n: c for n, c in codes.items() if c != 0 and n not in early}
    if bad:
        print(f"musclemon demo: exit codes not 0: {bad}", flush=True)
        rc = 1
    shutil.rmtree(run_dir, ignore_errors=True)
    print("musclemon demo: stopped", flush=True)
    return rc
