# The hardware bridge's configuration (hw_bridge.config.BridgeConfig; unknown keys refused).
# As written it describes a lab on this computer, which the emulator stands in for:
#   python -m hw_bridge.keygen examples/lab.key
#   python -m hw_bridge.emulator --scenario examples/lab-scenario.yaml --config examples/bridge.yaml
#   python -m sigma.fleet_sim --backend hardware --config examples/bridge.yaml \
#       --scenario examples/lab-scenario.yaml
# For real robots: Motive's address, the calibration of its frame against the grid's, each
# robot's rigid body id and the address its command receiver listens on.
natnet:
  server: 127.0.0.1      # the computer running Motive
  command_port: 1510     # Motive's NatNet command port
  multicast: false       # unicast streaming (Motive: Transmission Type "Unicast")
  data_port: 1511
  local_ip: 127.0.0.1    # this computer's address on the tracking network
calibration:             # Motive's Y-up frame -> the grid's world: a turn, then an offset
  offset: [-1.2, 0.8, 0.0]
  yaw_deg: 30.0
  up_axis: y
robots:                  # robot i of the scenario is robots[i]
  - {rigid_body: 101, address: [127.0.0.1, 9101]}
  - {rigid_body: 102, address: [127.0.0.1, 9102]}
  - {rigid_body: 103, address: [127.0.0.1, 9103]}
  - {rigid_body: 104, address: [127.0.0.1, 9104]}
command:
  ttl_s: 0.3             # a robot stops by itself when its last command is this old
  key_file: lab.key      # signs every command (relative to this file); each robot's receiver
                         # holds the same key: python -m hw_bridge.receiver --key-file lab.key
safety:
  stale_after_s: 0.1     # a pose older than this stops the robot and holds the fleet
  max_speed: 0.5
  max_yaw_rate: 2.5
  max_accel: 2.0
  max_yaw_accel: 10.0
  geofence: null         # null: the map's bounds widened by geofence_margin
  geofence_margin: 0.3
start_tolerance_m: 0.1   # every robot must stand this close to its start cell's centre
connect_timeout_s: 5.0
