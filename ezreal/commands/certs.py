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
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
import sys
from pathlib import Path

IDENTITIES = ("router", "planner", "base_driver", "camera", "perception", "memory", "tools", "ros2_bridge", "ros2")
# Issued only when asked for (`--identities ... ros2_teleop`): the bridge certificate that may drive.
OPTIONAL_IDENTITIES = ("ros2_teleop",)
DEFAULT_HOSTS = ("localhost", "127.0.0.1", "ezreal-robot")
CA_NAME = "ezreal-ca"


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
    gen.add_argument("--days", type=int, default=365, help="validity of every certificate (default %(default)s)")
    gen.add_argument("--force", action="store_true",
                     help="overwrite existing files (default: reuse an existing CA, refuse to overwrite a leaf)")
    gen.set_defaults(func=_generate)


def _generate(args: argparse.Namespace) -> int:
    try:
        written = generate(Path(args.out), hosts=args.hosts, identities=args.identities, days=args.days,
                           force=args.force)
    except (FileExistsError, ValueError) as exc:
        print(f"ezreal certs: {exc}", file=sys.stderr)
        return 2
    for path in written:
        print(path)
    return 0


def generate(out: Path, *, hosts: list[str] | tuple[str, ...] = (),
             identities: list[str] | tuple[str, ...] = IDENTITIES, days: int = 365,
             force: bool = False) -> list[Path]:
    """Write (or reuse) the CA in `out` and issue one leaf per identity; returns the files written."""
    from cryptography.hazmat.primitives import serialization

    for name in identities:
        if not name.replace("_", "").replace("-", "").isalnum():
            raise ValueError(f"identity {name!r} must be letters, digits, '_' or '-'")
    if days < 1:
        raise ValueError("--days must be at least 1")
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    ca_pem, ca_key_path = out / "ca.pem", out / "ca.key"
    if ca_pem.exists() and ca_key_path.exists() and not force:
        from cryptography import x509

        ca_cert = x509.load_pem_x509_certificate(ca_pem.read_bytes())
        ca_key = serialization.load_pem_private_key(ca_key_path.read_bytes(), password=None)
    else:
        ca_key = _new_key()
        ca_cert = _ca_certificate(ca_key, days)
        _write_pair(ca_pem, ca_key_path, ca_cert, ca_key)
        written += [ca_pem, ca_key_path]
    for name in identities:
        pem, key_path = out / f"{name}.pem", out / f"{name}.key"
        if (pem.exists() or key_path.exists()) and not force:
            raise FileExistsError(f"{pem} exists (use --force to reissue)")
        key = _new_key()
        sans = [name, *DEFAULT_HOSTS, *hosts] if name == "router" else [name]
        cert = _leaf_certificate(name, sans, key, ca_cert, ca_key, days)
        _write_pair(pem, key_path, cert, key)
        written += [pem, key_path]
    return written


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
    from cryptography.hazmat.primitives import serialization

    pem.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_bytes = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                  serialization.NoEncryption())
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key_bytes)
    os.chmod(key_path, 0o600)
