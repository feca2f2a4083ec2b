"""The hardware side of the fleet's Backend protocol: real robots tracked by OptiTrack. It sits
above `sigma.fleet` (which never imports it): `python -m sigma.fleet_sim --backend hardware`
picks it by name.

- `natnet`: the NatNet wire protocol (bitstreams 3.0, 3.1, 4.0, 4.1+), frames built and parsed.
- `client.NatNetClient`: command channel (connect, keep-alive) and frame reception.
- `mocap.Calibration`: Motive's Y-up frame -> the grid's z-up world, at this edge only.
- `command_link`: the robot command link (PROTOCOL.md): sender, and the reference receiver a
  robot runs (`python -m hw_bridge.receiver`).
- `integrity`: what each robot's tracked motion must satisfy (its drive's limits, the commands
  sent); the stream's own checks live in `client` (docs/threats.md).
- `backend.HardwareBackend`: `sigma.fleet`'s Backend protocol on all of the above, under the
  same safety layer (`sigma.fleet.safety`) as every simulated run; its `alarm()` names
  tracking it no longer trusts.
- `emulator`: Motive and the robots stood in by a MuJoCo fleet, over real sockets
  (`python -m hw_bridge.emulator --demo --out DIR`).
- `estop`: `python -m hw_bridge.estop --config bridge.yaml` stops every robot from any terminal.
"""
