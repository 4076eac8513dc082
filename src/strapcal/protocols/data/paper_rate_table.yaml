# The reference paper's per-axis gyro procedure (section 3, Figs. 9-11, Table 3):
# each gyro axis spun vertical from -150 to +150 deg/s in 30 deg/s steps, 11 rates per axis.
name: paper_rate_table
version: 1
description: >-
  Per-axis rate-table schedule of the reference paper: each gyro axis is mounted vertical (pointing
  up) on a single-axis rate table and spun from -150 to +150 deg/s in 30 deg/s steps (11 rates per
  axis), for the per-axis linear fits V_out = S_f w + b (Eq. 16, Table 3).
sensor: gyr
options:
  rates_per_axis: 11
  # A rate table holds its commanded rate to 1e-4 (rate_fraction: relative standard deviation of
  # each rate) and the axis is mounted vertical to about 0.1 deg (pose_deg, rms total angle).
  tolerances: {pose_deg: 0.1, rate_fraction: 1.0e-4}
steps:
  - sweep: {kind: rate, axis: +x, from_dps: -150, to_dps: 150, step_dps: 30, duration_s: 2}
  - sweep: {kind: rate, axis: +y, from_dps: -150, to_dps: 150, step_dps: 30, duration_s: 2}
  - sweep: {kind: rate, axis: +z, from_dps: -150, to_dps: 150, step_dps: 30, duration_s: 2}
