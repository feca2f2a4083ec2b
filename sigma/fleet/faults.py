"""Injected faults, applied to the commands the fleet sends: the fleet is not told of them and
must keep the spacing rule through whatever the robots do."""

from __future__ import annotations

import numpy as np


class Faults:
    """Injected faults: `delay` (a robot starts late), `stop` (halts for a while, braking at
    its acceleration limit), `slip` (moves at `factor` of what it is commanded for a while),
    `brake` (the robot's own emergency stop: it brakes as hard as it can and stays stopped for
    `duration_s`, 0.5 s by default), `stall` (its drive stops as hard and it stays put for
    `duration_s`, 5 s by default). None of them is told to the executor: the fleet must keep
    the spacing rule through whatever the robots do."""

    HALTS = ("brake", "stall")
    DEFAULT_S = {"brake": 0.5, "stall": 5.0}

    def __init__(self, specs: tuple, n: int) -> None:
        self.specs = []
        for k, f in enumerate(specs):
            robot = int(f.get("robot", 0))
            if not 0 <= robot < n:
                raise ValueError(f"faults[{k}]: robot {robot} does not exist ({n} robots)")
            self.specs.append({"kind": f["kind"], "robot": robot,
                               "start_s": float(f.get("start_s", 0.0)),
                               "duration_s": float(f.get("duration_s",
                                                         self.DEFAULT_S.get(f["kind"], 1.0))),
                               "factor": float(f.get("factor", 0.5))})
        self.active: set[int] = set()

    def apply(self, t: float, twists: np.ndarray
              ) -> tuple[np.ndarray, list[tuple[int, str]], np.ndarray]:
        """The twists the faulty robots get (a copy; the same array where the run has no
        faults), what began or ended, and the (n,) mask of robots to stop as hard as they can
        now (`brake`, `stall`)."""
        if not self.specs:  # a run without faults: the twists as they are
            return twists, [], np.zeros(len(twists), dtype=bool)
        out = twists.copy()
        changes = []
        halted = np.zeros(len(out), dtype=bool)
        for k, f in enumerate(self.specs):
            if f["kind"] == "delay":
                on = t < f["start_s"] + f["duration_s"]
            else:
                on = f["start_s"] <= t < f["start_s"] + f["duration_s"]
            if on:
                out[f["robot"]] *= f["factor"] if f["kind"] == "slip" else 0.0
                halted[f["robot"]] |= f["kind"] in self.HALTS
            if on and k not in self.active:
                self.active.add(k)
                changes.append((f["robot"], f"{f['kind']} begins"))
            elif not on and k in self.active:
                self.active.discard(k)
                changes.append((f["robot"], f"{f['kind']} ends"))
        return out, changes, halted
