"""Offscreen video of a run: a top-down plan view, and MuJoCo's perspective view beside it
(`view="both"`); H.264 (yuv420p) mp4 that plays in a browser, encoded by the ffmpeg that
imageio-ffmpeg ships (OpenCV's wheels carry no H.264 encoder).

The plan view alone (`view="plan"`, the fleet's default) is drawn at 800 x 800, where robot
numbers stay legible at 64 robots on a 40 x 40 room, and costs a few ms a frame; MuJoCo's
view is rendered by software GL here (EGL on Mesa, or OSMesa), 20 to 35 ms a frame whatever
its size, which made a 32-robot run with video about 9 times as long as without.

The plan view is drawn, not rendered: walls, each robot's planned path and its numbered goal in
the robot's colour, each robot as its oriented chassis with its number. (Rendered from above,
the walls' tops wash out under the lights and the numbers would have to be projected anyway.)
The perspective view is MuJoCo's, from a camera placed to hold the whole map. The overlay says
the time, the playback speed and how far the fleet is through its plan.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import mujoco
import numpy as np

from sigma.grid.frames import cell_to_world

from ._gl import render_error
from .scenario import VIDEO_VIEWS


@dataclass(frozen=True)
class VideoWorld:
    """What the plan view draws besides the robots."""

    grid: np.ndarray
    """(H, W) map, 1 = obstacle."""
    cell_size: float
    paths: np.ndarray
    """(T, n, 2) planned cells."""
    colors: np.ndarray
    """(n, 3) RGB in [0, 1]."""
    chassis: tuple[float, float]
    """(length, width) metres."""


def perspective_camera(h: int, w: int, cell_size: float, aspect: float = 4 / 3,
                       fovy_deg: float = 45.0, elevation_deg: float = 58.0
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(pos, xyaxes) of a camera south of the map, looking down at `elevation_deg`, at the
    distance where the whole map (walls included) fits the frame."""
    cx, cy = (w - 1) * cell_size / 2, (h - 1) * cell_size / 2
    half_w, half_h = (w / 2 + 0.5) * cell_size, (h / 2 + 0.5) * cell_size
    el = np.radians(elevation_deg)
    tan_v = np.tan(np.radians(fovy_deg) / 2)
    tan_h = tan_v * aspect
    # Vertically the map's depth shows foreshortened by sin(el); its near edge comes closer.
    dist = max(half_w / tan_h + half_h * np.cos(el), (half_h * np.sin(el)) / tan_v
               + half_h * np.cos(el)) * 1.08
    pos = np.array([cx, cy - dist * np.cos(el), dist * np.sin(el)])
    xyaxes = np.array([1.0, 0.0, 0.0, 0.0, np.sin(el), np.cos(el)])
    return pos, xyaxes


class PlanView:
    """The top-down view, drawn with OpenCV in a `size` frame."""

    def __init__(self, world: VideoWorld, size: tuple[int, int]) -> None:
        self.world = world
        h, w = world.grid.shape
        self.size = size
        margin = 10
        self.px = min((size[0] - 2 * margin) / w, (size[1] - 2 * margin - 28) / h)
        self.origin = np.array([(size[0] - w * self.px) / 2, 28 + (size[1] - 28 - h * self.px) / 2])
        self.colors = [tuple(int(255 * c) for c in rgb) for rgb in world.colors]
        self.background = self._static()

    def to_px(self, xy: np.ndarray) -> np.ndarray:
        """World metres (..., 2) -> pixel (u, v) of this view (v down)."""
        h = self.world.grid.shape[0]
        cs = self.world.cell_size
        u = self.origin[0] + (xy[..., 0] / cs + 0.5) * self.px
        v = self.origin[1] + (h - 0.5 - xy[..., 1] / cs) * self.px
        return np.stack((u, v), axis=-1)

    def _static(self) -> np.ndarray:
        world, px = self.world, self.px
        h, w = world.grid.shape
        img = np.full((self.size[1], self.size[0], 3), 250, dtype=np.uint8)
        x0, y0 = self.origin
        cv2.rectangle(img, (int(x0), int(y0)), (int(x0 + w * px), int(y0 + h * px)),
                      (236, 236, 230), -1)
        for r, c in np.argwhere(world.grid == 1):
            cv2.rectangle(img, (int(x0 + c * px), int(y0 + r * px)),
                          (int(x0 + (c + 1) * px) - 1, int(y0 + (r + 1) * px) - 1),
                          (70, 72, 80), -1)
        cv2.rectangle(img, (int(x0), int(y0)), (int(x0 + w * px), int(y0 + h * px)),
                      (40, 40, 45), 2)
        paths = cell_to_world(world.paths, h, world.cell_size)  # (T, n, 2)
        thick = max(1, int(px / 6))
        for i, color in enumerate(self.colors):
            pts = self.to_px(paths[:, i]).astype(np.int32)
            keep = np.concatenate(([True], (np.diff(pts, axis=0) != 0).any(1)))
            cv2.polylines(img, [pts[keep]], False, _tint(color), thick, cv2.LINE_AA)
        font = max(0.25, min(0.45, px / 40))
        for i, color in enumerate(self.colors):
            u, v = self.to_px(paths[-1, i]).astype(int)
            radius = max(3, int(px * 0.42))
            cv2.circle(img, (u, v), radius, color, 1 + thick // 2, cv2.LINE_AA)
            _text(img, str(i), (u, v), font, color)
        return img

    def draw(self, xyyaw: np.ndarray) -> np.ndarray:
        img = self.background.copy()
        length, width = self.world.chassis
        cs = self.world.cell_size
        scale = self.px / cs
        font = max(0.25, min(0.45, self.px / 40))
        centres = self.to_px(xyyaw[:, :2])
        for i, color in enumerate(self.colors):
            (u, v), yaw = centres[i], xyyaw[i, 2]
            box = cv2.boxPoints(((float(u), float(v)), (length * scale, width * scale),
                                 -np.degrees(yaw)))
            cv2.fillConvexPoly(img, box.astype(np.int32), color, cv2.LINE_AA)
            nose = (int(u + 0.45 * length * scale * np.cos(yaw)),
                    int(v - 0.45 * length * scale * np.sin(yaw)))
            cv2.circle(img, nose, max(1, int(self.px / 12)), (255, 255, 255), -1)
            _text(img, str(i), (int(u), int(v)), font, (255, 255, 255), outline=(30, 30, 30))
        return img


def _tint(color: tuple[int, ...]) -> tuple[int, ...]:
    """A lighter shade of a colour, for paths under the robots."""
    return tuple(int(c + 0.45 * (255 - c)) for c in color)


def _text(img: np.ndarray, text: str, centre: tuple[int, int], scale: float,
          color: tuple[int, ...], outline: tuple[int, ...] | None = None) -> None:
    (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    org = (int(centre[0] - tw / 2), int(centre[1] + th / 2))
    if outline is not None:
        cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, outline, 2, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, color, 1, cv2.LINE_AA)


VIEWS = VIDEO_VIEWS
"""What a video shows: the plan view alone, or beside MuJoCo's perspective view."""
PLAN_ONLY_SIZE = (800, 800)
"""The plan view's frame when it is the whole video (both views: `size` each)."""


class VideoWriter:
    def __init__(self, path: str | Path, model: mujoco.MjModel | None,
                 data: mujoco.MjData | None, world: VideoWorld,
                 size: tuple[int, int] = (640, 480), fps: float = 20.0, speed: float = 1.0,
                 view: str = "both") -> None:
        """`speed`: simulated seconds per second of video (1: real time), said in the
        overlay; `view` one of `VIEWS` (`plan` needs no model, no GL). Raises RuntimeError,
        in one line, where MuJoCo cannot render offscreen."""
        if view not in VIEWS:
            raise ValueError(f"video view {view!r}: allowed {list(VIEWS)}")
        self.path = Path(path)
        self.model, self.data = model, data
        self.view = view
        self.size = size if view == "both" else PLAN_ONLY_SIZE
        self.speed = float(speed)
        self.renderer = None
        if view == "both":
            try:
                with warnings.catch_warnings():  # GLFW warns before it fails: one line will do
                    warnings.simplefilter("ignore")
                    self.renderer = mujoco.Renderer(model, height=size[1], width=size[0])
            except Exception as exc:  # noqa: BLE001 - MuJoCo's GL failures have several types
                raise RuntimeError(f"video: {render_error(exc)}") from None
        try:
            import imageio_ffmpeg

            width = 2 * size[0] if view == "both" else self.size[0]
            self._encoder = imageio_ffmpeg.write_frames(
                str(self.path), (width, self.size[1]), fps=fps, codec="libx264",
                # frames go in as YUV 4:2:0, converted here (OpenCV, 0.5 ms): half the bytes
                # down the pipe and no conversion in ffmpeg; 5.0 -> 3.5-3.8 ms an 800 x 800
                # frame, the decoded colours as close to the drawing (1.29 levels on average)
                pix_fmt_in="yuv420p", pix_fmt_out="yuv420p", quality=6, macro_block_size=16,
                ffmpeg_log_level="error",
                # x264's default preset took 13 ms a frame of the plan view, twice veryfast's
                # for the same file size (measured: 300 kB for 150 frames either way)
                output_params=["-preset", "veryfast"])
            self._encoder.send(None)  # start the encoder process
        except BaseException:
            if self.renderer is not None:
                self.renderer.close()
            raise
        self.codec = "h264"
        self.plan_view = PlanView(world, self.size)
        if view == "plan":
            return
        h, w = world.grid.shape
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        pos, xyaxes = perspective_camera(h, w, world.cell_size, size[0] / size[1],
                                         float(model.vis.global_.fovy))
        forward = -np.cross(xyaxes[:3], xyaxes[3:])
        centre = np.array([(w - 1) * world.cell_size / 2, (h - 1) * world.cell_size / 2, 0.0])
        self.camera.lookat[:] = centre
        self.camera.distance = float(np.linalg.norm(pos - centre))
        self.camera.azimuth = 90.0
        self.camera.elevation = float(np.degrees(np.arcsin(forward[2])))

    def frame(self, t: float, xyyaw: np.ndarray, progress: tuple[int, int] | None = None
              ) -> None:
        """One frame: robots at `xyyaw` (n, 3) world poses; `progress` = (plan step every
        robot has got past, the plan's last step), said in the overlay."""
        canvas = self.plan_view.draw(np.asarray(xyyaw, dtype=np.float64))
        if self.renderer is not None:
            self.renderer.update_scene(self.data, camera=self.camera)
            canvas = np.concatenate((canvas, self.renderer.render()), axis=1)
        label = f"t = {t:6.2f} s   " + ("real time" if self.speed == 1 else f"{self.speed:g}x")
        if progress is not None:
            label += f"   plan step {progress[0]}/{progress[1]}"
        cv2.rectangle(canvas, (4, 4), (12 + 11 * len(label), 30), (255, 255, 255), -1)
        cv2.putText(canvas, label, (10, 23), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (30, 30, 30), 1,
                    cv2.LINE_AA)
        self._encoder.send(cv2.cvtColor(canvas, cv2.COLOR_RGB2YUV_I420).tobytes())

    @staticmethod
    def progress(executor) -> tuple[int, int]:
        """`plan_progress`, for the fleet loop (which imports this module only for a video)."""
        return plan_progress(executor)

    def close(self) -> None:
        self._encoder.close()
        if self.renderer is not None:
            self.renderer.close()


def plan_progress(executor) -> tuple[int, int]:
    """(the plan step every robot has got past, the plan's last step): an arrived robot has
    done its whole plan, even where its own last step comes early."""
    adg = executor.adg
    last = int(adg.plan_step.max())
    rows = np.arange(adg.n_robots)
    reached = np.where(executor.arrived, last, adg.plan_step[rows, executor.released])
    return int(reached.min()), last
