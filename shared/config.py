"""One configuration format for every service: JSON5 files validated by pydantic models.

The defaults live in config/defaults/<section>.json5, one file per service section (sim,
perception, memory, planner, base_driver, ...), each holding `{ <section>: {...} }`; each service
declares the pydantic model of its section beside its code. A user file (--config FILE or
EZREAL_CONFIG) is deep-merged on top, so it only needs the values it changes. Overrides come from `--set
section.key=value` arguments or the EZREAL_SET environment variable ("a.b=1;c.d=[1,2]"), values in
JSON5; an object value (`--set planner.fsm={arrival_jump_m: 3}`) merges into the section like a
file. A bad value fails at start-up with a ConfigError that names the field, never mid-episode.

Keys are checked wherever the configuration is loaded, whichever service reads it: every override and
every key of the user file must name a section of the defaults and a key of that section (a typo in
`--set planner.max_sped=1` given to `ezreal run memory` used to be ignored without a word). Where a key
is not in the defaults, the section's pydantic model decides (SECTION_MODELS): a free map (e.g.
perception.visibility.thresholds.<encoder>) or a field without a default entry is accepted.
"""

from __future__ import annotations

import copy
import importlib
import os
import types
import typing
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


# The model of each section ("module:attribute"), imported only to judge a key the defaults lack.
SECTION_MODELS = {
    "perception": "services.perception.config:PerceptionConfig",
    "memory": "services.memory.config:MemoryConfig",
    "planner": "services.planner.config:PlannerConfig",
    "sim": "services.base_driver.sim.config:SimConfig",
    "base_driver": "services.base_driver.scout.config:BaseDriverSection",
}


def _unwrap(annotation: Any) -> Any:
    """Optional[X] / Annotated[X, ...] / X | None -> X (the first non-None member)."""
    while True:
        origin = typing.get_origin(annotation)
        if origin is typing.Annotated:
            annotation = typing.get_args(annotation)[0]
        elif origin in (typing.Union, types.UnionType):
            members = [a for a in typing.get_args(annotation) if a is not type(None)]
            annotation = members[0] if members else annotation
            if len(members) != 1:
                return annotation
        else:
            return annotation


def _model_accepts(section: str, path: list[str]) -> bool:
    """Whether the section's model takes `path` although the defaults do not hold it: a field without
    a default entry, a key of a free map (dict field), or a model that allows extra keys."""
    spec = SECTION_MODELS.get(section)
    if spec is None:
        return False
    module, _, attr = spec.partition(":")
    try:
        model: Any = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError):  # a role not built into this checkout: strict
        return False
    for i, part in enumerate(path):
        fields = getattr(model, "model_fields", None)
        if fields is None:
            return False
        if part not in fields:
            return (getattr(model, "model_config", {}) or {}).get("extra") == "allow"
        ann = _unwrap(fields[part].annotation)
        if typing.get_origin(ann) is dict or ann is dict:
            return True
        if isinstance(ann, type) and hasattr(ann, "model_fields"):
            model = ann
            continue
        return i == len(path) - 1  # a plain value: it takes no keys below it
    return True


def check_key(defaults: dict[str, Any], parts: list[str], what: str) -> None:
    """ConfigError unless `parts` (section, key, ...) names a section and a key the defaults or the
    section's model know; `what` says where it came from (the override, the file)."""
    section = parts[0]
    if section not in defaults:
        raise ConfigError(f"{what}: unknown config section {section!r} (sections: {', '.join(sorted(defaults))})")
    node: Any = defaults[section]
    for i, part in enumerate(parts[1:], start=1):
        here = ".".join(parts[: i + 1])
        if isinstance(node, dict) and part in node:
            node = node[part]
            continue
        if _model_accepts(section, parts[1: i + 1]):
            return
        if isinstance(node, dict):
            known = ", ".join(sorted(node)) or "none"
            raise ConfigError(f"{what}: config field {here}: unknown key (known in {'.'.join(parts[:i])}: {known})")
        raise ConfigError(f"{what}: config field {'.'.join(parts[:i])} is a value, not a section: "
                          f"there is no {here}")


def _apply_override(cfg: dict[str, Any], item: str, defaults: dict[str, Any] | None = None) -> None:
    if "=" not in item:
        raise ConfigError(f"override {item!r} must look like section.key=value")
    dotted, raw = item.split("=", 1)
    parts = [p for p in dotted.strip().split(".") if p]
    if not parts:
        raise ConfigError(f"override {item!r} names no field")
    if defaults is not None:
        check_key(defaults, parts, f"--set {item}")
    try:
        value = json5.loads(raw)
    except ValueError:
        value = raw  # a bare word is a string: --set perception.encoder=compact
    if isinstance(value, dict) and defaults is not None:
        for leaf in _leaf_paths(value):
            check_key(defaults, [*parts, *leaf], f"--set {item}")
    node = cfg
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"override {item!r}: {part} is not a section")
    # An object merges into the section, as a user file does (found in review: it replaced the
    # section, silently dropping the file's other values there, and its keys went unchecked).
    old = node.get(parts[-1])
    node[parts[-1]] = deep_merge(old, value) if isinstance(value, dict) and isinstance(old, dict) else value


def _leaf_paths(data: dict[str, Any], prefix: tuple[str, ...] = ()) -> Iterable[list[str]]:
    for k, v in data.items():
        if isinstance(v, dict) and v:
            yield from _leaf_paths(v, (*prefix, str(k)))
        else:
            yield [*prefix, str(k)]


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
    """Defaults, then the user file (path or EZREAL_CONFIG), then EZREAL_SET, then overrides; every
    key of the file and of each override checked against the defaults (check_key)."""
    defaults = load_defaults()
    cfg = copy.deepcopy(defaults)
    user = path or os.environ.get("EZREAL_CONFIG")
    if user:
        data = load_json5(user)
        for parts in _leaf_paths(data):
            check_key(defaults, parts, f"config file {user}")
        cfg = deep_merge(cfg, data)
    env = os.environ.get("EZREAL_SET", "")
    for item in [s for s in env.split(";") if s.strip()] + list(overrides):
        _apply_override(cfg, item, defaults)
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
