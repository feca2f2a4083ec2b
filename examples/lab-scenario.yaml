# The scenario of a small lab run with the hardware bridge (examples/bridge.yaml): 4 robots,
# a generated 10 x 10 room of 0.3 m cells laid out on the lab floor.
map: room
map_size: 10
seed: 0
robots: 4
planner: sigma
shield: pibt
time_limit_s: 90.0
