# Issue 11: the goal of cube-palm-x-velocity on a rougher table (mu_e = 0.4 instead of
# 0.25; the task cube-push of the baselines). Both modes still solve it, but the order
# flips: the slide llff keeps the larger Phi_g (0.161) with a small control margin
# (Phi_c 0.086, Psi 0.086), the pivot sfff has Psi 0.107 (Phi_g; Phi_c 0.198). Ranking by
# Phi_g picks llff, the planner (Psi) sfff: does the larger Psi survive more?
name: cube-palm-rough-x-velocity
scene: cube-palm
goal: {G: [[1, 0, 0, 0, 0, 0]], b: [-0.02]}
duration: 0.5
entries:
  - {mode: llff, label: "llff (mu_e 0.4)", set: {env.0.friction: 0.4, env.1.friction: 0.4}}
  - {mode: sfff, label: "sfff (mu_e 0.4)", set: {env.0.friction: 0.4, env.1.friction: 0.4}}
perturb:
  - table_friction_scale:0:2      # mu_e known to +-100 % (0: frictionless)
  - sensor_rotation:-1:1         # rad, the field's bound
  - force_direction_error:-0.24:0.24 # rad: the HFVC's force target turned in its force plane (Phi_c's error)
steps: 13
trials: 3
base: {sensor_noise_force: 1.0}
