# The reference paper's per-axis accelerometer procedure (section 3, Figs. 6-8, Table 1):
# each sensitive axis tilted from -90 to +90 deg in 5 deg steps, 37 poses per axis.
name: paper_tilt_sweep
version: 1
description: >-
  Per-axis tilt sweep of the reference paper: each accelerometer axis is tilted from -90 to +90 deg
  in 5 deg steps (37 static poses per axis) so that it reads g sin(tilt) through -1..+1 g, for the
  per-axis linear fits D_out = S_f g sin(theta) + b (Eq. 9, Table 1).
sensor: acc
options:
  poses_per_axis: 37
  # A tilt fixture (dividing head or indexed plate) sets each tilt to about 0.1 deg: pose_deg is
  # the rms total angle of each pose's orientation error, model error in the per-axis fits.
  tolerances: {pose_deg: 0.1}
steps:
  - sweep: {kind: static, axis: x, tilt_about: y, from_deg: -90, to_deg: 90, step_deg: 5, duration_s: 1}
  - sweep: {kind: static, axis: y, tilt_about: x, from_deg: -90, to_deg: 90, step_deg: 5, duration_s: 1}
  - sweep: {kind: static, axis: z, tilt_about: y, from_deg: -90, to_deg: 90, step_deg: 5, duration_s: 1}
