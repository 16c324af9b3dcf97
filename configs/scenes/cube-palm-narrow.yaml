# cube-palm with a narrower palm that grips off-centre: 3 cm wide, 6 mm left of the top
# face's centre (hand contacts at x = +0.009 and -0.021 m in H), on a table of
# mu_e = 0.3, with the goal "push the cube left" (H's origin at 0.02 m/s along -x of H).
# With this palm the slide llff keeps the larger Phi_g (0.113) but the pivot sfff has
# the larger Psi (0.078; llff's Phi_c is 0.059): the task cube-push-offset
# (docs/robustness.md §3).
# Contact order: environment first (right corner, then left), then hand (right, left).
name: cube-palm-narrow
characteristic_length: 0.15   # m: torque/rotation scaling (docs/method.md §4)
force_magnitude: 15.0         # N: nominal force K_F
hand: {position: [0.0, 0.0435], angle: 0.0}
object:
  shape: box
  size: [0.0435, 0.0435]
  mass: 0.05
  pose: {position: [0.0, 0.02175], angle: 0.0}
contacts:
  environment:                # in W; normal into the object
    - {position: [0.02175, 0.0], normal: [0.0, 1.0], friction: 0.3}
    - {position: [-0.02175, 0.0], normal: [0.0, 1.0], friction: 0.3}
  hand:                       # in H; normal into the object
    - {position: [0.009, 0.0], normal: [0.0, -1.0], friction: 1.2}
    - {position: [-0.021, 0.0], normal: [0.0, -1.0], friction: 1.2}
goal:                         # G V = b, V = [v_O; v_H] in H: H's origin on the object moves left
  G: [[1, 0, 0, 0, 0, 0]]
  b: [-0.02]
