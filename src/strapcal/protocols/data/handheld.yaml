# Hand-held multi-position recording: the orientations are not known (gravity null); the fit uses
# only the norm of gravity (accelerometer) and the gyro-integrated attitude change between poses.
# free_poses: the recording may hold any number of poses (20-40 are better than 12); the repeat
# count below is only the nominal schedule that the simulator records and the prompts list.
name: handheld
version: 2
description: >-
  Hand-held recording: an initial rest of any length, then any number of poses (at least 9,
  better 20-40) held still by hand for 2 s or more in arbitrary, unknown orientations with free
  rotations between them. Accelerometer from the norm residual, gyro from integrating the motions
  between consecutive poses against the accelerometer's gravity directions.
sensor: both
options:
  free_poses: true
  min_static_s: 1
steps:
  - {kind: static, duration_s: 5, label: initial rest, prompt: Put the unit down in any orientation and keep it still}
  - repeat:
      times: 12
      steps:
        - {kind: rotation, duration_s: 2, label: 'move {i}', prompt: Turn the unit by hand to a new orientation}
        - {kind: static, duration_s: 3, label: 'pose {i}', prompt: Hold the unit still in this orientation}
