"""Pinhole camera model of a MuJoCo camera, for projecting world points to pixels.

Pixel convention (the same as a mask centroid computed from row/column indices): ``x`` is the
column, ``y`` the row, the image's top-left pixel *centre* is (0, 0), so the principal point of
an H x W image is ((W - 1) / 2, (H - 1) / 2). MuJoCo's ``fovy`` is the vertical field of view and
pixels are square, so fx = fy = (H / 2) / tan(fovy / 2).

Extrinsics use the OpenCV camera frame (x right, y down, z forward): ``p_cam = R @ p_world + t``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics K (3, 3), world-to-camera rotation R (3, 3) and translation t (3,)."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    height: int
    width: int
    name: str = ""

    @classmethod
    def from_mujoco(
        cls, model: Any, data: Any, camera: str, height: int, width: int
    ) -> PinholeCamera:
        """Build from a camera's ``fovy`` and its current pose (call after ``mj_forward``)."""
        cam = model.camera(camera)
        fovy = math.radians(float(model.cam_fovy[cam.id]))
        f = 0.5 * height / math.tan(0.5 * fovy)
        K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
        # MuJoCo camera axes (columns of cam_xmat): x right, y up, z backwards.
        axes = np.asarray(data.cam_xmat[cam.id]).reshape(3, 3)
        R = (axes * np.array([1.0, -1.0, -1.0])).T  # rows: OpenCV x, y, z axes in world
        t = -R @ np.asarray(data.cam_xpos[cam.id])
        return cls(K, R, t, int(height), int(width), camera)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points.

        Args:
            points: (..., 3) world coordinates, metres.

        Returns:
            uv: (..., 2) pixel coordinates (x = column, y = row).
            visible: (...,) bool, in front of the camera and inside the image.
        """
        p = np.asarray(points, dtype=float) @ self.R.T + self.t  # (..., 3) camera frame
        z = p[..., 2]
        safe = np.where(z > 1e-6, z, 1e-6)
        u = self.K[0, 0] * p[..., 0] / safe + self.K[0, 2]
        v = self.K[1, 1] * p[..., 1] / safe + self.K[1, 2]
        uv = np.stack([u, v], axis=-1)
        inside = (u >= -0.5) & (u <= self.width - 0.5) & (v >= -0.5) & (v <= self.height - 0.5)
        return uv, (z > 1e-6) & inside

    def to_json(self) -> dict[str, Any]:
        """Intrinsics and extrinsics as plain lists (for ``Episode.meta``)."""
        world_to_cam = np.eye(4)
        world_to_cam[:3, :3] = self.R
        world_to_cam[:3, 3] = self.t
        return {
            "name": self.name,
            "image_size": [self.height, self.width],
            "K": self.K.tolist(),
            "world_to_camera": world_to_cam.tolist(),
            "position": (-self.R.T @ self.t).tolist(),
            "convention": "opencv camera frame; pixel (0, 0) is the centre of the top-left pixel",
        }
