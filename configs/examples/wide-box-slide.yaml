# The task of configs/examples/wide-box.yaml (docs/scenes.md): the palm slides the
# box 3 cm to the left at 5 cm/s, the box staying flat. Run it with
#   sgenv run configs/examples/wide-box.yaml --task configs/examples/wide-box-slide.yaml
name: wide-box-slide
scene: configs/examples/wide-box.yaml
description: "a palm slides the wide box left (0.05 m/s); done after 3 cm"
stages:
  - name: slide
    goal:
      # the scene's goal row [1, 0, 0, 0, 0, 0] V = -0.05, recomputed every period
      - {object_velocity: -0.05, direction: [1, 0], frame: hand}
    until: {displacement: 0.03, direction: [-1, 0]}   # m of the box centre along -x of W
    duration: 1.2                       # s: twice the nominal 3 cm / 5 cm/s
success:
  held: true
failure:
  dropped: 3
  tilted: [-0.05, 0.05]                 # rad: a sliding box should not turn
