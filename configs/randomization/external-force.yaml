# The default randomization (default.yaml) plus a constant external force on the object
# (sgenv/perturbation.py external_force_x, external_force_y: N, W axes, at the object's
# centre, from reset): each axis uniform on +-8 N, about half the plans' K_F of 15 N and
# of the size of the push plans' disturbance margins (2 .. 30 N by direction,
# `planner-service disturbance`), the DISTURBANCE that the issue's claim "a larger
# stability margin survives more modelling error and disturbance" names beside the
# modelling errors of default.yaml. Applied to the SIMULATION only, alike for every
# controller (docs/robustness.md §3, "Under an external force").
table_friction_scale: {lo: 0.8, hi: 1.2}
hand_friction_scale: {lo: 0.8, hi: 1.2}
hand_contact_offset: {lo: -0.002, hi: 0.002}
object_width_scale: {lo: 0.99, hi: 1.01}
object_height_scale: {lo: 0.99, hi: 1.01}
object_mass_scale: {lo: 0.8, hi: 1.25}
table_tilt: {mean: 0.0, std: 0.01, lo: -0.03, hi: 0.03}
sensor_bias_x: {mean: 0.0, std: 0.3}
sensor_bias_y: {mean: 0.0, std: 0.3}
sensor_bias_torque: {mean: 0.0, std: 0.003}
sensor_noise_force: 0.5
sensor_delay: {choice: [0.0, 0.001, 0.002]}
external_force_x: {lo: -8.0, hi: 8.0}
external_force_y: {lo: -8.0, hi: 8.0}
