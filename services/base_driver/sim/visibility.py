"""How much of the target a viewpoint sees, by ray sampling (no rendering).

A grid of sample points spans the target's silhouette on the vertical plane through its centre,
facing the viewer. A sample counts as *on the target* when a ray that can only hit the target
(geom group GROUP_TARGET) hits it, and as *visible* when a ray against everything static hits a
target geom first. visible / on-target is the visible fraction: the same quantity as "visible
pixels / pixels the target would cover unoccluded", on a coarse grid, at ~0.3 ms per viewpoint with
mj_multiRay. The scenario generator measures occlusion intervals with it and the simulator reports
it as ground truth, so both always agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from services.base_driver.sim.spec import GROUP_TARGET, GROUP_WORLD

_ALL_STATIC = np.zeros(6, np.uint8)
_ALL_STATIC[[GROUP_WORLD, GROUP_TARGET]] = 1
_TARGET_ONLY = np.zeros(6, np.uint8)
_TARGET_ONLY[GROUP_TARGET] = 1


@dataclass(frozen=True)
class TargetSampler:
    """Sample grid geometry for one target; the points depend on where the viewer stands."""

    center_xy: tuple[float, float]
    radius_m: float
    height_m: float
    n_lateral: int
    n_vertical: int
    min_height_m: float

    def points(self, viewer_xy: np.ndarray) -> np.ndarray:
        """(N, 3) sample points on the plane through the target centre facing the viewer."""
        cx, cy = self.center_xy
        dx, dy = cx - float(viewer_xy[0]), cy - float(viewer_xy[1])
        n = math.hypot(dx, dy) or 1.0
        side = np.array([-dy / n, dx / n, 0.0])
        lat, z = self._grid
        return np.stack([cx + lat * side[0], cy + lat * side[1], z], axis=1)

    @property
    def _grid(self) -> tuple[np.ndarray, np.ndarray]:
        lat = np.linspace(-self.radius_m, self.radius_m, self.n_lateral) if self.n_lateral > 1 else np.zeros(1)
        L, Z = np.meshgrid(lat, np.linspace(self.min_height_m, self.height_m, self.n_vertical))
        return L.ravel(), Z.ravel()


class VisibilityProbe:
    """Casts the sample rays in one model. Not thread-safe (owns scratch buffers)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, sampler: TargetSampler,
                 exclude_body: int = -1) -> None:
        self.m, self.d, self.sampler = model, data, sampler
        self.exclude_body = exclude_body
        n = sampler.n_lateral * sampler.n_vertical
        self._gid = np.zeros(n, np.int32)
        self._dist = np.zeros(n, np.float64)
        self._target_geom = np.array([g == GROUP_TARGET for g in model.geom_group], bool)

    def _cast(self, origin: np.ndarray, dirs: np.ndarray, groups: np.ndarray) -> np.ndarray:
        mujoco.mj_multiRay(self.m, self.d, origin, dirs.ravel(), groups, 1, self.exclude_body,
                           self._gid, self._dist, None, len(dirs), 1e4)
        return self._gid.copy()

    def sample(self, eye: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(points, on_target, visible) boolean masks for a viewer eye position (3,)."""
        eye = np.asarray(eye, dtype=np.float64)
        pts = self.sampler.points(eye[:2])
        dirs = pts - eye
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        alone = self._cast(eye, dirs, _TARGET_ONLY)
        first = self._cast(eye, dirs, _ALL_STATIC)
        on_target = alone >= 0
        visible = on_target & (first >= 0) & self._target_geom[np.maximum(first, 0)]
        return pts, on_target, visible

    def fraction(self, eye: np.ndarray) -> float:
        _, on, vis = self.sample(eye)
        total = int(on.sum())
        return float(vis.sum()) / total if total else 0.0
