"""Remote-deployment security on loopback: certificates, mutual TLS and the router's access control.

The router runs as the real CLI (`ezreal router --profile router-remote --tls-dir D`) in a
subprocess; clients are in-process sessions presenting one certificate each, so every ACL decision
below is the one a deployed robot makes. tests/test_deploy_netns.py repeats the key refusals across
a real (namespaced) link.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import json5
import pytest
import zenoh

from ezreal.commands.certs import generate
from ezreal.ops import tls
from ezreal.ops.acl_audit import DenialFilter
from shared.config import CONFIG_DIR, ConfigError
from shared.streams import STREAMS
from shared.testing import free_port

ROOT = Path(__file__).resolve().parents[1]
PROFILE = CONFIG_DIR / "zenoh" / "router-remote.json5"
ROBOT = "acltest"
IDENTITIES = ["router", "planner", "base_driver", "camera", "perception", "memory", "tools", "intruder"]


# --- the policy file -------------------------------------------------------------------------------


def publishers(acl: dict, key: str) -> set[str]:
    """Subjects allowed to put `key` into the router (ingress), by the ACL's own semantics."""
    ke = zenoh.KeyExpr(key)
    rules = {r["id"]: r for r in acl["rules"]}
    owners: set[str] = set()
    for policy in acl["policies"]:
        for rid in policy["rules"]:
            r = rules[rid]
            if (r["permission"] == "allow" and "put" in r["messages"] and "ingress" in r.get("flows", ["ingress"])
                    and any(zenoh.KeyExpr(k).includes(ke) for k in r["key_exprs"])):
                owners.update(policy["subjects"])
    return owners


def test_every_stream_has_an_owner_and_control_is_exclusive():
    acl = json5.loads(PROFILE.read_text())["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    owners = {name: publishers(acl, f"ezreal/scout/{name}") for name in STREAMS}
    unowned = sorted(n for n, o in owners.items() if not o)
    assert not unowned, f"streams nobody may publish under router-remote: {unowned} (add them to {PROFILE.name})"
    # the planner drives; so does the ROS 2 bridge, only with its deliberately issued teleop certificate
    assert owners["cmd_vel"] == {"planner", "ros2_teleop"}
    assert owners["goal"] == {"tools", "ros2_bridge", "ros2_teleop"}
    # ROS 2 nodes on this router put only ROS keys (domain 0), never one of ours
    assert not any("ros2" in o for o in owners.values())
    assert "ros2" in publishers(acl, "0/scout/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_x")
    assert publishers(acl, "ezreal/scout/base/estop") == {"planner", "tools"}
    for name in ("odom", "base/status"):
        assert owners[name] == {"base_driver"}, (name, owners[name])
    # the camera streams: the simulated driver's, or the camera service's on the real robot
    for name in ("camera/rgb", "camera/rgb_jpeg", "camera/depth", "camera/info"):
        assert owners[name] == {"base_driver", "camera"}, (name, owners[name])
    assert publishers(acl, "ezreal/scout/camera/segmentation") == {"base_driver"}  # sim truth only
    # One subject per common name: a refusal in the log is then the final decision (see acl_audit).
    cns = [cn for s in acl["subjects"] for cn in s.get("cert_common_names", [])]
    assert len(cns) == len(set(cns)) and all(set(s) <= {"id", "cert_common_names"} for s in acl["subjects"])


# --- certificates ----------------------------------------------------------------------------------


def test_certs_generate_issues_a_chain_per_identity(tmp_path):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    out = tmp_path / "certs"
    rc = subprocess.run([sys.executable, "-m", "ezreal.cli", "certs", "generate", "--out", str(out),
                         "--hosts", "192.168.7.10", "robot.lan"], cwd=ROOT, capture_output=True, text=True)
    assert rc.returncode == 0, rc.stderr
    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    seen = set()
    for name in ("router", "planner", "base_driver", "perception", "memory", "tools"):
        cert = x509.load_pem_x509_certificate((out / f"{name}.pem").read_bytes())
        cert.verify_directly_issued_by(ca)
        cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
        assert cn == name
        seen.add(cn)
        assert stat.S_IMODE(os.stat(out / f"{name}.key").st_mode) == 0o600
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert len(seen) == 6
    san = x509.load_pem_x509_certificate((out / "router.pem").read_bytes()).extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert {"localhost", "robot.lan", "ezreal-robot"} <= set(san.get_values_for_type(x509.DNSName))
    assert {"127.0.0.1", "192.168.7.10"} <= {str(ip) for ip in san.get_values_for_type(x509.IPAddress)}
    # A second run keeps the CA but refuses to overwrite leaves without --force...
    rc = subprocess.run([sys.executable, "-m", "ezreal.cli", "certs", "generate", "--out", str(out)],
                        cwd=ROOT, capture_output=True, text=True)
    assert rc.returncode == 2 and "--force" in rc.stderr
    # ...and issues new identities from the same CA.
    generate(out, identities=["operator2"])
    x509.load_pem_x509_certificate((out / "operator2.pem").read_bytes()).verify_directly_issued_by(ca)
    assert x509.load_pem_x509_certificate((out / "ca.pem").read_bytes()) == ca


def test_cli_identity_and_missing_certificates(tmp_path):
    from ezreal.cli import build_parser
    from ezreal.common import zenoh_overrides

    generate(tmp_path, identities=["router", "tools"])
    parser = build_parser()
    router = zenoh_overrides(parser.parse_args(["router", "--profile", "router-remote", "--tls-dir", str(tmp_path)]))
    assert router["settings"][f"{tls.TLS_KEY}/listen_certificate"].endswith("router.pem")
    status = zenoh_overrides(parser.parse_args(["status", "--tls-dir", str(tmp_path)]))
    assert status["settings"][f"{tls.TLS_KEY}/connect_private_key"].endswith("tools.key")
    assert status["settings"][f"{tls.TLS_KEY}/enable_mtls"] is True
    assert zenoh_overrides(parser.parse_args(["status"]))["settings"] == {}
    with pytest.raises(ConfigError, match="uses TLS endpoints: pass --tls-dir"):
        zenoh_overrides(parser.parse_args(["router", "--profile", "router-remote"]))
    with pytest.raises(ConfigError, match="ezreal certs generate"):
        zenoh_overrides(parser.parse_args(["status", "--tls-dir", str(tmp_path), "--tls-identity", "planner"]))


def test_denial_filter_keeps_refusals_only():
    t = [0.0]
    f = DenialFilter(period_s=5.0, clock=lambda: t[0])
    acl = "\x1b[2mzenoh::net::routing::interceptor::access_control\x1b[0m: "
    zid = "6b0f4a8ffccb22645dccdec4e277c04d"
    allowed = (f"2026 TRACE rx-0 {acl}{zid} on CertCommonName(planner)+Transport(Tls)+{zid} "
               "is authorized to Put (ingress) on ezreal/s/cmd_vel\n")
    denied = (f"2026 TRACE rx-0 {acl}{zid} on Interface(eth0)+CertCommonName(perception)+Transport(Tls)+{zid} "
              "is unauthorized to Put (ingress) on ezreal/s/cmd_vel\n")
    assert f.line(allowed) is None
    first = f.line(denied)
    assert first is not None and "DENIED Put (ingress) on ezreal/s/cmd_vel from cn=perception if=eth0 tls" in first
    assert f.line(denied) is None  # rate-limited...
    t[0] = 6.0
    assert "(+1 more since last report)" in f.line(denied)  # ...and counted
    tls_warn = "2026 WARN acc-0 zenoh_link_tls::unicast: peer sent no certificates. Hint: raise the file limit.\n"
    assert f.line(tls_warn).endswith("W ezreal.acl: TLS connection refused: peer sent no certificates\n")
    assert f.denials == 3
    # Declaring a publisher makes zenoh precompute every action on its key: not refusals of messages...
    rx1 = "2026 TRACE rx-1 ThreadId(7)"
    assert f.line(f"{rx1} {acl}ACL (ingress): caching permissions for `ezreal/s/odom` ...") is None
    batch = denied.replace("ezreal/s/cmd_vel", "ezreal/s/odom").replace("2026 TRACE rx-0", rx1)
    assert f.line(batch) is None and f.denials == 3
    # ...while each later message on it is a "cached" decision, refused with the subject seen before.
    cached = f"{rx1} {acl}Using cached result: {zid} is unauthorized to Put (ingress) on ezreal/s/odom"
    assert "DENIED Put (ingress) on ezreal/s/odom from cn=perception" in f.line(cached)


# --- enforcement by a real router ------------------------------------------------------------------


@contextlib.contextmanager
def secure_router(cert_dir: Path, log: Path):
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "ezreal.cli", "router", "--profile", "router-remote",
                                 "--robot", ROBOT, "--tls-dir", str(cert_dir), "--listen", endpoint],
                                cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 20
        while "up (robot" not in log.read_text(errors="replace"):
            assert proc.poll() is None, log.read_text(errors="replace")
            assert time.monotonic() < deadline, "router did not start"
            time.sleep(0.05)
        yield endpoint
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def client(endpoint: str, cert_dir: Path, identity: str | None) -> zenoh.Session:
    conf = zenoh.Config()
    for k, v in {"mode": "client", "connect/endpoints": [endpoint], "listen/endpoints": [],
                 "scouting/multicast/enabled": False}.items():
        conf.insert_json5(k, json.dumps(v))
    if identity is None:
        conf.insert_json5(f"{tls.TLS_KEY}/root_ca_certificate", json.dumps(str(cert_dir / "ca.pem")))
    else:
        tls.apply(conf, tls.tls_settings(cert_dir, identity))
    return zenoh.open(conf)


def key(stream: str) -> str:
    return f"ezreal/{ROBOT}/{stream}"


@pytest.mark.timeout(90)
def test_router_grants_by_certificate_and_logs_refusals(tmp_path):
    certs, other = tmp_path / "certs", tmp_path / "other-ca"
    generate(certs, identities=IDENTITIES)
    generate(other, identities=["planner"])  # a CA the robot does not trust
    log = tmp_path / "router.log"
    sessions: list[zenoh.Session] = []
    try:
        with secure_router(certs, log) as endpoint:
            def open_as(identity: str | None, cert_dir: Path = certs) -> zenoh.Session:
                s = client(endpoint, cert_dir, identity)
                sessions.append(s)
                return s

            sink = open_as("base_driver")
            got: list[tuple[str, str]] = []
            sink.declare_subscriber(f"ezreal/{ROBOT}/**",
                                    lambda s: got.append((str(s.key_expr), s.payload.to_bytes().decode())))
            tools = open_as("tools")
            time.sleep(0.3)
            attempts = {
                "planner": ["cmd_vel", "planner/state", "odom"],
                "perception": ["cmd_vel", "perception/target", "camera/rgb"],
                "camera": ["camera/rgb", "cmd_vel", "odom"],
                "memory": ["memory/heading", "base/status"],
                "tools": ["cmd_vel", "goal"],
                "intruder": ["perception/target", "goal"],
            }
            tokens = {}
            for who, streams in attempts.items():
                s = open_as(who)
                role = "planner" if who in ("planner", "perception") else who
                tokens[who] = s.liveliness().declare_token(key(f"alive/{role}/{who}"))
                time.sleep(0.2)
                for stream in streams:
                    s.put(key(stream), who)
            time.sleep(0.5)
            alive = sorted(str(r.ok.key_expr) for r in tools.liveliness().get(key("alive/**"), timeout=1.0) if r.ok)

            for who in (None, "planner"):  # no certificate at all; a certificate from an unknown CA
                with pytest.raises(zenoh.ZError):
                    open_as(who, certs if who is None else other)
            time.sleep(0.3)
        router_log = log.read_text(errors="replace")
    finally:
        for s in reversed(sessions):
            with contextlib.suppress(Exception):
                s.close()

    delivered = sorted(set(got))
    assert delivered == sorted([
        (key("cmd_vel"), "planner"), (key("planner/state"), "planner"), (key("camera/rgb"), "camera"),
        (key("perception/target"), "perception"), (key("memory/heading"), "memory"), (key("goal"), "tools"),
    ]), delivered
    # Presence only under one's own role: perception cannot pose as the planner; tools and the intruder
    # hold no role at all. (The router's own token is local to its session, outside any ACL.)
    assert alive == [key("alive/camera/camera"), key("alive/memory/memory"), key("alive/planner/planner"),
                     key("alive/router/zenoh")], alive
    for line in ("DENIED Put (ingress) on ezreal/acltest/cmd_vel from cn=perception",
                 "DENIED Put (ingress) on ezreal/acltest/odom from cn=planner",
                 "DENIED Put (ingress) on ezreal/acltest/cmd_vel from cn=tools",
                 "DENIED Put (ingress) on ezreal/acltest/cmd_vel from cn=camera",
                 "DENIED Liveliness Token (ingress) on ezreal/acltest/alive/planner/perception from cn=perception",
                 "matches no ACL subject",  # the intruder's valid-CA, unknown-CN certificate
                 "TLS connection refused: peer sent no certificates",  # the anonymous TLS client
                 "TLS connection refused: received fatal alert"):  # the certificate from another CA
        assert line in router_log, f"{line!r} not in router log:\n{router_log[-4000:]}"


def test_clients_check_the_router_name(tmp_path):
    """verify_name_on_connect: a router whose certificate does not name the address dialled is
    refused, so a machine holding some other certificate of our CA cannot pose as the robot."""
    generate(tmp_path, identities=["router", "perception"])  # router SANs: localhost, 127.0.0.1, ...
    port = free_port()
    conf = zenoh.Config()
    for k, v in {"mode": "router", "listen/endpoints": [f"tls/127.0.0.2:{port}"],
                 "scouting/multicast/enabled": False}.items():
        conf.insert_json5(k, json.dumps(v))
    tls.apply(conf, tls.tls_settings(tmp_path, "router"))
    with zenoh.open(conf):
        with pytest.raises(zenoh.ZError):
            client(f"tls/127.0.0.2:{port}", tmp_path, "perception").close()
        lax = zenoh.Config()
        for k, v in {"mode": "client", "connect/endpoints": [f"tls/127.0.0.2:{port}"],
                     "scouting/multicast/enabled": False}.items():
            lax.insert_json5(k, json.dumps(v))
        tls.apply(lax, tls.tls_settings(tmp_path, "perception", verify_name=False))
        zenoh.open(lax).close()  # same certificates, name check off: connects
