# Temperature calibration on a continuous chamber ramp: the chamber set-point follows the
# piecewise-linear profile of options.temperature_ramp_c (knots equally spaced over the session),
# heating then cooling so that heating-versus-cooling hysteresis is visible, while a six-position
# schedule is cycled.
name: thermal_ramp
version: 1
description: >-
  Continuous chamber ramp -10 -> 60 -> -10 C (knots equally spaced in time over the session) while
  six static poses (each axis up and down) are cycled 60 times; temperature drift and heating
  versus cooling hysteresis of biases and scales.
sensor: both
options:
  t_ref_c: 25
  temperature_ramp_c: [-10, 60, -10]
steps:
  - repeat:
      times: 60
      steps:
        - {kind: static, duration_s: 5, gravity: +x, label: '+x up #{i}'}
        - {kind: static, duration_s: 5, gravity: -x, label: '-x up #{i}'}
        - {kind: static, duration_s: 5, gravity: +y, label: '+y up #{i}'}
        - {kind: static, duration_s: 5, gravity: -y, label: '-y up #{i}'}
        - {kind: static, duration_s: 5, gravity: +z, label: '+z up #{i}'}
        - {kind: static, duration_s: 5, gravity: -z, label: '-z up #{i}'}
