# A tall block, 4.35 cm wide and 8 cm high, under a palm as wide as its top face, on the
# cube-palm table (mu_e = 0.25), with the goal "push the block left": the top face's
# centre (H's origin) at 0.02 m/s along -x of H. The taller block tips more easily than
# the cube: the table slide llff keeps the larger Phi_g, but the pivot about the left
# corner, sfff, has the larger Psi (llff's Phi_c is smaller than sfff's Phi_g): the task
# tall-box-push, where the Phi_g-only baseline and the planner choose differently on the
# default table (docs/robustness.md §3). Mass: the cube's density (0.05 kg / 4.35 cm^2).
# Contact order: environment first (right corner, then left), then hand (right, left).
name: tall-box
characteristic_length: 0.15   # m: torque/rotation scaling (docs/method.md §4)
force_magnitude: 15.0         # N: nominal force K_F
hand: {position: [0.0, 0.08], angle: 0.0}
object:
  shape: box
  size: [0.0435, 0.08]
  mass: 0.092
  pose: {position: [0.0, 0.04], angle: 0.0}
contacts:
  environment:                # in W; normal into the object
    - {position: [0.02175, 0.0], normal: [0.0, 1.0], friction: 0.25}
    - {position: [-0.02175, 0.0], normal: [0.0, 1.0], friction: 0.25}
  hand:                       # in H; normal into the object
    - {position: [0.02175, 0.0], normal: [0.0, -1.0], friction: 1.2}
    - {position: [-0.02175, 0.0], normal: [0.0, -1.0], friction: 1.2}
goal:                         # G V = b, V = [v_O; v_H] in H: H's origin on the object moves left
  G: [[1, 0, 0, 0, 0, 0]]
  b: [-0.02]
