# Issue 11 (the Phi_g-only baseline), a third case where ranking by Phi_g and by Psi
# part, on the default table (mu_e = 0.25) this time: cube-push's goal (the palm pushes
# 1 cm left, "object x-velocity -0.02 m/s" of the top face's centre, H's origin, along
# -x of H) on a block twice as tall as wide (4.35 x 8 cm), the scene tall-box. The tall
# block tips more easily: the slide llff keeps the larger Phi_g (0.151) but its control
# margin is small (Phi_c 0.078), and the pivot about the left corner, sfff, has the
# larger Psi (0.128) (docs/robustness.md §3).
# Success asks for the push AS PLANNED, as cube-push does: the realized contact mode is
# the planned one in >= 90 % of the periods (min_agreement); the goal row leaves the mode
# open (a slide and a pivot both move H's origin left).
name: tall-box-push
scene: tall-box
description: "issue 11: the palm pushes a tall block left (the top face's centre at 0.02 m/s) as planned; done after 1 cm"
stages:
  - name: push
    goal:
      - {object_velocity: -0.02, direction: [1, 0], frame: hand}
    until: {displacement: 0.01, direction: [-1, 0]}   # m of the block's centre along -x of W
    duration: 1.0                                     # s: twice the nominal 1 cm / 0.02 m/s
success:
  held: true
  min_agreement: 0.9
failure:
  dropped: 3
  tilted: [-0.3, 0.6]                 # rad
