"""The ``musclemon`` command: one subcommand per service and tool.

The dispatcher imports only the chosen subcommand's module, at call time, so that a bed host running
``musclemon acquisition`` never loads the muscle model, piqp or rerun (tests/layout/test_architecture.py).
Each module has ``main(argv: list[str] | None) -> int``.
"""

from __future__ import annotations

import importlib
import sys

from musclemon._version import __version__

# name -> (module, one line for --help). Services first, then tools.
COMMANDS: dict[str, tuple[str, str]] = {
    "acquisition": ("musclemon.acquisition.main", "bedside service: read the Arduino, publish force samples"),
    "estimator": ("musclemon.estimator.main", "run the muscle model live for many beds"),
    "logger": ("musclemon.logger.main", "record every stream of a ward to MCAP files"),
    "viewer": ("musclemon.viewer.main", "nurse-station dashboard in Rerun"),
    "replay": ("musclemon.replay.main", "publish recorded MCAP files into the bus again"),
    "router": ("musclemon.operations.router", "the ward's zenoh router"),
    "demo": ("musclemon.operations.demo", "simulated beds, estimator, logger and viewer on loopback, in one command"),
    "setup": ("musclemon.operations.setup_cli", "create, show, check and push a bed's setup file"),
    "calibrate": ("musclemon.operations.calibrate", "load-cell tare and scale; band fit of eq. 1"),
    "simulate": ("musclemon.research.simulate", "simulated patient trials and a virtual Arduino"),
    "model": ("musclemon.research.model_cli", "muscle lengths and moment arms of the model (Figs. 9-10)"),
    "estimate": ("musclemon.research.estimate", "offline estimation of a recorded trial (CSV in, CSV out)"),
    "report": ("musclemon.clinic.report", "session report (HTML) from MCAP recordings"),
    "progress": ("musclemon.clinic.progress", "one patient's training across sessions (HTML trends, CSV)"),
    "compare": ("musclemon.research.compare", "say where two MCAP recordings differ"),
    "mcap": ("musclemon.research.mcap_cli", "inspect and recover MCAP files"),
    "bench": ("musclemon.bench.cli", "benchmarks; results go to docs/benchmarks.md"),
    "pki": ("musclemon.operations.pki", "make a ward's certificate authority and certificates"),
}


def _usage() -> str:
    width = max(len(n) for n in COMMANDS)
    lines = [
        f"musclemon {__version__}: live muscle-state monitoring for elbow resistance training",
        "",
        "usage: musclemon COMMAND [options]    (musclemon COMMAND --help for its options)",
        "",
        "commands:",
    ]
    lines += [f"  {name.ljust(width)}  {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    if args[0] in ("-V", "--version"):
        print(__version__)
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"musclemon: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module_name, _ = COMMANDS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and module_name.startswith(exc.name):
            print(f"musclemon {name}: not available in this build ({module_name} is missing)", file=sys.stderr)
            return 2
        raise
    rc = module.main(rest)
    return int(rc or 0)


if __name__ == "__main__":
    raise SystemExit(main())
