"""One configuration format for every service: JSON5 files validated by pydantic models.

The defaults live in config/defaults/<section>.json5, one file per service section (sim,
perception, memory, planner, base_driver, ...), each holding `{ <section>: {...} }`; each service
declares the pydantic model of its section beside its code. A user file (--config FILE or
EZREAL_CONFIG) is deep-merged on top, so it only needs the values it changes. Overrides come from `--set
section.key=value` arguments or the EZREAL_SET environment variable ("a.b=1;c.d=[1,2]"), values in
JSON5. A bad value fails at start-up with a ConfigError that names the field, never mid-episode.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any, TypeVar

import json5
from pydantic import BaseModel, ValidationError

T = TypeVar("T", bound=BaseModel)

REPO_ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = REPO_ROOT / "config"
DEFAULTS_DIR = CONFIG_DIR / "defaults"


class ConfigError(ValueError):
    """A configuration that cannot be used; the message names the offending field."""


def load_json5(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        data = json5.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {p} does not exist") from None
    except ValueError as exc:
        raise ConfigError(f"config file {p} is not valid JSON5: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {p} must hold an object at the top level")
    return data


def _apply_override(cfg: dict[str, Any], item: str) -> None:
    if "=" not in item:
        raise ConfigError(f"override {item!r} must look like section.key=value")
    dotted, raw = item.split("=", 1)
    parts = [p for p in dotted.strip().split(".") if p]
    if not parts:
        raise ConfigError(f"override {item!r} names no field")
    try:
        value = json5.loads(raw)
    except ValueError:
        value = raw  # a bare word is a string: --set perception.encoder=compact
    node = cfg
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"override {item!r}: {part} is not a section")
    node[parts[-1]] = value


def deep_merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_defaults() -> dict[str, Any]:
    cfg: dict[str, Any] = {}
    for f in sorted(DEFAULTS_DIR.glob("*.json5")):
        cfg = deep_merge(cfg, load_json5(f))
    return cfg


def load_config(path: str | Path | None = None, overrides: Iterable[str] = ()) -> dict[str, Any]:
    """Defaults, then the user file (path or EZREAL_CONFIG), then EZREAL_SET, then overrides."""
    cfg = load_defaults()
    user = path or os.environ.get("EZREAL_CONFIG")
    if user:
        cfg = deep_merge(cfg, load_json5(user))
    env = os.environ.get("EZREAL_SET", "")
    for item in [s for s in env.split(";") if s.strip()] + list(overrides):
        _apply_override(cfg, item)
    return cfg


def section(cfg: dict[str, Any], name: str, model: type[T]) -> T:
    """Validate one section; unknown keys are errors too, so a typo never silently keeps a default."""
    raw = cfg.get(name, {})
    if not isinstance(raw, dict):
        raise ConfigError(f"config section {name!r} must be an object")
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        raise config_error(name, exc) from None


def config_error(prefix: str, exc: ValidationError) -> ConfigError:
    """One ConfigError naming every offending field as `<prefix>.<path>`."""
    return ConfigError("; ".join(f"config field {prefix}.{'.'.join(str(p) for p in err['loc'])}: {err['msg']}"
                                 for err in exc.errors()))
