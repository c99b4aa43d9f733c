"""Zenoh TLS settings from a certificate directory written by `ezreal certs generate`.

Every session of a remote deployment authenticates with mutual TLS: the router presents
`router.pem` and checks each client's certificate against `ca.pem`; each client presents the
certificate of its identity (planner, perception, ...) and checks the router's name. The router's
access control (config/zenoh/router-remote.json5) then grants rights by certificate common name, so
the identity a process connects with decides what it may publish.

The same certificate/key pair is set for listening and connecting: a router only listens, a client
only connects, and one function serves both without knowing the session mode.
"""

from __future__ import annotations

import argparse
import datetime as dt
import logging
import os
import re
from pathlib import Path
from typing import Any

from shared.config import ConfigError

TLS_KEY = "transport/link/tls"
ENV_DIR = "EZREAL_TLS_DIR"
ENV_IDENTITY = "EZREAL_TLS_IDENTITY"
# Identity = certificate CN = ACL subject = file stem: one ASCII key-chunk-like word, at most the
# 64 characters X.509 allows in a CN; "ca" is the CA's own file stem (ca.pem/ca.key). The one rule
# for both `ezreal certs generate` (which issues) and cert_files (which loads).
IDENTITY_PATTERN = re.compile(r"[A-Za-z0-9_-]{1,64}")
RESERVED_IDENTITIES = ("ca",)
EXPIRY_WARNING_DAYS = 30
log = logging.getLogger("ezreal.tls")


def cert_files(cert_dir: str | Path, identity: str) -> dict[str, Path]:
    """Paths of the CA and of `identity`'s pair; ConfigError naming what is missing and how to make it.

    Found in review: the identity went into the file name unchecked, so `--tls-identity ../other/planner`
    presented a certificate from outside --tls-dir and `--tls-identity ca` the CA's own pair."""
    if not isinstance(identity, str) or not IDENTITY_PATTERN.fullmatch(identity) or identity in RESERVED_IDENTITIES:
        raise ConfigError(f"--tls-identity {identity!r}: must be 1 to 64 ASCII letters, digits, '_' or '-' "
                          "(and not 'ca')")
    d = Path(cert_dir).expanduser().resolve()
    files = {"ca": d / "ca.pem", "cert": d / f"{identity}.pem", "key": d / f"{identity}.key"}
    missing = [str(p) for p in files.values() if not p.is_file()]
    if missing:
        raise ConfigError(f"TLS identity {identity!r}: missing {', '.join(missing)} "
                          f"(create them with `ezreal certs generate --out {d}`)")
    return files


def tls_settings(cert_dir: str | Path, identity: str, *, verify_name: bool = True) -> dict[str, Any]:
    """Zenoh config entries (key path -> value) for mutual TLS as `identity`.

    verify_name=False skips the check that the router's certificate names the host dialled; keep it
    on outside tests, it is what stops a machine holding any CA-signed certificate from posing as the
    robot's router.
    """
    f = cert_files(cert_dir, identity)
    check_certificates(f, identity)
    return {
        f"{TLS_KEY}/root_ca_certificate": str(f["ca"]),
        f"{TLS_KEY}/listen_certificate": str(f["cert"]),
        f"{TLS_KEY}/listen_private_key": str(f["key"]),
        f"{TLS_KEY}/connect_certificate": str(f["cert"]),
        f"{TLS_KEY}/connect_private_key": str(f["key"]),
        f"{TLS_KEY}/enable_mtls": True,
        f"{TLS_KEY}/verify_name_on_connect": verify_name,
    }


def check_certificates(files: dict[str, Path], identity: str, *, now: dt.datetime | None = None) -> None:
    """ConfigError (one line, with the fix) unless `files` make a pair zenoh's mTLS will accept as `identity`.

    Found in review: nothing was checked before zenoh got the paths. An expired certificate, a
    pair copied under the wrong name (planner.pem holding CN=perception: the process silently got
    perception's ACL rights), a certificate from another robot's CA next to this robot's ca.pem,
    or a key that is not the certificate's, all surfaced only as an obscure TLS handshake error on
    the far end (or as refusals in the router's log). Certificates close to expiry are warned about.
    """
    from cryptography import x509
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives import serialization
    from cryptography.x509.oid import NameOID

    def load_cert(path: Path) -> Any:
        try:
            return x509.load_pem_x509_certificate(path.read_bytes())
        except (OSError, ValueError) as exc:
            raise ConfigError(f"TLS identity {identity!r}: {path} is not a readable PEM certificate ({exc})") from None

    ca, cert = load_cert(files["ca"]), load_cert(files["cert"])
    fix = f"reissue it with `ezreal certs generate --out {files['cert'].parent} --identities {identity} --force`"
    cns = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    if cns != [identity]:
        raise ConfigError(f"TLS identity {identity!r}: {files['cert']} is the certificate of "
                          f"{', '.join(map(repr, cns)) or 'no common name'}, not {identity!r}: the router's ACL "
                          "grants rights by that name; use the right file or --tls-identity")
    try:
        cert.verify_directly_issued_by(ca)
    except (InvalidSignature, ValueError, TypeError) as exc:
        raise ConfigError(f"TLS identity {identity!r}: {files['cert'].name} was not issued by the CA in "
                          f"{files['ca']} (certificates of another robot or an older CA?): {fix}") from exc
    try:
        key = serialization.load_pem_private_key(files["key"].read_bytes(), password=None)
    except (OSError, ValueError, TypeError) as exc:
        raise ConfigError(f"TLS identity {identity!r}: cannot load {files['key']} ({exc})") from None
    spki = serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    if key.public_key().public_bytes(*spki) != cert.public_key().public_bytes(*spki):
        raise ConfigError(f"TLS identity {identity!r}: {files['key'].name} is not the key of {files['cert'].name}")
    now = now or dt.datetime.now(dt.UTC)
    for what, c, path in (("CA", ca, files["ca"]), ("certificate", cert, files["cert"])):
        start, end = c.not_valid_before_utc, c.not_valid_after_utc
        if now < start:
            raise ConfigError(f"TLS identity {identity!r}: {what} {path} is not valid before {start:%Y-%m-%d %H:%M} "
                              "UTC (is this host's clock right?)")
        if now >= end:
            raise ConfigError(f"TLS identity {identity!r}: {what} {path} expired on {end:%Y-%m-%d %H:%M} UTC: "
                              + (fix if what == "certificate" else "issue a new CA with `ezreal certs generate "
                                 "--new-ca --force` and copy the new certificates to every host"))
        if end - now < dt.timedelta(days=EXPIRY_WARNING_DAYS):
            log.warning("TLS identity %r: %s %s expires on %s UTC (in %d days)", identity, what, path,
                        f"{end:%Y-%m-%d %H:%M}", (end - now).days)


def apply(conf: Any, settings: dict[str, Any]) -> Any:
    """Insert `settings` into a zenoh.Config (for code that builds its own config, e.g. tests)."""
    import json

    for key, value in settings.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def default_identity(args: argparse.Namespace) -> str:
    """The certificate a CLI command connects with: its service role, `router`, or `tools` for the
    operator commands (status, topic, swap, ...)."""
    explicit = getattr(args, "tls_identity", None)
    if explicit:
        return explicit
    role = getattr(args, "role", None)
    if role:
        return str(role)
    return "router" if getattr(args, "command", None) == "router" else "tools"


def add_arguments(group: argparse._ArgumentGroup | argparse.ArgumentParser) -> None:
    """--tls-dir / --tls-identity, defaulting to $EZREAL_TLS_DIR / $EZREAL_TLS_IDENTITY."""
    group.add_argument("--tls-dir", default=os.environ.get(ENV_DIR) or None, metavar="DIR",
                       help="certificate directory from `ezreal certs generate`: connect/listen with mutual TLS "
                            f"(env {ENV_DIR}; needed by the *-remote/workstation profiles)")
    group.add_argument("--tls-identity", default=os.environ.get(ENV_IDENTITY) or None, metavar="NAME",
                       help="certificate to present (default: the service role, 'router', or 'tools'; "
                            f"env {ENV_IDENTITY})")


def settings_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """TLS settings for a parsed CLI command, or {} when no --tls-dir was given.

    A TLS profile without certificates fails here with the fix, rather than inside zenoh with
    "Missing TLS private key"."""
    cert_dir = getattr(args, "tls_dir", None)
    if cert_dir:
        return tls_settings(cert_dir, default_identity(args))
    if any(e.startswith("tls/") for e in _endpoints(args)):
        raise ConfigError(f"profile {getattr(args, 'profile', '?')!r} uses TLS endpoints: pass --tls-dir DIR "
                          f"(or set {ENV_DIR}); create DIR with `ezreal certs generate --out DIR`")
    return {}


def _endpoints(args: argparse.Namespace) -> list[str]:
    """Every listen/connect endpoint the command's session would use."""
    import json

    from shared.bus import zenoh_config

    try:
        conf = zenoh_config(getattr(args, "profile", "robot"), mode=getattr(args, "mode", None),
                            connect=getattr(args, "connect", None), listen=getattr(args, "listen", None))
    except ConfigError:
        return []  # the session's own zenoh_config call reports it
    out: list[str] = []
    for key in ("listen/endpoints", "connect/endpoints"):
        value = json.loads(conf.get_json(key))
        for item in value.values() if isinstance(value, dict) else [value]:
            out.extend(e for e in (item if isinstance(item, list) else [item]) if isinstance(e, str))
    return out
