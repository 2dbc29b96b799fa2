"""The secured ward refuses what it must, with real zenoh sessions over TLS on loopback.

One router per module runs the configuration `musclemon pki ward` generates (TLS only, mutual TLS,
user/password dictionary, access control with default deny). Each refusal has a positive control
through the same router, so a test cannot pass because nothing works at all. Ordering makes the
negative checks exact without sleeps: a session's puts travel in order over one link, so once the
sentinel sent *after* the forbidden put has arrived, the forbidden one would have arrived too.
"""

from __future__ import annotations

import json
import queue
import threading
from pathlib import Path

import pytest
import zenoh

from musclemon import keys
from musclemon.operations import pki, ward_config

from helpers.paths import REPO
from helpers.peers import free_port
from helpers.waiting import wait_for

WARD = "w1"
BEDS = ["3", "4"]
REFUSE_TIMEOUT_MS = 1000


@pytest.fixture(scope="module")
def ward_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("pki")
    pki.make_ward(d, WARD, BEDS)
    return d


@pytest.fixture(scope="module")
def router(ward_dir):
    """The generated router configuration on a free loopback port: (port, session)."""
    port = free_port()
    conf = zenoh.Config.from_file(str(ward_dir / "router.json5"))
    conf.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    s = zenoh.open(conf)
    try:
        yield port, s
    finally:
        s.close()


class Clients:
    """Open client sessions from the generated identity files; every one is closed in teardown."""

    def __init__(self, ward_dir: Path, port: int) -> None:
        self.dir = ward_dir
        self.port = port
        self.opened: list = []

    def config(self, name: str, *, timeout_ms: int = 10_000, **tls_overrides: str):
        conf = zenoh.Config.from_file(str(self.dir / f"{name}.json5"))
        conf.insert_json5("connect/endpoints", json.dumps([f"tls/localhost:{self.port}"]))
        conf.insert_json5("connect/timeout_ms", str(timeout_ms))
        for key, value in tls_overrides.items():
            conf.insert_json5(key.replace("__", "/"), json.dumps(value))
        return conf

    def open(self, conf):
        s = zenoh.open(conf)
        self.opened.append(s)
        return s

    def identity(self, name: str):
        return self.open(self.config(name))

    def close(self) -> None:
        for s in self.opened:
            s.close()


@pytest.fixture
def clients(ward_dir, router):
    port, _ = router
    c = Clients(ward_dir, port)
    try:
        yield c
    finally:
        c.close()


def _password(ward_dir: Path, name: str) -> str:
    return pki.read_passwords(ward_dir / pki.PASSWORDS)[name]


def _refused(clients: Clients, conf) -> str:
    """Open must fail (the router closes the link): return zenoh's message."""
    with pytest.raises(zenoh.ZError) as info:
        clients.open(conf)
    return str(info.value)


class Recorder:
    """A subscriber on the whole ward that records (key, payload) in order."""

    def __init__(self, session, expr: str) -> None:
        self.got: queue.SimpleQueue = queue.SimpleQueue()
        self.seen: list[tuple[str, bytes]] = []
        self.sub = session.declare_subscriber(expr, lambda s: self.got.put((str(s.key_expr), s.payload.to_bytes())))

    def until(self, key: str, payload: bytes, timeout_s: float = 10.0) -> list[tuple[str, bytes]]:
        """Everything received up to and including ``(key, payload)``."""

        wait_for(lambda: (key, payload) in self.until_now(), timeout_s, what=f"{key} {payload!r} through the router")
        return list(self.seen)

    def until_now(self) -> list[tuple[str, bytes]]:
        """Everything received so far."""
        while True:
            try:
                self.seen.append(self.got.get_nowait())
            except queue.Empty:
                return list(self.seen)


def _wait_subscribed(pub_session, key: str) -> None:
    """A publisher on ``key`` sees the router's subscriber interest (so puts are not dropped early)."""
    with pub_session.declare_publisher(key) as pub:
        wait_for(lambda: pub.matching_status.matching, 10, what=f"a subscriber matching {key}")


# ---- who may connect -----------------------------------------------------------------------------


def test_a_valid_identity_connects_and_is_heard(clients):
    logger = clients.identity(pki.service_name(WARD, "logger"))
    rec = Recorder(logger, keys.ward_expr(WARD))
    bed = clients.identity(pki.bed_name(WARD, "3"))
    _wait_subscribed(bed, keys.raw_key(WARD, "3"))
    bed.put(keys.raw_key(WARD, "3"), b"sample")
    seen = rec.until(keys.raw_key(WARD, "3"), b"sample")
    assert seen.count((keys.raw_key(WARD, "3"), b"sample")) == 1
    assert len(list(bed.info.routers_zid())) == 1, "the bed host is a client of exactly the ward's router"


def test_a_client_without_a_certificate_cannot_connect(clients):
    conf = clients.config(pki.bed_name(WARD, "3"), timeout_ms=REFUSE_TIMEOUT_MS)
    conf.insert_json5("transport/link/tls/enable_mtls", "false")
    conf.insert_json5("transport/link/tls/connect_certificate", "null")
    conf.insert_json5("transport/link/tls/connect_private_key", "null")
    msg = _refused(clients, conf)
    assert "Unable to connect" in msg


def test_a_client_with_a_certificate_of_another_ca_cannot_connect(clients, tmp_path):
    other = tmp_path / "other-ward"
    pki.make_ca(other, "w1")  # same ward id, different key: an impostor's own CA
    fake = pki.issue(other, pki.bed_name(WARD, "3"))
    conf = clients.config(
        pki.bed_name(WARD, "3"),
        timeout_ms=REFUSE_TIMEOUT_MS,
        transport__link__tls__connect_certificate=str(fake.cert),
        transport__link__tls__connect_private_key=str(fake.key),
    )
    assert "Unable to connect" in _refused(clients, conf)


def test_a_self_signed_certificate_with_the_right_name_is_refused(clients, tmp_path):
    fake = pki.self_signed(tmp_path, pki.bed_name(WARD, "3"), dns=["localhost"], ips=["127.0.0.1"])
    assert pki.describe(fake.cert)["subject"] == pki.bed_name(WARD, "3")
    conf = clients.config(
        pki.bed_name(WARD, "3"),
        timeout_ms=REFUSE_TIMEOUT_MS,
        transport__link__tls__connect_certificate=str(fake.cert),
        transport__link__tls__connect_private_key=str(fake.key),
    )
    assert "Unable to connect" in _refused(clients, conf)


def test_the_right_certificate_with_a_wrong_or_missing_password_is_refused(clients, ward_dir):
    name = pki.bed_name(WARD, "3")
    wrong = clients.config(name, timeout_ms=REFUSE_TIMEOUT_MS, transport__auth__usrpwd__password="not-it")
    assert "Unable to connect" in _refused(clients, wrong)
    missing = clients.config(name, timeout_ms=REFUSE_TIMEOUT_MS)
    missing.insert_json5("transport/auth/usrpwd/user", "null")
    missing.insert_json5("transport/auth/usrpwd/password", "null")
    assert "Unable to connect" in _refused(clients, missing)


def test_plain_tcp_to_the_router_is_refused(clients, router):
    port, _ = router
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/timeout_ms", str(REFUSE_TIMEOUT_MS))
    assert "Unable to connect" in _refused(clients, conf)


def test_a_bed_host_refuses_an_impostor_router(ward_dir, tmp_path):
    """Mutual: the bed host checks the router's certificate too (a man in the middle gets nothing)."""
    fake = pki.self_signed(tmp_path, pki.router_name(WARD), dns=["localhost"], ips=["127.0.0.1"])
    port = free_port()
    conf = zenoh.Config.from_file(str(ward_dir / "router.json5"))
    conf.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    conf.insert_json5("transport/link/tls/listen_certificate", json.dumps(str(fake.cert)))
    conf.insert_json5("transport/link/tls/listen_private_key", json.dumps(str(fake.key)))
    with zenoh.open(conf):
        c = Clients(ward_dir, port)
        try:
            bed = c.config(pki.bed_name(WARD, "3"), timeout_ms=REFUSE_TIMEOUT_MS)
            assert "Unable to connect" in _refused(c, bed)
        finally:
            c.close()


# ---- what each identity may do -------------------------------------------------------------------


def test_bed_3_cannot_publish_on_bed_4s_keys(clients):
    logger = clients.identity(pki.service_name(WARD, "logger"))
    rec = Recorder(logger, keys.ward_expr(WARD))
    bed3 = clients.identity(pki.bed_name(WARD, "3"))
    _wait_subscribed(bed3, keys.raw_key(WARD, "3"))
    forged = [keys.raw_key(WARD, "4"), keys.setup_key(WARD, "4"), keys.bed_status_key(WARD, "4", "acquisition")]
    for k in forged:
        bed3.put(k, b"forged by bed 3")
    bed3.put(keys.raw_key(WARD, "3"), b"sentinel")
    seen = rec.until(keys.raw_key(WARD, "3"), b"sentinel")
    assert [k for k, _ in seen if k in forged] == [], f"bed 3 published on bed 4's keys: {seen}"
    # and bed 4's own identity may: the rule is per bed, not a blanket refusal
    bed4 = clients.identity(pki.bed_name(WARD, "4"))
    _wait_subscribed(bed4, keys.raw_key(WARD, "4"))
    bed4.put(keys.raw_key(WARD, "4"), b"own")
    rec.until(keys.raw_key(WARD, "4"), b"own")


def test_bed_3_cannot_listen_to_bed_4(clients):
    bed3 = clients.identity(pki.bed_name(WARD, "3"))
    wide = Recorder(bed3, keys.ward_expr(WARD))  # wider than its own bed: refused as a whole
    other = Recorder(bed3, keys.bed_expr(WARD, "4"))
    own = Recorder(bed3, keys.bed_expr(WARD, "3"))
    logger = clients.identity(pki.service_name(WARD, "logger"))
    rec_logger = Recorder(logger, keys.ward_expr(WARD))
    bed4 = clients.identity(pki.bed_name(WARD, "4"))
    _wait_subscribed(bed4, keys.raw_key(WARD, "4"))
    bed4.put(keys.raw_key(WARD, "4"), b"patient 4 data")
    rec_logger.until(keys.raw_key(WARD, "4"), b"patient 4 data")
    # the sentinel: the estimator's kinematics of bed 3, which bed 3 may receive, sent after bed 4's put
    est = clients.identity(pki.service_name(WARD, "estimator"))
    _wait_subscribed(est, keys.kinematics_key(WARD, "3"))
    est.put(keys.kinematics_key(WARD, "3"), b"sentinel for bed 3")
    own.until(keys.kinematics_key(WARD, "3"), b"sentinel for bed 3")
    assert other.until_now() == [], "bed 3 received bed 4's data"
    assert [k for k, _ in wide.until_now() if "/bed/4/" in k] == [], "bed 3 received bed 4's data"


def test_the_viewer_cannot_publish(clients):
    logger = clients.identity(pki.service_name(WARD, "logger"))
    rec = Recorder(logger, keys.ward_expr(WARD))
    viewer = clients.identity(pki.service_name(WARD, "viewer"))
    own_health = keys.service_status_key(WARD, "viewer", "station-1")
    _wait_subscribed(viewer, own_health)
    forged = [
        keys.raw_key(WARD, "3"),
        keys.alarm_key(WARD, "3"),
        keys.kinematics_key(WARD, "3"),
        keys.service_status_key(WARD, "logger", "x"),
    ]
    for k in forged:
        viewer.put(k, b"viewer write")
    viewer.delete(keys.setup_key(WARD, "3"))
    viewer.put(own_health, b"sentinel")
    seen = rec.until(own_health, b"sentinel")
    assert [k for k, _ in seen if k != own_health] == [], f"the viewer published: {seen}"


def test_the_logger_may_subscribe_and_query_but_not_publish(clients):
    viewer = clients.identity(pki.service_name(WARD, "viewer"))
    rec = Recorder(viewer, keys.ward_expr(WARD))
    logger = clients.identity(pki.service_name(WARD, "logger"))
    own_health = keys.service_status_key(WARD, "logger", "srv-1")
    _wait_subscribed(logger, own_health)
    logger.put(keys.raw_key(WARD, "3"), b"logger write")
    logger.put(keys.summary_key(WARD, "3"), b"logger write")
    logger.put(own_health, b"sentinel")
    seen = rec.until(own_health, b"sentinel")
    assert [k for k, _ in seen if k != own_health] == [], f"the logger published: {seen}"
    # query: the bed's setup queryable answers the logger
    bed3 = clients.identity(pki.bed_name(WARD, "3"))
    with bed3.declare_queryable(keys.setup_key(WARD, "3"), zenoh.handlers.FifoChannel(4)) as q:
        answered = _answer_in_thread(q, b"setup toml")
        replies = _get_until_reply(logger, keys.setup_key(WARD, "3"))
        answered.join(5)
    assert replies == [b"setup toml"]


def _answer_in_thread(queryable, payload: bytes) -> threading.Thread:
    def answer():
        try:
            query = queryable.recv()
        except Exception:  # the queryable closed: nothing came
            return
        query.reply(query.key_expr, payload)

    t = threading.Thread(target=answer, daemon=True)
    t.start()
    return t


def _get_until_reply(session, key: str, timeout_s: float = 10.0) -> list[bytes]:
    """Query until the queryable's declaration has reached the router (then one reply)."""
    got: list[bytes] = []

    def once():
        got[:] = [r.ok.payload.to_bytes() for r in session.get(key, timeout=1.0) if r.ok is not None]
        return got

    wait_for(once, timeout_s, what=f"a reply on {key}")
    return got


def test_only_the_operator_reaches_a_beds_commands(clients):
    bed3 = clients.identity(pki.bed_name(WARD, "3"))
    retare = keys.command_key(WARD, "3", keys.Verb.RETARE)
    received: list[str] = []
    with bed3.declare_queryable(retare, lambda q: (received.append(str(q.selector)), q.reply(q.key_expr, b"ok"))):
        operator = clients.identity(pki.service_name(WARD, "operator"))
        assert _get_until_reply(operator, retare) == [b"ok"]
        n = len(received)
        for who in ("viewer", "logger"):
            s = clients.identity(pki.service_name(WARD, who))
            for expr in (retare, keys.ward_expr(WARD)):
                replies = [r for r in s.get(expr, timeout=0.5) if r.ok is not None]
                assert replies == [], f"the {who} reached {retare} with a query on {expr}"
        operator.get(retare, timeout=2.0)  # ordered after the refused ones on the bed's link
        wait_for(lambda: len(received) == n + 1, 5, what="the operator's second query")
        assert len(received) == n + 1, f"refused queries reached the bed: {received}"


def test_a_stolen_password_of_another_bed_gives_nothing(clients, ward_dir):
    """bed 3's certificate with bed 4's user and password: authenticated, but no subject matches."""
    conf = clients.config(
        pki.bed_name(WARD, "3"),
        transport__auth__usrpwd__user=pki.bed_name(WARD, "4"),
        transport__auth__usrpwd__password=_password(ward_dir, pki.bed_name(WARD, "4")),
    )
    mixed = clients.open(conf)
    logger = clients.identity(pki.service_name(WARD, "logger"))
    rec = Recorder(logger, keys.ward_expr(WARD))
    for bed in BEDS:
        mixed.put(keys.raw_key(WARD, bed), b"mixed identity")
    bed3 = clients.identity(pki.bed_name(WARD, "3"))
    _wait_subscribed(bed3, keys.raw_key(WARD, "3"))
    # the sentinel comes over another link: give the mixed identity's puts a reply round trip first
    mixed.get(keys.setup_key(WARD, "3"), timeout=0.5)
    bed3.put(keys.raw_key(WARD, "3"), b"sentinel")
    seen = rec.until(keys.raw_key(WARD, "3"), b"sentinel")
    assert (keys.raw_key(WARD, "3"), b"mixed identity") not in seen
    assert (keys.raw_key(WARD, "4"), b"mixed identity") not in seen


def test_the_estimator_cannot_forge_raw_samples_but_publishes_its_streams(clients):
    logger = clients.identity(pki.service_name(WARD, "logger"))
    rec = Recorder(logger, keys.ward_expr(WARD))
    est = clients.identity(pki.service_name(WARD, "estimator"))
    _wait_subscribed(est, keys.muscles_key(WARD, "4"))
    est.put(keys.raw_key(WARD, "4"), b"forged raw")
    est.put(keys.setup_key(WARD, "4"), b"forged setup")
    est.put(keys.muscles_key(WARD, "4"), b"muscles")
    seen = rec.until(keys.muscles_key(WARD, "4"), b"muscles")
    assert [p for _, p in seen if p.startswith(b"forged")] == []


# ---- the generated files -------------------------------------------------------------------------


def test_generated_files_keep_secrets_private(ward_dir):
    for p in ward_dir.iterdir():
        mode = p.stat().st_mode & 0o777
        if p.suffix in (".key", ".json5") or p.name == pki.PASSWORDS:
            assert mode == 0o600, f"{p.name} is readable by others ({oct(mode)})"
    passwords = pki.read_passwords(ward_dir / pki.PASSWORDS)
    assert set(passwords) == {pki.router_name(WARD)} | {pki.bed_name(WARD, b) for b in BEDS} | {
        pki.service_name(WARD, s) for s in pki.SERVICES
    }
    assert len(set(passwords.values())) == len(passwords), "every identity has its own password"


def test_rerunning_ward_keeps_the_ca_and_passwords(ward_dir, tmp_path):
    d = tmp_path / "ward"
    pki.make_ward(d, WARD, ["1"])
    ca = (d / pki.CA_CERT).read_bytes()
    first = pki.read_passwords(d / pki.PASSWORDS)
    cert1 = (d / f"{pki.bed_name(WARD, '1')}.pem").read_bytes()
    pki.make_ward(d, WARD, ["1", "2"])
    assert (d / pki.CA_CERT).read_bytes() == ca
    assert (d / f"{pki.bed_name(WARD, '1')}.pem").read_bytes() == cert1, "bed 1's certificate was replaced"
    pki.make_ward(d, WARD, ["1", "2"], router_dns=["station-w1"])
    assert pki.describe(d / f"{pki.router_name(WARD)}.pem")["names"] == ["station-w1", "127.0.0.1"]
    pki.make_ward(d, WARD, ["1", "2"], reissue=True)
    assert (d / f"{pki.bed_name(WARD, '1')}.pem").read_bytes() != cert1
    second = pki.read_passwords(d / pki.PASSWORDS)
    assert second[pki.bed_name(WARD, "1")] == first[pki.bed_name(WARD, "1")]
    assert pki.bed_name(WARD, "2") in second
    acl = ward_config.access_control(WARD, ["1", "2"])
    assert {s["id"] for s in acl["subjects"]} >= {pki.bed_name(WARD, "1"), pki.bed_name(WARD, "2")}


def test_pki_refuses_bad_input(tmp_path, capsys):
    assert pki.main(["init", "--dir", str(tmp_path), "--ward", "w1"]) == 0
    assert pki.main(["init", "--dir", str(tmp_path), "--ward", "w1"]) == 1
    assert "already exists" in capsys.readouterr().err
    assert pki.main(["issue", "--dir", str(tmp_path), "--name", "bed/3"]) == 1
    assert "'/'" in capsys.readouterr().err
    assert pki.main(["issue", "--dir", str(tmp_path), "--name", "router-w1", "--ip", "10.0.0.300"]) == 1
    assert "10.0.0.300" in capsys.readouterr().err
    assert pki.main(["issue", "--dir", str(tmp_path / "nope"), "--name", "x"]) == 1
    assert "no CA" in capsys.readouterr().err
    assert pki.main(["ward", "--dir", str(tmp_path / "w"), "--ward", "w*", "--beds", "1"]) == 1
    assert pki.main(["show", str(tmp_path / "ca.key")]) == 1
    assert "not a PEM certificate" in capsys.readouterr().err


# ---- musclemon router with the generated configuration ---------------------------------------------


def test_musclemon_router_serves_the_secured_ward(ward_dir, service):
    port = free_port()
    router = service(
        "router",
        "--ward",
        WARD,
        "--config",
        str(ward_dir / "router.json5"),
        "--listen",
        f"tls/127.0.0.1:{port}",
        "--status-period-s",
        "0.2",
    )
    router.wait_line("musclemon router ready")
    line = router.wait_line("musclemon router security:")
    assert "mutual TLS" in line and "user/password required" in line and "default deny" in line, line
    c = Clients(ward_dir, port)
    try:
        logger = c.identity(pki.service_name(WARD, "logger"))
        rec = Recorder(logger, keys.service_status_expr(WARD, "router"))
        wait_for(lambda: rec.until_now(), 10, what="the router's status through its own access control")
        assert all(k.startswith(f"musclemon/{WARD}/svc/router/") for k, _ in rec.until_now())
    finally:
        c.close()
    assert router.stop() == 0


def test_the_router_warns_of_clear_text_off_loopback():
    from musclemon.operations.router import security_summary

    plain = zenoh.Config.from_file(str(REPO / "compose" / "router.json5"))
    text, clear = security_summary(plain)
    assert clear == ["tcp/0.0.0.0:7447"] and "access control off" in text
    plain.insert_json5("listen/endpoints", '["tcp/127.0.0.1:7447"]')
    assert security_summary(plain)[1] == []
