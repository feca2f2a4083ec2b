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


_ACCEPTED = ("", "enable", "enabled", "on", "true", "1", "glfw", "disable", "disabled", "off",
             "false", "0")
ACCEPTED = {"linux": _ACCEPTED + ("glx", "egl", "osmesa"), "win32": _ACCEPTED + ("wgl",),
            "darwin": _ACCEPTED + ("cgl",)}
"""The `MUJOCO_GL` values MuJoCo takes on each platform (`mujoco/rendering/classic/
gl_context.py`, compared lower-cased and stripped); any other makes `import mujoco` fail."""


def gl_value_error() -> str | None:
    """The one-line error for a `MUJOCO_GL` MuJoCo would refuse on this platform, or None."""
    value = os.environ.get("MUJOCO_GL", "")
    platform = "linux" if sys.platform.startswith("linux") else sys.platform
    accepted = ACCEPTED.get(platform)
    if accepted is None or value.lower().strip() in accepted:
        return None
    names = [v for v in accepted if v in ("glfw", "egl", "osmesa", "glx", "wgl", "cgl")]
    return render_error(RuntimeError(f"MuJoCo takes {', '.join(names)} or disable here, not "
                                     f"{value!r}"))


def choose_gl_backend() -> str | None:
    """Set `MUJOCO_GL` for offscreen rendering where it is unset and there is no display;
    returns what MuJoCo will use ('egl', 'osmesa', or None: its own default). A `MUJOCO_GL`
    MuJoCo refuses ends the program here in one line (exit 2): `import mujoco` would
    otherwise fail with a traceback, and nothing of `sigma.fleet` works without it."""
    if os.environ.get("MUJOCO_GL"):
        problem = gl_value_error()
        if problem is not None:
            print(f"error: {problem}", file=sys.stderr)
            raise SystemExit(2)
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
