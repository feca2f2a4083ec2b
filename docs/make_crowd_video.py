"""docs/crowd-128-cell-vs-follow.mp4: 128 robots on one LaCAM plan (40 x 40 room, seed 0), with
whole-cell hand-offs (left, before) and safe-distance following (right, after), side by side
from their logs: the first `--seconds` of each run, `--speed` times real time, top-down.

    python docs/make_crowd_video.py [--out docs/crowd-128-cell-vs-follow.mp4] [--seconds 240]
        [--speed 8] [--logs CELL.mcap FOLLOW.mcap]

Without `--logs` it runs both (`python -m sigma.fleet_sim --map room --map-size 40 --robots 128
--planner lacam --handoff cell|follow`, about a minute of wall time each here).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import imageio_ffmpeg
import numpy as np

from scenes import robot_color
from sigma.fleet.review import read_log

PX = 10
"""Pixels per grid cell."""


def panel(log, t: float, title: str) -> np.ndarray:
    """One frame: the map, every robot's chassis at the pose recorded nearest before `t`,
    and how many have arrived."""
    grid = np.asarray(log.grid)
    h, w = grid.shape
    cell = float(log.plan["cell_size"])
    img = np.full((h * PX + 32, w * PX, 3), 255, np.uint8)
    walls = np.kron(grid, np.ones((PX, PX), np.uint8)) > 0
    img[32:][walls] = (60, 60, 60)
    times = panel.times.setdefault(id(log), np.array([s for s, _ in log.states]))
    i = max(0, int(np.searchsorted(times, t, side="right")) - 1)
    robots = log.states[i][1]
    half = np.array([0.115, 0.10]) / cell * PX
    for r, pose in enumerate(robots):
        cx = (pose["x"] / cell + 0.5) * PX
        cy = 32 + (h - 0.5 - pose["y"] / cell) * PX
        colour = tuple(int(255 * c) for c in robot_color(r)[:3][::-1])
        cv2.rectangle(img, (int(cx - half[0]), int(cy - half[1])),
                      (int(cx + half[0]), int(cy + half[1])), colour, -1)
    arrived = sum(1 for e in log.events if e["kind"] == "arrived" and e["t"] <= t)
    cv2.putText(img, f"{title}  t = {t:5.1f} s  arrived {arrived}/{len(robots)}", (6, 19),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return img


panel.times = {}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", type=Path,
                   default=Path(__file__).parent / "crowd-128-cell-vs-follow.mp4")
    p.add_argument("--seconds", type=float, default=240.0)
    p.add_argument("--speed", type=float, default=8.0)
    p.add_argument("--fps", type=float, default=15.0)
    p.add_argument("--logs", nargs=2, type=Path, metavar=("CELL", "FOLLOW"))
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        logs = args.logs
        if logs is None:
            logs = []
            for handoff in ("cell", "follow"):
                out = Path(tmp) / handoff
                subprocess.run([sys.executable, "-m", "sigma.fleet_sim", "--quiet", "--map",
                                "room", "--map-size", "40", "--robots", "128", "--planner",
                                "lacam", "--handoff", handoff, "--out", str(out)], check=True,
                               stdout=subprocess.DEVNULL)
                logs.append(out / "run.mcap")
        cell, follow = (read_log(path) for path in logs)
        frames = int(args.seconds * args.fps / args.speed)
        first = np.hstack((panel(cell, 0.0, "cell by cell"), panel(follow, 0.0, "following")))
        size = (first.shape[1], first.shape[0])
        writer = imageio_ffmpeg.write_frames(str(args.out), size, fps=args.fps,
                                             codec="libx264", pix_fmt_out="yuv420p",
                                             quality=5, macro_block_size=8,
                                             ffmpeg_log_level="error")
        writer.send(None)
        for k in range(frames):
            t = k * args.speed / args.fps
            both = np.hstack((panel(cell, t, "cell by cell"), panel(follow, t, "following")))
            writer.send(np.ascontiguousarray(both[:, :, ::-1]))
        writer.close()
    print(f"wrote {args.out} ({frames} frames, {args.out.stat().st_size / 1024:.0f} KiB)")


if __name__ == "__main__":
    main()
