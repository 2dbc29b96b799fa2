"""Two secured wards whose routers mesh (`musclemon pki mesh`): each ward's data crosses only as the
access control says, over TLS with both CAs trusted by the routers only."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh
from test_security import REFUSE_TIMEOUT_MS, Recorder, _get_until_reply, _wait_subscribed

from musclemon import keys
from musclemon.errors import ConfigError
from musclemon.operations import pki

from helpers.peers import free_port
from helpers.waiting import wait_for


@pytest.fixture(scope="module")
def wards(tmp_path_factory):
    """Wards w1 and w2, meshed (w1's router connects to w2's), both routers running."""
    root = tmp_path_factory.mktemp("mesh")
    a, b = root / "w1", root / "w2"
    pa, pb = free_port(), free_port()
    pki.make_ward(a, "w1", ["1"], router_endpoints=[f"tls/localhost:{pa}"], listen=[f"tls/127.0.0.1:{pa}"])
    pki.make_ward(b, "w2", ["1"], router_endpoints=[f"tls/localhost:{pb}"], listen=[f"tls/127.0.0.1:{pb}"])
    assert pki.mesh(a, b, connect=f"tls/localhost:{pb}") == ("w1", "w2")
    opened = []
    try:
        for d in (b, a):  # either order works; this one connects at once
            opened.append(zenoh.open(zenoh.Config.from_file(str(d / "router.json5"))))
        wait_for(lambda: len(list(opened[1].info.routers_zid())) == 1, 10, what="the two routers meshed")
        yield a, b, opened
    finally:
        for s in opened:
            s.close()


def _client(d: Path, name: str, *, timeout_ms: int = 10_000, **overrides):
    conf = zenoh.Config.from_file(str(d / f"{name}.json5"))
    conf.insert_json5("connect/timeout_ms", str(timeout_ms))
    for k, v in overrides.items():
        conf.insert_json5(k, json.dumps(v))
    return zenoh.open(conf)


def test_the_other_wards_logger_receives_this_wards_beds(wards):
    a, b, _ = wards
    with _client(b, "logger-w2") as logger2, _client(a, "bed-w1-1") as bed:
        rec = Recorder(logger2, keys.ward_expr("w1"))
        _wait_subscribed(bed, keys.raw_key("w1", "1"))
        bed.put(keys.raw_key("w1", "1"), b"w1 sample")
        rec.until(keys.raw_key("w1", "1"), b"w1 sample")


def test_the_other_wards_router_cannot_write_into_this_ward(wards):
    """Even a compromised router of the other ward: router w1 refuses its puts on w1's keys."""
    a, _, (router2, _) = wards
    with _client(a, "logger-w1") as logger1:
        own = Recorder(logger1, keys.ward_expr("w1"))
        rec = Recorder(logger1, keys.ward_expr("w2"))  # w1's logger may read w2
        _wait_subscribed(router2, keys.raw_key("w2", "1"))
        router2.put(keys.raw_key("w1", "1"), b"forged by router w2")
        router2.put(keys.setup_key("w1", "1"), b"forged by router w2")
        router2.put(keys.raw_key("w2", "1"), b"sentinel")  # the same link, after the forged ones
        rec.until(keys.raw_key("w2", "1"), b"sentinel")
        assert [k for k, p in own.until_now() if p == b"forged by router w2"] == []


def test_a_bed_of_the_other_ward_cannot_connect_here_although_its_ca_is_trusted(wards):
    a, b, _ = wards
    pa = json.loads((a / "ward.json").read_text())["router_endpoints"]
    with pytest.raises(zenoh.ZError):
        _client(b, "bed-w2-1", timeout_ms=REFUSE_TIMEOUT_MS, connect={"endpoints": pa}).close()


def test_the_other_ward_cannot_reach_this_wards_commands(wards):
    a, b, _ = wards
    retare = keys.command_key("w1", "1", keys.Verb.RETARE)
    with _client(a, "bed-w1-1") as bed, _client(a, "operator-w1") as op, _client(b, "logger-w2") as logger2:
        hits: list[str] = []
        with bed.declare_queryable(retare, lambda q: (hits.append("q"), q.reply(q.key_expr, b"ok"))):
            assert _get_until_reply(op, retare) == [b"ok"]
            n = len(hits)
            for expr in (retare, keys.ward_expr("w1")):
                assert [r for r in logger2.get(expr, timeout=0.5) if r.ok is not None] == []
            assert len(hits) == n, "a query from the other ward reached a bed's command"


def test_this_wards_estimator_does_not_see_the_other_ward(wards):
    a, b, _ = wards
    with _client(a, "estimator-w1") as est, _client(a, "logger-w1") as logger1, _client(b, "bed-w2-1") as bed2:
        other = Recorder(est, keys.ward_expr("w2"))
        rec = Recorder(logger1, keys.ward_expr("w2"))
        _wait_subscribed(bed2, keys.raw_key("w2", "1"))
        bed2.put(keys.raw_key("w2", "1"), b"w2 data")
        rec.until(keys.raw_key("w2", "1"), b"w2 data")
        assert other.until_now() == []


def test_mesh_refuses_bad_input(tmp_path, wards):
    a, b, _ = wards
    with pytest.raises(ConfigError, match="tcp/x:1"):
        pki.mesh(a, b, connect="tcp/x:1")
    with pytest.raises(pki.PkiError, match="cannot mesh with itself"):
        pki.mesh(a, a, connect="tls/localhost:1")
    with pytest.raises(pki.PkiError, match=r"no ward\.json"):
        pki.mesh(a, tmp_path, connect="tls/localhost:1")
