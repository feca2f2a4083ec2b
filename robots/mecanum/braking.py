"""How hard the robot brakes at its hardest: an emergency stop (every wheel commanded to zero at
once, no acceleration limit, `MecanumFleet.stop`) from a steady drive, measured in MuJoCo.

`python -m robots.mecanum.braking` prints, per fidelity and direction, the distance the chassis
still travels after the stop and the deceleration that distance is equivalent to
(v^2 / (2 d)). `params.yaml`'s `controller.hardest_braking` is the largest of these, rounded
up, and `controller.emergency_braking` the smallest, rounded down; tests/robots/test_braking.py
keeps them in step. The fleet's safety rule (`sigma.fleet.spacing`) credits a leader with no
more braking distance than the hardest leaves it, and a follower with no more braking than the
least: a follower must be able to stop behind a leader that stops as hard as it can.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import mujoco
import numpy as np

from .fleet import MecanumFleet
from .model import standalone_scene
from .params import RobotParams


@dataclass(frozen=True)
class StopMeasurement:
    fidelity: str
    direction: str
    speed: float
    """m/s the robot drove at when the stop came (measured)."""
    distance: float
    """m the chassis travelled from the stop to rest."""
    seconds: float
    """s from the stop to rest."""

    @property
    def deceleration(self) -> float:
        """m/s^2 of a constant deceleration that would stop in the same distance."""
        return self.speed ** 2 / (2 * self.distance) if self.distance > 0 else float("inf")


DIRECTIONS = {"forward": (1.0, 0.0), "strafe": (0.0, 1.0)}


def measure_stop(fidelity: str = "planar", direction: str = "forward", speed: float = 0.4,
                 params: RobotParams | None = None, drive_s: float = 1.5) -> StopMeasurement:
    """Drive at `speed` m/s in `direction` (body frame) until steady, then e-stop."""
    if direction not in DIRECTIONS:
        raise ValueError(f"direction = {direction!r}: allowed {sorted(DIRECTIONS)}")
    params = params or RobotParams.load()
    model = standalone_scene(fidelity, params).compile()
    data = mujoco.MjData(model)
    fleet = MecanumFleet(model, [""], fidelity, params)
    dt = model.opt.timestep
    twist = np.array([[*(speed * np.array(DIRECTIONS[direction])), 0.0]])
    for _ in range(round(drive_s / dt)):
        fleet.command_twists(data, twist, dt)
        mujoco.mj_step(model, data)
    v0 = float(np.linalg.norm(fleet.twists(data)[0, :2]))
    start = fleet.poses(data)[0, :2].copy()
    fleet.stop(data)
    t = 0.0
    while t < 2.0:
        fleet.command_wheels(data, np.zeros((1, 4)), dt)
        mujoco.mj_step(model, data)
        t += dt
        if np.linalg.norm(fleet.twists(data)[0, :2]) < 1e-3:
            break
    moved = fleet.poses(data)[0, :2] - start
    return StopMeasurement(fidelity, direction, v0, float(np.linalg.norm(moved)), t)


def hardest_braking(params: RobotParams | None = None,
                    fidelities: tuple[str, ...] = ("planar", "rollers"),
                    speeds: tuple[float, ...] = (0.2, 0.4)) -> list[StopMeasurement]:
    """Every combination of fidelity, direction and speed."""
    return [measure_stop(f, d, s, params) for f in fidelities for d in DIRECTIONS for s in speeds]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m robots.mecanum.braking", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fidelity", nargs="+", default=["planar", "rollers"])
    p.add_argument("--speeds", nargs="+", type=float, default=[0.2, 0.4])
    args = p.parse_args(argv)
    params = RobotParams.load()
    rows = hardest_braking(params, tuple(args.fidelity), tuple(args.speeds))
    print("fidelity  direction  speed (m/s)  distance (mm)  time (s)  deceleration (m/s^2)")
    for m in rows:
        print(f"{m.fidelity:8s}  {m.direction:9s}  {m.speed:11.3f}  {1000 * m.distance:13.1f}  "
              f"{m.seconds:8.3f}  {m.deceleration:20.2f}")
    worst = max(m.deceleration for m in rows)
    least = min(m.deceleration for m in rows)
    print(f"hardest: {worst:.2f} m/s^2 (params.yaml controller.hardest_braking = "
          f"{params.controller.hardest_braking})")
    print(f"least:   {least:.2f} m/s^2 (params.yaml controller.emergency_braking = "
          f"{params.controller.emergency_braking})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
