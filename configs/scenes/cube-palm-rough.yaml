# cube-palm on a rougher (rubber-like) table, mu_e = 0.4 instead of 0.25, with the goal
# "push the cube left": the top face's centre (H's origin) at 0.02 m/s along -x of H.
# Here the table slide llff keeps the larger Phi_g but the pivot about the left corner,
# sfff, has the larger Psi (Phi_c of llff 0.086 rad): the task cube-push, where the
# Phi_g-only baseline and the planner choose differently (docs/robustness.md §3).
# Contact order: environment first (right corner, then left), then hand (right, left).
name: cube-palm-rough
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
    - {position: [0.02175, 0.0], normal: [0.0, 1.0], friction: 0.4}
    - {position: [-0.02175, 0.0], normal: [0.0, 1.0], friction: 0.4}
  hand:                       # in H; normal into the object
    - {position: [0.02175, 0.0], normal: [0.0, -1.0], friction: 1.2}
    - {position: [-0.02175, 0.0], normal: [0.0, -1.0], friction: 1.2}
goal:                         # G V = b, V = [v_O; v_H] in H: H's origin on the object moves left
  G: [[1, 0, 0, 0, 0, 0]]
  b: [-0.02]
