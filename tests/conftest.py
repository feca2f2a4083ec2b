"""Test-wide settings: offscreen rendering through EGL (no display on CI machines)."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
