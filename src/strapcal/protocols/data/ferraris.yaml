# The six-position + three-rotation schedule of Ferraris et al. as used by imucal (see
# ../shared/data/imucal_ferraris_session/README.md): static poses x_p .. z_a, then one full turn
# of -360 deg (clockwise) about each axis, made from that axis' up pose.
name: ferraris
version: 1
description: >-
  Ferraris six-position and three-rotation calibration: each axis up (_p) and down (_a) held still,
  then a full -360 deg hand rotation about x, y and z (each started from that axis' up pose), so
  gyro scales follow from the integrated angle instead of a rate table.
sensor: both
options:
  labels: [x_p, x_a, y_p, y_a, z_p, z_a, x_rot, y_rot, z_rot]
  # Declared accuracy of the assumed geometry (model error in the covariance): a box set on a
  # table by hand sits within a few tenths of a degree of axis-aligned (pose_deg: rms total angle
  # of each pose's orientation error, also that of each turn's axis), and a turn made by hand
  # ends within about two degrees of a full turn (turn_deg: standard deviation of its angle).
  tolerances: {pose_deg: 0.5, turn_deg: 2.0}
steps:
  - {kind: static, duration_s: 3, gravity: +x, label: x_p, prompt: Place the unit with +X up and keep it still}
  - {kind: static, duration_s: 3, gravity: -x, label: x_a, prompt: Place the unit with -X up (X down) and keep it still}
  - {kind: static, duration_s: 3, gravity: +y, label: y_p, prompt: Place the unit with +Y up and keep it still}
  - {kind: static, duration_s: 3, gravity: -y, label: y_a, prompt: Place the unit with -Y up (Y down) and keep it still}
  - {kind: static, duration_s: 3, gravity: +z, label: z_p, prompt: Place the unit with +Z up and keep it still}
  - {kind: static, duration_s: 3, gravity: -z, label: z_a, prompt: Place the unit with -Z up (Z down) and keep it still}
  - {kind: rotation, duration_s: 5, gravity: +x, rate_axis: +x, angle_deg: -360, label: x_rot, prompt: 'With +X up, turn the unit one full turn clockwise about X'}
  - {kind: rotation, duration_s: 5, gravity: +y, rate_axis: +y, angle_deg: -360, label: y_rot, prompt: 'With +Y up, turn the unit one full turn clockwise about Y'}
  - {kind: rotation, duration_s: 5, gravity: +z, rate_axis: +z, angle_deg: -360, label: z_rot, prompt: 'With +Z up, turn the unit one full turn clockwise about Z'}
