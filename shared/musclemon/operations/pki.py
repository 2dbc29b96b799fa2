"""``musclemon pki``: a ward's certificate authority and the certificates of its hosts and services.

Every zenoh link of a ward is TLS; bed hosts and services authenticate with a client certificate
signed by the ward's CA (mutual TLS), and the router's access control matches the certificate's
common name (docs/adr/0080-ward-security.md). Names::

    router-<ward>            the ward's router (server and client: it also meshes with other routers)
    bed-<ward>-<bed>         the host at one bed (runs ``musclemon acquisition``)
    estimator-<ward>         every estimator shard of the ward
    logger-<ward>, viewer-<ward>
    operator-<ward>          ``musclemon setup push`` and re-tare from the station

Subcommands:

``init``   make the CA (``ca.pem``, ``ca.key``) in ``--dir``;
``issue``  sign one certificate (``<name>.pem``, ``<name>.key``) with that CA;
``ward``   the whole ward at once: the CA if missing, a certificate per bed and per service, the
           router's password dictionary and each identity's password, and the zenoh configuration
           files of the router and of every identity (see :mod:`musclemon.operations.ward_config`);
``show``   print a certificate's subject, issuer, names and validity.

Keys are ECDSA P-256 in PKCS#8 PEM, written with mode 0600; certificates are X.509 v3 with the key
usages rustls (zenoh's TLS) checks.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
import secrets
import sys
from dataclasses import dataclass
from pathlib import Path

from musclemon.errors import ConfigError, InvalidIdError, MusclemonError
from musclemon.ids import parse_bed_selection, validate_id

CA_CERT = "ca.pem"
CA_KEY = "ca.key"
PASSWORDS = "passwords.txt"  # the router's usrpwd dictionary: one ``user:password`` per line
DEFAULT_CA_DAYS = 3650
DEFAULT_DAYS = 825  # the CA/Browser forum's former ceiling; hospitals rotate yearly or so
SERVICES = ("estimator", "logger", "viewer", "operator")  # operator: setup push and re-tare


class PkiError(MusclemonError):
    """A certificate authority or certificate that cannot be made or read (names the file and why)."""


# ---- names ---------------------------------------------------------------------------------------


def router_name(ward: str) -> str:
    return f"router-{validate_id(ward, what='ward')}"


def bed_name(ward: str, bed: str) -> str:
    return f"bed-{validate_id(ward, what='ward')}-{validate_id(bed, what='bed')}"


def service_name(ward: str, service: str) -> str:
    return f"{validate_id(service, what='service')}-{validate_id(ward, what='ward')}"


# ---- making keys and certificates ----------------------------------------------------------------


def _new_key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _write_key(path: Path, key) -> None:
    from cryptography.hazmat.primitives import serialization

    data = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _write_cert(path: Path, cert) -> None:
    from cryptography.hazmat.primitives import serialization

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _name(common_name: str, org: str | None = None):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    attrs = [x509.NameAttribute(NameOID.COMMON_NAME, common_name)]
    if org:
        attrs.append(x509.NameAttribute(NameOID.ORGANIZATION_NAME, org))
    return x509.Name(attrs)


def _validity(days: int) -> tuple[dt.datetime, dt.datetime]:
    if not 1 <= days <= 36500:
        raise PkiError(f"validity of {days} days is outside 1..36500")
    now = dt.datetime.now(dt.UTC)
    return now - dt.timedelta(minutes=5), now + dt.timedelta(days=days)


def make_ca(directory: Path, ward: str, *, days: int = DEFAULT_CA_DAYS, force: bool = False) -> Path:
    """Make the ward's CA in ``directory``: ``ca.pem`` (certificate) and ``ca.key`` (0600).

    Refuses to overwrite an existing CA unless ``force`` (every certificate it signed would stop
    being trusted). Returns the certificate's path.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    validate_id(ward, what="ward")
    directory = Path(directory)
    cert_path, key_path = directory / CA_CERT, directory / CA_KEY
    if not force and (cert_path.exists() or key_path.exists()):
        raise PkiError(f"{cert_path} already exists: a new CA would invalidate every certificate it signed (--force)")
    key = _new_key()
    start, end = _validity(days)
    name = _name(f"musclemon ward {ward} CA", org="musclemon")
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(ski, critical=False)
        .sign(key, hashes.SHA256())
    )
    _write_key(key_path, key)
    _write_cert(cert_path, cert)
    return cert_path


@dataclass(frozen=True)
class Issued:
    """Paths of an issued certificate and its key."""

    name: str
    cert: Path
    key: Path


def _load_ca(directory: Path):
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    cert_path, key_path = Path(directory) / CA_CERT, Path(directory) / CA_KEY
    if not cert_path.is_file() or not key_path.is_file():
        raise PkiError(f"no CA in {directory} (expected {CA_CERT} and {CA_KEY}; run `musclemon pki init`)")
    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    except ValueError as exc:
        raise PkiError(f"CA in {directory} cannot be read: {exc}") from None
    return cert, key


def _parse_sans(dns: list[str], ips: list[str]):
    from cryptography import x509

    names: list = []
    for d in dns:
        if not d or any(c.isspace() for c in d) or "/" in d:
            raise PkiError(f"DNS name {d!r} is not a host name")
        names.append(x509.DNSName(d))
    for ip in ips:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(ip)))
        except ValueError:
            raise PkiError(f"IP address {ip!r} is not an IPv4 or IPv6 address") from None
    return names


def issue(
    directory: Path,
    name: str,
    *,
    dns: list[str] | None = None,
    ips: list[str] | None = None,
    days: int = DEFAULT_DAYS,
    out_dir: Path | None = None,
    ca_dir: Path | None = None,
) -> Issued:
    """Sign a certificate with common name ``name`` for both TLS server and client use.

    ``dns``/``ips`` become subject alternative names, which a TLS client checks against the host
    it connects to (zenoh's ``verify_name_on_connect``); the common name is what the router's
    access control matches (``cert_common_names``). A host that only connects needs none.
    The files are ``<out_dir>/<name>.pem`` and ``<name>.key``.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    validate_id(name, what="certificate name")
    ca_cert, ca_key = _load_ca(Path(ca_dir or directory))
    sans = _parse_sans(list(dns or []), list(ips or []))
    key = _new_key()
    start, end = _validity(days)
    end = min(end, ca_cert.not_valid_after_utc)
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(name, org="musclemon"))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
            critical=False,
        )
    )
    if sans:
        builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
    cert = builder.sign(ca_key, hashes.SHA256())
    out = Path(out_dir or directory)
    issued = Issued(name, out / f"{name}.pem", out / f"{name}.key")
    _write_key(issued.key, key)
    _write_cert(issued.cert, cert)
    return issued


def self_signed(directory: Path, name: str, *, dns: list[str] | None = None, ips: list[str] | None = None) -> Issued:
    """A certificate signed by its own key, with the given name: what an impostor can make.

    Kept here so that the tests and ``musclemon pki selfsigned`` show that the router refuses it.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    validate_id(name, what="certificate name")
    key = _new_key()
    start, end = _validity(30)
    subject = _name(name, org="musclemon")
    builder = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
    )
    sans = _parse_sans(list(dns or []), list(ips or []))
    if sans:
        builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
    cert = builder.sign(key, hashes.SHA256())
    out = Path(directory)
    issued = Issued(name, out / f"{name}.pem", out / f"{name}.key")
    _write_key(issued.key, key)
    _write_cert(issued.cert, cert)
    return issued


def describe(path: Path) -> dict[str, object]:
    """Subject CN, issuer CN, alternative names and validity of a PEM certificate."""
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    p = Path(path)
    try:
        cert = x509.load_pem_x509_certificate(p.read_bytes())
    except (OSError, ValueError) as exc:
        raise PkiError(f"{p}: not a PEM certificate: {exc}") from None

    def cn(name) -> str:
        attrs = name.get_attributes_for_oid(NameOID.COMMON_NAME)
        return str(attrs[0].value) if attrs else ""

    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        names = [str(v) for v in san.get_values_for_type(x509.DNSName)] + [
            str(v) for v in san.get_values_for_type(x509.IPAddress)
        ]
    except x509.ExtensionNotFound:
        names = []
    return {
        "subject": cn(cert.subject),
        "issuer": cn(cert.issuer),
        "names": names,
        "not_before": cert.not_valid_before_utc.isoformat(),
        "not_after": cert.not_valid_after_utc.isoformat(),
        "serial": format(cert.serial_number, "x"),
    }


# ---- passwords -----------------------------------------------------------------------------------


def new_password() -> str:
    """A random password of 32 URL-safe characters (192 bits); no ':' (the dictionary's separator)."""
    return secrets.token_urlsafe(24)


def read_passwords(path: Path) -> dict[str, str]:
    """The router's ``user:password`` dictionary as a dict (blank lines and ``#`` comments skipped)."""
    out: dict[str, str] = {}
    p = Path(path)
    if not p.is_file():
        return out
    for n, line in enumerate(p.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        user, sep, pwd = line.partition(":")
        if not sep or not user or not pwd:
            raise PkiError(f"{p}:{n}: expected user:password")
        out[user] = pwd
    return out


def write_passwords(path: Path, passwords: dict[str, str]) -> None:
    """Write the dictionary with mode 0600, users sorted."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        for user in sorted(passwords):
            f.write(f"{user}:{passwords[user]}\n")
    os.chmod(p, 0o600)


# ---- the whole ward ------------------------------------------------------------------------------


def make_ward(
    directory: Path,
    ward: str,
    beds: list[str],
    *,
    router_dns: list[str] | None = None,
    router_ips: list[str] | None = None,
    router_endpoints: list[str] | None = None,
    listen: list[str] | None = None,
    days: int = DEFAULT_DAYS,
    pki_path: str | None = None,
    reissue: bool = False,
) -> dict[str, Issued]:
    """Everything a secured ward needs, in ``directory``; returns the issued identities by name.

    Re-running adds beds without disturbing the others: the CA, the passwords and every certificate
    that this CA signed, that has the names asked for and that stays valid for another
    ``RENEW_BEFORE_DAYS`` are kept; only new, changed or expiring ones are issued (``reissue``
    forces all). Writes ``router.json5`` and ``<identity>.json5`` (zenoh configuration files, see
    :mod:`musclemon.operations.ward_config`).
    """
    from musclemon.operations import ward_config

    directory = Path(directory)
    if not (directory / CA_CERT).exists():
        make_ca(directory, ward)
    passwords = read_passwords(directory / PASSWORDS)
    issued: dict[str, Issued] = {}
    rname = router_name(ward)
    dns = list(router_dns if router_dns is not None else ["localhost"])
    ips = list(router_ips if router_ips is not None else ["127.0.0.1"])
    wanted = {rname: (dns, ips)} | {n: ([], []) for n in [bed_name(ward, b) for b in beds]}
    wanted |= {service_name(ward, s): ([], []) for s in SERVICES}
    for n, (d, i) in wanted.items():
        kept = None if reissue else _still_good(directory, n, d, i)
        issued[n] = kept or issue(directory, n, dns=d, ips=i, days=days)
    names = [n for n in wanted if n != rname]
    for n in [rname, *names]:
        passwords.setdefault(n, new_password())
    write_passwords(directory / PASSWORDS, passwords)
    before = _ward_file(directory)
    ward_config.write_ward_configs(
        directory,
        ward=ward,
        beds=beds,
        passwords=passwords,
        router_endpoints=router_endpoints or ["tls/localhost:7447"],
        listen=listen or ["tls/127.0.0.1:7447"],
        pki_path=pki_path,
        peers=before.get("peers", []),
        connect=before.get("connect", []),
    )
    return issued


def _ward_file(directory: Path) -> dict:
    import json

    p = Path(directory) / "ward.json"
    if not p.is_file():
        return {}
    try:
        return json.loads(p.read_text())
    except ValueError as exc:
        raise PkiError(f"{p}: not JSON: {exc}") from None


def mesh(dir_a: Path, dir_b: Path, *, connect: str) -> tuple[str, str]:
    """Mesh two secured wards: A's router connects to B's at ``connect`` (e.g. ``tls/router-w2:7447``).

    Both routers trust both CAs (``cas.pem``), B's password dictionary learns router A's password,
    each ward's access control names the other's router (:func:`ward_config.access_control`), and
    both ``router.json5`` files are written again. Returns the two ward ids.
    """
    from musclemon.operations import ward_config

    a, b = _ward_file(dir_a), _ward_file(dir_b)
    for d, w in ((dir_a, a), (dir_b, b)):
        if not w:
            raise PkiError(f"{d}: no ward.json; make the ward with `musclemon pki ward` first")
    if a["ward"] == b["ward"]:
        raise PkiError(f"both folders hold ward {a['ward']!r}: a ward cannot mesh with itself")
    ward_config.check_endpoint(connect)
    for d, w, other_dir, other in ((dir_a, a, dir_b, b), (dir_b, b, dir_a, a)):
        bundle = Path(d) / ward_config.CA_BUNDLE
        pems = bundle.read_text() if bundle.is_file() else (Path(d) / CA_CERT).read_text()
        theirs = (Path(other_dir) / CA_CERT).read_text()
        if theirs not in pems:
            pems = pems.rstrip("\n") + "\n" + theirs
        bundle.write_text(pems)
        if other["ward"] not in w["peers"]:
            w["peers"].append(other["ward"])
    if connect not in a["connect"]:
        a["connect"].append(connect)
    pw_a, pw_b = read_passwords(Path(dir_a) / PASSWORDS), read_passwords(Path(dir_b) / PASSWORDS)
    pw_b[router_name(a["ward"])] = pw_a[router_name(a["ward"])]
    write_passwords(Path(dir_b) / PASSWORDS, pw_b)
    for d, w, pw in ((dir_a, a, pw_a), (dir_b, b, pw_b)):
        ward_config.write_ward_configs(
            Path(d),
            ward=w["ward"],
            beds=w["beds"],
            passwords=pw,
            router_endpoints=w["router_endpoints"],
            listen=w["listen"],
            pki_path=w["pki_path"],
            peers=w["peers"],
            connect=w["connect"],
        )
    return a["ward"], b["ward"]


RENEW_BEFORE_DAYS = 30


def _still_good(directory: Path, name: str, dns: list[str], ips: list[str]) -> Issued | None:
    """The existing certificate of ``name`` if this CA signed it for these names and it stays valid."""
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec

    cert_path, key_path = directory / f"{name}.pem", directory / f"{name}.key"
    if not cert_path.is_file() or not key_path.is_file():
        return None
    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        ca = x509.load_pem_x509_certificate((directory / CA_CERT).read_bytes())
        ca_key = ca.public_key()
        if not isinstance(ca_key, ec.EllipticCurvePublicKey):
            return None
        ca_key.verify(cert.signature, cert.tbs_certificate_bytes, ec.ECDSA(cert.signature_hash_algorithm))
    except Exception:  # unreadable, or not signed by this CA: issue a new one
        return None
    info = describe(cert_path)
    if info["subject"] != name or sorted(info["names"]) != sorted([*dns, *ips]):
        return None
    left = cert.not_valid_after_utc - dt.datetime.now(dt.UTC)
    if left < dt.timedelta(days=RENEW_BEFORE_DAYS):
        return None
    return Issued(name, cert_path, key_path)


# ---- command line --------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="musclemon pki", description="Make a ward's CA and certificates.")
    sub = p.add_subparsers(dest="cmd", required=True)

    init = sub.add_parser("init", help="make the ward's certificate authority (ca.pem, ca.key)")
    init.add_argument("--dir", required=True, help="folder of the ward's PKI")
    init.add_argument("--ward", required=True, help="ward id (in the CA's name)")
    init.add_argument("--days", type=int, default=DEFAULT_CA_DAYS, help=f"validity (default {DEFAULT_CA_DAYS})")
    init.add_argument("--force", action="store_true", help="replace an existing CA")

    iss = sub.add_parser("issue", help="sign one certificate (<name>.pem, <name>.key)")
    iss.add_argument("--dir", required=True, help="folder of the ward's PKI (holds ca.pem, ca.key)")
    iss.add_argument("--name", required=True, help="common name, e.g. bed-w1-3, router-w1, logger-w1")
    iss.add_argument("--dns", action="append", default=[], help="DNS alternative name (repeatable)")
    iss.add_argument("--ip", action="append", default=[], help="IP alternative name (repeatable)")
    iss.add_argument("--days", type=int, default=DEFAULT_DAYS, help=f"validity (default {DEFAULT_DAYS})")
    iss.add_argument("--out", default=None, help="folder for the files (default: --dir)")

    ward = sub.add_parser("ward", help="the whole ward: CA, certificates, passwords, zenoh configuration files")
    ward.add_argument("--dir", required=True, help="folder of the ward's PKI")
    ward.add_argument("--ward", required=True, help="ward id")
    ward.add_argument("--beds", required=True, help="bed selection, e.g. 1-20,31")
    ward.add_argument("--router-dns", action="append", default=None, help="router's DNS name (default localhost)")
    ward.add_argument("--router-ip", action="append", default=None, help="router's IP address (default 127.0.0.1)")
    ward.add_argument(
        "--router-endpoint",
        action="append",
        default=None,
        help="endpoint the others connect to (default tls/localhost:7447)",
    )
    ward.add_argument(
        "--listen", action="append", default=None, help="the router's listen endpoint (default tls/127.0.0.1:7447)"
    )
    ward.add_argument("--days", type=int, default=DEFAULT_DAYS, help=f"validity (default {DEFAULT_DAYS})")
    ward.add_argument(
        "--pki-path",
        default=None,
        help="folder of these files on the hosts, written into the configurations (default: --dir, absolute)",
    )
    ward.add_argument("--reissue", action="store_true", help="issue every certificate again (new keys)")

    rc = sub.add_parser("router-config", help="print (or write) a router's zenoh configuration, no secrets in it")
    rc.add_argument("--ward", required=True, help="ward id")
    rc.add_argument("--beds", required=True, help="bed selection, e.g. 1-20,31")
    rc.add_argument("--pki-path", required=True, help="folder of the PKI files on the router host")
    rc.add_argument("--listen", action="append", required=True, help="listen endpoint (repeatable)")
    rc.add_argument("--no-acl", action="store_true", help="TLS, mutual TLS and passwords, but no access control")
    rc.add_argument("--plain", action="store_true", help="clear-text TCP: a closed lab bench only")
    rc.add_argument("--out", default=None, help="file to write (default: standard output)")

    me = sub.add_parser("mesh", help="mesh two secured wards' routers (CA bundle, password, access control)")
    me.add_argument("--dir", required=True, help="PKI folder of the ward whose router connects")
    me.add_argument("--peer-dir", required=True, help="PKI folder of the ward whose router it connects to")
    me.add_argument("--connect", required=True, help="the peer router's endpoint, e.g. tls/station-w2:7447")

    ss = sub.add_parser("selfsigned", help="a self-signed certificate (what an impostor can make; for tests)")
    ss.add_argument("--dir", required=True)
    ss.add_argument("--name", required=True)

    show = sub.add_parser("show", help="print a certificate's names and validity")
    show.add_argument("cert", help="PEM certificate file")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.cmd == "init":
            path = make_ca(Path(args.dir), args.ward, days=args.days, force=args.force)
            print(f"CA of ward {args.ward}: {path} (key {Path(args.dir) / CA_KEY}, keep it offline)")
        elif args.cmd == "issue":
            out = issue(
                Path(args.dir),
                args.name,
                dns=args.dns,
                ips=args.ip,
                days=args.days,
                out_dir=Path(args.out) if args.out else None,
            )
            print(f"{out.name}: {out.cert} (key {out.key})")
        elif args.cmd == "ward":
            beds = parse_bed_selection(args.beds)
            issued = make_ward(
                Path(args.dir),
                args.ward,
                beds,
                router_dns=args.router_dns,
                router_ips=args.router_ip,
                router_endpoints=args.router_endpoint,
                listen=args.listen,
                days=args.days,
                pki_path=args.pki_path,
                reissue=args.reissue,
            )
            print(f"ward {args.ward}: {len(issued)} certificates, passwords and zenoh configurations in {args.dir}")
            for n in issued:
                print(f"  {n}")
        elif args.cmd == "router-config":
            from musclemon.operations import ward_config

            conf = ward_config.router_config(
                args.ward,
                parse_bed_selection(args.beds),
                pki_path=args.pki_path,
                listen=args.listen,
                tls=not args.plain,
                acl=not (args.no_acl or args.plain),
            )
            made_by = ["musclemon", "pki", "router-config", "--ward", args.ward, "--beds", args.beds]
            made_by += ["--pki-path", args.pki_path, *[f"--listen {e}" for e in args.listen]]
            made_by += ["--no-acl"] * args.no_acl + ["--plain"] * args.plain
            text = ward_config.dumps(conf, command=made_by)
            if args.out:
                Path(args.out).write_text(text)
            else:
                sys.stdout.write(text)
        elif args.cmd == "mesh":
            wa, wb = mesh(Path(args.dir), Path(args.peer_dir), connect=args.connect)
            print(f"router-{wa} connects to router-{wb} at {args.connect}; restart both routers")
        elif args.cmd == "selfsigned":
            out = self_signed(Path(args.dir), args.name)
            print(f"{out.name} (self-signed): {out.cert}")
        elif args.cmd == "show":
            for k, v in describe(Path(args.cert)).items():
                print(f"{k}: {v}")
    except (PkiError, InvalidIdError, ConfigError) as exc:
        print(f"musclemon pki: {exc}", file=sys.stderr)
        return 1
    return 0
