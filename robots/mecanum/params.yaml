# The mecanum robot of the SIGMA fleet: sized like the paper's hardware (about 0.23 m x 0.20 m,
# one robot per 0.3 m cell). SI units throughout: m, kg, s, rad, N, N m.
chassis:
  length: 0.23          # m, along the robot's x (forward)
  width: 0.20           # m, along y (left), wheels included
  height: 0.05          # m, collision box height
  clearance: 0.012      # m, floor to the bottom of the chassis box
  mass: 1.2             # kg, chassis with battery and electronics
wheels:
  radius: 0.03          # m, outer radius of the rolling profile
  width: 0.025          # m
  base_x: 0.075         # m, wheel centre ahead of / behind the chassis centre (lx)
  base_y: 0.0875        # m, wheel centre left / right of the chassis centre (ly)
  hub_mass: 0.05        # kg per wheel, rollers excluded
rollers:
  count: 12             # per wheel, passive, axes at 45 degrees to the wheel axis
  max_radius: 0.009     # m, radius of a roller at its middle
  half_length: 0.0081   # m, half the roller length: adjacent rollers meet (2 % overlap)
  mass: 0.003           # kg per roller
  damping: 0.0000002    # N m s / rad, roller bearing friction
  armature: 0.000005    # kg m^2, added roller inertia: resolves the roller spin at 2 ms steps
motors:
  max_speed: 16.0       # rad/s at the wheel (0.48 m/s of wheel rim)
  max_torque: 0.6       # N m at the wheel
  velocity_gain: 0.3    # N m / (rad/s), the velocity servo's gain
  max_acceleration: 40.0  # rad/s^2 at the wheel, applied to commands
  reflected_inertia: 0.001  # kg m^2, motor rotor and gearbox seen at the wheel (ratio^2 x rotor)
contact:
  friction: 1.0         # floor-roller sliding friction
  timeconst: 0.004      # s, floor-roller contact time constant (>= 2 timesteps)
controller:               # pose tracking (robots.mecanum.controller)
  position_gain: 3.0    # 1/s, body velocity per metre of position error
  heading_gain: 4.0     # 1/s, yaw rate per radian of heading error
  max_linear_speed: 0.40  # m/s
  max_angular_speed: 2.0  # rad/s
  max_linear_acceleration: 1.0   # m/s^2
  max_angular_acceleration: 6.0  # rad/s^2
  hardest_braking: 12.0  # m/s^2, the most an e-stop from a steady drive gives (measured: python -m robots.mecanum.braking)
  emergency_braking: 5.0  # m/s^2, the least it gives (the same measurement, rounded down)
planar:                   # the fast fidelity level
  # Fraction of the kinematic body speed the rollers model achieves (forward, strafe, turn),
  # measured on it (tests/robots/test_mecanum.py keeps these in step with the model).
  efficiency_x: 0.997
  efficiency_y: 0.978
  efficiency_yaw: 0.991
  velocity_gain: 200.0  # N / (m/s) and N m / (rad/s): how stiffly the chassis follows the wheels
  max_force: 12.0       # N, traction the floor can give the whole robot
  max_torque: 1.5       # N m
simulation:
  timestep_rollers: 0.002   # s
  timestep_planar: 0.005    # s
