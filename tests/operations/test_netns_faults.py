"""Faults between real hosts: the compose ward on network namespaces (a router host, three bed hosts
and a station with the estimator, the logger and the viewer), every link TLS with access control.

In one run: a bed's cable is pulled for 10 s, the router restarts, the estimator and the logger are
killed (SIGKILL) and restarted. Afterwards the logger's MCAP files hold every raw sample of every bed
(sequence numbers contiguous and as many as each acquisition says it published), the viewer's
recording shows the outage as a technical alarm of that bed, and the restarted estimator serves
every bed again within 2 s of being ready. The figures go to docs/reliability.md (printed with -s).
"""

from __future__ import annotations

import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from musclemon import keys
from musclemon.recording.reader import read_messages

from helpers.compose_plan import plan
from helpers.netns import Ward, netns_available, wait_until

WARD = "w1"
BEDS = ("1", "2", "3")
CUT_S = 10.0
SERVE_AGAIN_S = 2.0
HOSTS = {
    "router": "router",
    "bed-1": "bed-1",
    "bed-2": "bed-2",
    "bed-3": "bed-3",
    "estimator": "station",
    "logger": "station",
    "viewer": "station",
}

_SKIP = netns_available()
pytestmark = [
    pytest.mark.slow,
    pytest.mark.netns,
    pytest.mark.skipif(_SKIP is not None, reason=_SKIP or ""),
    pytest.mark.timeout(240),
]


class Recording:
    """What the logger has written so far (all its files, finished or not), re-read on demand."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder

    def messages(self, topic_filter=None) -> list:
        files = sorted(self.folder.glob("*.mcap"))
        if not files:
            return []
        try:
            return list(read_messages(files, topic_filter=topic_filter))
        except Exception:  # a chunk being written right now
            return []

    def outputs_since(self, since_ns: int, *, source_prefix: str = "estimator/") -> dict[str, int]:
        """First publish time (UTC ns) per bed of kinematics published after ``since_ns``."""
        wanted = {keys.kinematics_key(WARD, b): b for b in BEDS}
        first: dict[str, int] = {}
        for m in self.messages(lambda t: t in wanted):
            h = m.decode().header
            if h.publish_time_ns > since_ns and h.source.startswith(source_prefix):
                b = wanted[m.topic]
                first[b] = min(first.get(b, h.publish_time_ns), h.publish_time_ns)
        return first

    def raw_seqs(self) -> dict[str, list[int]]:
        out: dict[str, list[int]] = {b: [] for b in BEDS}
        for m in self.messages(lambda t: t.endswith("/raw")):
            msg = m.decode()
            out.setdefault(msg.header.bed, []).extend(int(s) for s in msg.seq)
        return out

    def published_samples(self, after_ns: int) -> dict[str, int]:
        """Each acquisition's own count of published samples, from its last status sent after ``after_ns``.

        The acquisition publishes one last status after its last batch when it stops, so a status
        published after the SIGTERM holds the final count.
        """
        latest: dict[str, tuple[int, int]] = {}
        for m in self.messages(lambda t: t.endswith("/status/acquisition")):
            msg = m.decode()
            t = msg.header.publish_time_ns
            if t > after_ns and t >= latest.get(msg.header.bed, (0, 0))[0]:
                latest[msg.header.bed] = (t, int(msg.counters.get("samples", 0)))
        return {b: n for b, (_, n) in latest.items()}


def _alarm_rows(rrd: Path, ward: str, bed: str) -> list[tuple[int, str]]:
    """(time UTC ns, text) of every TextLog row the viewer logged on the bed's alarm entity."""
    import pyarrow as pa
    import rerun.chunk as rrc

    path = f"/{ward}/{bed}/alarms"
    rows: list[tuple[int, str]] = []
    for ch in rrc.RrdReader(rrd).stream().collect().stream():
        if str(ch.entity_path) != path or ch.is_static:
            continue
        rb = ch.to_record_batch()
        times = rb.column(rb.schema.get_field_index("time")).cast(pa.int64()).to_pylist()
        texts = rb.column(rb.schema.get_field_index("TextLog:text")).to_pylist()
        rows += [(t, " ".join(x if isinstance(x, list) else [x])) for t, x in zip(times, texts, strict=True)]
    return sorted(rows)


def test_cut_cable_router_restart_and_killed_services_lose_nothing(tmp_path):
    services = plan(tmp_path)
    made = subprocess.run(services.pop("pki").argv, capture_output=True, text=True, timeout=60)
    assert made.returncode == 0, made.stderr
    rrd = tmp_path / "viewer.rrd"
    services["viewer"].argv += ["--save", str(rrd)]
    services["logger"].argv += ["--record-estimates", "full"]  # the estimates' publish times are measured here
    rec = Recording(services["logger"].mounts["/var/lib/musclemon/mcap"])
    figures: dict[str, float] = {}
    with Ward(sorted(set(HOSTS.values()))) as ward:

        def start(name: str):
            return ward.run(HOSTS[name], name, services[name].argv)

        procs = {name: start(name) for name in services}
        try:
            _run_faults(ward, procs, start, rec, figures)
        except BaseException:
            for name, p in procs.items():
                print(f"---- {name} (exit {p.proc.poll()})\n{p.output}")
            raise
        # stop: beds first (each flushes its last batch and status), the others once that is recorded
        stopping = time.time_ns()
        for b in BEDS:
            procs[f"bed-{b}"].send(signal.SIGTERM)
        codes = {f"bed-{b}": procs[f"bed-{b}"].wait() for b in BEDS}

        def complete():
            seqs, published = rec.raw_seqs(), rec.published_samples(stopping)
            return all(published.get(b) and len(set(seqs[b])) >= published[b] for b in BEDS) and (seqs, published)

        def shortfall() -> str:
            seqs, published = rec.raw_seqs(), rec.published_samples(stopping)
            return ", ".join(
                f"bed {b}: {len(set(seqs.get(b, [])))} recorded of {published.get(b)} published" for b in BEDS
            )

        try:
            # a loaded machine (the whole suite on 2 cores) needs more than the logger's chunk bound
            seqs, published = wait_until(complete, 40, "every published raw sample in the logger's MCAP", 0.5)
        except BaseException:
            print(f"logger shortfall: {shortfall()}")
            for name, p in procs.items():
                print(f"---- {name} (exit {p.proc.poll()})\n{p.output[-3000:]}")
            raise
        for name in ("estimator", "logger", "viewer", "router"):
            procs[name].send(signal.SIGTERM)
        codes |= {name: procs[name].wait() for name in ("estimator", "logger", "viewer", "router")}
    assert codes == {n: 0 for n in codes}, f"exit codes {codes}"

    for b in BEDS:
        s = sorted(set(seqs[b]))
        missing = sorted(set(range(s[0], s[-1] + 1)) - set(s))
        assert missing == [], f"bed {b}: {len(missing)} raw samples missing, first {missing[:10]}"
        assert len(s) == published[b], f"bed {b}: recorded {len(s)} samples, its acquisition published {published[b]}"
        figures[f"bed {b} samples"] = len(s)
    cut, plugged = figures.pop("cut_ns"), figures.pop("plugged_ns")
    alarms = _alarm_rows(rrd, WARD, "1")
    raised = [t for t, a in alarms if cut <= t <= plugged and re.match(r"\[(HIGH|MEDIUM)\] (no data|bed offline)", a)]
    cleared = [t for t, a in alarms if t > (raised or [plugged])[0] and a.startswith("[cleared]")]
    assert raised, f"the viewer showed no technical alarm for bed 1 during its outage: {alarms}"
    assert cleared and cleared[0] < plugged + 5e9, f"bed 1's alarm did not clear after the cable came back: {alarms}"
    figures["cut: cable pulled to alarm shown s"] = (raised[0] - cut) / 1e9
    figures["cut: cable back to alarm cleared s"] = (cleared[0] - plugged) / 1e9
    print("\nreliability figures:", figures)


def _run_faults(ward: Ward, procs: dict, start, rec: Recording, figures: dict[str, float]) -> None:
    t0 = time.time_ns()
    wait_until(lambda: len(rec.outputs_since(t0)) == len(BEDS), 60, "the estimator's outputs for every bed", 0.2)
    figures["start to all beds served s"] = (time.time_ns() - t0) / 1e9

    # 1. pull bed 1's cable for 10 s
    figures["cut_ns"] = time.time_ns()
    ward.cut("bed-1")
    time.sleep(CUT_S)  # the fault itself lasts this long
    ward.plug("bed-1")
    plugged = figures["plugged_ns"] = time.time_ns()
    first = wait_until(lambda: rec.outputs_since(plugged).get("1"), 40, "bed 1 served again after the cut", 0.2)
    figures["cut: plug to bed 1 served s"] = (first - plugged) / 1e9
    assert first - plugged < 10e9, "bed 1 took longer than a lease to be served again after its cable came back"

    # 2. restart the router
    procs["router"].send(signal.SIGTERM)
    assert procs["router"].wait() == 0, procs["router"].output
    procs["router"] = start("router")
    procs["router"].wait_line("musclemon router ready")
    ready = time.time_ns()
    served = wait_until(lambda: _all(rec.outputs_since(ready)), 40, "every bed served after the router restart", 0.2)
    figures["router restart: ready to all beds served s"] = (max(served.values()) - ready) / 1e9
    assert max(served.values()) - ready < 10e9, "the ward took longer than a lease to recover from the router restart"

    # 3. kill the estimator and the logger, then start them again
    for name in ("estimator", "logger"):
        procs[name].send(signal.SIGKILL)
        procs[name].wait()
    started = time.time_ns()
    procs["logger"] = start("logger")
    procs["estimator"] = start("estimator")
    line = procs["estimator"].wait_line("estimator ready")
    ready = time.time_ns()
    instance = re.search(r"instance (\S+)", line).group(1)
    procs["logger"].wait_line("logger ready")
    served = wait_until(
        lambda: _all(rec.outputs_since(started, source_prefix=f"estimator/{instance}")),
        40,
        "every bed served by the restarted estimator",
        0.2,
    )
    latency = (max(served.values()) - ready) / 1e9
    figures["estimator restart: ready to all beds served s"] = latency
    figures["estimator restart: start to ready s"] = (ready - started) / 1e9
    assert latency <= SERVE_AGAIN_S, f"the restarted estimator served every bed after {latency:.2f} s"


def _all(first: dict[str, int]) -> dict[str, int] | None:
    return first if len(first) == len(BEDS) else None
