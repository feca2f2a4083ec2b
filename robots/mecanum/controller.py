"""Pose tracking for mecanum robots, vectorized over robots: world pose error -> body twist,
with speed and acceleration limits. The fleet's cell tracker builds on this; the robot's
tests use it to drive both fidelity levels the same way."""

from __future__ import annotations

import numpy as np
from numba import njit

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
        twists, within the same speed and acceleration limits: the velocity capped at the
        top speed and turned into the body frame, the turn rate proportional to the heading
        error (capped); the change from the last twist at most the acceleration limits times
        `dt`, linear as a vector in the body frame, angular on its own. One compiled loop
        (`_track`); `yaw` one heading for all or one per robot."""
        g = self.gains
        target = np.asarray(yaw, dtype=np.float64).reshape(-1)
        if target.shape[0] not in (1, len(poses)):
            raise ValueError(f"yaw: expected one heading or {len(poses)}, got {target.shape[0]}")
        self.twist = _track(np.ascontiguousarray(velocity, dtype=np.float64), target,
                            poses[:, 2], self.twist, g.max_linear_speed, g.heading_gain,
                            g.max_angular_speed, g.max_linear_acceleration * dt,
                            g.max_angular_acceleration * dt)
        return self.twist.copy()


@njit(cache=True)
def _track(v, target, heading, last, max_speed, heading_gain, max_rate, max_dv, max_dw):
    """`PoseController.track` per robot: the same operations in the same order as its array
    form (heading error wrapped as `wrap_angle` does, norm, cap, clip, body frame,
    acceleration limits), so the same twists bit for bit."""
    n = v.shape[0]
    out = np.empty((n, 3))
    two_pi = 2 * np.pi
    for r in range(n):
        yaw = target[0] if target.shape[0] == 1 else target[r]
        error = (yaw - heading[r] + np.pi) % two_pi - np.pi
        c, s = np.cos(heading[r]), np.sin(heading[r])
        vx, vy = v[r, 0], v[r, 1]
        scale = min(1.0, max_speed / max(np.sqrt(vx * vx + vy * vy), 1e-12))
        vx, vy = vx * scale, vy * scale
        wz = min(max(heading_gain * error, -max_rate), max_rate)
        bx, by = c * vx + s * vy, -s * vx + c * vy
        dx, dy = bx - last[r, 0], by - last[r, 1]
        step = min(1.0, max_dv / max(np.sqrt(dx * dx + dy * dy), 1e-12))
        dw = min(max(wz - last[r, 2], -max_dw), max_dw)
        out[r, 0], out[r, 1] = last[r, 0] + dx * step, last[r, 1] + dy * step
        out[r, 2] = last[r, 2] + dw
    return out
