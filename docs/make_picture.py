"""docs/default-run.png: a frame of the default run's video, a third of the way through.

    python docs/make_picture.py [--out docs/default-run.png] [--at 0.35]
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


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "default-run.png")
    p.add_argument("--at", type=float, default=0.35, help="where in the run, 0..1")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-m", "sigma.fleet_sim", "--quiet", "--video", "--out",
                        tmp], check=True, stdout=subprocess.DEVNULL)
        reader = imageio_ffmpeg.read_frames(str(Path(tmp) / "video.mp4"))
        meta = next(reader)
        frames = [np.frombuffer(f, np.uint8) for f in reader]
    w, h = meta["size"]
    frame = frames[int(args.at * (len(frames) - 1))].reshape(h, w, 3)
    cv2.imwrite(str(args.out), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    print(f"wrote {args.out} (frame {int(args.at * (len(frames) - 1))} of {len(frames)})")


if __name__ == "__main__":
    main()
