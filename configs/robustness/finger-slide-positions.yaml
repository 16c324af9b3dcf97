# Issue 11: the finger-slide block (paper §VI-C, mode llf: both table corners slide left,
# the finger sticks) with the finger at six positions x along the top face (hand.0.x, m;
# the nominal is 0, the §VI-D step-crawl finger 0.03). Psi grows from 0.032 rad at
# x = -0.015 to 0.283 at x = 0.03; left of -0.015 llf is F-infeasible. Each runs under a
# table friction known to +-100 %, a rotated wrist sensor and a force along gravity.
name: finger-slide-positions
scene: finger-slide
duration: 0.5
entries:
  - {mode: llf, label: "x=-0.015", set: {hand.0.x: -0.015}}
  - {mode: llf, label: "x=-0.0075", set: {hand.0.x: -0.0075}}
  - {mode: llf, label: "x=0", set: {hand.0.x: 0.0}}
  - {mode: llf, label: "x=0.015", set: {hand.0.x: 0.015}}
  - {mode: llf, label: "x=0.03", set: {hand.0.x: 0.03}}
  - {mode: llf, label: "x=0.045", set: {hand.0.x: 0.045}}
perturb:
  - table_friction_scale:0:2      # mu_e known to +-100 % (0: frictionless)
  - sensor_rotation:-1:1      # the field's bound: llf held to 0.6 rad
  - force_direction_error:-1.2:1.2 # rad: llf's force plane (f_y, tau/L) cannot load the tangential force
  - external_force_y:-80:0    # llf held 30 N; its margin along gravity is ~33 N
steps: 13
trials: 3
base: {sensor_noise_force: 1.0}
