"""T_base_camera from the configured mount: the optical frame (z forward, x right, y down) in base_link.

The same construction as the simulator's camera (shared.geometry.camera_pose_in_base: base_link
axes turned into the optical frame, then tilted), with roll added for a camera mounted askew, so
a mount of the simulator's numbers publishes the simulator's camera/info pose exactly.
"""

from __future__ import annotations

import math

import numpy as np

from services.camera.config import Mount
from shared.geometry import R_BASE_OPTICAL, SE3, quat_from_matrix, quat_from_rpy, quat_to_matrix


def base_camera(mount: Mount) -> SE3:
    """The optical frame's pose in base_link for this mount (pitch down positive, yaw left positive)."""
    R_tilt = quat_to_matrix(quat_from_rpy(math.radians(mount.roll_deg), math.radians(mount.pitch_deg),
                                          math.radians(mount.yaw_deg)))
    return SE3(np.asarray(mount.position_m, dtype=float), quat_from_matrix(R_tilt @ R_BASE_OPTICAL))
