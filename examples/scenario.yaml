# A fleet scenario: every key is a field of sigma.fleet.Scenario (unknown keys are refused).
#   python -m sigma.fleet_sim --scenario examples/scenario.yaml
map: room            # a generated room map (rooms, corridors, doors), seeded
map_size: 24
seed: 3
robots: 12
planner: sigma       # the shipped SIGMA policy ...
shield: pibt         # ... in its collision shield (none: the greedy policy alone)
fallback: lacam      # if the rollout does not solve the grid, the robots execute LaCAM's plan
fidelity: planar     # planar robots (rollers: wheels with passive rollers, slower)
faults:              # robot 2 starts 3 s late, robot 5 slips to half speed for 4 s
  - {kind: delay, robot: 2, duration_s: 3.0}
  - {kind: slip, robot: 5, start_s: 5.0, duration_s: 4.0, factor: 0.5}
