# A scene that is not bundled (docs/scenes.md, "A worked example"): a wide, heavy box
# (16 x 6 cm, 0.5 kg; the bundled blocks are 4.35 cm / 50 g and 10 cm / 200 g) lying on
# a table, a flat palm pressing on its top face with two contacts 10 cm apart. The
# palm slides the box to the left without turning it (mode llff).
# Contact order (= mode-string order): environment e1 (bottom-right corner), e2
# (bottom-left corner), then hand h1 (palm, right), h2 (palm, left).
name: wide-box
characteristic_length: 0.15   # m: L, the torque/rotation scaling (docs/method.md §4)
force_magnitude: 15.0         # N: K_F, how hard the palm presses (docs/method.md §7)
hand: {position: [0.0, 0.06], angle: 0.0}      # H in W: the centre of the top face
object:
  shape: box
  size: [0.16, 0.06]          # m: width, height
  mass: 0.5                   # kg: used by the simulator (the planner is quasi-static)
  pose: {position: [0.0, 0.03], angle: 0.0}    # the box centre (frame O) in W
contacts:
  environment:                # in W; normal into the object
    - {position: [0.08, 0.0], normal: [0.0, 1.0], friction: 0.3}
    - {position: [-0.08, 0.0], normal: [0.0, 1.0], friction: 0.3}
  hand:                       # in H; normal into the object
    - {position: [0.05, 0.0], normal: [0.0, -1.0], friction: 0.8}
    - {position: [-0.05, 0.0], normal: [0.0, -1.0], friction: 0.8}
goal:                         # G V = b, V = [v_O; v_H] in H
  # the object point at H's origin (top centre) moves along -x of H at 5 cm/s
  G: [[1, 0, 0, 0, 0, 0]]
  b: [-0.05]
