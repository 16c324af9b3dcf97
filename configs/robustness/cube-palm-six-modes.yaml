# Issue 11 / paper §VI-A: six modes of the cube with a palm that move the object, each
# with a goal it solves (Procedure WrenchStamping): pivots about either bottom corner,
# the pivot-slide of Fig. 3 and its mirror, and slides either way. Rates are slow
# enough for the robot limits (1 rad/s, sfff pivots at w, the palm at H moves ~w x 4 cm).
name: cube-palm-six-modes
scene: cube-palm
duration: 0.5
entries:
  - {mode: sfff, label: "sfff pivot left", goal: {G: [[0, 0, 1, 0, 0, 0]], b: [0.5]}}
  - {mode: fsff, label: "fsff pivot right", goal: {G: [[0, 0, 1, 0, 0, 0]], b: [-0.5]}}
  - {mode: slff, label: "slff pivot-slide", goal: {G: [[1, 0, 0.0435, 0, 0, 0], [0, 0, 1, 0, 0, 0]], b: [-0.1, 0.5]}}
  - {mode: rsff, label: "rsff pivot-slide mirrored", goal: {G: [[1, 0, 0.0435, 0, 0, 0], [0, 0, 1, 0, 0, 0]], b: [0.1, -0.5]}}
  - {mode: llff, label: "llff slide left", goal: {G: [[1, 0, 0, 0, 0, 0]], b: [-0.02]}}
  - {mode: rrff, label: "rrff slide right", goal: {G: [[1, 0, 0, 0, 0, 0]], b: [0.02]}}
perturb:
  - table_friction_scale:0:2      # mu_e known to +-100 % (0: frictionless)
  - sensor_rotation:-1:1         # rad, the field's bound
  - force_direction_error:-0.24:0.24 # rad: the HFVC's force target turned in its force plane (Phi_c's error)
  - external_force_y:-60:0        # N along gravity (the weight is 0.49 N)
steps: 13
trials: 3
base: {sensor_noise_force: 1.0}
