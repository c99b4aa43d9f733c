"""compose.yaml and the Dockerfile, checked without a Docker engine.

Every service's command must be a real `ezreal` CLI entry whose options the real argument parser
accepts (so a renamed option fails here, not on the robot), and the deployment essentials must be
there: host networking, can0 access for the base driver, mounted certificates with an identity
`ezreal certs generate` issues, a GPU reservation for remote perception, and health: the router
healthy once its own listener's port accepts connections, each service once `ezreal status --role`
finds it alive, and nothing started before the router is healthy.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
import yaml

from ezreal.commands.certs import IDENTITIES
from ezreal.common import UsageError
from ezreal.ops import tls
from shared.config import CONFIG_DIR, load_json5

ROOT = Path(__file__).resolve().parents[1]
ROBOT_SERVICES = ("router", "base_driver", "camera", "perception", "memory", "planner")
_VAR = re.compile(r"\$\$|\$\{(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?::?-(?P<default>[^}]*))?\}")


def interpolate(value, env: dict[str, str]):
    """Compose's ${VAR}, ${VAR:-default} and $$ substitution, applied to every string."""
    if isinstance(value, str):
        return _VAR.sub(lambda m: "$" if m.group(0) == "$$" else env.get(m["name"]) or (m["default"] or ""), value)
    if isinstance(value, list):
        return [interpolate(v, env) for v in value]
    if isinstance(value, dict):
        return {k: interpolate(v, env) for k, v in value.items()}
    return value


@pytest.fixture(scope="module")
def compose() -> dict:
    doc = yaml.safe_load((ROOT / "compose.yaml").read_text())
    return interpolate(doc, {k: v for k, v in os.environ.items() if not k.startswith("EZREAL_")})


@pytest.fixture(scope="module")
def parser():
    from ezreal.cli import build_parser

    return build_parser()


def argv_of(service: dict) -> list[str]:
    entry = service.get("entrypoint") or []
    command = service.get("command") or []
    assert isinstance(entry, list) and isinstance(command, list), "use exec-form lists (no shell parsing)"
    return [*entry, *command]


def test_compose_has_the_robot_services_and_remote_perception(compose):
    services = compose["services"]
    assert set(ROBOT_SERVICES) <= set(services)
    remote = services["perception-remote"]
    assert remote["profiles"] == ["remote-perception"]
    gpu = remote["deploy"]["resources"]["reservations"]["devices"]
    assert any(d["driver"] == "nvidia" and "gpu" in d["capabilities"] for d in gpu)
    for name in ROBOT_SERVICES:
        assert "profiles" not in services[name], f"{name} must start with a plain `docker compose up`"
    for name, svc in services.items():
        assert svc["network_mode"] == "host", name
        assert svc["build"]["context"] == "." and (ROOT / svc["build"]["dockerfile"]).is_file(), name
        assert any(v.endswith(":/certs:ro") or v.endswith(":/certs") for v in svc["volumes"]), name
        for dep in svc.get("depends_on", []):
            assert dep in services, (name, dep)
    base = services["base_driver"]
    assert "NET_ADMIN" in base["cap_add"]
    assert "can0" in argv_of(base)


@pytest.mark.parametrize("name", [*ROBOT_SERVICES, "perception-remote", "certs"])
def test_each_command_is_a_valid_cli_entry(compose, parser, name, capsys):
    svc = compose["services"][name]
    argv = argv_of(svc)
    assert argv and argv[0] == "ezreal", f"{name}: command must run the ezreal CLI, got {argv}"
    try:
        args = parser.parse_args(argv[1:])
    except UsageError as exc:
        pytest.fail(f"{name}: `{' '.join(argv)}` rejected by the CLI: {exc}")
    assert callable(getattr(args, "func", None)), name
    if args.command in ("router", "run"):
        profile = CONFIG_DIR / "zenoh" / f"{args.profile}.json5"
        assert profile.is_file(), f"{name}: no zenoh profile {profile}"
        # Certificates are mounted at EZREAL_TLS_DIR; the identity must be one `ezreal certs` issues.
        assert svc["environment"]["EZREAL_TLS_DIR"] == "/certs", name
        assert tls.default_identity(args) in IDENTITIES, (name, tls.default_identity(args))
        assert "remote" in args.profile or args.profile == "workstation", f"{name}: use a TLS profile"
    if getattr(args, "role", None) == "base_driver":
        assert args.driver == "scout" and args.can_channel == "can0"


def test_dockerfile_builds_cpu_torch_then_the_project():
    text = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim\b", text, re.M)
    assert "download.pytorch.org/whl/cpu" in text and 'TORCH_VERSION=2.13.0' in text
    assert text.index("torch==") < text.index("pip install --no-deps -e .")
    ignore = (ROOT / ".dockerignore").read_text().split()
    assert "certs/" in ignore and ".venv" in ignore  # keys and the dev venv never enter an image


SERVICE_ROLES = {"base_driver": "base_driver", "camera": "camera", "perception": "perception", "memory": "memory",
                 "planner": "planner", "perception-remote": "perception"}


def test_router_healthcheck_probes_the_port_its_profile_listens_on(compose, parser):
    router = compose["services"]["router"]
    profile = parser.parse_args(argv_of(router)[1:]).profile
    listen = load_json5(CONFIG_DIR / "zenoh" / f"{profile}.json5")["listen"]["endpoints"]
    ports = {e.rsplit(":", 1)[1] for e in listen}
    test = router["healthcheck"]["test"]
    assert test[0] == "CMD", "exec form: no shell in the image's healthcheck"
    assert any(re.search(rf"\b{p}\b", " ".join(test)) for p in ports), (test, ports)


@pytest.mark.parametrize("name", sorted(SERVICE_ROLES))
def test_service_healthcheck_is_ezreal_status_of_its_role(compose, parser, name):
    svc = compose["services"][name]
    check = svc["healthcheck"]
    assert check["test"][0] == "CMD" and check["test"][1] == "ezreal", check["test"]
    try:
        args = parser.parse_args(check["test"][2:])
    except UsageError as exc:
        pytest.fail(f"{name}: healthcheck `{' '.join(check['test'])}` rejected by the CLI: {exc}")
    assert args.command == "status" and args.check_role == SERVICE_ROLES[name], name
    served = parser.parse_args(argv_of(svc)[1:])
    # it asks the router the service itself talks to, over the same TLS profile
    assert args.profile == served.profile, name
    assert (args.connect or []) == (served.connect or []), name
    assert tls.default_identity(args) in IDENTITIES
    assert args.wait is not None and args.wait + args.timeout < _seconds(check["timeout"]), name
    assert _seconds(check["start_period"]) >= 20, name


def test_services_start_once_the_router_is_healthy(compose):
    for name in ("base_driver", "perception", "memory", "planner"):
        deps = compose["services"][name]["depends_on"]
        assert isinstance(deps, dict), f"{name}: depends_on needs the long form to name a condition"
        assert deps["router"]["condition"] == "service_healthy", name


def _seconds(value: str) -> float:
    m = re.fullmatch(r"(\d+(?:\.\d+)?)(ms|s|m)", value)
    assert m, value
    return float(m[1]) * {"ms": 1e-3, "s": 1.0, "m": 60.0}[m[2]]
