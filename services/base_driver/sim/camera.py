"""Headless RGB + metric depth (+ segmentation) from MuJoCo in one pass (research/simulator.md).

One `mjr_render` + one `mjr_readPixels(rgb, depth)` per frame (MuJoCo's `Renderer` does two
passes); the raw reversed-Z depth is linearised with d = n f / (n + z (f - n)); pixels with no
return (z <= 0: nothing within the far plane) get depth inf and a sky gradient. Segmentation is a
second pass with mjRND_SEGMENT | mjRND_IDCOLOR whose colours decode to scene-geom indices.

A GL context is current in the thread that made it: create and use a Renderer in ONE thread.
"""

from __future__ import annotations

import os
import threading

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from services.base_driver.sim.config import CameraConfig


def _sky(cam: CameraConfig, pitch_deg: float) -> np.ndarray:
    """(H, W, 3) sky: horizon colour at the horizon row, top colour at the image top."""
    h, w = cam.height, cam.width
    f = (h / 2) / np.tan(np.radians(cam.effective_vfov_deg) / 2)
    horizon = h / 2 - f * np.tan(np.radians(pitch_deg))  # pitch down (positive) raises the horizon
    rows = np.arange(h, dtype=np.float32)
    t = np.clip((horizon - rows) / max(horizon, 1.0), 0.0, 1.0)[:, None]
    top, hor = np.array(cam.sky_top_rgb, np.float32), np.array(cam.sky_horizon_rgb, np.float32)
    col = (hor * (1 - t) + top * t).astype(np.uint8)
    return np.repeat(col[:, None, :], w, axis=1)


class Renderer:
    """Offscreen renderer for one named camera of one model."""

    def __init__(self, model: mujoco.MjModel, camera: str, cam_cfg: CameraConfig, geom_labels: np.ndarray,
                 pitch_deg: float = 0.0) -> None:
        self.m = model
        self.w, self.h = cam_cfg.width, cam_cfg.height
        self.thread = threading.get_ident()
        self.gl = mujoco.GLContext(self.w, self.h)
        self.gl.make_current()
        self.ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.ctx)
        self.ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR  # raw reversed-Z: 1 near, 0 far
        self.scn = mujoco.MjvScene(model, maxgeom=model.ngeom + 64)
        self.opt = mujoco.MjvOption()
        self.pert = mujoco.MjvPerturb()
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.cam.fixedcamid = model.camera(camera).id
        self.rect = mujoco.MjrRect(0, 0, self.w, self.h)
        self._rgb = np.empty((self.h, self.w, 3), np.uint8)
        self._z = np.empty((self.h, self.w), np.float32)
        self._near = model.vis.map.znear * model.stat.extent
        self._far = model.vis.map.zfar * model.stat.extent
        self._sky = _sky(cam_cfg, pitch_deg)
        self._geom_labels = np.asarray(geom_labels, np.uint8)
        self._closed = False

    def _check_thread(self) -> None:
        if threading.get_ident() != self.thread:
            raise RuntimeError("the MuJoCo GL context belongs to the thread that created the Renderer")

    def _draw(self, data: mujoco.MjData, segment: bool) -> None:
        mujoco.mjv_updateScene(self.m, data, self.opt, self.pert, self.cam, mujoco.mjtCatBit.mjCAT_ALL, self.scn)
        self.scn.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0   # the skybox would write depth ~205 m
        self.scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = int(segment)
        self.scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = int(segment)
        mujoco.mjr_render(self.rect, self.scn, self.ctx)

    def render(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """-> rgb (H, W, 3) uint8, depth (H, W) float32 metres along the optical axis (inf: sky)."""
        self._check_thread()
        self.gl.make_current()
        self._draw(data, segment=False)
        mujoco.mjr_readPixels(self._rgb, self._z, self.rect, self.ctx)
        z = self._z[::-1]                                   # GL rows are bottom-up
        n, f = self._near, self._far
        sky = z <= 0.0
        with np.errstate(divide="ignore"):
            depth = (n * f / (n + z.astype(np.float64) * (f - n))).astype(np.float32)
        depth[sky] = np.inf
        rgb = self._rgb[::-1].copy()
        rgb[sky] = self._sky[sky]
        return rgb, depth

    def segment(self, data: mujoco.MjData) -> np.ndarray:
        """-> labels (H, W) uint8: the class of the geom seen at each pixel, 0 (sky) for none."""
        self._check_thread()
        self.gl.make_current()
        self._draw(data, segment=True)
        mujoco.mjr_readPixels(self._rgb, None, self.rect, self.ctx)
        img = self._rgb[::-1]
        if self.scn.ngeom < 255:  # ids fit the red channel: skip the 3-channel decode
            ids = img[:, :, 0]
        else:
            ids = (img[:, :, 0].astype(np.int32) | (img[:, :, 1].astype(np.int32) << 8)
                   | (img[:, :, 2].astype(np.int32) << 16))
        lut = np.zeros(self.scn.ngeom + 1, np.uint8)
        for i in range(self.scn.ngeom):
            g = self.scn.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and 0 <= g.objid < len(self._geom_labels):
                lut[i + 1] = self._geom_labels[g.objid]
        return lut[np.clip(ids, 0, self.scn.ngeom)]

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.gl.make_current()
            self.ctx.free()
        finally:
            self.gl.free()
