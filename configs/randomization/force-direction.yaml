# The default randomization (default.yaml) plus a force-direction error: the HFVC's
# force target turned by up to +-0.15 rad (8.6 deg) in its force-controlled plane
# (sgenv/perturbation.py force_direction_error) -- an error of the force direction of
# the size of the control margins Phi_c of the cube-palm plans (0.086 .. 0.2 rad), the
# error Phi_c is the margin against. Applied to the SIMULATION only, alike for every
# controller; position control (n_af = 0) has no force target to turn.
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
force_direction_error: {lo: -0.15, hi: 0.15}
