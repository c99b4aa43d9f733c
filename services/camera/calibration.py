"""An RGB camera's calibration: read it from OpenCV's files, fit it to the capture size, undistort.

- `load_calibration(path)`: the YAML or JSON that `cv2.FileStorage` writes around `cv2.calibrateCamera`'s
  output (camera_matrix / distortion_coefficients as !!opencv-matrix, image_width / image_height),
  and the ROS camera_calibration YAML (the same names with {rows, cols, data} maps; its
  distortion_model must be plumb_bob or rational_polynomial, a fisheye is refused). Read through
  cv2.FileStorage, so whatever OpenCV writes, OpenCV reads; a file that lacks a field names it.
- `Calibration.scaled_to(w, h)`: a calibration made at 1280x720 used at 640x360 (same aspect) scales K;
  another aspect is refused (the crop is unknown).
- `Undistorter`: precomputed remap tables to a pinhole image whose K is getOptimalNewCameraMatrix's,
  so perception's pinhole rays hold for every pixel. Without undistortion the calibrated K is
  published as it is (sound only for a lens with little distortion).
- `ideal_pinhole(w, h, hfov)`: no calibration at all: square pixels, centred, from the nominal FOV.

Pure: numpy in, numpy out.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from services.camera.frames import SourceError
from shared.geometry import CameraIntrinsics

_K_NAMES = ("camera_matrix", "cameraMatrix", "K", "intrinsics")
_D_NAMES = ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D", "distortion")
_ROS_MODELS = {"plumb_bob": 5, "rational_polynomial": 8}  # ROS distortion_model: OpenCV's order, this many


@dataclass(frozen=True)
class Calibration:
    width: int
    height: int
    K: np.ndarray      # (3, 3) float64
    dist: np.ndarray   # (N,) float64, OpenCV's order (k1, k2, p1, p2[, k3[, k4, k5, k6]])

    def scaled_to(self, width: int, height: int) -> Calibration:
        """The calibration for frames of width x height (same aspect ratio; distortion is unitless)."""
        if (width, height) == (self.width, self.height):
            return self
        sx, sy = width / self.width, height / self.height
        if abs(sx - sy) > 1e-3 * max(sx, sy):
            raise SourceError(f"calibration is for {self.width}x{self.height}, frames are {width}x{height}: "
                              f"another aspect ratio (recalibrate at this size)", "bad_config")
        K = self.K.copy()
        K[0, :] *= sx
        K[1, :] *= sy
        # Pixel centres: OpenCV's cx is in pixel units of the corner-origin convention; scaling about
        # the corner (x' = s x) is exact for it.
        return Calibration(width, height, K, self.dist)


def _read_matrix(fs: cv2.FileStorage, names: tuple[str, ...], what: str, path: Path) -> np.ndarray:
    for name in names:
        node = fs.getNode(name)
        if node.empty() or node.isNone():
            continue
        if node.isMap():  # the ROS layout: {rows, cols, data}
            data = node.getNode("data")
            if data.empty() or not data.isSeq():
                raise SourceError(f"calibration {path}: {name} has no data list", "bad_config")
            values = [data.at(i).real() for i in range(data.size())]
            rows = int(node.getNode("rows").real()) if not node.getNode("rows").empty() else 1
            if rows < 1 or len(values) % rows:  # reshape's ValueError ended the capture thread (found in review)
                raise SourceError(f"calibration {path}: {name} says rows: {rows} for {len(values)} values",
                                  "bad_config")
            return np.asarray(values, np.float64).reshape(rows, -1)
        if node.isSeq():  # plain JSON/YAML lists, flat or nested
            flat = []
            for i in range(node.size()):
                item = node.at(i)
                if item.isSeq():
                    flat.append([item.at(j).real() for j in range(item.size())])
                else:
                    flat.append(item.real())
            return np.asarray(flat, np.float64)
        mat = node.mat()
        if mat is not None:
            return np.asarray(mat, np.float64)
    raise SourceError(f"calibration {path}: no {what} (looked for {', '.join(names)})", "bad_config")


def _read_int(fs: cv2.FileStorage, names: tuple[str, ...]) -> int | None:
    for name in names:
        node = fs.getNode(name)
        if not node.empty() and not node.isNone():
            return int(node.real())
    return None


def load_calibration(path: str | Path) -> Calibration:
    """Read an OpenCV (or ROS) calibration file; SourceError naming the file and the missing field."""
    p = Path(path)
    if not p.is_file():
        raise SourceError(f"calibration file {p} does not exist", "bad_config")
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise SourceError(f"calibration {p}: not an OpenCV YAML/JSON file ({str(exc).strip()[:100]})",
                          "bad_config") from None
    try:
        if not fs.isOpened():
            raise SourceError(f"calibration {p}: not an OpenCV YAML/JSON file", "bad_config")
        K = _read_matrix(fs, _K_NAMES, "camera matrix", p)
        D = _read_matrix(fs, _D_NAMES, "distortion coefficients", p).ravel()
        w = _read_int(fs, ("image_width", "width"))
        h = _read_int(fs, ("image_height", "height"))
        model_node = fs.getNode("distortion_model")
        model = model_node.string() if not model_node.empty() and model_node.isString() else None
    finally:
        fs.release()
    if model is not None and _ROS_MODELS.get(model) != D.size:
        # ROS's equidistant (fisheye) k1..k4 read as OpenCV's k1, k2, p1, p2 undistorted wrongly and
        # silently (found in review): only the models OpenCV's pinhole undistortion implements pass.
        raise SourceError(f"calibration {p}: distortion_model {model!r} with {D.size} coefficients is not "
                          f"supported (the pinhole models: plumb_bob with 5, rational_polynomial with 8)",
                          "bad_config")
    if K.size != 9:
        raise SourceError(f"calibration {p}: camera matrix has {K.size} values, not 9", "bad_config")
    K = K.reshape(3, 3)
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise SourceError(f"calibration {p}: camera matrix needs finite, positive focal lengths", "bad_config")
    if D.size not in (4, 5, 8, 12, 14) or not np.isfinite(D).all():
        raise SourceError(f"calibration {p}: {D.size} distortion coefficients (OpenCV takes 4, 5, 8, 12 or 14)",
                          "bad_config")
    if w is None or h is None or w < 1 or h < 1:
        raise SourceError(f"calibration {p}: no image_width/image_height (the size it was made at)", "bad_config")
    return Calibration(w, h, K, D)


def ideal_pinhole(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """K of an undistorted camera with square pixels, centred, of the given horizontal FOV: the
    simulator's own construction (CameraIntrinsics.from_fov), so both publish the same K."""
    return np.asarray(CameraIntrinsics.from_fov(width, height, hfov_deg).K, np.float64)


class Undistorter:
    """Remap tables for one calibration at one size: frames in, pinhole frames (and their K) out."""

    def __init__(self, cal: Calibration, alpha: float = 0.0) -> None:
        size = (cal.width, cal.height)
        newK, _roi = cv2.getOptimalNewCameraMatrix(cal.K, cal.dist, size, alpha, size)
        self.K = np.asarray(newK, np.float64)
        self.size = size
        self._mx, self._my = cv2.initUndistortRectifyMap(cal.K, cal.dist, None, self.K, size, cv2.CV_16SC2)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        if image.shape[1::-1] != self.size:
            raise ValueError(f"frame is {image.shape[1]}x{image.shape[0]}, the undistorter is for "
                             f"{self.size[0]}x{self.size[1]}")
        return cv2.remap(image, self._mx, self._my, cv2.INTER_LINEAR)
