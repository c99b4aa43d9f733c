"""The world geometry an episode is scored and drawn against: top-down footprints of a simulated
world, the target's polygons, and a point's distance to them. It owns that geometry; the episode
runner (its success radius) and the trajectory plot use it, and it imports neither."""

from __future__ import annotations

import math

import numpy as np


def _circle(cx: float, cy: float, r: float, n: int = 24) -> np.ndarray:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1)


def _box(cx: float, cy: float, hx: float, hy: float, yaw: float) -> np.ndarray:
    corners = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    c, s = math.cos(yaw), math.sin(yaw)
    return corners @ np.array([[c, s], [-s, c]]) + np.array([cx, cy])


def _segment(x0: float, y0: float, x1: float, y1: float, r: float) -> np.ndarray:
    length = math.hypot(x1 - x0, y1 - y0)
    yaw = math.atan2(y1 - y0, x1 - x0)
    return _box((x0 + x1) / 2, (y0 + y1) / 2, length / 2 + r, r, yaw)


def footprints(world) -> list[tuple[np.ndarray, str]]:
    """(polygon (N, 2), kind) for every primitive of a WorldSpec, kind from its class label, except
    the scenario's gates (role "gate"): they carry a building or billboard label for the camera,
    but a plot must tell the occluder the robot drives through apart from a building."""
    from services.base_driver.sim import CLASS_NAMES, TARGET_KINDS

    target_labels = {k.label for k in TARGET_KINDS.values()}
    out = []
    for p in world.primitives:
        name = CLASS_NAMES[p.label] if p.label < len(CLASS_NAMES) else "other"
        if name in ("sky", "ground", "robot"):
            continue
        kind = "target" if p.label in target_labels else "gate" if p.role == "gate" else name
        if p.fromto is not None:
            x0, y0, _, x1, y1, _ = p.fromto
            poly = _segment(x0, y0, x1, y1, p.size[0])
        elif p.type == "box":
            poly = _box(p.pos[0], p.pos[1], p.size[0], p.size[1], p.yaw)
        else:
            poly = _circle(p.pos[0], p.pos[1], p.size[0])
        out.append((poly, kind))
    return out


def target_polygons(world) -> list[np.ndarray]:
    """Footprints of the episode target's own parts (not distractors in its colours)."""
    from services.base_driver.sim import TARGET_KINDS

    label = TARGET_KINDS[world.target_kind].label
    return [poly for (poly, _), p in zip(footprints_with_labels(world), world.primitives, strict=True)
            if p.label == label]


def footprints_with_labels(world) -> list[tuple[np.ndarray, str]]:
    """Like footprints(), one entry per primitive in order (ground and sky included)."""
    out = []
    for p in world.primitives:
        if p.fromto is not None:
            x0, y0, _, x1, y1, _ = p.fromto
            out.append((_segment(x0, y0, x1, y1, p.size[0]), str(p.label)))
        elif p.type == "box":
            out.append((_box(p.pos[0], p.pos[1], p.size[0], p.size[1], p.yaw), str(p.label)))
        else:
            out.append((_circle(p.pos[0], p.pos[1], p.size[0]), str(p.label)))
    return out


def distance_to_polygons(x: float, y: float, polygons: list[np.ndarray]) -> float:
    """2D distance from (x, y) to the nearest polygon (0 inside one): "within 5 m of the target"
    means within 5 m of its footprint, so a 40 m library counts from its walls, not its centre."""
    best = math.inf
    pt = np.array([x, y])
    for poly in polygons:
        a = poly
        b = np.roll(poly, -1, axis=0)
        ab = b - a
        t = np.clip(((pt - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
        d = np.linalg.norm(a + t[:, None] * ab - pt, axis=1).min()
        cross = ab[:, 0] * (pt[1] - a[:, 1]) - ab[:, 1] * (pt[0] - a[:, 0])
        inside = (cross >= 0).all() or (cross <= 0).all()  # convex footprints only
        best = min(best, 0.0 if inside else float(d))
    return best
