# Issue 11 (the Phi_g-only baseline), a second scene where ranking by Phi_g and by Psi
# part: cube-push's goal (the palm pushes the cube 1 cm left, "object x-velocity
# -0.02 m/s" of the top face's centre, H's origin, along -x of H) with a narrower palm
# that grips off-centre: 3 cm wide, 6 mm left of the top face's centre (contacts at
# x = -0.021 and +0.009 m in H), on a table of mu_e = 0.3: the scene cube-palm-narrow.
# With this palm the slide llff keeps
# the larger Phi_g but sfff, the pivot about the left corner, has the larger Psi for
# mu_e 0.26 .. 0.36 (scan in steps of 0.01; the full palm of cube-push: 0.35 .. 0.49);
# 0.3 is that band's middle (docs/robustness.md §3).
# Success asks for the push AS PLANNED, as cube-push does: the realized contact mode is
# the planned one in >= 90 % of the periods (min_agreement). The goal row leaves the
# mode open (a slide and a pivot both move H's origin left), so reaching 1 cm alone
# would not tell a plan kept from a plan lost; losing the planned mode is the
# instability Psi is the margin against.
name: cube-push-offset
scene: cube-palm-narrow
description: "issue 11: a narrow off-centre palm pushes the cube left (the top face's centre at 0.02 m/s) as planned; done after 1 cm"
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
