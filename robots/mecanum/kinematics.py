"""Mecanum kinematics, vectorized over robots. The sign conventions, written down once:

- Body twist (vx, vy, wz): vx forward (+x of the robot), vy to the left (+y), wz
  counter-clockwise seen from above (+z). Wheel order: fl, fr, rl, rr.
- A positive wheel speed (rad/s, about the wheel's +y axis) rolls the robot forward.
- Rollers in an X seen from above: the rollers touching the floor have their axes at +45 deg
  (fl, rr) and -45 deg (fr, rl) from the forward axis, so

    w_fl = (vx - vy - k wz) / r      w_fr = (vx + vy + k wz) / r
    w_rl = (vx + vy - k wz) / r      w_rr = (vx - vy + k wz) / r,     k = lx + ly.
"""

from __future__ import annotations

import functools

import numpy as np

WHEELS = ("fl", "fr", "rl", "rr")


@functools.lru_cache(maxsize=16)
def _matrix(radius: float, lx: float, ly: float) -> np.ndarray:
    k = lx + ly
    m = np.array([[1.0, -1.0, -k],
                  [1.0, 1.0, k],
                  [1.0, 1.0, -k],
                  [1.0, -1.0, k]]) / radius
    m.setflags(write=False)
    return m


@functools.lru_cache(maxsize=16)
def _pinv(radius: float, lx: float, ly: float) -> np.ndarray:
    m = np.linalg.pinv(_matrix(radius, lx, ly))
    m.setflags(write=False)
    return m


def inverse(twist: np.ndarray, radius: float, lx: float, ly: float,
            max_speed: float | None = None) -> np.ndarray:
    """(..., 3) body twists -> (..., 4) wheel speeds. With `max_speed`, a robot whose fastest
    wheel would exceed it has all four wheels scaled down by the same factor, so the motion
    keeps its direction and only slows."""
    wheels = np.asarray(twist, dtype=np.float64) @ _matrix(radius, lx, ly).T
    if max_speed is not None:
        peak = np.abs(wheels).max(axis=-1, keepdims=True)
        wheels = wheels * np.minimum(1.0, max_speed / np.maximum(peak, 1e-12))
    return wheels


def forward(wheels: np.ndarray, radius: float, lx: float, ly: float) -> np.ndarray:
    """(..., 4) wheel speeds -> (..., 3) body twist (least squares; exact for consistent
    wheel speeds)."""
    return np.asarray(wheels, dtype=np.float64) @ _pinv(radius, lx, ly).T


def body_to_world(twist: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(..., 3) body twists at headings `yaw` -> (..., 3) world (vx, vy, wz)."""
    c, s = np.cos(yaw), np.sin(yaw)
    vx, vy, wz = twist[..., 0], twist[..., 1], twist[..., 2]
    return np.stack((c * vx - s * vy, s * vx + c * vy, wz), axis=-1)


def world_to_body(twist: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    vx, vy, wz = twist[..., 0], twist[..., 1], twist[..., 2]
    return np.stack((c * vx + s * vy, -s * vx + c * vy, wz), axis=-1)
