"""Faults found in the review of the deployment security code (certificates, TLS settings, the
router's ACL and its audit log). Each test failed on the code before the fix; the router test runs
the real `ezreal router --profile router-remote` on loopback (fixtures of tests/test_deploy_acl.py).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import logging
import os
import shutil
import stat
import subprocess
import sys
import time
from pathlib import Path

import json5
import pytest
import zenoh

from ezreal.commands import certs
from ezreal.commands.certs import generate
from ezreal.ops import tls
from ezreal.ops.acl_audit import DenialFilter
from shared.config import CONFIG_DIR, ConfigError

ROOT = Path(__file__).resolve().parents[1]
PROFILE = CONFIG_DIR / "zenoh" / "router-remote.json5"
ROBOT = "acltest"


def _x509():
    from cryptography import x509

    return x509


def _verifies(cert_dir: Path, name: str) -> bool:
    """Whether `name`.pem still verifies against the ca.pem now in `cert_dir`."""
    x509 = _x509()
    ca = x509.load_pem_x509_certificate((cert_dir / "ca.pem").read_bytes())
    try:
        x509.load_pem_x509_certificate((cert_dir / f"{name}.pem").read_bytes()).verify_directly_issued_by(ca)
        return True
    except Exception:
        return False


def _cli(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ezreal.cli", "certs", "generate", *argv], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)


# --- ezreal certs generate: the CA is never replaced by accident -----------------------------------


def test_force_reissues_a_leaf_without_replacing_the_ca(tmp_path):
    generate(tmp_path, identities=["router", "planner", "perception"])
    generate(tmp_path, identities=["perception"], force=True)  # reissue one compromised leaf
    assert _verifies(tmp_path, "router") and _verifies(tmp_path, "perception")


def test_ca_pem_without_ca_key_is_not_replaced(tmp_path):
    generate(tmp_path, identities=["router", "planner"])
    (tmp_path / "ca.key").unlink()  # docs/deployment.md: keep the CA key off the robot
    ca_before = (tmp_path / "ca.pem").read_bytes()
    with pytest.raises(ValueError, match=r"ca\.key does not"):
        generate(tmp_path, identities=["operator2"])
    assert (tmp_path / "ca.pem").read_bytes() == ca_before and _verifies(tmp_path, "router")
    assert not (tmp_path / "operator2.pem").exists()


def test_new_ca_must_reissue_every_leaf(tmp_path):
    generate(tmp_path, identities=["router", "planner"])
    with pytest.raises(ValueError, match=r"planner\.pem"):
        generate(tmp_path, identities=["router"], force=True, new_ca=True)
    generate(tmp_path, identities=["router", "planner"], force=True, new_ca=True)
    assert _verifies(tmp_path, "router") and _verifies(tmp_path, "planner")


def test_identity_ca_cannot_overwrite_the_ca(tmp_path):
    generate(tmp_path, identities=["router"])
    with pytest.raises(ValueError, match="reserved"):
        generate(tmp_path, identities=["ca"], force=True)
    assert _verifies(tmp_path, "router")
    with pytest.raises(ValueError, match="ASCII"):
        generate(tmp_path / "x", identities=["plann²er"])


# --- ezreal certs generate: arguments -----------------------------------------------------------------


def test_days_out_of_range_is_one_line(tmp_path):
    r = _cli("--out", str(tmp_path / "c"), "--days", "100000000")
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == f"ezreal certs: --days 100000000: must be between 1 and {certs.MAX_DAYS}"


@pytest.mark.parametrize("host", ["192.168.1.10:7448", "tls/192.168.1.10", "robot lan", "", "robot.lan."])
def test_bad_hosts_are_refused_before_writing(tmp_path, host):
    r = _cli("--out", str(tmp_path / "c"), "--hosts", host)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "--hosts" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "c" / "router.pem").exists()


def test_good_hosts_still_accepted(tmp_path):
    generate(tmp_path, identities=["router"], hosts=["192.168.1.10", "fe80::1", "robot.lan", "robot-1"])
    x509 = _x509()
    san = x509.load_pem_x509_certificate((tmp_path / "router.pem").read_bytes()).extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert "robot.lan" in san.get_values_for_type(x509.DNSName)


def test_passphrase_protected_ca_key_is_one_line(tmp_path):
    from cryptography.hazmat.primitives import serialization

    generate(tmp_path, identities=["router"])
    key = serialization.load_pem_private_key((tmp_path / "ca.key").read_bytes(), password=None)
    (tmp_path / "ca.key").write_bytes(key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.BestAvailableEncryption(b"secret")))  # good practice for a CA key
    r = _cli("--out", str(tmp_path), "--identities", "operator2")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith("ezreal certs: cannot load the CA") and len(r.stderr.strip().splitlines()) == 1


def test_bad_identity_names_are_refused(tmp_path):
    for name in ("plann²er", "pérception", "a" * 65):  # non-ASCII; longer than an X.509 CN may be
        with pytest.raises(ValueError, match="ASCII"):
            generate(tmp_path, identities=[name])
    assert not list(tmp_path.glob("*.pem"))


def test_reissued_key_is_never_world_readable(tmp_path, monkeypatch):
    generate(tmp_path, identities=["planner"])
    os.chmod(tmp_path / "planner.key", 0o644)  # e.g. after `cp` without -p
    modes: list[int] = []
    real_fdopen = os.fdopen

    class Spy:
        """A file whose writes note the mode of the file a private key lands in."""

        def __init__(self, f) -> None:
            self.f = f

        def write(self, data: bytes) -> int:
            if b"PRIVATE KEY" in bytes(data):
                modes.append(stat.S_IMODE(os.fstat(self.f.fileno()).st_mode))
            return self.f.write(data)

        def __enter__(self):
            return self

        def __exit__(self, *exc) -> None:
            self.f.close()

    monkeypatch.setattr(os, "fdopen", lambda fd, *a, **k: Spy(real_fdopen(fd, *a, **k)))
    generate(tmp_path, identities=["planner"], force=True)
    monkeypatch.undo()
    assert modes and all(m & 0o077 == 0 for m in modes), [oct(m) for m in modes]
    assert stat.S_IMODE(os.stat(tmp_path / "planner.key").st_mode) == 0o600


def test_expired_ca_is_refused_when_issuing(tmp_path, monkeypatch):
    real = certs._validity
    monkeypatch.setattr(certs, "_validity", lambda days: (real(days)[0] - dt.timedelta(days=30),
                                                          real(days)[0] - dt.timedelta(days=2)))
    generate(tmp_path, identities=["router"])
    monkeypatch.setattr(certs, "_validity", real)
    with pytest.raises(ValueError, match="expired"):
        generate(tmp_path, identities=["operator2"])



def test_leaves_cut_short_by_the_ca_are_reported(tmp_path):
    assert _cli("--out", str(tmp_path), "--identities", "router", "--days", "10").returncode == 0
    r = _cli("--out", str(tmp_path), "--identities", "planner", "--days", "365")
    assert r.returncode == 0, r.stderr
    assert "the CA expires on" in r.stderr, r.stderr  # the planner certificate got 10 days, not 365


# --- ezreal/ops/tls.py: the pair a process presents is checked before zenoh gets it ---------------


def test_certificate_of_another_identity_is_refused(tmp_path):
    generate(tmp_path, identities=["planner", "perception"])
    for ext in ("pem", "key"):  # perception's pair copied in as the planner's
        shutil.copy(tmp_path / f"perception.{ext}", tmp_path / f"planner.{ext}")
    with pytest.raises(ConfigError, match="certificate of 'perception', not 'planner'"):
        tls.tls_settings(tmp_path, "planner")


def test_certificate_of_another_ca_is_refused(tmp_path):
    mine, other = tmp_path / "mine", tmp_path / "other"
    generate(mine, identities=["router"])
    generate(other, identities=["planner"])  # another robot's directory
    for ext in ("pem", "key"):
        shutil.copy(other / f"planner.{ext}", mine / f"planner.{ext}")
    with pytest.raises(ConfigError, match="not issued by the CA"):
        tls.tls_settings(mine, "planner")


def test_key_of_another_certificate_is_refused(tmp_path):
    generate(tmp_path, identities=["planner", "memory"])
    shutil.copy(tmp_path / "memory.key", tmp_path / "planner.key")
    with pytest.raises(ConfigError, match=r"planner\.key is not the key of planner\.pem"):
        tls.tls_settings(tmp_path, "planner")


def test_expired_certificate_is_refused_and_near_expiry_warned(tmp_path, monkeypatch, caplog):
    generate(tmp_path, identities=["router"])  # the CA: 365 days
    generate(tmp_path, identities=["planner"], days=10)
    later = dt.datetime.now(dt.UTC) + dt.timedelta(days=11)
    real = tls.check_certificates if hasattr(tls, "check_certificates") else None
    assert real is not None, "tls_settings does not check the certificates at all"
    monkeypatch.setattr(tls, "check_certificates", lambda f, i, now=None: real(f, i, now=later))
    with pytest.raises(ConfigError, match=r"expired on .*--identities planner --force"):
        tls.tls_settings(tmp_path, "planner")
    monkeypatch.undo()
    with caplog.at_level(logging.WARNING, logger="ezreal.tls"):
        tls.tls_settings(tmp_path, "planner")
    assert "expires on" in caplog.text


def test_expired_certificate_fails_on_the_old_code_too(tmp_path, monkeypatch):
    """The same fault without the new hook: a certificate that expired yesterday was handed to zenoh."""
    real = certs._validity
    monkeypatch.setattr(certs, "_validity", lambda days: (real(days)[0] - dt.timedelta(days=30),
                                                          real(days)[0] - dt.timedelta(days=1)))
    generate(tmp_path, identities=["planner"])
    monkeypatch.setattr(certs, "_validity", real)
    with pytest.raises(ConfigError, match="expired on"):
        tls.tls_settings(tmp_path, "planner")


@pytest.mark.parametrize("identity", ["../other/planner", "ca", "pl*anner", "a/b", "$x", ""])
def test_tls_identity_is_validated(tmp_path, identity):
    generate(tmp_path, identities=["planner"])
    (tmp_path / "other").mkdir()
    generate(tmp_path / "other", identities=["planner"])
    with pytest.raises(ConfigError, match="--tls-identity"):
        tls.tls_settings(tmp_path, identity)


# --- router-remote's ACL: the supervisor's control queryable ---------------------------------------


def _allowed(acl: dict, subject: str, message: str, key: str, flow: str = "ingress") -> bool:
    """Whether `subject` may send `message` on `key` (allow-list semantics: a rule must include the key)."""
    ke = zenoh.KeyExpr(key)
    rules = {r["id"]: r for r in acl["rules"]}
    return any(
        r["permission"] == "allow" and message in r["messages"] and flow in r.get("flows", ["ingress", "egress"])
        and any(zenoh.KeyExpr(k).includes(ke) for k in r["key_exprs"])
        for p in acl["policies"] if subject in p["subjects"] for r in (rules[i] for i in p["rules"]))


def test_acl_only_tools_may_query_the_supervisor():
    acl = json5.loads(PROFILE.read_text())["access_control"]
    control = f"ezreal/{ROBOT}/supervisor"
    askers = {s["id"] for s in acl["subjects"] if _allowed(acl, s["id"], "query", control)}
    assert askers == {"tools"}, askers
    for s in ("perception", "camera", "ros2_bridge"):
        assert not _allowed(acl, s, "query", f"ezreal/{ROBOT}/**"), s  # a wildcard query reaches it too
    # what the services do query stays allowed
    assert _allowed(acl, "planner", "query", f"ezreal/{ROBOT}/memory/reid")
    assert _allowed(acl, "perception", "query", f"ezreal/{ROBOT}/lease/perception")
    assert _allowed(acl, "tools", "query", f"ezreal/{ROBOT}/health/*/*")


@pytest.mark.timeout(90)
def test_router_refuses_a_swap_request_from_perception(tmp_path):
    """Live: a `swap` query from the perception certificate must never reach the supervisor."""
    from test_deploy_acl import client, secure_router

    cert_dir = tmp_path / "certs"
    generate(cert_dir, identities=["router", "tools", "perception", "planner"])
    log = tmp_path / "router.log"
    sessions: list[zenoh.Session] = []
    received: list[str] = []
    try:
        with secure_router(cert_dir, log) as endpoint:
            def open_as(identity: str) -> zenoh.Session:
                s = client(endpoint, cert_dir, identity)
                sessions.append(s)
                return s

            supervisor = open_as("tools")

            def on_query(q: zenoh.Query) -> None:
                received.append(q.payload.to_bytes().decode() if q.payload is not None else "")
                q.reply(q.key_expr, json.dumps({"ok": True}))

            supervisor.declare_queryable(f"ezreal/{ROBOT}/supervisor", on_query)
            time.sleep(0.5)
            request = json.dumps({"cmd": "swap", "role": "planner", "impl": "evil"})
            for who in ("perception", "planner"):
                s = open_as(who)
                time.sleep(0.3)
                replies = [r for r in s.get(f"ezreal/{ROBOT}/supervisor", payload=request, timeout=2.0) if r.ok]
                assert not replies, f"{who}'s swap request was answered by the supervisor"
            operator = open_as("tools")
            time.sleep(0.3)
            ok = [r for r in operator.get(f"ezreal/{ROBOT}/supervisor", payload=json.dumps({"cmd": "status"}),
                                          timeout=2.0) if r.ok]
            assert ok, "the operator (tools) can no longer reach the supervisor"
    finally:
        for s in reversed(sessions):
            with contextlib.suppress(Exception):
                s.close()
    assert received == [json.dumps({"cmd": "status"})], received


# --- ezreal/ops/acl_audit.py: the refusal log stays bounded ------------------------------------------

_ACL = "zenoh::net::routing::interceptor::access_control"
_ZID = "6b0f4a8ffccb22645dccdec4e277c04d"


def _denied(key: str) -> str:
    return (f"2026 TRACE rx-0 {_ACL}: {_ZID} on CertCommonName(perception)+Transport(Tls)+{_ZID} "
            f"is unauthorized to Put (ingress) on {key}\n")


def test_refusals_on_ever_new_keys_do_not_flood_the_log():
    t = [0.0]
    f = DenialFilter(period_s=5.0, clock=lambda: t[0])
    lines = [out for i in range(1000) if (out := f.line(_denied(f"ezreal/s/x{i}"))) is not None]
    assert len(lines) <= 25, len(lines)
    assert f.denials == 1000
    assert "further refusals are counted" in lines[-1]
    t[0] = 6.0  # next period: reported again, with what was withheld
    nxt = f.line(_denied("ezreal/s/cmd_vel"))
    assert nxt is not None and "DENIED Put (ingress) on ezreal/s/cmd_vel from cn=perception" in nxt
    assert "refusals on other keys not logged" in nxt


def test_unmatched_sessions_do_not_grow_memory_without_bound():
    from ezreal.ops import acl_audit

    f = DenialFilter()
    for i in range(acl_audit._MAX_TRACKED + 100):
        assert "matches no ACL subject" in f.line(
            f"2026 INFO rx-0 {_ACL}: {i:032x} did not match any configured ACL subject\n")
    assert len(f._subjects) <= acl_audit._MAX_TRACKED + 1
