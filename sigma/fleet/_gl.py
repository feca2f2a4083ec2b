"""Which OpenGL MuJoCo renders offscreen with, picked before `mujoco` is first imported.

MuJoCo reads `MUJOCO_GL` once, when it is imported, and defaults to GLFW, which needs a display.
On a machine without one (a server, CI, a container) a video or a review render then ends in a
page of `mujoco.FatalError`. Where `MUJOCO_GL` is unset and no display is set, this picks EGL
(GPU or Mesa), else OSMesa (software), whichever library this machine has; a user's own
`MUJOCO_GL` is never changed.
"""

from __future__ import annotations

import ctypes.util
import os
import sys

OFFSCREEN = (("egl", "EGL"), ("osmesa", "OSMesa"))


def choose_gl_backend() -> str | None:
    """Set `MUJOCO_GL` for offscreen rendering where it is unset and there is no display;
    returns what MuJoCo will use ('egl', 'osmesa', or None: its own default)."""
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    if not sys.platform.startswith("linux") or os.environ.get("DISPLAY") or \
            os.environ.get("WAYLAND_DISPLAY"):
        return None
    if "mujoco" in sys.modules:  # too late to choose: MuJoCo has read the variable already
        return None
    for name, library in OFFSCREEN:
        if ctypes.util.find_library(library):
            os.environ["MUJOCO_GL"] = name
            return name
    return None


def render_error(exc: BaseException) -> str:
    """One line for a renderer MuJoCo could not create."""
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    using = os.environ.get("MUJOCO_GL") or "glfw (MuJoCo's default; needs a display)"
    return (f"cannot render offscreen with MUJOCO_GL={using} ({first}); on a machine without "
            f"a display install EGL or OSMesa (libegl1 / libosmesa6) and set MUJOCO_GL=egl or "
            f"MUJOCO_GL=osmesa")
