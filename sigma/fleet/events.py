"""What happens to robots during a run, as the log's `/executor/events` channel carries it."""

from __future__ import annotations

from dataclasses import dataclass

EVENT_KINDS = ("allowed", "released", "waiting", "arrived", "fault", "contact")


@dataclass(frozen=True, slots=True)
class FleetEvent:
    """One event of a run. Fields that do not apply to a kind keep their defaults.

    - allowed / released / waiting: robot `robot` was granted / left / waits for cell `cell`,
      the `visit`-th cell of its path; waiting names the robot it waits for in `other`;
    - arrived: the robot reached its goal (its last visit);
    - fault: a watchdog, injected-fault or e-stop event (`robot` -1: the whole fleet), said in
      `detail`;
    - contact: robot `robot` touched robot `other` (-1: a wall), measured as `detail` says.
    """

    t: float
    kind: str
    robot: int = -1
    visit: int = -1
    cell: tuple[int, int] = (-1, -1)
    other: int = -1
    detail: str = ""

    def __post_init__(self) -> None:
        if self.kind not in EVENT_KINDS:
            raise ValueError(f"event kind {self.kind!r}: allowed {', '.join(EVENT_KINDS)}")
