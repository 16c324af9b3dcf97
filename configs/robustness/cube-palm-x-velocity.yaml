# Issue 11: the cube with a palm, goal "object x-velocity -0.02 m/s" (the object point
# at H's origin moves along -x of H; slow, so that sfff's pivot, 0.46 rad/s, stays within
# the robot's 1 rad/s). Every mode WrenchStamping solves for it (llff: both table
# corners slide left, Psi 0.108; sfff: pivot about the left corner, Psi 0.069) runs under
# a table friction known to +-100 %, a rotated wrist sensor (a force-direction error of
# up to +-1 rad) and a constant force on the object along gravity (sgenv/robustness.py).
name: cube-palm-x-velocity
scene: cube-palm
goal: {G: [[1, 0, 0, 0, 0, 0]], b: [-0.02]}
duration: 0.5
perturb:
  - table_friction_scale:0:2      # mu_e known to +-100 % (0: frictionless)
  - sensor_rotation:-1:1         # rad, the field's bound
  - force_direction_error:-0.24:0.24 # rad: the HFVC's force target turned in its force plane (Phi_c's error)
  - external_force_y:-60:0        # N along gravity (the weight is 0.49 N)
steps: 13
trials: 3
base: {sensor_noise_force: 1.0}
