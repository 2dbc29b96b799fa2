"""compose/compose.yaml cannot rot: it matches the compose specification's schema, every command line
parses, the committed router configurations are what `musclemon pki` makes, and (as root) the whole
ward runs from it as plain processes, one network namespace per service.
"""

from __future__ import annotations

import copy
import importlib
import json
import os
import re
import signal
import subprocess
from pathlib import Path

import jsonschema
import pytest

from musclemon import cli, keys
from musclemon.operations import pki, ward_config
from musclemon.recording.reader import read_messages

from helpers.compose_plan import COMPOSE_DIR, REPO, load_compose, musclemon_invocations, on_loopback, plan
from helpers.netns import Ward, netns_available, wait_until
from helpers.paths import DATA
from helpers.peers import free_port
from helpers.proc import Proc

SCHEMA = DATA / "compose-spec.json"


def _validator():
    # the file says "http://json-schema.org/draft/2019-09/schema#", which jsonschema does not know by that
    # spelling: name the draft explicitly
    schema = json.loads(SCHEMA.read_text())
    assert "2019-09" in schema["$schema"]
    return jsonschema.Draft201909Validator(schema)


def test_the_compose_file_matches_the_compose_specification():
    validator = _validator()
    errors = sorted(validator.iter_errors(load_compose()), key=str)
    assert errors == [], "\n".join(f"{list(e.path)}: {e.message}" for e in errors)


@pytest.mark.parametrize(
    "mutate, what",
    [
        (lambda c: c["services"]["router"].update(comand=["x"]), "a misspelt key"),
        (lambda c: c["services"]["logger"].update(depends_on={"pki": {"condition": "done"}}), "a bad enum"),
        (lambda c: c.update(servics={}), "an unknown top-level key"),
    ],
)
def test_the_schema_check_catches_mistakes(mutate, what):
    bad = copy.deepcopy(load_compose())
    mutate(bad)
    validator = _validator()
    assert list(validator.iter_errors(bad)), f"the schema did not catch {what}"


def _services_with_commands():
    return [(n, s["command"]) for n, s in load_compose()["services"].items()]


@pytest.mark.parametrize("name, command", _services_with_commands(), ids=[n for n, _ in _services_with_commands()])
def test_every_command_line_parses(name, command, capsys):
    calls = musclemon_invocations(command)
    assert calls, f"{name} runs no musclemon command"
    for args in calls:
        module_name, _ = cli.COMMANDS[args[0]]
        rest = args[1:]
        if args[:2] == ["simulate", "arduino"]:  # `musclemon simulate` hands these to the Arduino's own parser
            module_name, rest = "musclemon.simulate.arduino", args[2:]
        module = importlib.import_module(module_name)
        try:
            module.build_parser().parse_args(rest)
        except SystemExit as exc:
            pytest.fail(f"{name}: musclemon {' '.join(args)} does not parse ({exc}): {capsys.readouterr().err}")


def test_the_ward_in_the_compose_file_is_consistent():
    compose = load_compose()
    services = compose["services"]
    pki_args = musclemon_invocations(services["pki"]["command"])[0]
    ward = pki_args[pki_args.index("--ward") + 1]
    beds = pki_args[pki_args.index("--beds") + 1]
    acquisitions = [a for s in services.values() for a in musclemon_invocations(s["command"]) if a[0] == "acquisition"]
    bed_ids = sorted(a[a.index("--bed") + 1] for a in acquisitions)
    assert bed_ids == ["1", "2", "3"] and beds == "1-3"
    for s in services.values():
        for a in musclemon_invocations(s["command"]):
            if "--ward" in a:
                assert a[a.index("--ward") + 1] == ward, f"{a} is not in ward {ward}"
            if a[0] == "acquisition":
                bed = a[a.index("--bed") + 1]
                assert a[a.index("--config") + 1].endswith(f"/{pki.bed_name(ward, bed)}.json5")
    # the committed router configuration's access control is the one pki ward makes for these beds
    secure = json.loads(_strip_comments((COMPOSE_DIR / "router-secure.json5").read_text()))
    assert secure["access_control"] == ward_config.access_control(ward, bed_ids)
    # and every service reads its configuration from the pki volume or the committed file
    for name, s in services.items():
        for a in musclemon_invocations(s["command"]):
            if "--config" in a and a[0] != "pki":
                conf = a[a.index("--config") + 1]
                assert conf.startswith("/etc/musclemon/"), f"{name}: {conf}"


def _strip_comments(text: str) -> str:
    return "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("//"))


@pytest.mark.parametrize("name", ["router.json5", "router-tls.json5", "router-secure.json5"])
def test_the_committed_router_configs_are_what_pki_makes(name, tmp_path, capsys):
    path = COMPOSE_DIR / name
    made_by = next(line for line in path.read_text().splitlines() if line.startswith("// made by: "))
    args = made_by.removeprefix("// made by: ").split()
    assert args[:3] == ["musclemon", "pki", "router-config"]
    assert pki.main([*args[2:], "--out", str(tmp_path / name)]) == 0
    assert (tmp_path / name).read_text() == path.read_text(), f"compose/{name} is stale: re-run `{made_by[12:]}`"


def test_the_dockerfile_installs_the_project_on_python_3_11_slim():
    text = (COMPOSE_DIR / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim$", text, re.M)
    installed = re.search(r"^RUN pip install (.+?) &&", text.replace("\\\n", " "), re.M)
    assert installed, "the image installs the services' folders"
    folders = {w.strip('"').split("[")[0].removeprefix("./") for w in installed.group(1).split()}
    assert folders == {
        "shared",
        "services/acquisition",
        "services/estimator",
        "services/logger",
        "services/viewer",
        "services/replay",
    }, folders
    for src in re.findall(r"^COPY (\S+)", text, re.M):
        assert (REPO / src).exists(), f"Dockerfile copies {src}, which the repository does not have"
    assert re.search(r"^USER musclemon$", text, re.M), "services must not run as root in the image"


# ---- the ward from the compose file, as processes in network namespaces ---------------------------

_SKIP = netns_available()


def _read_topics(mcap_dir: Path) -> dict[str, int]:
    files = sorted(mcap_dir.glob("*.mcap"))
    counts: dict[str, int] = {}
    if not files:
        return counts
    try:
        for m in read_messages(files):
            counts[m.topic] = counts.get(m.topic, 0) + 1
    except Exception:  # a chunk being written right now: try again at the next poll
        return {}
    return counts


class _Loopback:
    """The host processes of a ward without namespaces (same interface as helpers.netns.Ward)."""

    def __init__(self) -> None:
        self.procs: list[Proc] = []

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        for p in self.procs:
            p.kill()

    def run(self, host: str, name: str, argv: list[str]) -> Proc:
        p = Proc(argv, name=name)
        self.procs.append(p)
        return p


@pytest.mark.slow
@pytest.mark.parametrize("where", [pytest.param("netns", marks=pytest.mark.netns), "loopback"])
def test_the_compose_ward_runs_as_processes(tmp_path, where):
    """One namespace per service where possible (root); else the same command lines on loopback."""
    forced = os.environ.get("MUSCLEMON_TEST_COMPOSE_LOOPBACK") == "1"
    if where == "netns" and (_SKIP or forced):
        pytest.skip(_SKIP or "MUSCLEMON_TEST_COMPOSE_LOOPBACK=1")
    if where == "loopback" and not (_SKIP or forced):
        pytest.skip("ran in network namespaces instead")
    compose = load_compose()
    services = plan(tmp_path, compose)
    pki_run = services.pop("pki")
    if where == "loopback":
        on_loopback(services, router_port=free_port(), web_port=free_port(), grpc_port=free_port())

    made = subprocess.run(pki_run.argv, capture_output=True, text=True, timeout=60)
    assert made.returncode == 0, made.stderr
    # the estimates in the file are this test's sign that the estimator serves every bed
    services["logger"].argv += ["--record-estimates", "full"]
    mcap_dir = services["logger"].mounts["/var/lib/musclemon/mcap"]
    ward_id = "w1"
    with Ward(list(services)) if where == "netns" else _Loopback() as ward:
        procs = {name: ward.run(name, name, s.argv) for name, s in services.items()}
        procs["router"].wait_line("musclemon router ready")
        want = [keys.kinematics_key(ward_id, b) for b in ("1", "2", "3")] + [
            keys.raw_key(ward_id, b) for b in ("1", "2", "3")
        ]

        def all_flowing():
            topics = _read_topics(mcap_dir)
            statuses = all(
                any(t.startswith(f"musclemon/{ward_id}/svc/{svc}/") for t in topics)
                for svc in ("router", "estimator", "logger", "viewer")
            )
            return statuses and all(topics.get(k, 0) >= 3 for k in want) and topics

        try:
            topics = wait_until(all_flowing, 60, "every bed's samples and kinematics, every status in the MCAP")
        except BaseException:
            for name, p in procs.items():
                print(f"---- {name} (exit {p.proc.poll()})\n{p.output}")
            print("topics:", _read_topics(mcap_dir))
            raise
        assert all(topics[k] >= 3 for k in want), topics
        codes = {}
        # compose stops dependents before what they depend on: the router goes last (a logger whose router
        # vanishes while it flushes its last chunk and status can take longer than the timeout to leave)
        for group in (("bed-1", "bed-2", "bed-3"), ("estimator",), ("logger", "viewer"), ("router",)):
            for name in group:
                procs[name].send(signal.SIGTERM)
            for name in group:
                codes[name] = procs[name].wait(timeout_s=20)
    assert codes == {name: 0 for name in codes}, {n: procs[n].output for n, c in codes.items() if c != 0}


# ---- the systemd units of docs/deployment.md -------------------------------------------------------

SYSTEMD = COMPOSE_DIR / "systemd"


def _units() -> list[Path]:
    return sorted(SYSTEMD.glob("*.service"))


def _env() -> dict[str, str]:
    out = {}
    for line in (SYSTEMD / "musclemon.env").read_text().splitlines():
        if line and not line.startswith("#"):
            k, _, v = line.partition("=")
            out[k] = v
    return out


@pytest.mark.parametrize("unit", _units(), ids=[u.name for u in _units()])
def test_every_systemd_unit_runs_a_command_that_parses(unit, capsys):
    import shlex

    text = unit.read_text()
    fields = dict(line.split("=", 1) for line in text.splitlines() if "=" in line and not line.startswith("#"))
    assert fields["User"] == "musclemon" and fields["Restart"] == "always", f"{unit.name}: not hardened as the others"
    assert fields["KillSignal"] == "SIGTERM"
    cmd = fields["ExecStart"].replace("%I", "1-20")
    for k, v in _env().items():
        cmd = cmd.replace("${" + k + "}", v)
    assert "${" not in cmd, f"{unit.name}: a variable musclemon.env does not set: {cmd}"
    argv = shlex.split(cmd)
    assert argv[0] == "/opt/musclemon/bin/musclemon"
    _parse(unit.name, argv[1:], capsys)
    assert "--config" in argv and argv[argv.index("--config") + 1].startswith("/etc/musclemon/pki/")


def _parse(name: str, args: list[str], capsys) -> None:
    module_name, _ = cli.COMMANDS[args[0]]
    module = importlib.import_module(module_name)
    try:
        module.build_parser().parse_args(args[1:])
    except SystemExit as exc:
        pytest.fail(f"{name}: musclemon {' '.join(args)} does not parse ({exc}): {capsys.readouterr().err}")
