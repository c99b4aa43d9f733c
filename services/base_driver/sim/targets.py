"""Segmentation classes, the prompted target kinds, and their primitive geometry.

Targets are built from a handful of primitives with a distinctive silhouette and colour each
(a red tank on legs, a brick block with white columns and a green dome, a red/white striped mast,
a bronze figure on a stone pedestal) so a CLIP-like encoder can tell them apart at 150 m, while
distractors reuse the same colours on other shapes so colour alone never identifies the target.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from services.base_driver.sim.spec import GROUP_WORLD, Primitive

CLASS_NAMES: list[str] = [
    "sky", "ground", "building", "billboard", "vegetation", "distractor", "robot",
    "water_tower", "library", "radio_mast", "statue",
]
LABEL: dict[str, int] = {name: i for i, name in enumerate(CLASS_NAMES)}

RED = (0.78, 0.12, 0.10, 1.0)
WHITE = (0.93, 0.93, 0.90, 1.0)
GREY = (0.55, 0.55, 0.57, 1.0)
BRICK = (0.70, 0.45, 0.32, 1.0)
PATINA = (0.30, 0.58, 0.48, 1.0)
BRONZE = (0.45, 0.36, 0.18, 1.0)
STONE = (0.68, 0.66, 0.62, 1.0)


@dataclass(frozen=True)
class TargetKind:
    name: str
    label: int
    prompts: list[str]
    description: str
    height_m: float      # top of the structure above ground
    radius_m: float      # half-extent of its footprint
    center_z_m: float    # the height perception should point at (the distinctive part)


TARGET_KINDS: dict[str, TargetKind] = {
    "water_tower": TargetKind(
        "water_tower", LABEL["water_tower"],
        ["a red water tower", "the water tower", "a water tower", "the red water tank on legs",
         "a tall water tower"],
        "a red spherical tank (10 m) on a grey column and four legs, 29 m tall", 29.0, 5.0, 24.0),
    "library": TargetKind(
        "library", LABEL["library"],
        ["the library", "a library building", "a library with columns and a green dome",
         "the brick library", "a large library"],
        "a brick building 28 x 18 m, 10 m tall, white colonnade, green dome (top 16 m)", 16.0, 15.0, 7.0),
    "radio_mast": TargetKind(
        "radio_mast", LABEL["radio_mast"],
        ["a radio mast", "the radio mast", "the red and white radio tower", "a tall antenna mast",
         "a striped radio tower"],
        "a 40 m red/white striped lattice mast with a grey equipment hut", 41.0, 2.0, 20.0),
    "statue": TargetKind(
        "statue", LABEL["statue"],
        ["a statue", "the statue", "the bronze statue on a pedestal", "a green statue",
         "a monument statue"],
        "a bronze figure (6 m) with a raised arm on a 3 m stone pedestal", 9.5, 2.0, 6.0),
}


def _rot(x: float, y: float, yaw: float) -> tuple[float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return c * x - s * y, s * x + c * y


def _place(parts: list[Primitive], x: float, y: float, yaw: float, group: int, role: str) -> list[Primitive]:
    """Move parts built around the origin to (x, y) turned by yaw."""
    out = []
    for p in parts:
        if p.fromto is not None:
            a = _rot(p.fromto[0], p.fromto[1], yaw)
            b = _rot(p.fromto[3], p.fromto[4], yaw)
            ft = (a[0] + x, a[1] + y, p.fromto[2], b[0] + x, b[1] + y, p.fromto[5])
            out.append(Primitive(p.type, p.size, p.rgba, p.label, fromto=ft, group=group, role=role))
        else:
            px, py = _rot(p.pos[0], p.pos[1], yaw)
            out.append(Primitive(p.type, p.size, p.rgba, p.label, (px + x, py + y, p.pos[2]),
                                 yaw + p.yaw, group=group, role=role))
    return out


def _water_tower(lab: int) -> list[Primitive]:
    parts = [Primitive("cylinder", (1.2, 9.5), GREY, lab, (0, 0, 9.5)),
             Primitive("sphere", (5.0,), RED, lab, (0, 0, 24.0)),
             Primitive("cylinder", (5.4, 0.25), GREY, lab, (0, 0, 20.2))]
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        parts.append(Primitive("capsule", (0.35,), GREY, lab,
                               fromto=(4.2 * sx, 4.2 * sy, 0.0, 2.6 * sx, 2.6 * sy, 20.0)))
    return parts


def _library(lab: int) -> list[Primitive]:
    parts = [Primitive("box", (14.0, 9.0, 5.0), BRICK, lab, (0, 0, 5.0)),
             Primitive("box", (14.6, 9.6, 0.4), WHITE, lab, (0, 0, 10.2)),
             Primitive("sphere", (6.0,), PATINA, lab, (0, 0, 10.2)),
             Primitive("box", (8.0, 2.2, 0.6), WHITE, lab, (0, -10.6, 8.6))]
    for i in range(6):
        parts.append(Primitive("cylinder", (0.5, 4.0), WHITE, lab, (-6.5 + 2.6 * i, -11.8, 4.0)))
    return parts


def _radio_mast(lab: int) -> list[Primitive]:
    parts = [Primitive("box", (1.8, 1.4, 1.3), GREY, lab, (2.6, 0, 1.3))]
    for i in range(8):
        parts.append(Primitive("box", (0.6, 0.6, 2.5), RED if i % 2 == 0 else WHITE, lab, (0, 0, 2.5 + 5.0 * i)))
    parts.append(Primitive("sphere", (0.9,), RED, lab, (0, 0, 40.4)))
    return parts


def _statue(lab: int) -> list[Primitive]:
    return [Primitive("box", (1.8, 1.8, 1.5), STONE, lab, (0, 0, 1.5)),
            Primitive("capsule", (0.75, 1.3), BRONZE, lab, (0, 0, 5.1)),
            Primitive("capsule", (0.45,), BRONZE, lab, fromto=(-0.35, 0, 3.0, -0.35, 0, 4.2)),
            Primitive("capsule", (0.45,), BRONZE, lab, fromto=(0.35, 0, 3.0, 0.35, 0, 4.2)),
            Primitive("sphere", (0.65,), BRONZE, lab, (0, 0, 7.6)),
            Primitive("capsule", (0.28,), BRONZE, lab, fromto=(0.7, 0, 6.2, 1.3, 0, 8.9)),
            Primitive("capsule", (0.28,), PATINA, lab, fromto=(-0.7, 0, 6.2, -1.0, 0, 4.4))]


_BUILDERS = {"water_tower": _water_tower, "library": _library, "radio_mast": _radio_mast, "statue": _statue}


def target_primitives(kind: str, x: float, y: float, yaw: float, group: int) -> list[Primitive]:
    """The target structure of `kind` with its footprint centre at (x, y)."""
    k = TARGET_KINDS[kind]
    return _place(_BUILDERS[kind](k.label), x, y, yaw, group, "target" if group != GROUP_WORLD else "landmark")


def distractor_primitives(rng: random.Random, x: float, y: float) -> tuple[list[Primitive], float]:
    """A small object in a target's colours but not its shape; returns (parts, footprint radius)."""
    lab = LABEL["distractor"]
    choice = rng.randrange(5)
    yaw = rng.uniform(0, math.pi)
    if choice == 0:  # red ball on a pole: water-tower colours, a tenth of its size
        h = rng.uniform(2.5, 5.0)
        r = rng.uniform(0.8, 1.6)
        parts = [Primitive("cylinder", (0.15, h / 2), GREY, lab, (0, 0, h / 2)),
                 Primitive("sphere", (r,), RED, lab, (0, 0, h + r * 0.8))]
        radius = r
    elif choice == 1:  # short striped pole: radio-mast colours
        n = rng.randint(2, 3)
        parts = [Primitive("cylinder", (0.25, 1.0), RED if i % 2 == 0 else WHITE, lab, (0, 0, 1.0 + 2.0 * i))
                 for i in range(n)]
        radius = 0.5
    elif choice == 2:  # brick kiosk with a green roof: library colours
        hx, hy = rng.uniform(1.5, 3.0), rng.uniform(1.5, 2.5)
        parts = [Primitive("box", (hx, hy, 1.4), BRICK, lab, (0, 0, 1.4)),
                 Primitive("box", (hx + 0.3, hy + 0.3, 0.2), PATINA, lab, (0, 0, 3.0))]
        radius = math.hypot(hx, hy)
    elif choice == 3:  # bronze bollard figure without pedestal: statue colours
        parts = [Primitive("capsule", (0.5, 0.8), BRONZE, lab, (0, 0, 1.3)),
                 Primitive("sphere", (0.4,), BRONZE, lab, (0, 0, 2.6))]
        radius = 0.6
    else:  # red silo
        r, h = rng.uniform(1.2, 2.2), rng.uniform(2.0, 4.0)
        parts = [Primitive("cylinder", (r, h / 2), RED, lab, (0, 0, h / 2)),
                 Primitive("sphere", (r,), GREY, lab, (0, 0, h))]
        radius = r
    return _place(parts, x, y, yaw, GROUP_WORLD, "distractor"), radius
