"""Motive's frame -> the fleet's world frame, at the bridge's edge and nowhere else.

Motive streams Y-up by default (x right, y up, z towards the viewer, right-handed); the fleet's
world is z-up (ARCHITECTURE: x = col * cell, y = (H - 1 - row) * cell). The axis change is a
+90 degree rotation about x: (x, y, z)_Yup -> (x, -z, y)_Zup. A calibration then places the
mocap origin in the grid's world: rotate by `yaw_deg` about z, then add `offset`. A robot's
rigid body may be defined in Motive with its forward axis off the robot's; `yaw_offset_deg`
per robot corrects that.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_S = np.sqrt(0.5)
_Y_UP_TO_Z_UP = np.array([_S, 0.0, 0.0, _S])  # (x, y, z, w): +90 degrees about x


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of (..., 4) quaternions stored (x, y, z, w)."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def yaw_of(q: np.ndarray) -> np.ndarray:
    """Rotation about +z of (..., 4) z-up quaternions (x, y, z, w), radians."""
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def y_up_to_z_up(position: np.ndarray, quaternion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (m, 3) and orientations (m, 4) from Motive's Y-up frame to z-up."""
    p = np.asarray(position, dtype=np.float64)
    pz = np.stack([p[:, 0], -p[:, 2], p[:, 1]], axis=1)
    c = np.broadcast_to(_Y_UP_TO_Z_UP, quaternion.shape)
    qz = quat_mul(quat_mul(c, np.asarray(quaternion, dtype=np.float64)), quat_conj(c))
    return pz, qz


def z_up_to_y_up(position: np.ndarray, quaternion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse (the emulator's side)."""
    p = np.asarray(position, dtype=np.float64)
    py = np.stack([p[:, 0], p[:, 2], -p[:, 1]], axis=1)
    c = np.broadcast_to(_Y_UP_TO_Z_UP, quaternion.shape)
    qy = quat_mul(quat_mul(quat_conj(c), np.asarray(quaternion, dtype=np.float64)), c)
    return py, qy


def yaw_quaternion(yaw: np.ndarray) -> np.ndarray:
    """z-up quaternions (m, 4) of rotations about z."""
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2),
                     np.cos(yaw / 2)], axis=-1)


@dataclass(frozen=True)
class Calibration:
    """Where the mocap frame sits in the grid's world frame."""

    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """World position (m) of the mocap origin, after the axis change."""
    yaw_deg: float = 0.0
    """Rotation (degrees) of the mocap axes about world z."""
    up_axis: str = "y"
    """'y' (Motive's default streaming) or 'z' (Motive set to stream Z-up)."""

    def __post_init__(self) -> None:
        if self.up_axis not in ("y", "z"):
            raise ValueError(f"calibration.up_axis = {self.up_axis!r}: allowed 'y', 'z'")
        if len(self.offset) != 3 or not np.all(np.isfinite(self.offset)):
            raise ValueError(f"calibration.offset = {self.offset!r}: three finite numbers")

    def to_world(self, position: np.ndarray, quaternion: np.ndarray,
                 yaw_offset: np.ndarray | float = 0.0) -> np.ndarray:
        """(m, 3) x, y, yaw in the world frame."""
        if self.up_axis == "y":
            p, q = y_up_to_z_up(position, quaternion)
        else:
            p, q = np.asarray(position, dtype=np.float64), np.asarray(quaternion, np.float64)
        a = np.radians(self.yaw_deg)
        c, s = np.cos(a), np.sin(a)
        x = c * p[:, 0] - s * p[:, 1] + self.offset[0]
        y = s * p[:, 0] + c * p[:, 1] + self.offset[1]
        yaw = yaw_of(q) + a + yaw_offset
        return np.stack([x, y, np.arctan2(np.sin(yaw), np.cos(yaw))], axis=1)

    def to_mocap(self, xyyaw: np.ndarray, z: float = 0.0,
                 yaw_offset: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """World x, y, yaw (m, 3) -> mocap positions and quaternions (the emulator's side)."""
        xyyaw = np.asarray(xyyaw, dtype=np.float64)
        a = np.radians(self.yaw_deg)
        c, s = np.cos(a), np.sin(a)
        dx, dy = xyyaw[:, 0] - self.offset[0], xyyaw[:, 1] - self.offset[1]
        p = np.stack([c * dx + s * dy, -s * dx + c * dy, np.full(len(dx), z - self.offset[2])],
                     axis=1)
        q = yaw_quaternion(xyyaw[:, 2] - a - yaw_offset)
        if self.up_axis == "y":
            return z_up_to_y_up(p, q)
        return p, q
