"""`python -m robots.mecanum --fidelity rollers --xml OUT.xml [--png OUT.png]`

Writes the robot on a floor as a standalone MJCF scene that loads on its own, and optionally
renders a picture of it offscreen (MUJOCO_GL=egl on a machine without a display).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import mujoco

from sigma.paths import check_output_file

from .model import FIDELITIES, standalone_scene
from .params import DEFAULT_PARAMS, RobotParams


def render_png(model: mujoco.MjModel, path: Path, camera: str = "overview",
               size: tuple[int, int] = (640, 480)) -> None:
    import cv2

    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, height=size[1], width=size[0]) as renderer:
        renderer.update_scene(data, camera=camera)
        rgb = renderer.render()
    cv2.imwrite(str(path), rgb[:, :, ::-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m robots.mecanum", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fidelity", choices=FIDELITIES, default="rollers")
    p.add_argument("--xml", type=Path, required=True, help="output MJCF file")
    p.add_argument("--params", type=Path, default=DEFAULT_PARAMS, help="robot parameter YAML")
    p.add_argument("--png", type=Path, help="also render a picture here")
    args = p.parse_args(argv)
    try:
        check_output_file(args.xml, "--xml")
        check_output_file(args.png, "--png")
        params = RobotParams.load(args.params)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    spec = standalone_scene(args.fidelity, params)
    spec.compile()
    args.xml.write_text(spec.to_xml())
    model = mujoco.MjModel.from_xml_path(str(args.xml))  # prove it loads on its own
    print(f"wrote {args.xml}: {model.nbody} bodies, {model.njnt} joints, {model.nu} actuators "
          f"({', '.join(model.actuator(i).name for i in range(model.nu))})")
    if args.png:
        render_png(model, args.png)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
