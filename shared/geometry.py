"""Rigid-body geometry shared by every service.

Frames follow ROS REP-103/105: world `map`/`odom` and body `base_link` are x forward, y left, z up;
the camera optical frame is z forward, x right, y down. Quaternions are (x, y, z, w), as in ROS.
Angles are radians. Keeping one implementation here means the perception bearing, the memory
heading and the planner's frontier angles can never disagree about a sign convention.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Rotation taking optical-frame vectors (z fwd, x right, y down) into base_link (x fwd, y left, z up).
R_BASE_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap to [-pi, pi): the form every heading comparison in the stack assumes."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def angle_diff(a: float, b: float) -> float:
    """Signed smallest difference a - b, wrap-safe."""
    return float(wrap_angle(a - b))


def yaw_of(v: np.ndarray) -> float:
    """Bearing (yaw in the x-y plane) of a world vector."""
    return math.atan2(float(v[1]), float(v[0]))


def unit_from_yaw(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw), math.sin(yaw), 0.0])


# --- quaternions (x, y, z, w) -------------------------------------------------------------------


def quat_normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {q} has no direction")
    return q / n


def quat_from_yaw(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)])


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = quat_normalize(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Shepperd's method: numerically safe for every rotation."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = quat_normalize(np.array(q))
    return q if q[3] >= 0 else -q


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def yaw_from_quat(q: np.ndarray) -> float:
    x, y, z, w = quat_normalize(q)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


# --- poses --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SE2:
    """Planar pose: what the planner and the skid-steer base reason in."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def compose(self, other: SE2) -> SE2:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return SE2(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            float(wrap_angle(self.yaw + other.yaw)),
        )

    def inverse(self) -> SE2:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return SE2(-c * self.x - s * self.y, s * self.x - c * self.y, float(wrap_angle(-self.yaw)))

    def apply(self, pts: np.ndarray) -> np.ndarray:
        """Transform (N, 2) points from this pose's frame into its parent frame."""
        pts = np.asarray(pts, dtype=float)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        R = np.array([[c, -s], [s, c]])
        return pts @ R.T + np.array([self.x, self.y])

    def to_se3(self, z: float = 0.0) -> SE3:
        return SE3(np.array([self.x, self.y, z]), quat_from_yaw(self.yaw))


@dataclass(frozen=True)
class SE3:
    """Full pose: translation (3,) and unit quaternion (x, y, z, w) of a child frame in a parent."""

    t: np.ndarray
    q: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", np.asarray(self.t, dtype=float).reshape(3))
        object.__setattr__(self, "q", quat_normalize(self.q))

    @staticmethod
    def identity() -> SE3:
        return SE3(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))

    @staticmethod
    def from_matrix(T: np.ndarray) -> SE3:
        return SE3(T[:3, 3], quat_from_matrix(T[:3, :3]))

    @property
    def R(self) -> np.ndarray:
        return quat_to_matrix(self.q)

    def matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.t
        return T

    def compose(self, other: SE3) -> SE3:
        return SE3(self.R @ other.t + self.t, quat_multiply(self.q, other.q))

    def inverse(self) -> SE3:
        Rt = self.R.T
        return SE3(-Rt @ self.t, np.array([-self.q[0], -self.q[1], -self.q[2], self.q[3]]))

    def apply(self, pts: np.ndarray) -> np.ndarray:
        """Transform (N, 3) or (3,) points into the parent frame."""
        return np.asarray(pts, dtype=float) @ self.R.T + self.t

    def rotate(self, v: np.ndarray) -> np.ndarray:
        return np.asarray(v, dtype=float) @ self.R.T

    @property
    def yaw(self) -> float:
        return yaw_from_quat(self.q)

    def to_se2(self) -> SE2:
        return SE2(float(self.t[0]), float(self.t[1]), self.yaw)


# --- camera -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics. Directions come from K^-1, never from a per-column linear guess."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera size {self.width}x{self.height} must be positive")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths fx={self.fx}, fy={self.fy} must be positive")

    @staticmethod
    def from_fov(width: int, height: int, hfov_deg: float) -> CameraIntrinsics:
        """Square pixels, principal point at the image centre, horizontal field of view given."""
        if not 1.0 <= hfov_deg < 179.0:
            raise ValueError(f"hfov_deg={hfov_deg} outside [1, 179)")
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return CameraIntrinsics(width, height, f, f, width / 2.0, height / 2.0)

    @staticmethod
    def from_vfov(width: int, height: int, vfov_deg: float) -> CameraIntrinsics:
        if not 1.0 <= vfov_deg < 179.0:
            raise ValueError(f"vfov_deg={vfov_deg} outside [1, 179)")
        f = (height / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
        return CameraIntrinsics(width, height, f, f, width / 2.0, height / 2.0)

    @staticmethod
    def from_matrix(K: np.ndarray, width: int, height: int) -> CameraIntrinsics:
        K = np.asarray(K, dtype=float).reshape(3, 3)
        return CameraIntrinsics(width, height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hfov(self) -> float:
        return 2.0 * math.atan2(self.width / 2.0, self.fx)

    def pixel_to_ray(self, u: float | np.ndarray, v: float | np.ndarray) -> np.ndarray:
        """Unit ray(s) in the optical frame: normalize(K^-1 [u, v, 1])."""
        u = np.asarray(u, dtype=float)
        v = np.asarray(v, dtype=float)
        rays = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], axis=-1)
        return rays / np.linalg.norm(rays, axis=-1, keepdims=True)

    def bearing_of_pixel(self, u: float, v: float) -> float:
        """Camera-frame bearing, positive to the left (REP-103 yaw about the camera's up axis)."""
        ray = R_BASE_OPTICAL @ self.pixel_to_ray(u, v)
        return math.atan2(ray[1], ray[0])


def camera_pose_in_base(position: tuple[float, float, float], pitch_deg: float = 0.0, yaw_deg: float = 0.0) -> SE3:
    """Optical-frame pose in base_link for a camera at `position`, tilted down by `pitch_deg`."""
    R_tilt = quat_to_matrix(quat_from_rpy(0.0, math.radians(pitch_deg), math.radians(yaw_deg)))
    return SE3(np.asarray(position, dtype=float), quat_from_matrix(R_tilt @ R_BASE_OPTICAL))


def world_ray(K: CameraIntrinsics, T_base_cam: SE3, T_world_base: SE3, u: float, v: float) -> np.ndarray:
    """d = R_wc * normalize(K^-1 p~): the paper's direction equation (method §3), as a unit vector."""
    R_wc = T_world_base.R @ T_base_cam.R
    d = R_wc @ K.pixel_to_ray(u, v)
    return d / np.linalg.norm(d)
