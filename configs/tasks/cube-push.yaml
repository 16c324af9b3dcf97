# Issue 11 (the Φ_g-only baseline): the palm pushes the cube 1 cm to the left, the goal
# "object x-velocity -0.02 m/s" (the top face's centre, H's origin, along -x of H). Which
# mode solves it depends on the table's friction: at the cube-palm scene's mu_e = 0.25
# the slide llff has both the largest Phi_g and the largest Psi; on a rougher table
# (mu_e 0.36 .. 0.48; this task runs on the scene cube-palm-rough, mu_e = 0.4)
# the slide keeps the larger Phi_g (0.161) but its control margin drops (Phi_c 0.086),
# and the pivot about the left corner, sfff, has the larger Psi (0.107): ranking by
# Phi_g and by Psi pick different modes (docs/robustness.md §3).
# Success asks for the push AS PLANNED: the realized contact mode is the planned one in
# >= 90 % of the periods (min_agreement; a corner lifting off or sticking where the plan
# slides it is the instability Psi is the margin against).
name: cube-push
scene: cube-palm-rough
description: "issue 11: the palm pushes the cube left (the top face's centre at 0.02 m/s) as planned; done after 1 cm"
stages:
  - name: push
    goal:
      - {object_velocity: -0.02, direction: [1, 0], frame: hand}
    until: {displacement: 0.01, direction: [-1, 0]}   # m of the cube's centre along -x of W
    duration: 1.0                                     # s: twice the nominal 1 cm / 0.02 m/s
success:
  held: true
  min_agreement: 0.9
failure:
  dropped: 3
  tilted: [-0.3, 0.6]                 # rad
