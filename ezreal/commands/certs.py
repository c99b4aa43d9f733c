"""`ezreal certs generate`: a private CA and one certificate per identity for the mTLS links.

Zenoh's TLS transport authenticates both ends with these (`enable_mtls`), and the router's access
control matches the peer certificate's common name against the ACL of
config/zenoh/router-remote.json5, so each service gets a certificate whose CN is its role: that CN
is what lets the router accept cmd_vel from `planner` and refuse it from `perception`. Besides the
roles: `tools` (operator commands), `ros2_bridge` (`ezreal bridge ros2`), `ros2` (ROS 2 nodes on
this router) and, only when asked for, `ros2_teleop` (the bridge with --teleop, which may drive).

Layout of DIR (what ezreal/ops/tls.py expects):
  ca.pem             the root every side trusts (copy to every host)
  ca.key             the CA's private key: keep it off the robot once the certificates are issued
  <identity>.pem     certificate, CN = SAN DNS = identity, usable as TLS server and client
  <identity>.key     its PKCS#8 private key (mode 0600)

Only the router's certificate is name-checked by its clients (`verify_name_on_connect`), so it also
carries every --hosts entry (the robot's LAN IP or hostname) as a SAN.

An existing CA (ca.pem + ca.key) is always reused, --force included: a new CA would silently
invalidate every certificate already copied to the robot and the workstation. Only --new-ca
replaces it, and then every leaf in DIR must be reissued in the same run.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import ipaddress
import os
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

from ezreal.ops.tls import IDENTITY_PATTERN, RESERVED_IDENTITIES

IDENTITIES = ("router", "planner", "base_driver", "camera", "perception", "memory", "tools", "ros2_bridge", "ros2")
# Issued only when asked for (`--identities ... ros2_teleop`): the bridge certificate that may drive.
OPTIONAL_IDENTITIES = ("ros2_teleop",)
DEFAULT_HOSTS = ("localhost", "127.0.0.1", "ezreal-robot")
CA_NAME = "ezreal-ca"
# Found in review: --days 100000000 crashed with an OverflowError traceback. Ten years is far beyond
# any sensible rotation period and far below the datetime limit.
MAX_DAYS = 3650
_DNS_LABEL = re.compile(r"(?!-)[A-Za-z0-9-]{1,63}(?<!-)")


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("certs", help="generate the CA and per-service TLS certificates", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    csub = parser.add_subparsers(dest="certs_cmd", metavar="ACTION", required=True)
    gen = csub.add_parser("generate", help="write ca.pem and <identity>.pem/.key into --out")
    gen.add_argument("--out", required=True, metavar="DIR", help="directory to write the certificates into")
    gen.add_argument("--hosts", nargs="+", default=[], metavar="HOST",
                     help="DNS names / IP addresses the robot's router is reached at, e.g. 192.168.1.10 "
                          f"(added to the router certificate; {', '.join(DEFAULT_HOSTS)} always are)")
    gen.add_argument("--identities", nargs="+", default=list(IDENTITIES), metavar="NAME",
                     help="certificate common names to issue (default: %(default)s; also known: "
                          f"{', '.join(OPTIONAL_IDENTITIES)}, the bridge that may drive)")
    gen.add_argument("--days", type=int, default=365,
                     help=f"validity of every certificate, 1 to {MAX_DAYS} (default %(default)s)")
    gen.add_argument("--force", action="store_true",
                     help="reissue existing leaf certificates (an existing CA is still reused)")
    gen.add_argument("--new-ca", action="store_true",
                     help="replace the CA too: every certificate already in DIR must be reissued in the same run")
    gen.set_defaults(func=_generate)


def _generate(args: argparse.Namespace) -> int:
    """CLI entry: one `ezreal certs: ...` line and exit code 2 for any refusal or I/O error.

    Found in review: a passphrase-protected ca.key (TypeError) and --days beyond the datetime range
    (OverflowError) ended in a traceback instead of one line naming the problem; OSError (a
    directory that cannot be written) is caught too."""
    notes: list[str] = []
    try:
        written = generate(Path(args.out), hosts=args.hosts, identities=args.identities, days=args.days,
                           force=args.force, new_ca=args.new_ca, notes=notes)
    except (OSError, ValueError, TypeError) as exc:
        print(f"ezreal certs: {exc}", file=sys.stderr)
        return 2
    for note in notes:
        print(f"ezreal certs: note: {note}", file=sys.stderr)
    for path in written:
        print(path)
    return 0


def check_identity(name: str) -> str:
    """`name` if it can be a certificate identity, else ValueError.

    Found in review: the old check used str.isalnum(), which accepts non-ASCII letters and digits
    ('²', 'é'), and nothing refused 'ca', whose files are the CA's own (`--identities ca --force`
    replaced ca.pem/ca.key with a leaf and broke every certificate)."""
    if not isinstance(name, str) or not IDENTITY_PATTERN.fullmatch(name):
        raise ValueError(f"--identities {name!r}: must be 1 to 64 ASCII letters, digits, '_' or '-'")
    if name in RESERVED_IDENTITIES:
        raise ValueError(f"--identities {name!r}: reserved for the CA's own files ({name}.pem, {name}.key)")
    return name


def check_host(host: str) -> str:
    """`host` if it is an IP address or a DNS name, else ValueError naming --hosts.

    Found in review: `--hosts 192.168.1.10:7448` (or 'tls/...', or a name with a space) was written
    into the router certificate as a DNS SAN no client ever matches, so every client then failed
    the name check with an obscure TLS error."""
    try:
        ipaddress.ip_address(host)
        return host
    except ValueError:
        pass
    if not host or len(host) > 253 or not all(_DNS_LABEL.fullmatch(label) for label in host.split(".")):
        raise ValueError(f"--hosts {host!r}: not an IP address or DNS name (no port, scheme or spaces)")
    return host


def check_days(days: int) -> int:
    """`days` if within 1..MAX_DAYS, else ValueError naming --days."""
    if isinstance(days, bool) or not isinstance(days, int) or not 1 <= days <= MAX_DAYS:
        raise ValueError(f"--days {days!r}: must be between 1 and {MAX_DAYS}")
    return days


def generate(out: Path, *, hosts: list[str] | tuple[str, ...] = (),
             identities: list[str] | tuple[str, ...] = IDENTITIES, days: int = 365,
             force: bool = False, new_ca: bool = False, notes: list[str] | None = None) -> list[Path]:
    """Write (or reuse) the CA in `out` and issue one leaf per identity; returns the files written.

    Everything is validated before the first file is written, so a refusal leaves `out` as it was.
    `notes` (if given) receives warnings for the operator, e.g. leaves cut short by the CA's expiry.
    """
    for name in identities:
        check_identity(name)
    for host in hosts:
        check_host(host)
    check_days(days)
    if len(set(identities)) != len(identities):
        raise ValueError(f"--identities lists a name twice: {list(identities)}")
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    ca_pem, ca_key_path = out / "ca.pem", out / "ca.key"
    # Found in review: --force regenerated the CA, and a ca.pem without ca.key (the docs say to keep
    # the CA key off the robot) was silently replaced by a new CA: either way every certificate
    # issued before, on every host, stopped verifying. The CA is now replaced only on --new-ca.
    if new_ca or not (ca_pem.exists() or ca_key_path.exists()):
        stale = sorted(p.name for p in out.glob("*.pem") if p.name != "ca.pem" and p.stem not in identities)
        if new_ca and stale:
            raise ValueError(f"--new-ca would leave {', '.join(stale)} signed by the old CA: "
                             "add them to --identities (reissued together) or remove them")
        if new_ca and not force and any((out / f"{n}.pem").exists() or (out / f"{n}.key").exists()
                                        for n in identities):
            raise FileExistsError(f"--new-ca reissues existing certificates in {out}: add --force")
        ca_key = _new_key()
        ca_cert = _ca_certificate(ca_key, days)
        pending = [(ca_pem, ca_key_path, ca_cert, ca_key)]
    else:
        ca_cert, ca_key = _load_ca(ca_pem, ca_key_path)
        pending = []
    for name in identities:
        pem, key_path = out / f"{name}.pem", out / f"{name}.key"
        if (pem.exists() or key_path.exists()) and not force:
            raise FileExistsError(f"{pem} exists (use --force to reissue)")
    for name in identities:
        key = _new_key()
        sans = [name, *DEFAULT_HOSTS, *hosts] if name == "router" else [name]
        cert = _leaf_certificate(name, sans, key, ca_cert, ca_key, days)
        pending.append((out / f"{name}.pem", out / f"{name}.key", cert, key))
    requested_end = _validity(days)[1]
    ca_end = ca_cert.not_valid_after_utc
    if notes is not None and identities and ca_end < requested_end - dt.timedelta(days=1):
        notes.append(f"the CA expires on {ca_end:%Y-%m-%d}, so these certificates do too (not in {days} "
                     "days); plan a --new-ca rotation before then")
    for pem, key_path, cert, key in pending:
        _write_pair(pem, key_path, cert, key)
        written += [pem, key_path]
    return written


def _load_ca(ca_pem: Path, ca_key_path: Path) -> tuple[Any, Any]:
    """The existing CA, refusing a half-present, mismatched or expired one with the fix."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    if not ca_key_path.exists():
        raise ValueError(f"{ca_pem} exists but {ca_key_path.name} does not: issue certificates where the CA key "
                         "is kept, or replace the CA with --new-ca (every issued certificate then must be reissued)")
    if not ca_pem.exists():
        raise ValueError(f"{ca_key_path} exists but {ca_pem.name} does not: restore it, or use --new-ca")
    try:
        ca_cert = x509.load_pem_x509_certificate(ca_pem.read_bytes())
        ca_key = serialization.load_pem_private_key(ca_key_path.read_bytes(), password=None)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"cannot load the CA in {ca_pem.parent}: {exc}") from None
    if ca_key.public_key().public_bytes(serialization.Encoding.DER,
                                        serialization.PublicFormat.SubjectPublicKeyInfo) != \
            ca_cert.public_key().public_bytes(serialization.Encoding.DER,
                                              serialization.PublicFormat.SubjectPublicKeyInfo):
        raise ValueError(f"{ca_key_path.name} is not the key of {ca_pem.name} in {ca_pem.parent}")
    if ca_cert.not_valid_after_utc <= dt.datetime.now(dt.UTC) + dt.timedelta(hours=1):
        raise ValueError(f"the CA in {ca_pem} expired on {ca_cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC: "
                         "replace it with --new-ca --force and reissue every certificate")
    return ca_cert, ca_key


def _new_key():
    from cryptography.hazmat.primitives.asymmetric import ec

    # P-256 ECDSA: small, fast handshakes, and accepted by rustls (zenoh's TLS stack).
    return ec.generate_private_key(ec.SECP256R1())


def _name(common_name: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "ezreal"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _validity(days: int) -> tuple[dt.datetime, dt.datetime]:
    now = dt.datetime.now(dt.UTC)
    # Backdated a little so a robot whose clock lags the workstation's still accepts fresh certs.
    return now - dt.timedelta(hours=1), now + dt.timedelta(days=days)


def _ca_certificate(key, days: int):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    start, end = _validity(days)
    pub = key.public_key()
    return (
        x509.CertificateBuilder()
        .subject_name(_name(CA_NAME)).issuer_name(_name(CA_NAME))
        .public_key(pub).serial_number(x509.random_serial_number())
        .not_valid_before(start).not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                     content_commitment=False, key_encipherment=False, data_encipherment=False,
                                     key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(pub), critical=False)
        .sign(key, hashes.SHA256())
    )


def _san(entries: list[str]):
    from cryptography import x509

    names: list[x509.GeneralName] = []
    for entry in entries:
        try:
            name: x509.GeneralName = x509.IPAddress(ipaddress.ip_address(entry))
        except ValueError:
            # '_' is not valid in a DNS name (base_driver); the CN still carries the exact identity.
            name = x509.DNSName(entry.replace("_", "-"))
        if name not in names:
            names.append(name)
    return x509.SubjectAlternativeName(names)


def _leaf_certificate(name: str, sans: list[str], key, ca_cert, ca_key, days: int):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    start, end = _validity(days)
    pub = key.public_key()
    ca_ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    return (
        x509.CertificateBuilder()
        .subject_name(_name(name)).issuer_name(ca_cert.subject)
        .public_key(pub).serial_number(x509.random_serial_number())
        .not_valid_before(start).not_valid_after(min(end, ca_cert.not_valid_after_utc))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                     content_commitment=False, key_encipherment=False, data_encipherment=False,
                                     key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
        # Both usages: the same file serves a router's listener and a client's connection.
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                       critical=False)
        .add_extension(_san(sans), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(pub), critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False)
        .sign(ca_key, hashes.SHA256())
    )


def _write_pair(pem: Path, key_path: Path, cert, key) -> None:
    """Write the key first, then the certificate, each atomically.

    Found in review: os.open(O_CREAT) keeps the mode of an existing file, so reissuing over a key
    that was 0644 (e.g. after a copy) wrote the new private key into a world-readable file and only
    chmod-ed it afterwards. Now the key goes to a fresh 0600 temporary file renamed into place."""
    from cryptography.hazmat.primitives import serialization

    key_bytes = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                  serialization.NoEncryption())
    _atomic_write(key_path, key_bytes, 0o600)
    _atomic_write(pem, cert.public_bytes(serialization.Encoding.PEM), 0o644)


def _atomic_write(path: Path, data: bytes, mode: int) -> None:
    """`data` into `path` via a temporary file of `mode` in the same directory (never a partial file)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")  # mkstemp: mode 0600
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
