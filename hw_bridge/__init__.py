"""The hardware side of the fleet's Backend protocol: real robots tracked by OptiTrack.

- `natnet`: the NatNet wire protocol (bitstreams 3.0, 3.1, 4.0, 4.1+), frames built and parsed.
- `client.NatNetClient`: command channel (connect, keep-alive) and frame reception.
- `mocap.Calibration`: Motive's Y-up frame -> the grid's z-up world, at this edge only.
- `command_link`: the robot command link (PROTOCOL.md): sender, and the reference receiver a
  robot runs (`python -m hw_bridge.receiver`).
- `safety.Safety`: pose watchdog, speed / acceleration / geofence limits, e-stop; the fleet
  runs it in simulation too.
- `backend.HardwareBackend`: the Backend protocol on all of the above.
- `emulator`: Motive and the robots stood in by a MuJoCo fleet, over real sockets
  (`python -m hw_bridge.emulator --demo --out DIR`).
- `estop`: `python -m hw_bridge.estop --config bridge.yaml` stops every robot from any terminal.
"""
