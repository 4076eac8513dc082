# Hand-held multi-position recording: the orientations are not known (gravity null); the fit uses
# only the norm of gravity (accelerometer) and the gyro-integrated attitude change between poses.
name: handheld
version: 1
description: >-
  Hand-held recording: an initial rest, then 12 poses held still by hand in arbitrary, unknown
  orientations with free rotations between them. Accelerometer from the norm residual, gyro from
  integrating the motions between consecutive poses against the accelerometer's gravity directions.
sensor: both
options:
  n_poses: 12
  initial_rest_s: 5
  min_static_s: 2
steps:
  - {kind: static, duration_s: 5, label: initial rest, prompt: Put the unit down in any orientation and keep it still}
  - repeat:
      times: 12
      steps:
        - {kind: rotation, duration_s: 2, label: 'move {i}', prompt: Turn the unit by hand to a new orientation}
        - {kind: static, duration_s: 3, label: 'pose {i}', prompt: Hold the unit still in this orientation}
