"""Offscreen video of a run: top-down and perspective views side by side, with the time and
robot ids drawn in; H.264 (yuv420p) mp4 that plays in a browser, encoded by the ffmpeg that
imageio-ffmpeg ships (OpenCV's wheels carry no H.264 encoder)."""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import mujoco
import numpy as np

from ._gl import render_error


class VideoWriter:
    def __init__(self, path: str | Path, model: mujoco.MjModel, data: mujoco.MjData,
                 size: tuple[int, int] = (640, 480), fps: float = 20.0,
                 speed: float = 1.0) -> None:
        """`speed`: simulated seconds per second of video (1: real time), said in the
        overlay. Raises RuntimeError, in one line, where MuJoCo cannot render offscreen."""
        self.path = Path(path)
        self.model, self.data = model, data
        self.size = size
        self.speed = float(speed)
        try:
            with warnings.catch_warnings():  # GLFW warns before it fails: one line is enough
                warnings.simplefilter("ignore")
                self.renderer = mujoco.Renderer(model, height=size[1], width=size[0])
        except Exception as exc:  # noqa: BLE001 - MuJoCo's GL failures have several types
            raise RuntimeError(f"video: {render_error(exc)}") from None
        import imageio_ffmpeg

        self._encoder = imageio_ffmpeg.write_frames(
            str(self.path), (2 * size[0], size[1]), fps=fps, codec="libx264",
            pix_fmt_out="yuv420p", quality=6, macro_block_size=16, ffmpeg_log_level="error")
        self._encoder.send(None)  # start the encoder process
        self.codec = "h264"
        self._top = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "top")
        self._persp = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "perspective")

    def _view(self, camera: int) -> np.ndarray:
        self.renderer.update_scene(self.data, camera=camera)
        return self.renderer.render().copy()

    def frame(self, t: float, executor) -> None:
        top = self._view(self._top)
        # Robot ids over the top view: project world xy with the top camera's fit.
        cam_pos = self.model.cam_pos[self._top]
        fovy = np.radians(self.model.cam_fovy[self._top])
        half_h = cam_pos[2] * np.tan(fovy / 2)
        w, h = self.size
        scale = (h / 2) / half_h
        poses = executor.last_xy if executor.last_xy is not None else np.zeros((0, 2))
        for i, (x, y) in enumerate(poses):
            u = int(w / 2 + (x - cam_pos[0]) * scale)
            v = int(h / 2 - (y - cam_pos[1]) * scale)
            cv2.putText(top, str(i), (u - 6, v + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                        (20, 20, 20), 1, cv2.LINE_AA)
        persp = self._view(self._persp)
        canvas = np.concatenate((top, persp), axis=1)
        label = f"t = {t:6.2f} s   " + ("real time" if self.speed == 1 else f"{self.speed:g}x")
        adg = getattr(executor, "adg", None)
        if adg is not None:  # fleet progress: the plan step every robot has got past
            last = int(adg.plan_step.max())
            rows = np.arange(adg.n_robots)
            # A robot that has arrived has done its whole plan (its last step may be early).
            reached = np.where(executor.arrived, last, adg.plan_step[rows, executor.released])
            label += f"   plan step {int(reached.min())}/{last}"
        cv2.rectangle(canvas, (4, 4), (12 + 11 * len(label), 30), (255, 255, 255), -1)
        cv2.putText(canvas, label, (10, 23), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (30, 30, 30), 1,
                    cv2.LINE_AA)
        self._encoder.send(np.ascontiguousarray(canvas).tobytes())

    def close(self) -> None:
        self._encoder.close()
        self.renderer.close()

