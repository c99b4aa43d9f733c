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
import os
from pathlib import Path
from typing import Any

from shared.config import ConfigError

TLS_KEY = "transport/link/tls"
ENV_DIR = "EZREAL_TLS_DIR"
ENV_IDENTITY = "EZREAL_TLS_IDENTITY"


def cert_files(cert_dir: str | Path, identity: str) -> dict[str, Path]:
    """Paths of the CA and of `identity`'s pair; ConfigError naming what is missing and how to make it."""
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
    return {
        f"{TLS_KEY}/root_ca_certificate": str(f["ca"]),
        f"{TLS_KEY}/listen_certificate": str(f["cert"]),
        f"{TLS_KEY}/listen_private_key": str(f["key"]),
        f"{TLS_KEY}/connect_certificate": str(f["cert"]),
        f"{TLS_KEY}/connect_private_key": str(f["key"]),
        f"{TLS_KEY}/enable_mtls": True,
        f"{TLS_KEY}/verify_name_on_connect": verify_name,
    }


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
