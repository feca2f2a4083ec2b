"""Pose tracking for mecanum robots, vectorized over robots: world pose error -> body twist,
with speed and acceleration limits. The fleet's cell tracker builds on this; the robot's
tests use it to drive both fidelity levels the same way."""

from __future__ import annotations

import numpy as np

from . import kinematics
from .params import Controller


def wrap_angle(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


class PoseController:
    """Proportional pose control: v = k_p * position error (capped in norm), wz = k_h *
    heading error (capped), each rate-limited by the acceleration limits."""

    def __init__(self, gains: Controller, n: int) -> None:
        self.gains = gains
        self.twist = np.zeros((n, 3))

    def reset(self) -> None:
        self.twist[:] = 0.0

    def __call__(self, poses: np.ndarray, targets: np.ndarray, dt: float) -> np.ndarray:
        """(n, 3) poses and (n, 3) target poses (x, y, yaw) -> (n, 3) body twists."""
        g = self.gains
        v = g.position_gain * (targets[:, :2] - poses[:, :2])
        speed = np.linalg.norm(v, axis=1, keepdims=True)
        v = v * np.minimum(1.0, g.max_linear_speed / np.maximum(speed, 1e-12))
        return self.track(poses, v, targets[:, 2], dt)

    def track(self, poses: np.ndarray, velocity: np.ndarray, yaw: np.ndarray | float,
              dt: float) -> np.ndarray:
        """Follow (n, 2) world velocities while turning to heading `yaw` -> (n, 3) body
        twists, within the same speed and acceleration limits."""
        g = self.gains
        v = np.asarray(velocity, dtype=np.float64)
        speed = np.linalg.norm(v, axis=1, keepdims=True)
        v = v * np.minimum(1.0, g.max_linear_speed / np.maximum(speed, 1e-12))
        wz = np.clip(g.heading_gain * wrap_angle(yaw - poses[:, 2]),
                     -g.max_angular_speed, g.max_angular_speed)
        wanted = kinematics.world_to_body(np.column_stack((v, wz)), poses[:, 2])
        # Acceleration limits, in the body frame: linear as a vector, angular on its own.
        dv = wanted[:, :2] - self.twist[:, :2]
        dv_norm = np.linalg.norm(dv, axis=1, keepdims=True)
        dv = dv * np.minimum(1.0, g.max_linear_acceleration * dt / np.maximum(dv_norm, 1e-12))
        dw = np.clip(wanted[:, 2] - self.twist[:, 2], -g.max_angular_acceleration * dt,
                     g.max_angular_acceleration * dt)
        self.twist = np.column_stack((self.twist[:, :2] + dv, self.twist[:, 2] + dw))
        return self.twist.copy()
