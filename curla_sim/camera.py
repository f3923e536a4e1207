"""The cameras: the dashboard camera the agent sees, its segmentation mask and a chase view.

Rendering only reads the PyBullet scene, so the cameras take the ego pose as arguments
instead of reading the ego themselves: what they draw never feeds back into the physics or
the next observation.
"""

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import pybullet as pb


class SegClass(IntEnum):
    """Classes of the segmentation mask (the VAE's optional reconstruction target)."""

    SKY = 0
    GRASS = 1
    ROAD = 2
    MARKING = 3
    VEHICLE = 4
    EGO = 5


@dataclass(frozen=True)
class CameraConfig:
    """The dashboard camera of the reference setup (CARLA RGB camera at x 1.6 m, z 1.7 m)."""

    width: int = 160
    """Image width, px (the paper: 160x80)."""
    height: int = 80
    """Image height, px."""
    forward: float = 1.6
    """Mount point ahead of the car's centre, m."""
    up: float = 1.7
    """Mount height above the road, m."""
    pitch_deg: float = -8.0
    """Downward tilt, degrees (negative looks down), so the road fills the lower image."""
    fov_deg: float = 90.0
    """Horizontal field of view, degrees (CARLA's default)."""
    far: float = 250.0
    """Far clipping plane, m."""

    @property
    def vertical_fov_deg(self) -> float:
        """Vertical field of view, degrees (PyBullet's projection takes this one)."""
        half = math.radians(self.fov_deg) / 2.0
        return math.degrees(2.0 * math.atan(math.tan(half) * self.height / self.width))


class Cameras:
    """The world's TinyRenderer views; `call` is PyBullet bound to the world's client."""

    def __init__(self, call: Callable, cam: CameraConfig, segmentation: bool,
                 seg_lut: np.ndarray):
        self._call = call
        self._cam = cam
        self._segmentation = segmentation
        self._seg_lut = seg_lut
        # The dashboard intrinsics never change, so the projection is computed once.
        self._projection = call(
            pb.computeProjectionMatrixFOV, cam.vertical_fov_deg, cam.width / cam.height, 0.1,
            cam.far,
        )

    def dashboard(self, x: float, y: float, yaw: float):
        """(rgb, segmentation or None) of the dashboard camera of an ego at (x, y, yaw)."""
        cam = self._cam
        c, s = math.cos(yaw), math.sin(yaw)
        eye = [x + cam.forward * c, y + cam.forward * s, cam.up]
        pitch = math.radians(cam.pitch_deg)
        target = [eye[0] + c * math.cos(pitch), eye[1] + s * math.cos(pitch),
                  eye[2] + math.sin(pitch)]
        return self._render(cam.width, cam.height, eye, target, self._projection,
                            self._segmentation)

    def chase(self, x: float, y: float, yaw: float, width: int, height: int) -> np.ndarray:
        """Rgb of a view from behind and above an ego at (x, y, yaw), for videos."""
        c, s = math.cos(yaw), math.sin(yaw)
        eye = [x - 9.0 * c, y - 9.0 * s, 4.0]
        target = [x + 6.0 * c, y + 6.0 * s, 1.0]
        proj = pb.computeProjectionMatrixFOV(50.0, width / height, 0.1, 400.0)
        return self._render(width, height, eye, target, proj, False)[0]

    def _render(self, width, height, eye, target, projection, segmentation: bool):
        view = pb.computeViewMatrix(eye, target, [0, 0, 1])
        flags = 0 if segmentation else pb.ER_NO_SEGMENTATION_MASK
        _, _, rgba, _, seg = self._call(
            pb.getCameraImage, width, height, view, projection, renderer=pb.ER_TINY_RENDERER,
            flags=flags, shadow=0,
        )
        rgb = np.ascontiguousarray(np.asarray(rgba, np.uint8).reshape(height, width, 4)[..., :3])
        if not segmentation:
            return rgb, None
        lut = self._seg_lut
        # The low 24 bits are the body id (the high bits the link). The background (-1)
        # masks to 2**24 - 1, which the clip sends to the table's last entry, SKY.
        ids = np.asarray(seg, np.int64).reshape(height, width) & ((1 << 24) - 1)
        return rgb, lut[np.minimum(ids, len(lut) - 1)]
