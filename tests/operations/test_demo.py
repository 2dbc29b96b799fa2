"""The demo: one command starts the ward on loopback, produces data, and stops on SIGINT leaving no process."""

from __future__ import annotations

import importlib.util
import re
import signal

import psutil
import pytest

from helpers.peers import free_port
from helpers.waiting import wait_for

HAVE_BEDS = all(
    importlib.util.find_spec(m) is not None for m in ("musclemon.acquisition.main", "musclemon.simulate.arduino")
)


def _counts(line: str) -> dict[str, int]:
    return {k: int(v) for k, v in re.findall(r"(\w+) (\d+)", line.split(":", 1)[1])}


@pytest.mark.slow
def test_demo_produces_data_and_stops_cleanly_on_sigint(service, tmp_path) -> None:
    port, web, grpc = free_port(), free_port(), free_port()
    out = tmp_path / "mcap"
    demo = service(
        "demo",
        "--beds",
        "2",
        "--port",
        str(port),
        "--web-port",
        str(web),
        "--grpc-port",
        str(grpc),
        "--out",
        str(out),
        "--report-every-s",
        "1",
        "--quiet",
    )
    demo.wait_line("musclemon demo: ready", timeout_s=30)
    me = psutil.Process(demo.proc.pid)
    if HAVE_BEDS:

        def raw_flowing():
            for line in reversed(demo.lines):
                if line.startswith("musclemon demo: messages so far:"):
                    return _counts(line).get("raw", 0) >= 5
            return False

        wait_for(raw_flowing, 60, 0.2, "raw batches from the simulated beds")
    children = me.children(recursive=True)
    assert children or not HAVE_BEDS, "the demo should have started its services"
    rc = demo.stop(signal.SIGINT, timeout_s=60)
    assert rc == 0, demo.output
    assert "musclemon demo: stopped" in demo.output
    left = [p for p in children if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
    assert not left, f"processes left behind: {[p.cmdline() for p in left]}"
    if HAVE_BEDS and importlib.util.find_spec("musclemon.logger.main") is not None:
        assert list(out.glob("*.mcap")), f"no MCAP file in {out}: {demo.output[-2000:]}"


def test_demo_refuses_bad_arguments(service) -> None:
    p = service("demo", "--beds", "0")
    assert p.proc.wait(20) == 2
    p.kill()
    assert "argument --beds: must be within 1-200" in p.output


def test_demo_beds_have_distinct_prescriptions_and_show_a_cue_in_the_first_minute(tmp_path) -> None:
    import numpy as np

    from musclemon.bedsetup import load_setup
    from musclemon.messages import musclemon_pb2 as pb
    from musclemon.model.chain import BedChain
    from musclemon.operations.demo import ROLES, role_of, write_setup
    from musclemon.simulate.patient import simulate_trial

    prescriptions = []
    for i in range(len(ROLES)):
        path = tmp_path / f"bed-{i + 1}.toml"
        write_setup(path, role_of(i))
        p = load_setup(path).prescription
        assert p is not None and 8 <= p.repetitions_per_set <= 10 and 20 <= p.velocity_loss_stop_pct <= 30
        prescriptions.append(p)
    assert len(set(prescriptions)) == len(ROLES), "each demo bed should have its own prescription"
    # the first bed's trial from where the demo starts it, through the live chain (batch-invariant, so in
    # one call): its velocity-loss cue comes within 75 s
    role, rate_hz = role_of(0), 80.0
    setup = load_setup(tmp_path / "bed-1.toml")
    trial = simulate_trial(setup, role.plan(), rate_hz=rate_hz, seed=1, duration_s=role.start_s + 75.0)
    force = trial.force_n[round(role.start_s * rate_hz) :]
    n = len(force)
    t_ns = np.arange(n, dtype=np.int64) * round(1e9 / rate_hz)
    got = BedChain(setup, nominal_rate_hz=rate_hz).process(np.arange(n, dtype=np.uint64), t_ns, force)
    cues = [c for c in got.summaries if isinstance(c, pb.Cue)]
    raised = [c for c in cues if c.active and c.kind == pb.CUE_KIND_VELOCITY_LOSS]
    assert raised, [c.text for c in cues]
    assert raised[0].raised_t_device_ns < 75e9 and raised[0].velocity_loss_pct >= 20.0
